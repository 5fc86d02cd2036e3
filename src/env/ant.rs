//! Ant: free-floating torso on four legs. Observation
//! `qpos[2:] ++ qvel ++ clip(cfrc_ext[1:], -1, 1)` (13 + 14 + 78 = 105). Reward:
//! `1 (healthy) + torso x velocity - 0.5 |clamp(a)|^2 - 5e-4 |clip(cfrc_ext[1:])|^2`;
//! terminates when the torso height leaves [0.2, 1.0] or the state is not finite.
//!
//! As in Gymnasium, the x velocity comes from the torso's body position `xpos`, which
//! lags `qpos` by one physics substep. After a restore, `xpos` is recomputed from the
//! restored `qpos`, so the first reward after a restore differs from the original run by
//! that lag; observations and states are unaffected.

use super::mujoco::Robot;
use super::{EnvName, Reward};
use crate::sim::{Data, Model};

/// The ant robot (see `models/ant.xml`).
pub struct Ant;

/// Body index of the torso (0 is the world).
const TORSO: usize = 1;
/// Healthy torso height range.
const HEALTHY_Z: (f64, f64) = (0.2, 1.0);
/// Weight of the contact cost on clipped external forces.
const CONTACT_COST: f64 = 5e-4;

fn clipped_contacts(data: &Data) -> impl Iterator<Item = f64> + '_ {
    data.cfrc_ext()[6..].iter().map(|f| f.clamp(-1.0, 1.0))
}

impl Robot for Ant {
    const NAME: EnvName = EnvName::Ant;
    const XML: &'static str = include_str!("../../models/ant.xml");
    const OBS_DIM: usize = 105;
    const JOINTS: &'static [&'static str] = &[
        "root", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3", "hip_4", "ankle_4",
    ];
    const ACTUATED: &'static [&'static str] = &[
        "hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3",
    ];
    const CTRL_COST: f64 = 0.5;

    fn progress(data: &Data) -> f64 {
        data.xpos(TORSO)[0]
    }

    fn observe(data: &Data, out: &mut Vec<f64>) {
        out.extend_from_slice(&data.qpos()[2..]);
        out.extend_from_slice(data.qvel());
        out.extend(clipped_contacts(data));
    }

    fn obs_names(model: &Model) -> Vec<String> {
        let hinges = &Self::JOINTS[1..];
        let root = ["torso z", "torso qw", "torso qx", "torso qy", "torso qz"];
        let root_vel = [
            "torso vx", "torso vy", "torso vz", "torso wx", "torso wy", "torso wz",
        ];
        let forces = [
            "torque x", "torque y", "torque z", "force x", "force y", "force z",
        ];
        let bodies = model.body_names();
        root.iter()
            .map(|r| r.to_string())
            .chain(hinges.iter().map(|j| format!("{j} angle")))
            .chain(root_vel.iter().map(|r| r.to_string()))
            .chain(hinges.iter().map(|j| format!("{j} velocity")))
            .chain(
                bodies
                    .iter()
                    .skip(1)
                    .flat_map(|b| forces.iter().map(move |f| format!("{b} contact {f}"))),
            )
            .collect()
    }

    fn after_step(data: &mut Data) {
        data.rne_post_constraint();
    }

    fn health(data: &Data) -> (Reward, bool) {
        let finite = data.qpos().iter().chain(data.qvel()).all(|v| v.is_finite());
        let z = data.qpos()[2];
        let healthy = finite && (HEALTHY_Z.0..=HEALTHY_Z.1).contains(&z);
        let contact = -CONTACT_COST * clipped_contacts(data).map(|f| f * f).sum::<f64>();
        let reward = Reward {
            contact,
            healthy: if healthy { 1.0 } else { 0.0 },
            ..Reward::default()
        };
        (reward, !healthy)
    }
}
