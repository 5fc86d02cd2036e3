//! The policy file: a [safetensors](https://huggingface.co/docs/safetensors) file, so that
//! Python's `safetensors` package (and anything else that reads the format) opens it
//! without this tool.
//!
//! Written and read through the `safetensors` crate ([`crate::tensors::TensorsOut`],
//! [`crate::tensors::TensorFile`]); the header's `"__metadata__"` maps `"causil"` to the
//! [`PolicyMeta`] as JSON. Tensors, all `F32`:
//!
//! | name | shape | |
//! |---|---|---|
//! | `layers.<i>.weight` | `[out, in]` | layer `i`'s `W`, row-major |
//! | `layers.<i>.bias` | `[out]` | layer `i`'s `b` |
//! | `obs_mean`, `obs_std` | `[obs_dim]` | the observation normaliser |
//! | `act_offset`, `act_scale` | `[act_dim]` | the action scale, both or neither |

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::{EnvName, EnvSpec};
use crate::error::{Error, Result};
use crate::nn::nets::{Layer, NetConfig};
use crate::nn::scaling::{ActionScale, Normalizer};
use crate::policy::network::NetPolicy;
use crate::policy::Policy;
use crate::tensors::{TensorFile, TensorsOut};

/// The version of the policy file layout that this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// The largest file accepted, in bytes (a 2 x 256 policy takes about 300 kB; this is
/// room for networks a thousand times larger, and keeps a wrong file from filling memory).
pub const MAX_FILE_LEN: u64 = 1 << 30;

/// The key of causil's metadata inside the header's `__metadata__`.
const META_KEY: &str = "causil";

/// What a policy file says about the policy: where it comes from and what it runs on.
/// Stored as JSON in the safetensors header's `__metadata__.causil`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyMeta {
    /// Layout version of the file ([`FORMAT_VERSION`]).
    pub format_version: u32,
    /// The environment the policy was trained for.
    pub env: EnvName,
    /// Observation length (the first layer's input width).
    pub obs_dim: usize,
    /// Action length (the last layer's output width).
    pub act_dim: usize,
    /// The network's shape.
    pub net: NetConfig,
    /// The hidden layers' activation (causil's networks use ReLU throughout).
    #[serde(default = "relu")]
    pub activation: String,
    /// The algorithm that trained it: "bc", "doubil", "residuil", "sac", ...
    pub algo: String,
    /// Hash of the training data, when it came from a recording.
    pub data_hash: Option<String>,
    /// The training data's episodes, where they are those of one `record` run (so that
    /// `eval --test` can tell a test set that shares them); absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_episodes: Option<RecordedEpisodes>,
    /// Hash of the model the policy was trained on ([`EnvSpec::model_hash`]; absent in
    /// files written before it was stored). Evaluating on another model is refused.
    #[serde(default)]
    pub model_hash: Option<String>,
    /// The noise of the data it was trained on (the recording's, or SAC's training noise);
    /// `eval --noise tcn` runs under it unless told otherwise. Absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<crate::env::noise::NoiseConfig>,
    /// Set when the training was interrupted (Ctrl-C, SIGTERM): the stage and step it
    /// stopped at; the weights are that stage's best (or average) so far.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interrupted: Option<String>,
    /// What the final fit chose from the data where it chooses (the budgets an IV learner
    /// tried, their held-out scores and the one kept), as the learner reports it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<serde_json::Value>,
    /// The training configuration, as the algorithm's Config serialises it.
    pub config: serde_json::Value,
    /// The tool and version that wrote the file, e.g. "causil 0.1.0".
    pub created_by: String,
}

impl PolicyMeta {
    /// Metadata for a policy on `spec`'s environment, written by this build, with no data
    /// hash.
    pub fn new(spec: &EnvSpec, net: NetConfig, algo: &str, config: serde_json::Value) -> Self {
        let shape = (spec.obs_dim, spec.act_dim);
        Self::of(spec.name, &spec.model_hash, shape, net, algo, config)
    }

    /// Metadata for a policy mapping `obs_dim -> act_dim` on `env`'s model `model_hash`
    /// (an environment outside causil included), written by this build, with no data hash.
    pub fn of(
        env: EnvName,
        model_hash: &str,
        (obs_dim, act_dim): (usize, usize),
        net: NetConfig,
        algo: &str,
        config: serde_json::Value,
    ) -> Self {
        PolicyMeta {
            format_version: FORMAT_VERSION,
            env,
            obs_dim,
            act_dim,
            net,
            activation: relu(),
            algo: algo.to_string(),
            data_hash: None,
            data_episodes: None,
            model_hash: Some(model_hash.to_string()),
            interrupted: None,
            selection: None,
            noise: None,
            config,
            created_by: concat!("causil ", env!("CARGO_PKG_VERSION")).to_string(),
        }
    }
}

/// The activation of every causil network's hidden layers.
fn relu() -> String {
    "relu".into()
}

/// Checks that a policy fits an environment: same environment, model (when the file names
/// one), observation and action lengths.
pub fn check_env(meta: &PolicyMeta, spec: &EnvSpec) -> Result<()> {
    if meta.env != spec.name {
        return Err(Error::Invalid(format!(
            "policy trained for {}, but the env is {}",
            meta.env, spec.name
        )));
    }
    if let Some(hash) = meta.model_hash.as_ref().filter(|h| **h != spec.model_hash) {
        let path = meta.config["model"]
            .as_str()
            .map_or(String::new(), |p| format!(" ({p})"));
        return Err(Error::Invalid(format!(
            "policy trained on the {} model {hash}{path}, but this env's model is {}: pass \
             that model with --model",
            meta.env, spec.model_hash
        )));
    }
    if meta.obs_dim != spec.obs_dim {
        return Err(Error::Invalid(format!(
            "policy takes observations of length {}, but this {} gives {} (another model?)",
            meta.obs_dim, spec.name, spec.obs_dim
        )));
    }
    if meta.act_dim != spec.act_dim {
        return Err(Error::Invalid(format!(
            "policy gives actions of length {}, but this {} takes {} (another model?)",
            meta.act_dim, spec.name, spec.act_dim
        )));
    }
    Ok(())
}

/// The episodes `0..count` of a `record` run with `seed`: episode k was recorded with the
/// seeds `rollout::episode_seeds(seed, k)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RecordedEpisodes {
    /// The run's seed.
    pub seed: u64,
    /// How many episodes, from the first.
    pub count: usize,
}

/// Writes a policy and its metadata to `path`, atomically: into a temporary file next to
/// it, flushed to disk, then renamed over `path`, so `path` is never half written.
/// Checks first that the metadata describes the policy. Returns the written file's
/// [`short_hash`](crate::files::short_hash).
pub fn save(path: &Path, policy: &NetPolicy, meta: &PolicyMeta) -> Result<String> {
    check_meta_fits(meta, policy).map_err(|p| Error::file(path, p))?;
    let layers = policy.layers();
    tensors(policy, &layers, meta).write(path)
}

/// Checks that the metadata describes the policy (sizes, shape, version).
fn check_meta_fits(meta: &PolicyMeta, policy: &NetPolicy) -> std::result::Result<(), String> {
    if meta.format_version != FORMAT_VERSION {
        return Err(format!(
            "metadata says format version {}, but this build writes version {FORMAT_VERSION}",
            meta.format_version
        ));
    }
    if (meta.obs_dim, meta.act_dim) != (policy.obs_dim(), policy.act_dim()) {
        return Err(format!(
            "metadata says {} -> {}, but the policy maps {} -> {}",
            meta.obs_dim,
            meta.act_dim,
            policy.obs_dim(),
            policy.act_dim()
        ));
    }
    if meta.activation != "relu" {
        return Err(format!(
            "metadata says the hidden activation is {:?}; causil's networks use relu",
            meta.activation
        ));
    }
    if meta.net != policy.config() {
        return Err(format!(
            "metadata says the net is {:?}, but the policy's is {:?}",
            meta.net,
            policy.config()
        ));
    }
    Ok(())
}

/// The tensors of a policy (its `layers`) and the metadata, to write.
fn tensors<'a>(policy: &NetPolicy, layers: &'a [Layer], meta: &PolicyMeta) -> TensorsOut<'a> {
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut out = TensorsOut::default();
    for (i, layer) in layers.iter().enumerate() {
        let shape = [layer.out_dim, layer.in_dim];
        out.add(format!("layers.{i}.weight"), &shape, &layer.weight);
        out.add(format!("layers.{i}.bias"), &shape[..1], &layer.bias);
    }
    let norm = policy.normalizer();
    let scale = policy.action_scale();
    let vectors = [("obs_mean", &norm.mean), ("obs_std", &norm.std)].into_iter();
    let scale = scale
        .iter()
        .flat_map(|s| [("act_offset", &s.offset), ("act_scale", &s.scale)]);
    for (name, values) in vectors.chain(scale) {
        out.add(name.into(), &[values.len()], f32s(values));
    }
    // PolicyMeta holds nothing that fails to serialise.
    let json = serde_json::to_string(meta).expect("metadata serialises");
    out.meta(META_KEY, json);
    out
}

/// Reads a policy file and checks everything in it: the header length and JSON, the
/// metadata, that every tensor is `F32` with the shape the metadata implies (the layers
/// chain from `obs_dim` to `act_dim`), that the data offsets lie in the file, are
/// contiguous and do not overlap, and that every number is finite. Every problem is an
/// [`Error::File`] naming the file.
pub fn load(path: &Path) -> Result<(NetPolicy, PolicyMeta)> {
    load_hashed(path).map(|(policy, meta, _)| (policy, meta))
}

/// [`load`], with the file's [`short_hash`](crate::files::short_hash) of the bytes read.
pub fn load_hashed(path: &Path) -> Result<(NetPolicy, PolicyMeta, String)> {
    let bytes = crate::files::read_input(path, MAX_FILE_LEN, "a policy file")?;
    let (policy, meta) = from_bytes(path, &bytes)?;
    Ok((policy, meta, crate::files::short_hash(&bytes)))
}

/// Parses a policy file's bytes, checked as [`load`] checks them; errors name `path`.
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<(NetPolicy, PolicyMeta)> {
    decode(bytes).map_err(|problem| Error::file(path, problem))
}

/// Parses a whole file; errors are the problem, without the path.
fn decode(bytes: &[u8]) -> std::result::Result<(NetPolicy, PolicyMeta), String> {
    let file = TensorFile::parse(bytes)?;
    let meta = parse_meta(file.meta(META_KEY))?;
    let widths = layer_widths(&file, &meta)?;
    let mut expected = Vec::new();
    let mut take = |name: String, shape: &[usize]| {
        let values = file.values::<f32>(&name, shape)?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "tensor {name} holds a non-finite number ({}) at index {i}",
                values[i]
            ));
        }
        expected.push(name);
        Ok(values)
    };
    let mut layers = Vec::new();
    for (i, w) in widths.windows(2).enumerate() {
        let (in_dim, out_dim) = (w[0], w[1]);
        layers.push(Layer {
            in_dim,
            out_dim,
            weight: take(format!("layers.{i}.weight"), &[out_dim, in_dim])?,
            bias: take(format!("layers.{i}.bias"), &[out_dim])?,
        });
    }
    let mut f64s = |name: &str, len: usize| {
        take(name.into(), &[len]).map(|v| v.into_iter().map(f64::from).collect::<Vec<f64>>())
    };
    let normalizer = Normalizer {
        mean: f64s("obs_mean", meta.obs_dim)?,
        std: f64s("obs_std", meta.obs_dim)?,
    };
    let action_scale = match (file.shape("act_offset"), file.shape("act_scale")) {
        (None, None) => None,
        (Some(_), Some(_)) => Some(ActionScale {
            offset: f64s("act_offset", meta.act_dim)?,
            scale: f64s("act_scale", meta.act_dim)?,
        }),
        _ => return Err("act_offset and act_scale come together; the file has one".into()),
    };
    if let Some(name) = file.names().into_iter().find(|n| !expected.contains(n)) {
        return Err(format!("unexpected tensor {name}"));
    }
    let policy = NetPolicy::new(normalizer, &layers, meta.net.output, action_scale).map_err(
        |e| match e {
            Error::Invalid(problem) => problem,
            other => other.to_string(),
        },
    )?;
    Ok((policy, meta))
}

/// The causil metadata from the header's `__metadata__` entry.
fn parse_meta(text: Option<&str>) -> std::result::Result<PolicyMeta, String> {
    let text = text.ok_or_else(|| {
        format!("no {META_KEY} metadata: a safetensors file, but not a causil policy")
    })?;
    let meta: PolicyMeta =
        crate::files::versioned_json(text, &format!("the {META_KEY} metadata"), FORMAT_VERSION)?;
    meta.net.check().map_err(|e| format!("metadata net: {e}"))?;
    if meta.obs_dim == 0 || meta.act_dim == 0 {
        return Err(format!(
            "metadata says {} -> {}: both must be at least 1",
            meta.obs_dim, meta.act_dim
        ));
    }
    Ok(meta)
}

/// The layer widths `[obs_dim, hidden.., act_dim]`, from the weight shapes in the file,
/// checked to chain and to agree with the metadata.
fn layer_widths(file: &TensorFile, meta: &PolicyMeta) -> std::result::Result<Vec<usize>, String> {
    let mut shapes = Vec::new();
    while let Some(shape) = file.shape(&format!("layers.{}.weight", shapes.len())) {
        let &[out, inp] = shape else {
            return Err(format!(
                "tensor layers.{}.weight has shape {shape:?}; a weight is [out, in]",
                shapes.len(),
            ));
        };
        shapes.push((out, inp));
    }
    if shapes.is_empty() {
        return Err("tensor layers.0.weight is missing".into());
    }
    for (i, pair) in shapes.windows(2).enumerate() {
        if pair[0].0 != pair[1].1 {
            return Err(format!(
                "layer shapes do not chain: layers.{i} has {} outputs, but layers.{} takes {} \
                 inputs",
                pair[0].0,
                i + 1,
                pair[1].1
            ));
        }
    }
    let (first_in, last_out) = (shapes[0].1, shapes[shapes.len() - 1].0);
    if first_in != meta.obs_dim {
        return Err(format!(
            "layers.0 takes {first_in} inputs, but the metadata says obs_dim {}",
            meta.obs_dim
        ));
    }
    if last_out != meta.act_dim {
        return Err(format!(
            "the last layer gives {last_out} outputs, but the metadata says act_dim {}",
            meta.act_dim
        ));
    }
    let hidden: Vec<usize> = shapes[..shapes.len() - 1].iter().map(|s| s.0).collect();
    if hidden != meta.net.hidden {
        return Err(format!(
            "the layers' hidden widths {hidden:?} differ from the metadata's net.hidden {:?}",
            meta.net.hidden
        ));
    }
    Ok(std::iter::once(first_in)
        .chain(shapes.iter().map(|s| s.0))
        .collect())
}
