//! Experts: the shipped trained policies of the robots, the LQG system's optimal
//! controller, and any policy file a user passes.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use super::baselines::LqgExpert;
use crate::env::lqg::LqgConfig;
use crate::env::{EnvName, EnvSpec};
use crate::error::{Error, Result};
use crate::files::short_hash;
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

/// A trained policy shipped in `models/experts/`, compiled into the binary like the
/// models, so that an installed or moved binary has it.
pub struct Shipped {
    /// The robot it drives.
    pub env: EnvName,
    /// Its name for `--expert` (the file's stem).
    pub name: &'static str,
    /// Its file, relative to the project (what recordings and results name).
    pub path: &'static str,
    /// The policy file's bytes.
    pub bytes: &'static [u8],
}

/// The shipped expert `models/experts/<name>.policy` of `env`.
macro_rules! shipped {
    ($env:expr, $name:literal) => {
        Shipped {
            env: $env,
            name: $name,
            path: concat!("models/experts/", $name, ".policy"),
            bytes: include_bytes!(concat!("../../models/experts/", $name, ".policy")),
        }
    };
}

/// Every shipped expert; the first of each robot is its default.
pub const SHIPPED: [Shipped; 4] = [
    shipped!(EnvName::HalfCheetah, "half-cheetah"),
    shipped!(EnvName::Ant, "ant"),
    shipped!(EnvName::Ant, "ant-tcn2"),
    shipped!(EnvName::Lander, "lander"),
];

/// The shipped expert that `choice` names for `env` (`ant-tcn2`); with no choice, the
/// env's default. `None` when `choice` names no shipped expert (then it is a file).
pub fn shipped(env: EnvName, choice: Option<&Path>) -> Option<&'static Shipped> {
    SHIPPED.iter().find(|s| {
        s.env == env
            && match choice {
                None => true,
                Some(c) => c == Path::new(s.name),
            }
    })
}

/// The expert for the environment of `spec`: the shipped expert or policy file `path`
/// names (see [`shipped`]), else the env's shipped default (the optimal controller for
/// the LQG system). The policy must fit the env (name,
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
    // A shipped expert is named relative to the project, so that no file written with
    // it holds a path of this machine; its hash identifies it. Its bytes are the ones
    // compiled in, so that a moved binary and one in the project agree.
    let (path, bytes): (PathBuf, Cow<[u8]>) = match (shipped(env, path), path) {
        (Some(s), _) => (PathBuf::from(s.path), Cow::Borrowed(s.bytes)),
        (None, Some(p)) => {
            if let Some(other) = SHIPPED.iter().find(|s| p == Path::new(s.name)) {
                return Err(Error::Invalid(format!(
                    "the shipped expert {} drives the {}, not the {env}",
                    other.name, other.env
                )));
            }
            if !p.exists() {
                let names: Vec<&str> = SHIPPED.iter().map(|s| s.name).collect();
                return Err(Error::file(
                    p,
                    format!(
                        "no such policy file, nor a shipped expert (shipped: {})",
                        names.join(", ")
                    ),
                ));
            }
            let bytes =
                crate::files::read_input(p, crate::policy::file::MAX_FILE_LEN, "a policy file")?;
            (p.to_path_buf(), Cow::Owned(bytes))
        }
        (None, None) => {
            let names: Vec<&str> = SHIPPED.iter().map(|s| s.name).collect();
            return Err(Error::Invalid(format!(
                "no shipped expert for {env} (shipped: {}): pass --expert FILE",
                names.join(", ")
            )));
        }
    };
    let (policy, meta) = crate::policy::file::from_bytes(&path, &bytes)?;
    crate::policy::file::check_env(&meta, spec).map_err(|e| Error::file(&path, e.to_string()))?;
    Ok(Expert {
        policy: Box::new(policy),
        description: path.display().to_string(),
        hash: short_hash(&bytes),
        training: training(&meta),
    })
}
