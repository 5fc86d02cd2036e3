//! The full simulator state of MuJoCo 2.2 (which has no `mj_getState`).

use serde::{Deserialize, Serialize};

use super::{Model, Result, SimError};

/// Everything that determines the next step: time, qpos, qvel, act, ctrl and the solver's
/// warm start (without it a restored step is close, but not bit-identical).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimState {
    /// Simulated time in seconds.
    pub time: f64,
    /// Generalised positions (nq).
    pub qpos: Vec<f64>,
    /// Generalised velocities (nv).
    pub qvel: Vec<f64>,
    /// Actuator activations (na).
    pub act: Vec<f64>,
    /// Controls (nu).
    pub ctrl: Vec<f64>,
    /// Constraint solver warm start (nv).
    pub qacc_warmstart: Vec<f64>,
}

impl SimState {
    /// Checks the sizes against a model and that every number is finite.
    pub fn check(&self, model: &Model) -> Result<()> {
        self.check_sizes(model.nq(), model.nv(), model.na(), model.nu())
    }

    /// Checks the sizes `(nq, nv, na, nu)` and that every number is finite.
    pub fn check_sizes(&self, nq: usize, nv: usize, na: usize, nu: usize) -> Result<()> {
        let fields: [(&str, &[f64], usize); 5] = [
            ("qpos", &self.qpos, nq),
            ("qvel", &self.qvel, nv),
            ("act", &self.act, na),
            ("ctrl", &self.ctrl, nu),
            ("qacc_warmstart", &self.qacc_warmstart, nv),
        ];
        for (name, values, len) in fields {
            if values.len() != len {
                return Err(SimError::Invalid(format!(
                    "state field {name} has {} numbers, the model needs {len}",
                    values.len()
                )));
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(SimError::Invalid(format!(
                    "state field {name} holds a non-finite number"
                )));
            }
        }
        if !self.time.is_finite() {
            return Err(SimError::Invalid("state time is not finite".into()));
        }
        Ok(())
    }
}
