//! The JSON messages of a recording, their JSON Schemas, and conversions to and from
//! [`Episode`]s.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use super::{Episode, RecordingInfo};
use crate::data::rollout::{EpisodeSummary, StepRecord};
use crate::env::Reward;
use crate::sim::SimState;

/// Topic of the per-step records.
pub(crate) const STEP_TOPIC: &str = "/step";
/// Topic of the simulator states.
pub(crate) const STATE_TOPIC: &str = "/state";
/// Topic of the end-of-episode records.
pub(crate) const EPISODE_TOPIC: &str = "/episode";
/// The topics every recording has, in this order.
pub(crate) const TOPICS: [&str; 3] = [STEP_TOPIC, STATE_TOPIC, EPISODE_TOPIC];
/// Name of the metadata record that holds the [`RecordingInfo`].
pub(crate) const METADATA_NAME: &str = "causil";
/// Key of the metadata entry that holds the [`RecordingInfo`] as JSON.
pub(crate) const INFO_KEY: &str = "info";

/// A reward by term, with its total.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct RewardMessage {
    forward: f64,
    control: f64,
    contact: f64,
    healthy: f64,
    total: f64,
}

impl From<&Reward> for RewardMessage {
    fn from(r: &Reward) -> Self {
        RewardMessage {
            forward: r.forward,
            control: r.control,
            contact: r.contact,
            healthy: r.healthy,
            total: r.total(),
        }
    }
}

impl RewardMessage {
    /// The reward, if the total is the sum of the terms.
    fn reward(&self) -> Result<Reward, String> {
        let reward = Reward {
            forward: self.forward,
            control: self.control,
            contact: self.contact,
            healthy: self.healthy,
        };
        if reward.total() != self.total {
            return Err(format!(
                "the reward total {} is not the sum of its terms ({})",
                self.total,
                reward.total()
            ));
        }
        Ok(reward)
    }
}

/// A message about step `t` of an episode.
pub(crate) trait Numbered {
    /// (episode, t).
    fn numbered(&self) -> (usize, usize);
}

/// A `/step` message: step `t` of episode `episode`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct StepMessage {
    episode: usize,
    t: usize,
    obs: Vec<f64>,
    action: Vec<f64>,
    expert_action: Vec<f64>,
    noise: Vec<f64>,
    reward: RewardMessage,
    terminated: bool,
    truncated: bool,
}

/// A `/state` message: the simulator state before step `t` of episode `episode`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct StateMessage {
    episode: usize,
    t: usize,
    time: f64,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    act: Vec<f64>,
    ctrl: Vec<f64>,
    qacc_warmstart: Vec<f64>,
}

/// An `/episode` message, written after the episode's steps.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct EpisodeMessage {
    pub episode: usize,
    #[serde(with = "seed_text")]
    env_seed: u64,
    #[serde(with = "seed_text")]
    noise_seed: u64,
    pub steps: usize,
    #[serde(rename = "return")]
    ret: f64,
    reward: RewardMessage,
    terminated: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    final_obs: Option<Vec<f64>>,
}

impl Numbered for StepMessage {
    fn numbered(&self) -> (usize, usize) {
        (self.episode, self.t)
    }
}

impl Numbered for StateMessage {
    fn numbered(&self) -> (usize, usize) {
        (self.episode, self.t)
    }
}

impl StepMessage {
    /// The message of step `step` of episode `episode`.
    pub fn new(episode: usize, step: &StepRecord) -> Self {
        StepMessage {
            episode,
            t: step.t,
            obs: step.obs.clone(),
            action: step.action.clone(),
            expert_action: step.expert_action.clone(),
            noise: step.noise.clone(),
            reward: RewardMessage::from(&step.reward),
            terminated: step.terminated,
            truncated: step.truncated,
        }
    }

    /// The step, with the state recorded before it.
    pub fn into_record(self, state: StateMessage) -> Result<StepRecord, String> {
        Ok(StepRecord {
            t: self.t,
            reward: self.reward.reward()?,
            obs: self.obs,
            action: self.action,
            expert_action: self.expert_action,
            noise: self.noise,
            terminated: self.terminated,
            truncated: self.truncated,
            state: Some(state.into_state()),
        })
    }
}

impl StateMessage {
    /// The message of `state`, before step `t` of episode `episode`.
    pub fn new(episode: usize, t: usize, state: &SimState) -> Self {
        StateMessage {
            episode,
            t,
            time: state.time,
            qpos: state.qpos.clone(),
            qvel: state.qvel.clone(),
            act: state.act.clone(),
            ctrl: state.ctrl.clone(),
            qacc_warmstart: state.qacc_warmstart.clone(),
        }
    }

    fn into_state(self) -> SimState {
        SimState {
            time: self.time,
            qpos: self.qpos,
            qvel: self.qvel,
            act: self.act,
            ctrl: self.ctrl,
            qacc_warmstart: self.qacc_warmstart,
        }
    }
}

impl EpisodeMessage {
    /// The closing message of `episode`.
    pub fn new(episode: &Episode) -> Self {
        EpisodeMessage {
            episode: episode.index,
            env_seed: episode.env_seed,
            noise_seed: episode.noise_seed,
            steps: episode.summary.steps,
            ret: episode.summary.ret(),
            reward: RewardMessage::from(&episode.summary.reward),
            terminated: episode.summary.terminated,
            final_obs: episode.final_obs.clone(),
        }
    }

    /// The episode made of this record and its steps.
    pub fn into_episode(self, steps: Vec<StepRecord>) -> Result<Episode, String> {
        let reward = self.reward.reward()?;
        if self.ret != reward.total() {
            return Err(format!(
                "the return {} is not the reward total {}",
                self.ret,
                reward.total()
            ));
        }
        Ok(Episode {
            index: self.episode,
            env_seed: self.env_seed,
            noise_seed: self.noise_seed,
            steps,
            summary: EpisodeSummary {
                steps: self.steps,
                reward,
                terminated: self.terminated,
            },
            final_obs: self.final_obs,
        })
    }
}

/// The JSON Schema (draft 2020-12) of each topic's messages: (topic, schema name, schema).
pub(crate) fn schemas(info: &RecordingInfo) -> [(&'static str, &'static str, Value); 3] {
    let step = object(
        "One environment step: the observation before it, the executed (noisy) action, \
         the expert's clean action, the noise, and the reward by term.",
        &[
            ("episode", integer("Episode index, from 0.")),
            ("t", integer("Step index within the episode, from 0.")),
            (
                "obs",
                numbers(
                    &format!("Observation before the step{}.", named(&info.obs_names)),
                    Some(info.obs_dim),
                ),
            ),
            (
                "action",
                numbers(
                    &format!(
                        "Executed action before clamping: expert action plus noise{}.",
                        named(&info.act_names)
                    ),
                    Some(info.act_dim),
                ),
            ),
            (
                "expert_action",
                numbers("The expert's clean action.", Some(info.act_dim)),
            ),
            (
                "noise",
                numbers(
                    "The noise added: action - expert_action.",
                    Some(info.act_dim),
                ),
            ),
            ("reward", reward_schema("The step's reward.")),
            (
                "terminated",
                boolean("The episode ended in a terminal state after this step."),
            ),
            (
                "truncated",
                boolean("The episode reached its step limit after this step."),
            ),
        ],
    );
    let state = object(
        "The full simulator state before step t (matching that step's obs).",
        &[
            ("episode", integer("Episode index, from 0.")),
            ("t", integer("Step index within the episode, from 0.")),
            (
                "time",
                number("Simulated time since the episode's reset, seconds."),
            ),
            ("qpos", numbers("Generalised positions (nq).", None)),
            ("qvel", numbers("Generalised velocities (nv).", None)),
            ("act", numbers("Actuator activations (na).", None)),
            ("ctrl", numbers("Controls (nu).", None)),
            (
                "qacc_warmstart",
                numbers("Constraint solver warm start (nv).", None),
            ),
        ],
    );
    let episode = object(
        "The end of an episode, written after its steps.",
        &[
            ("episode", integer("Episode index, from 0.")),
            ("env_seed", seed("Seed of the environment reset")),
            ("noise_seed", seed("Seed of the noise process")),
            ("steps", integer("Number of steps in the episode.")),
            ("return", number("Sum of all rewards.")),
            ("reward", reward_schema("Sum of the rewards, by term.")),
            (
                "terminated",
                boolean("The episode ended in a terminal state (not at the step limit)."),
            ),
            (
                "final_obs",
                numbers(
                    "The observation after the last step (the next observation of the last \
                     transition).",
                    Some(info.obs_dim),
                ),
            ),
        ],
    );
    let top = |title: &str, mut schema: Value| {
        schema["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
        schema["title"] = json!(title);
        schema
    };
    [
        (STEP_TOPIC, "causil.Step", top("causil.Step", step)),
        (STATE_TOPIC, "causil.State", top("causil.State", state)),
        (
            EPISODE_TOPIC,
            "causil.Episode",
            top("causil.Episode", episode),
        ),
    ]
}

/// ": [0] name, [1] name, ..." for a description, or nothing without names.
fn named(names: &[String]) -> String {
    if names.is_empty() {
        return String::new();
    }
    let list: Vec<String> = names
        .iter()
        .enumerate()
        .map(|(i, n)| format!("[{i}] {n}"))
        .collect();
    format!(": {}", list.join(", "))
}

/// A seed: decimal text, since seeds use all 64 bits and JSON numbers beyond 2^53 lose
/// precision in JavaScript readers (Foxglove).
fn seed(description: &str) -> Value {
    json!({
        "type": "string",
        "pattern": "^[0-9]+$",
        "description": format!("{description}, as decimal text (it may exceed 2^53)."),
    })
}

/// Seeds written as decimal text and read from text or (older files) numbers.
mod seed_text {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(seed: &u64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&seed.to_string())
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Seed {
        Text(String),
        Number(u64),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u64, D::Error> {
        match Seed::deserialize(d)? {
            Seed::Number(n) => Ok(n),
            Seed::Text(t) => t.parse().map_err(serde::de::Error::custom),
        }
    }
}

fn reward_schema(description: &str) -> Value {
    object(
        description,
        &[
            (
                "forward",
                number("Forward progress (LQG: minus the state cost)."),
            ),
            ("control", number("Minus the control cost.")),
            ("contact", number("Minus the contact cost.")),
            ("healthy", number("The healthy bonus.")),
            ("total", number("The sum of the terms.")),
        ],
    )
}

/// An object schema whose properties are all required.
fn object(description: &str, properties: &[(&str, Value)]) -> Value {
    let names: Vec<&str> = properties.iter().map(|(name, _)| *name).collect();
    let properties: serde_json::Map<String, Value> = properties
        .iter()
        .map(|(name, schema)| (name.to_string(), schema.clone()))
        .collect();
    json!({
        "type": "object",
        "description": description,
        "properties": properties,
        "required": names,
    })
}

/// An array of numbers, of length `len` when known.
fn numbers(description: &str, len: Option<usize>) -> Value {
    let mut schema = json!({
        "type": "array",
        "description": description,
        "items": { "type": "number" },
    });
    if let Some(len) = len {
        schema["minItems"] = json!(len);
        schema["maxItems"] = json!(len);
    }
    schema
}

fn integer(description: &str) -> Value {
    json!({ "type": "integer", "minimum": 0, "description": description })
}

fn number(description: &str) -> Value {
    json!({ "type": "number", "description": description })
}

fn boolean(description: &str) -> Value {
    json!({ "type": "boolean", "description": description })
}

#[cfg(test)]
mod tests;
