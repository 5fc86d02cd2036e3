//! The MuJoCo robots' shared env loop: frame skip, reset, clamping, step counting.
//! What differs between robots (observation, reward, health, how an action drives the
//! actuators) is the [`Robot`] trait.

use std::marker::PhantomData;
use std::path::Path;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::{Env, EnvName, EnvSpec, Reward, Step};
use crate::error::{Error, Result};
use crate::files::short_hash;
use crate::sim::{Data, Model, SimState};

/// Episode length in env steps.
const MAX_STEPS: usize = 1000;
/// Reset noise of the walkers: qpos = qpos0 + U(-s, s), qvel = s N(0, 1).
const RESET_NOISE: f64 = 0.1;

/// What makes one MuJoCo robot: its model, layout, observation, reward and health rule.
pub trait Robot: Send + Sync + 'static {
    /// Which environment this robot is.
    const NAME: EnvName;
    /// The shipped MJCF.
    const XML: &'static str;
    /// Observation length.
    const OBS_DIM: usize;
    /// Every joint's name, in model order.
    const JOINTS: &'static [&'static str];
    /// The joint (or site) each actuator drives, in actuator order.
    const ACTUATED: &'static [&'static str];
    /// Weight of the control cost `w |clamp(a)|^2` (0 where [`Robot::control_reward`] is
    /// not quadratic).
    const CTRL_COST: f64;
    /// Physics steps per env step.
    const FRAME_SKIP: usize = 5;

    /// The quantity whose change is the forward reward: the root's x position for the
    /// walkers (per second: [`Robot::forward_reward`]).
    fn progress(data: &Data) -> f64;
    /// The forward reward of a step from the progress before and after it: by default the
    /// change per second.
    fn forward_reward(before: f64, after: f64, dt: f64) -> f64 {
        (after - before) / dt
    }
    /// Writes the actuators' controls for a clamped action (by default the action itself).
    fn actuate(action: &[f64], ctrl: &mut [f64]) {
        ctrl.copy_from_slice(action);
    }
    /// The reward's control term for a clamped action: by default `-CTRL_COST |a|^2`.
    fn control_reward(action: &[f64]) -> f64 {
        -Self::CTRL_COST * action.iter().map(|a| a * a).sum::<f64>()
    }
    /// Puts `data` (already reset to the model's reference) in an episode's random initial
    /// state. By default the walkers': qpos = qpos0 + U(-0.1, 0.1), qvel = 0.1 N(0, 1).
    fn initial_state(data: &mut Data, rng: &mut ChaCha8Rng) {
        let qpos0 = data.model().qpos0().to_vec();
        for (q, q0) in data.qpos_mut().iter_mut().zip(qpos0) {
            *q = q0 + rng.gen_range(-RESET_NOISE..RESET_NOISE);
        }
        for v in data.qvel_mut() {
            *v = RESET_NOISE * rng.sample::<f64, _>(StandardNormal);
        }
    }
    /// Appends the observation of `data` to `out`.
    fn observe(data: &Data, out: &mut Vec<f64>);
    /// What each number of the observation is (OBS_DIM names), from the model's names.
    fn obs_names(model: &Model) -> Vec<String>;
    /// Post-step computations the observation needs (e.g. contact forces).
    fn after_step(_data: &mut Data) {}
    /// The contact cost and healthy bonus of the state after a step, and whether the
    /// episode terminates there.
    fn health(data: &Data) -> (Reward, bool);
    /// The name of the task's goal state, if it has one (the walkers have none).
    const GOAL: Option<&'static str> = None;
    /// Whether an episode that ended so (in a terminal state or not, with these summed
    /// reward terms) reached the goal state.
    fn succeeded(_terminated: bool, _episode: &Reward) -> bool {
        false
    }
    /// The step's reward from all its terms and whether it ended the episode: by default
    /// the terms as they are.
    fn step_reward(terms: Reward, _terminated: bool) -> Reward {
        terms
    }
}

/// A MuJoCo robot as an [`Env`].
pub struct MjEnv<R: Robot> {
    data: Data,
    spec: EnvSpec,
    steps: usize,
    robot: PhantomData<R>,
}

impl<R: Robot> MjEnv<R> {
    /// Loads the shipped model, or a user's MJCF file (`path`) with the same layout.
    pub fn load(path: Option<&Path>) -> Result<Self> {
        let (model, text, source) = match path {
            None => (Model::from_xml(R::XML)?, R::XML.as_bytes().to_vec(), None),
            Some(p) => {
                let text = std::fs::read(p).map_err(|e| Error::io(p, e))?;
                (Model::from_file(p)?, text, Some(p.display().to_string()))
            }
        };
        let source = source.unwrap_or_else(|| format!("shipped {}", R::NAME));
        Self::with_model(model, short_hash(&text), &source)
    }

    fn with_model(model: Arc<Model>, model_hash: String, source: &str) -> Result<Self> {
        check_layout::<R>(&model, source)?;
        let ranges = model.ctrl_range();
        let (act_low, act_high) = ranges
            .iter()
            .map(|r| r.expect("layout check requires limited controls"))
            .unzip();
        let spec = EnvSpec {
            name: R::NAME,
            obs_dim: R::OBS_DIM,
            act_dim: model.nu(),
            dt: model.timestep() * R::FRAME_SKIP as f64,
            frame_skip: R::FRAME_SKIP,
            act_low,
            act_high,
            max_steps: MAX_STEPS,
            model_hash,
            ctrl_cost: R::CTRL_COST,
            obs_names: R::obs_names(&model),
            act_names: R::ACTUATED.iter().map(|j| j.to_string()).collect(),
        };
        let mut env = MjEnv {
            data: Data::new(&model)?,
            spec,
            steps: 0,
            robot: PhantomData,
        };
        env.data.forward()?;
        Ok(env)
    }

    /// The simulation data (read only).
    pub fn data(&self) -> &Data {
        &self.data
    }

    /// The simulation data, to set up states a test needs (call `forward` afterwards).
    pub fn data_mut(&mut self) -> &mut Data {
        &mut self.data
    }
}

fn check_layout<R: Robot>(model: &Model, source: &str) -> Result<()> {
    let layout_error = |problem: String| Error::Layout {
        model: source.to_string(),
        robot: R::NAME.to_string(),
        problem,
    };
    let timestep = model.timestep();
    if !(timestep.is_finite() && timestep > 0.0) {
        return Err(layout_error(format!(
            "its timestep is {timestep}: it must be a positive number of seconds"
        )));
    }
    let joints = model.joint_names();
    if joints != R::JOINTS {
        return Err(layout_error(format!(
            "joints are {joints:?}, expected {:?}",
            R::JOINTS
        )));
    }
    let actuated = model.actuator_targets();
    if actuated != R::ACTUATED {
        return Err(layout_error(format!(
            "actuators drive {actuated:?}, expected {:?}",
            R::ACTUATED
        )));
    }
    if let Some(i) = model.ctrl_range().iter().position(Option::is_none) {
        return Err(layout_error(format!(
            "actuator {i} ({}) has no control range (ctrllimited)",
            R::ACTUATED[i]
        )));
    }
    Ok(())
}

impl<R: Robot> Env for MjEnv<R> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f64>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.data.reset();
        R::initial_state(&mut self.data, &mut rng);
        self.data.forward()?;
        R::after_step(&mut self.data);
        self.steps = 0;
        Ok(self.observe())
    }

    fn step(&mut self, action: &[f64]) -> Result<Step> {
        self.spec.check_action(action)?;
        let clamped = self.spec.clamp(action);
        R::actuate(&clamped, self.data.ctrl_mut());
        let before = R::progress(&self.data);
        self.data.step(self.spec.frame_skip)?;
        R::after_step(&mut self.data);
        let after = R::progress(&self.data);
        self.steps += 1;
        let (mut reward, terminated) = R::health(&self.data);
        reward.forward = R::forward_reward(before, after, self.spec.dt);
        reward.control = R::control_reward(&clamped);
        let reward = R::step_reward(reward, terminated);
        let obs = self.observe();
        if !(reward.total().is_finite() && obs.iter().all(|v| v.is_finite())) {
            return Err(Error::Invalid(format!(
                "the simulation gave a non-finite observation or reward at t = {:.3} s",
                self.data.time()
            )));
        }
        Ok(Step {
            obs,
            reward,
            terminated,
            truncated: !terminated && self.steps >= self.spec.max_steps,
        })
    }

    fn observe(&self) -> Vec<f64> {
        let mut obs = Vec::with_capacity(R::OBS_DIM);
        R::observe(&self.data, &mut obs);
        obs
    }

    fn state(&self) -> SimState {
        self.data.capture()
    }

    fn control_reward(&self, action: &[f64]) -> f64 {
        R::control_reward(&self.spec.clamp(action))
    }

    fn goal(&self) -> Option<&'static str> {
        R::GOAL
    }

    fn succeeded(&self, terminated: bool, episode: &Reward) -> bool {
        R::succeeded(terminated, episode)
    }

    fn restore(&mut self, state: &SimState) -> Result<()> {
        self.data.restore(state)?;
        R::after_step(&mut self.data);
        self.steps = (state.time / self.spec.dt).round() as usize;
        Ok(())
    }

    fn geoms(&self) -> Vec<super::Geom> {
        let shapes = self.data.model().geom_shapes();
        shapes
            .into_iter()
            .zip(self.data.geom_poses())
            .map(|(shape, (position, rotation))| super::Geom {
                shape,
                position,
                rotation,
            })
            .collect()
    }

    /// Body 1, the robot's root (the layout check requires a body under the world).
    fn root_pose(&self) -> ([f64; 3], [f64; 4]) {
        self.data
            .body_pose(1)
            .unwrap_or(([0.0; 3], [1.0, 0.0, 0.0, 0.0]))
    }

    fn fork(&self) -> Result<Box<dyn Env>> {
        let model = Arc::clone(self.data.model());
        let mut env = MjEnv::<R> {
            data: Data::new(&model)?,
            spec: self.spec.clone(),
            steps: 0,
            robot: PhantomData,
        };
        env.data.forward()?;
        Ok(Box::new(env))
    }
}
