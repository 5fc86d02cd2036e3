//! Experts: the shipped trained policies of the robots, the LQG system's optimal
//! controller, and any policy file a user passes.

use std::path::{Path, PathBuf};

use super::baselines::LqgExpert;
use crate::env::lqg::LqgConfig;
use crate::env::{short_hash, EnvName, EnvSpec};
use crate::error::{Error, Result};
use crate::policy::Policy;

/// An expert ready to act, with what a recording says about it.
pub struct Expert {
    /// The policy.
    pub policy: Box<dyn Policy>,
    /// What it is: a file path, or "lqg-optimal".
    pub description: String,
    /// Hash of its file (or of its gain for the LQG controller).
    pub hash: String,
    /// How it was trained, in words (from its file's metadata).
    pub training: String,
}

/// How a policy file's policy was trained, in words: the algorithm, and for SAC the noise
/// in the loop.
fn training(meta: &crate::policy::file::PolicyMeta) -> String {
    if meta.algo != "sac" {
        return match &meta.data_hash {
            Some(hash) => format!("{} on recording {hash}", meta.algo),
            None => meta.algo.clone(),
        };
    }
    let steps = meta.config["steps"].as_u64().unwrap_or_default();
    match serde_json::from_value::<crate::env::noise::NoiseConfig>(meta.config["noise"].clone()) {
        Ok(n) if n.sigma > 0.0 => format!(
            "sac under TCN sigma {}, H {}, {} noise (budget {steps} steps)",
            n.sigma, n.horizon, n.dims
        ),
        _ => format!("sac without noise (budget {steps} steps)"),
    }
}

/// The shipped expert of `env` (`models/experts/<env>.policy`), compiled into the binary
/// like the models, so that an installed or moved binary has it: its name and bytes.
pub fn shipped(env: EnvName) -> Option<(&'static str, &'static [u8])> {
    match env {
        EnvName::HalfCheetah => Some((
            "models/experts/half-cheetah.policy",
            include_bytes!("../../models/experts/half-cheetah.policy"),
        )),
        EnvName::Ant => Some((
            "models/experts/ant.policy",
            include_bytes!("../../models/experts/ant.policy"),
        )),
        EnvName::Lander => Some((
            "models/experts/lander.policy",
            include_bytes!("../../models/experts/lander.policy"),
        )),
        EnvName::Lqg => None,
    }
}

/// The expert for the environment of `spec`: the file `path` if given, else the shipped
/// one (the optimal controller for the LQG system). The policy must fit the env (name,
/// dimensions, and the model it was trained on, when its file names one).
pub fn load(spec: &EnvSpec, path: Option<&Path>) -> Result<Expert> {
    let env = spec.name;
    if env == EnvName::Lqg && path.is_none() {
        let expert = LqgExpert::new(&LqgConfig::default());
        let hash = short_hash(format!("{:?}", expert.gain).as_bytes());
        return Ok(Expert {
            policy: Box::new(expert),
            description: "lqg-optimal".into(),
            hash,
            training: "the optimal controller of the LQG system (Riccati)".into(),
        });
    }
    // The shipped expert is named relative to the project, so that no file written with
    // it holds a path of this machine; its hash identifies it.
    let (path, bytes, description) = match path {
        Some(p) => {
            crate::files::check_input(p, crate::policy::file::MAX_FILE_LEN, "a policy file")?;
            let bytes = std::fs::read(p).map_err(|e| Error::io(p, e))?;
            (p.to_path_buf(), bytes, p.display().to_string())
        }
        None => {
            let (name, bytes) = shipped(env).ok_or_else(|| {
                Error::Invalid(format!("no shipped expert for {env}: pass --expert FILE"))
            })?;
            (PathBuf::from(name), bytes.to_vec(), name.to_string())
        }
    };
    let (policy, meta) = crate::policy::file::from_bytes(&path, &bytes)?;
    crate::policy::file::check_env(&meta, spec).map_err(|e| Error::file(&path, e.to_string()))?;
    Ok(Expert {
        policy: Box::new(policy),
        description,
        hash: short_hash(&bytes),
        training: training(&meta),
    })
}
