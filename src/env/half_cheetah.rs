//! Half-cheetah: planar runner, observation `qpos[1:] ++ qvel` (17), never terminates.
//! Reward: `(x_after - x_before) / dt - 0.1 |clamp(a)|^2`.

use super::mujoco::Robot;
use super::{EnvName, Reward};
use crate::sim::{Data, Model};

/// The half-cheetah robot (see `models/half_cheetah.xml`).
pub struct HalfCheetah;

impl Robot for HalfCheetah {
    const NAME: EnvName = EnvName::HalfCheetah;
    const XML: &'static str = include_str!("../../models/half_cheetah.xml");
    const OBS_DIM: usize = 17;
    const JOINTS: &'static [&'static str] = &[
        "rootx", "rootz", "rooty", "bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot",
    ];
    const ACTUATED: &'static [&'static str] =
        &["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"];
    const CTRL_COST: f64 = 0.1;

    fn progress(data: &Data) -> f64 {
        data.qpos()[0]
    }

    fn observe(data: &Data, out: &mut Vec<f64>) {
        out.extend_from_slice(&data.qpos()[1..]);
        out.extend_from_slice(data.qvel());
    }

    fn obs_names(_model: &Model) -> Vec<String> {
        let positions = Self::JOINTS[1..].iter().map(|j| format!("{j} position"));
        let velocities = Self::JOINTS.iter().map(|j| format!("{j} velocity"));
        positions.chain(velocities).collect()
    }

    fn health(_data: &Data) -> (Reward, bool) {
        (Reward::default(), false)
    }
}
