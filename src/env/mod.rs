//! Environments: one [`Env`] trait, the MuJoCo robots and the LQG system.
//!
//! The semantics follow Gymnasium v5 (frame skip, reset noise, observation layout,
//! termination), with one deliberate change: the control cost is charged on the action the
//! actuators receive (clamped to the control range), not on the raw action, so that the
//! confounding noise does not dominate every return.

mod ant;
mod half_cheetah;
mod lander;
pub mod lqg;
mod mujoco;
pub mod noise;

use std::path::Path;

use serde::{Deserialize, Serialize};

pub use ant::Ant;
pub use half_cheetah::HalfCheetah;
pub use lander::Lander;
pub use mujoco::{MjEnv, Robot};

use crate::error::Result;
use crate::sim::SimState;

/// The environments causil knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum EnvName {
    /// Planar half-cheetah runner (obs 17, act 6).
    HalfCheetah,
    /// Four-legged ant (obs 105, act 8).
    Ant,
    /// Planar lander with main and side engines, after Gymnasium's LunarLanderContinuous
    /// (obs 8, act 2).
    Lander,
    /// The sliding brick of the paper's appendix B.3 (obs 2, act 1), with a known optimal
    /// linear controller.
    Lqg,
    /// An environment causil does not simulate: a recording made outside causil (from
    /// Python, by `causil_py`), whose info's `source` names it. The offline learners train
    /// on it; nothing that steps or resimulates the environment runs.
    #[value(skip)]
    External,
}

impl EnvName {
    /// The name as written on the command line and in files.
    pub fn as_str(self) -> &'static str {
        match self {
            EnvName::HalfCheetah => "half-cheetah",
            EnvName::Ant => "ant",
            EnvName::Lander => "lander",
            EnvName::Lqg => "lqg",
            EnvName::External => "external",
        }
    }

    /// Parses the name written by [`EnvName::as_str`].
    pub fn parse(name: &str) -> Option<EnvName> {
        [
            EnvName::HalfCheetah,
            EnvName::Ant,
            EnvName::Lander,
            EnvName::Lqg,
            EnvName::External,
        ]
        .into_iter()
        .find(|e| e.as_str() == name)
    }

    /// The default confounding noise scale sigma: the paper's 3 for half-cheetah, 2 for
    /// the ant and 0.5 for the lander; 1 (the paper's standard normal) for the LQG system
    /// and for an environment outside causil.
    pub fn default_sigma(self) -> f64 {
        match self {
            EnvName::HalfCheetah => 3.0,
            EnvName::Ant => 2.0,
            EnvName::Lander => 0.5,
            EnvName::Lqg | EnvName::External => 1.0,
        }
    }

    /// The observation and action lengths of this environment (a user's model of the robot
    /// has its layout, so these too); None for an environment outside causil, whose
    /// recording states them.
    pub fn dims(self) -> Option<(usize, usize)> {
        use mujoco::Robot;
        Some(match self {
            EnvName::HalfCheetah => (HalfCheetah::OBS_DIM, HalfCheetah::ACTUATED.len()),
            EnvName::Ant => (Ant::OBS_DIM, Ant::ACTUATED.len()),
            EnvName::Lander => (Lander::OBS_DIM, Lander::ACTUATED.len()),
            EnvName::Lqg => (2, 1),
            EnvName::External => return None,
        })
    }

    /// Builds the environment, from the shipped model or from a user's MJCF file with the
    /// same joint and actuator layout.
    pub fn make(self, model: Option<&Path>) -> Result<Box<dyn Env>> {
        Ok(match self {
            EnvName::HalfCheetah => Box::new(MjEnv::<HalfCheetah>::load(model)?),
            EnvName::Ant => Box::new(MjEnv::<Ant>::load(model)?),
            EnvName::Lander => Box::new(MjEnv::<Lander>::load(model)?),
            EnvName::Lqg => {
                if let Some(path) = model {
                    return Err(crate::Error::Invalid(format!(
                        "the lqg environment has no model file (got --model {})",
                        path.display()
                    )));
                }
                Box::new(lqg::Lqg::new(lqg::LqgConfig::default()))
            }
            EnvName::External => {
                return Err(crate::Error::Invalid(
                    "the environment is outside causil (a recording made from Python): causil \
                     cannot step or resimulate it; the offline learners (bc, residuil, 2sls, \
                     oracle, unconfounded) train on its recording, and causil_py's policy \
                     loader runs the policy in the environment itself"
                        .into(),
                ))
            }
        })
    }
}

impl std::fmt::Display for EnvName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What an environment is: sizes, timing, action box and the model it simulates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Which environment.
    pub name: EnvName,
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Seconds of simulated time per env step (timestep x frame skip).
    pub dt: f64,
    /// Physics steps per env step.
    pub frame_skip: usize,
    /// Lower bound of the action box (act_dim).
    pub act_low: Vec<f64>,
    /// Upper bound of the action box (act_dim).
    pub act_high: Vec<f64>,
    /// Steps after which an episode is truncated.
    pub max_steps: usize,
    /// Hash of the model definition (SHA-256 of the MJCF text, or of the LQG constants).
    pub model_hash: String,
    /// Weight w of the reward's control term `-w |clamp(a)|^2`.
    pub ctrl_cost: f64,
    /// What each observation number is (obs_dim), e.g. "bthigh angle", "rootx velocity".
    pub obs_names: Vec<String>,
    /// What each action number drives (act_dim): the actuated joint.
    pub act_names: Vec<String>,
}

impl EnvSpec {
    /// The reward's control term for an action: `-w |clamp(a)|^2`.
    pub fn control_reward(&self, action: &[f64]) -> f64 {
        -self.ctrl_cost * self.clamp(action).iter().map(|a| a * a).sum::<f64>()
    }

    /// Clamps an action into the action box, as the actuators see it.
    pub fn clamp(&self, action: &[f64]) -> Vec<f64> {
        action
            .iter()
            .zip(self.act_low.iter().zip(&self.act_high))
            .map(|(&a, (&lo, &hi))| a.clamp(lo, hi))
            .collect()
    }

    /// Checks an action's length and that it is finite.
    pub fn check_action(&self, action: &[f64]) -> Result<()> {
        if action.len() != self.act_dim {
            return Err(crate::Error::Invalid(format!(
                "{} takes actions of length {}, got {}",
                self.name,
                self.act_dim,
                action.len()
            )));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(crate::Error::Invalid(format!(
                "action component {i} is not finite ({})",
                action[i]
            )));
        }
        Ok(())
    }
}

/// The reward of one step, by term; costs are negative.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Reward {
    /// Forward progress: x velocity of the root (LQG: minus the state cost; lander: the
    /// change of its shaping potential).
    pub forward: f64,
    /// Minus the control cost, on the clamped action (lander: minus the fuel).
    pub control: f64,
    /// Minus the contact cost (ant).
    pub contact: f64,
    /// The healthy bonus (ant); the outcome (lander: +100 landed, -100 crashed).
    pub healthy: f64,
}

impl Reward {
    /// The reward: the sum of its terms.
    pub fn total(&self) -> f64 {
        self.forward + self.control + self.contact + self.healthy
    }

    /// Adds another step's terms to these.
    pub fn accumulate(&mut self, other: &Reward) {
        self.forward += other.forward;
        self.control += other.control;
        self.contact += other.contact;
        self.healthy += other.healthy;
    }
}

/// The outcome of one env step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation after the step (obs_dim).
    pub obs: Vec<f64>,
    /// The reward, by term.
    pub reward: Reward,
    /// The episode ended in a terminal state (ant unhealthy, lander landed or crashed).
    pub terminated: bool,
    /// The episode reached its step limit.
    pub truncated: bool,
}

/// An environment that can be reset, stepped, and captured and restored exactly.
pub trait Env: Send + Sync {
    /// Sizes, timing and model of this environment.
    fn spec(&self) -> &EnvSpec;
    /// Starts an episode from a seeded random initial state; returns the observation.
    fn reset(&mut self, seed: u64) -> Result<Vec<f64>>;
    /// Applies an action (clamped to the action box) for one env step.
    fn step(&mut self, action: &[f64]) -> Result<Step>;
    /// The observation of the current state.
    fn observe(&self) -> Vec<f64>;
    /// The full state, enough to continue bit for bit.
    fn state(&self) -> SimState;
    /// The reward's control term of an action (clamped to the action box), as a step with
    /// it would charge.
    fn control_reward(&self, action: &[f64]) -> f64 {
        self.spec().control_reward(action)
    }
    /// The name of the task's goal state, if it has one: the lander's "landed" (at rest on
    /// its legs); the walkers and the LQG system have none.
    fn goal(&self) -> Option<&'static str> {
        None
    }
    /// Whether an episode that ended so (in a terminal state or not, with these summed
    /// reward terms) reached the goal state.
    fn succeeded(&self, _terminated: bool, _episode: &Reward) -> bool {
        false
    }
    /// Restores a captured state; the step count follows from its time.
    fn restore(&mut self, state: &SimState) -> Result<()>;
    /// A fresh environment on the same model (for parallel work).
    fn fork(&self) -> Result<Box<dyn Env>>;
    /// The body parts of the current state in the world frame, to draw it (the `/scene`
    /// topic); valid after [`Env::reset`] or [`Env::restore`].
    fn geoms(&self) -> Vec<Geom>;
    /// The pose of the robot's root body in the world frame, position and unit quaternion
    /// (w, x, y, z): the frame a viewer follows (the `/tf` topic); valid when
    /// [`Env::geoms`] is.
    fn root_pose(&self) -> ([f64; 3], [f64; 4]);
}

/// A body part to draw: its shape and its pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geom {
    /// Type, size and colour.
    pub shape: crate::sim::GeomShape,
    /// Position of its centre.
    pub position: [f64; 3],
    /// Rotation matrix, row-major.
    pub rotation: [f64; 9],
}
