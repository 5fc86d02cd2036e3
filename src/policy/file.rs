//! The policy file: a [safetensors](https://huggingface.co/docs/safetensors) file, so that
//! Python's `safetensors` package (and anything else that reads the format) opens it
//! without this tool.
//!
//! Layout: an 8-byte little-endian header length `N`, `N` bytes of JSON (padded with spaces
//! to a multiple of 8), then the tensors' raw little-endian bytes, contiguous, in the order
//! below. The header maps each tensor name to `{"dtype": "F32", "shape": [..],
//! "data_offsets": [begin, end]}` (byte offsets into the data that follows the header), and
//! `"__metadata__"` to `{"causil": "<PolicyMeta as JSON>"}`. Tensors, all `F32`:
//!
//! | name | shape | |
//! |---|---|---|
//! | `layers.<i>.weight` | `[out, in]` | layer `i`'s `W`, row-major |
//! | `layers.<i>.bias` | `[out]` | layer `i`'s `b` |
//! | `obs_mean`, `obs_std` | `[obs_dim]` | the observation normaliser |
//! | `act_offset`, `act_scale` | `[act_dim]` | the action scale, both or neither |

use std::collections::BTreeMap;
use std::fs;
use std::io::Read;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::env::{EnvName, EnvSpec};
use crate::error::{Error, Result};
use crate::nn::nets::{ActionScale, Layer, NetConfig, Normalizer};
use crate::policy::network::NetPolicy;
use crate::policy::Policy;

/// The version of the policy file layout that this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// The largest header accepted, in bytes (the limit of the reference safetensors reader).
const MAX_HEADER_LEN: u64 = 100_000_000;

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
    /// The training configuration, as the algorithm's Config serialises it.
    pub config: serde_json::Value,
    /// The tool and version that wrote the file, e.g. "causil 0.1.0".
    pub created_by: String,
}

impl PolicyMeta {
    /// Metadata for a policy on `spec`'s environment, written by this build, with no data
    /// hash.
    pub fn new(spec: &EnvSpec, net: NetConfig, algo: &str, config: serde_json::Value) -> Self {
        PolicyMeta {
            format_version: FORMAT_VERSION,
            env: spec.name,
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            net,
            activation: relu(),
            algo: algo.to_string(),
            data_hash: None,
            model_hash: Some(spec.model_hash.clone()),
            interrupted: None,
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

/// One tensor to write: name, shape and numbers.
struct Named {
    name: String,
    shape: Vec<usize>,
    values: Vec<f32>,
}

/// A tensor's entry in the header.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TensorInfo {
    /// Element type; causil writes and reads only "F32".
    dtype: String,
    /// Dimensions.
    shape: Vec<usize>,
    /// `[begin, end)` byte range in the data section.
    data_offsets: [usize; 2],
}

/// Writes a policy and its metadata to `path`, atomically: into a temporary file next to
/// it, flushed to disk, then renamed over `path`, so `path` is never half written.
/// Checks first that the metadata describes the policy.
pub fn save(path: &Path, policy: &NetPolicy, meta: &PolicyMeta) -> Result<()> {
    check_meta_fits(meta, policy).map_err(|p| Error::file(path, p))?;
    let bytes = encode(policy, meta).map_err(|p| Error::file(path, p))?;
    crate::files::write_atomic(path, &bytes)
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

/// The tensors of a policy, in file order.
fn tensors(policy: &NetPolicy) -> Vec<Named> {
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut out = Vec::new();
    for (i, layer) in policy.layers().into_iter().enumerate() {
        out.push(Named {
            name: format!("layers.{i}.weight"),
            shape: vec![layer.out_dim, layer.in_dim],
            values: layer.weight,
        });
        out.push(Named {
            name: format!("layers.{i}.bias"),
            shape: vec![layer.out_dim],
            values: layer.bias,
        });
    }
    let norm = policy.normalizer();
    for (name, values) in [("obs_mean", &norm.mean), ("obs_std", &norm.std)] {
        out.push(Named {
            name: name.into(),
            shape: vec![values.len()],
            values: f32s(values),
        });
    }
    if let Some(scale) = policy.action_scale() {
        for (name, values) in [("act_offset", &scale.offset), ("act_scale", &scale.scale)] {
            out.push(Named {
                name: name.into(),
                shape: vec![values.len()],
                values: f32s(values),
            });
        }
    }
    out
}

/// The whole file as bytes.
fn encode(policy: &NetPolicy, meta: &PolicyMeta) -> std::result::Result<Vec<u8>, String> {
    let tensors = tensors(policy);
    let mut header = serde_json::Map::new();
    let mut offset = 0;
    for t in &tensors {
        let len = 4 * t.values.len();
        let info = TensorInfo {
            dtype: "F32".into(),
            shape: t.shape.clone(),
            data_offsets: [offset, offset + len],
        };
        header.insert(
            t.name.clone(),
            serde_json::to_value(info).map_err(|e| e.to_string())?,
        );
        offset += len;
    }
    let meta_json = serde_json::to_string(meta).map_err(|e| format!("metadata: {e}"))?;
    let mut meta_map = serde_json::Map::new();
    meta_map.insert(META_KEY.into(), meta_json.into());
    header.insert("__metadata__".into(), meta_map.into());
    let mut header = serde_json::to_vec(&header).map_err(|e| e.to_string())?;
    // Pad with spaces so the data starts 8-byte aligned, as the reference writer does.
    while header.len() % 8 != 0 {
        header.push(b' ');
    }
    let mut bytes = Vec::with_capacity(8 + header.len() + offset);
    bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&header);
    for t in &tensors {
        for v in &t.values {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    Ok(bytes)
}

/// Reads a policy file and checks everything in it: the header length and JSON, the
/// metadata, that every tensor is `F32` with the shape the metadata implies (the layers
/// chain from `obs_dim` to `act_dim`), that the data offsets lie in the file, are
/// contiguous and do not overlap, and that every number is finite. Every problem is an
/// [`Error::File`] naming the file.
pub fn load(path: &Path) -> Result<(NetPolicy, PolicyMeta)> {
    let len = crate::files::check_input(path, MAX_FILE_LEN, "a policy file")?;
    let mut file = fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::with_capacity(len as usize);
    file.read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    from_bytes(path, &bytes)
}

/// Parses a policy file's bytes, checked as [`load`] checks them; errors name `path`.
pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<(NetPolicy, PolicyMeta)> {
    decode(bytes).map_err(|problem| Error::file(path, problem))
}

/// Parses a whole file; errors are the problem, without the path.
fn decode(bytes: &[u8]) -> std::result::Result<(NetPolicy, PolicyMeta), String> {
    let (header, data) = split(bytes)?;
    let mut entries: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(header)
        .map_err(|e| format!("the header is not a JSON object: {e} (corrupt file?)"))?;
    let meta = parse_meta(entries.remove("__metadata__"))?;
    let mut infos = BTreeMap::new();
    for (name, value) in entries {
        let info: TensorInfo = serde_json::from_value(value)
            .map_err(|e| format!("tensor {name}: malformed header entry: {e}"))?;
        infos.insert(name, info);
    }
    check_offsets(&infos, data.len())?;

    let widths = layer_widths(&infos, &meta)?;
    let mut layers = Vec::new();
    for (i, w) in widths.windows(2).enumerate() {
        let (in_dim, out_dim) = (w[0], w[1]);
        layers.push(Layer {
            in_dim,
            out_dim,
            weight: take(
                &mut infos,
                data,
                &format!("layers.{i}.weight"),
                &[out_dim, in_dim],
            )?,
            bias: take(&mut infos, data, &format!("layers.{i}.bias"), &[out_dim])?,
        });
    }
    let f64s = |v: Vec<f32>| v.into_iter().map(f64::from).collect::<Vec<f64>>();
    let normalizer = Normalizer {
        mean: f64s(take(&mut infos, data, "obs_mean", &[meta.obs_dim])?),
        std: f64s(take(&mut infos, data, "obs_std", &[meta.obs_dim])?),
    };
    let action_scale = match (
        infos.contains_key("act_offset"),
        infos.contains_key("act_scale"),
    ) {
        (false, false) => None,
        (true, true) => Some(ActionScale {
            offset: f64s(take(&mut infos, data, "act_offset", &[meta.act_dim])?),
            scale: f64s(take(&mut infos, data, "act_scale", &[meta.act_dim])?),
        }),
        _ => return Err("act_offset and act_scale come together; the file has one".into()),
    };
    if let Some(name) = infos.keys().next() {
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

/// Removes tensor `name` from `infos` and decodes it, checking dtype, shape and that every
/// number is finite.
fn take(
    infos: &mut BTreeMap<String, TensorInfo>,
    data: &[u8],
    name: &str,
    shape: &[usize],
) -> std::result::Result<Vec<f32>, String> {
    let info = infos
        .remove(name)
        .ok_or_else(|| format!("tensor {name} is missing"))?;
    if info.dtype != "F32" {
        return Err(format!(
            "tensor {name} has dtype {}; policy tensors are F32",
            info.dtype
        ));
    }
    if info.shape != shape {
        return Err(format!(
            "tensor {name} has shape {:?}, expected {shape:?}",
            info.shape
        ));
    }
    // check_offsets made sure the range lies in the data and fits the shape.
    let raw = &data[info.data_offsets[0]..info.data_offsets[1]];
    let values: Vec<f32> = raw
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(format!(
            "tensor {name} holds a non-finite number ({}) at index {i}",
            values[i]
        ));
    }
    Ok(values)
}

/// Splits the file into header and data, checking the header length.
fn split(bytes: &[u8]) -> std::result::Result<(&[u8], &[u8]), String> {
    let Some((len, rest)) = bytes.split_first_chunk::<8>() else {
        return Err(format!(
            "truncated: {} bytes, too short for the 8-byte header length (not a policy file?)",
            bytes.len()
        ));
    };
    let len = u64::from_le_bytes(*len);
    if len > MAX_HEADER_LEN {
        return Err(format!(
            "header length {len} exceeds the limit of {MAX_HEADER_LEN} bytes \
             (not a safetensors policy file?)"
        ));
    }
    if len > rest.len() as u64 {
        return Err(format!(
            "truncated: the header length says {len} bytes, but only {} follow",
            rest.len()
        ));
    }
    let (header, data) = rest.split_at(len as usize);
    if header.first() != Some(&b'{') {
        return Err("the header does not start with '{' (not a safetensors file?)".into());
    }
    Ok((header, data))
}

/// The causil metadata from the header's `__metadata__` entry.
fn parse_meta(entry: Option<serde_json::Value>) -> std::result::Result<PolicyMeta, String> {
    let missing = || format!("no {META_KEY} metadata: a safetensors file, but not a causil policy");
    let entry = entry.ok_or_else(missing)?;
    let map: BTreeMap<String, String> = serde_json::from_value(entry)
        .map_err(|e| format!("__metadata__ is not a map of strings: {e}"))?;
    let text = map.get(META_KEY).ok_or_else(missing)?;
    let value: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| format!("the {META_KEY} metadata is not valid JSON: {e}"))?;
    match value.get("format_version").and_then(|v| v.as_u64()) {
        Some(v) if v == u64::from(FORMAT_VERSION) => {}
        Some(v) => {
            return Err(format!(
                "policy format version {v}, but this build reads version {FORMAT_VERSION}"
            ))
        }
        None => return Err(format!("the {META_KEY} metadata has no format_version")),
    }
    let meta: PolicyMeta = serde_json::from_value(value)
        .map_err(|e| format!("the {META_KEY} metadata is malformed: {e}"))?;
    meta.net.check().map_err(|e| format!("metadata net: {e}"))?;
    if meta.obs_dim == 0 || meta.act_dim == 0 {
        return Err(format!(
            "metadata says {} -> {}: both must be at least 1",
            meta.obs_dim, meta.act_dim
        ));
    }
    Ok(meta)
}

/// Checks the data offsets: each range within the data, of the size its shape needs, and
/// together contiguous from 0 to the end of the data (no overlap, no gap, nothing after).
fn check_offsets(
    infos: &BTreeMap<String, TensorInfo>,
    data_len: usize,
) -> std::result::Result<(), String> {
    let mut ranges = Vec::new();
    for (name, info) in infos {
        let [begin, end] = info.data_offsets;
        if begin > end {
            return Err(format!(
                "tensor {name} has data_offsets [{begin}, {end}]: begin after end"
            ));
        }
        if end > data_len {
            return Err(format!(
                "tensor {name}'s data [{begin}, {end}) lies beyond the {data_len} data bytes \
                 (truncated file?)"
            ));
        }
        let size = info
            .shape
            .iter()
            .try_fold(4usize, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| format!("tensor {name} has shape {:?}: too large", info.shape))?;
        if info.dtype == "F32" && end - begin != size {
            return Err(format!(
                "tensor {name} has shape {:?} ({size} bytes of F32), but its data_offsets \
                 span {} bytes",
                info.shape,
                end - begin
            ));
        }
        ranges.push((begin, end, name));
    }
    ranges.sort();
    let mut at = 0;
    let mut previous: Option<&str> = None;
    for (begin, end, name) in ranges {
        if begin < at {
            return Err(format!(
                "tensors {} and {name} overlap in the data",
                previous.unwrap_or("?")
            ));
        }
        if begin > at {
            return Err(format!(
                "a gap of {} bytes before tensor {name}: tensor data must be contiguous",
                begin - at
            ));
        }
        at = end;
        previous = Some(name);
    }
    if at != data_len {
        return Err(format!(
            "{} bytes after the last tensor's data (corrupt file?)",
            data_len - at
        ));
    }
    Ok(())
}

/// The layer widths `[obs_dim, hidden.., act_dim]`, from the weight shapes in the file,
/// checked to chain and to agree with the metadata.
fn layer_widths(
    infos: &BTreeMap<String, TensorInfo>,
    meta: &PolicyMeta,
) -> std::result::Result<Vec<usize>, String> {
    let mut shapes = Vec::new();
    while let Some(info) = infos.get(&format!("layers.{}.weight", shapes.len())) {
        if info.shape.len() != 2 {
            return Err(format!(
                "tensor layers.{}.weight has shape {:?}; a weight is [out, in]",
                shapes.len(),
                info.shape
            ));
        }
        shapes.push((info.shape[0], info.shape[1]));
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
