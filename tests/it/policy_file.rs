//! The policy file: round trips, corrupt files, environment checks, and Python's
//! safetensors reading what causil writes (and causil reading what safetensors writes).

use std::path::{Path, PathBuf};
use std::process::Command;

use causil::env::{EnvName, EnvSpec};
use causil::nn::nets::{Layer, NetConfig, Output};
use causil::nn::scaling::{ActionScale, Normalizer};
use causil::policy;
use causil::policy::file::PolicyMeta;
use causil::policy::network::NetPolicy;
use causil::policy::Policy;
use causil::Error;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Map, Value};

/// The environment's spec, from the shipped model.
fn spec(name: EnvName) -> EnvSpec {
    name.make(None).expect("env").spec().clone()
}

/// A policy with random weights for `obs_dim -> hidden.. -> act_dim`.
fn random_policy(
    obs_dim: usize,
    act_dim: usize,
    net: &NetConfig,
    scaled: bool,
    seed: u64,
) -> NetPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let widths = net.widths(obs_dim, act_dim);
    let layers: Vec<Layer> = widths
        .windows(2)
        .map(|w| Layer {
            in_dim: w[0],
            out_dim: w[1],
            weight: (0..w[0] * w[1]).map(|_| rng.gen_range(-0.3..0.3)).collect(),
            bias: (0..w[1]).map(|_| rng.gen_range(-0.1..0.1)).collect(),
        })
        .collect();
    let norm = Normalizer {
        mean: (0..obs_dim).map(|_| rng.gen_range(-2.0..2.0)).collect(),
        std: (0..obs_dim).map(|_| rng.gen_range(0.01..3.0)).collect(),
    };
    let scale = scaled
        .then(|| ActionScale::from_box(&vec![-0.7; act_dim], &vec![1.3; act_dim]).expect("box"));
    NetPolicy::new(norm, &layers, net.output, scale).expect("policy")
}

/// Metadata for a policy on `spec` with a training config full of awkward numbers.
fn meta_for(spec: &EnvSpec, net: NetConfig) -> PolicyMeta {
    let config = json!({"lr": 3e-4, "steps": 50000, "tiny": 1e-300, "third": 1.0 / 3.0,
                        "name": "ünïcode \"quoted\""});
    let mut meta = PolicyMeta::new(spec, net, "doubil", config);
    meta.data_hash = Some("0123456789abcdef".into());
    meta
}

/// A saved half-cheetah policy (2 x 256, tanh, scaled), its path and bytes.
fn saved_policy(dir: &Path) -> (PathBuf, NetPolicy, PolicyMeta, Vec<u8>) {
    let spec = spec(EnvName::HalfCheetah);
    let net = NetConfig {
        output: Output::Tanh,
        ..NetConfig::default()
    };
    let policy = random_policy(spec.obs_dim, spec.act_dim, &net, true, 1);
    let meta = meta_for(&spec, net);
    let path = dir.join("cheetah.policy");
    policy::file::save(&path, &policy, &meta).expect("save");
    let bytes = std::fs::read(&path).expect("read");
    (path, policy, meta, bytes)
}

/// The header's length and JSON of a file's bytes.
fn header(bytes: &[u8]) -> (usize, Map<String, Value>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    (
        n,
        serde_json::from_slice(&bytes[8..8 + n]).expect("header JSON"),
    )
}

/// The file with its header edited (the data section kept as it is).
fn patch_header(bytes: &[u8], edit: impl FnOnce(&mut Map<String, Value>)) -> Vec<u8> {
    let (n, mut h) = header(bytes);
    edit(&mut h);
    let h = serde_json::to_vec(&h).expect("JSON");
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

/// The file with its causil metadata edited.
fn patch_meta(bytes: &[u8], edit: impl FnOnce(&mut Map<String, Value>)) -> Vec<u8> {
    patch_header(bytes, |h| {
        let text = h["__metadata__"]["causil"]
            .as_str()
            .expect("string")
            .to_string();
        let mut meta: Map<String, Value> = serde_json::from_str(&text).expect("meta JSON");
        edit(&mut meta);
        h["__metadata__"]["causil"] = Value::String(Value::Object(meta).to_string());
    })
}

/// A safetensors file written by hand: F32 tensors, contiguous in the given order.
fn write_raw(path: &Path, tensors: &[(&str, Vec<usize>, Vec<f32>)], meta: Option<&str>) {
    let mut h = Map::new();
    let mut data = Vec::new();
    for (name, shape, values) in tensors {
        let begin = data.len();
        values
            .iter()
            .for_each(|v| data.extend_from_slice(&v.to_le_bytes()));
        h.insert(
            name.to_string(),
            json!({"dtype": "F32", "shape": shape, "data_offsets": [begin, data.len()]}),
        );
    }
    if let Some(meta) = meta {
        h.insert("__metadata__".into(), json!({ "causil": meta }));
    }
    let h = serde_json::to_vec(&h).expect("JSON");
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&data);
    std::fs::write(path, out).expect("write");
}

/// Loads `bytes` as a file and returns the error's message, checking it is a File error
/// naming the file.
fn load_error(dir: &Path, bytes: &[u8]) -> String {
    let path = dir.join("broken.policy");
    std::fs::write(&path, bytes).expect("write");
    load_path_error(&path)
}

/// The message of the File error that loading `path` gives.
fn load_path_error(path: &Path) -> String {
    match policy::file::load(path) {
        Ok(_) => panic!("{} loaded, but it is broken", path.display()),
        Err(Error::File { path: p, problem }) => {
            assert_eq!(p, path, "the error names the file");
            problem
        }
        Err(other) => panic!("expected a File error, got {other:?}"),
    }
}

/// Asserts that `message` contains `needle`.
fn assert_mentions(message: &str, needle: &str) {
    assert!(
        message.contains(needle),
        "{message:?} should mention {needle:?}"
    );
}

#[test]
fn save_load_round_trip_is_bit_identical() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (path, policy, meta, bytes) = saved_policy(dir.path());
    let (loaded, loaded_meta) = policy::file::load(&path).expect("load");
    assert_eq!(loaded_meta, meta);
    assert_eq!(loaded, policy);
    let bits = |p: &NetPolicy| -> Vec<u32> {
        p.layers()
            .iter()
            .flat_map(|l| l.weight.iter().chain(&l.bias))
            .map(|v| v.to_bits())
            .collect()
    };
    assert_eq!(bits(&loaded), bits(&policy));
    assert_eq!(loaded.normalizer(), policy.normalizer());
    assert_eq!(loaded.action_scale(), policy.action_scale());
    let obs: Vec<f64> = (0..17).map(|i| i as f64 * 0.1 - 0.8).collect();
    assert_eq!(loaded.act(&obs), policy.act(&obs));
    // The header is padded so the data starts 8-byte aligned.
    assert_eq!((8 + header(&bytes).0) % 8, 0);

    // Without an action scale, on another environment, a linear net.
    let lqg = spec(EnvName::Lqg);
    let net = NetConfig::linear(Output::Identity);
    let policy = random_policy(lqg.obs_dim, lqg.act_dim, &net, false, 2);
    let meta = meta_for(&lqg, net);
    let path = dir.path().join("lqg.policy");
    policy::file::save(&path, &policy, &meta).expect("save");
    let (loaded, loaded_meta) = policy::file::load(&path).expect("load");
    assert_eq!((loaded, loaded_meta), (policy, meta));
}

#[test]
fn save_replaces_atomically_and_checks_the_metadata() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (path, policy, meta, _) = saved_policy(dir.path());
    // Saving again over the file leaves exactly that file: no temporary behind.
    policy::file::save(&path, &policy, &meta).expect("save again");
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["cheetah.policy"]);

    let missing = dir.path().join("no/such/dir/x.policy");
    let err = policy::file::save(&missing, &policy, &meta).expect_err("no dir");
    // Named by the user's path and the folder missing, not by the temporary file.
    assert!(matches!(err, Error::File { .. }), "{err:?}");
    assert_mentions(&err.to_string(), "there is no folder");
    assert_mentions(&err.to_string(), "no/such/dir/x.policy");

    let mut wrong = meta.clone();
    wrong.obs_dim = 105;
    let err = policy::file::save(&path, &policy, &wrong)
        .expect_err("meta mismatch")
        .to_string();
    assert_mentions(&err, "metadata says 105 -> 6, but the policy maps 17 -> 6");
    let mut wrong = meta;
    wrong.net.hidden = vec![256];
    let err = policy::file::save(&path, &policy, &wrong)
        .expect_err("net mismatch")
        .to_string();
    assert_mentions(&err, "metadata says the net is");
    assert!(
        policy::file::load(&path).is_ok(),
        "refused saves leave the file intact"
    );
}

#[test]
fn truncated_and_foreign_files_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (_, _, _, bytes) = saved_policy(dir.path());

    let e = load_error(dir.path(), &bytes[..bytes.len() - 10]);
    assert_mentions(&e, "truncated");
    let e = load_error(dir.path(), &bytes[..40]);
    assert_mentions(&e, "truncated: the header length says");
    let e = load_error(dir.path(), b"abc");
    assert_mentions(&e, "3 bytes, too short");

    let mut huge = bytes.clone();
    huge[..8].copy_from_slice(&(u64::MAX / 2).to_le_bytes());
    let e = load_error(dir.path(), &huge);
    assert_mentions(&e, "header length 9223372036854775807 exceeds the limit");

    // A file too large to be a policy is refused before it is read (sparse: no disk used).
    let big = dir.path().join("big.policy");
    let file = std::fs::File::create(&big).expect("create");
    file.set_len((1 << 30) + 1).expect("set_len");
    assert_mentions(&load_path_error(&big), "more than a policy file holds");

    let mut garbled = bytes.clone();
    let n = header(&bytes).0;
    garbled[9..8 + n].fill(b'#');
    let e = load_error(dir.path(), &garbled);
    assert_mentions(&e, "the header is not a JSON object");

    let mut not_json = bytes.clone();
    not_json[8] = b'P';
    let e = load_error(dir.path(), &not_json);
    assert_mentions(&e, "does not start with '{'");

    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| {
            h.remove("__metadata__");
        }),
    );
    assert_mentions(&e, "not a causil policy");

    let e = load_error(
        dir.path(),
        &patch_meta(&bytes, |m| {
            m.insert("format_version".into(), json!(2));
        }),
    );
    assert_mentions(
        &e,
        "policy format version 2, but this build reads version 1",
    );

    let e = load_error(
        dir.path(),
        &patch_meta(&bytes, |m| {
            m.insert("env".into(), json!("hopper"));
        }),
    );
    assert_mentions(&e, "the causil metadata is malformed");
}

#[test]
fn inconsistent_tensors_are_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (_, _, meta, bytes) = saved_policy(dir.path());

    // Shapes that do not chain (written by hand: causil's writer cannot produce them).
    let mut one_hidden = meta.clone();
    one_hidden.net.hidden = vec![256];
    let meta_json = serde_json::to_string(&one_hidden).expect("meta");
    let path = dir.path().join("chain.policy");
    let tensors = |second_in: usize, extra: bool| {
        let mut t = vec![
            ("layers.0.weight", vec![256, 17], vec![0.1; 256 * 17]),
            ("layers.0.bias", vec![256], vec![0.0; 256]),
            (
                "layers.1.weight",
                vec![6, second_in],
                vec![0.1; 6 * second_in],
            ),
            ("layers.1.bias", vec![6], vec![0.0; 6]),
            ("obs_mean", vec![17], vec![0.0; 17]),
            ("obs_std", vec![17], vec![1.0; 17]),
        ];
        if extra {
            t.push(("extra", vec![1], vec![0.0]));
        }
        t
    };
    write_raw(&path, &tensors(255, false), Some(&meta_json));
    let e = load_path_error(&path);
    assert_mentions(
        &e,
        "layer shapes do not chain: layers.0 has 256 outputs, but layers.1 takes 255 inputs",
    );
    write_raw(&path, &tensors(256, true), Some(&meta_json));
    assert_mentions(&load_path_error(&path), "unexpected tensor extra");
    write_raw(&path, &tensors(256, false), Some(&meta_json));
    assert!(
        policy::file::load(&path).is_ok(),
        "the hand-written file is otherwise fine"
    );

    // A NaN weight.
    let (n, h) = header(&bytes);
    let begin = h["layers.0.weight"]["data_offsets"][0]
        .as_u64()
        .expect("offset") as usize;
    let mut nan = bytes.clone();
    let at = 8 + n + begin + 4 * 3;
    nan[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = load_error(dir.path(), &nan);
    assert_mentions(
        &e,
        "tensor layers.0.weight holds a non-finite number (NaN) at index 3",
    );

    // A zero std (a normaliser that divides by zero).
    let begin = h["obs_std"]["data_offsets"][0].as_u64().expect("offset") as usize;
    let mut zero = bytes.clone();
    zero[8 + n + begin..8 + n + begin + 4].copy_from_slice(&0f32.to_le_bytes());
    assert_mentions(
        &load_error(dir.path(), &zero),
        "std[0] must be finite and positive",
    );

    // Another dtype, of the same size and of another.
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| h["obs_std"]["dtype"] = json!("I32")),
    );
    assert_mentions(&e, "tensor obs_std has dtype I32; expected F32");
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| h["obs_std"]["dtype"] = json!("F64")),
    );
    assert_mentions(
        &e,
        "tensor obs_std has shape [17] (136 bytes of F64), but its data_offsets span 68",
    );

    // Overlapping and out-of-file offsets.
    let mean_offsets = h["obs_mean"]["data_offsets"].clone();
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| h["obs_std"]["data_offsets"] = mean_offsets),
    );
    assert_mentions(&e, "overlap");
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| {
            h["obs_std"]["data_offsets"] = json!([1u64 << 40, (1u64 << 40) + 68])
        }),
    );
    assert_mentions(&e, "lies beyond the");
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| h["obs_std"]["shape"] = json!([16])),
    );
    assert_mentions(
        &e,
        "tensor obs_std has shape [16] (64 bytes of F32), but its data_offsets span 68",
    );

    // Metadata that disagrees with the tensors.
    let e = load_error(
        dir.path(),
        &patch_meta(&bytes, |m| {
            m.insert("obs_dim".into(), json!(18));
        }),
    );
    assert_mentions(
        &e,
        "layers.0 takes 17 inputs, but the metadata says obs_dim 18",
    );
    let e = load_error(
        dir.path(),
        &patch_meta(&bytes, |m| {
            m.insert(
                "net".into(),
                json!({"hidden": [256, 128], "output": "tanh"}),
            );
        }),
    );
    assert_mentions(
        &e,
        "hidden widths [256, 256] differ from the metadata's net.hidden [256, 128]",
    );
    // A tensor left out of the header: a gap in the data, or, the last one, bytes left
    // unclaimed.
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| {
            h.remove("act_offset");
        }),
    );
    assert_mentions(&e, "leaves a gap");
    let last = h
        .iter()
        .filter(|(name, _)| *name != "__metadata__")
        .max_by_key(|(_, t)| t["data_offsets"][1].as_u64())
        .map(|(name, _)| name.clone())
        .expect("tensors");
    let e = load_error(
        dir.path(),
        &patch_header(&bytes, |h| {
            h.remove(&last);
        }),
    );
    assert_mentions(&e, "bytes after the last tensor's data");
}

#[test]
fn check_env_names_the_mismatch() {
    let cheetah = spec(EnvName::HalfCheetah);
    let ant = spec(EnvName::Ant);
    let meta = meta_for(&ant, NetConfig::default());
    policy::file::check_env(&meta, &ant).expect("the ant policy fits the ant");
    let e = policy::file::check_env(&meta, &cheetah)
        .expect_err("wrong env")
        .to_string();
    assert_mentions(&e, "policy trained for ant, but the env is half-cheetah");
    let mut other_model = ant.clone();
    other_model.obs_dim = 27;
    let e = policy::file::check_env(&meta, &other_model)
        .expect_err("wrong size")
        .to_string();
    assert_mentions(
        &e,
        "policy takes observations of length 105, but this ant gives 27",
    );
}

#[test]
fn python_safetensors_reads_the_file_and_writes_one_causil_reads() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (path, policy, meta, _) = saved_policy(dir.path());
    let n = 5;
    let obs: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..17)
                .map(|j| ((i * 17 + j) as f64 * 0.37).sin() * 2.0)
                .collect()
        })
        .collect();
    let act: Vec<Vec<f64>> = obs.iter().map(|o| policy.act(o)).collect();
    let expected = dir.path().join("expected.json");
    let expected_json = json!({"obs": obs, "act": act, "env": "half-cheetah", "algo": "doubil"});
    std::fs::write(&expected, expected_json.to_string()).expect("write");
    let copy = dir.path().join("copy.policy");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/interop/read_policy.py");
    let out = Command::new("python3")
        .arg(&script)
        .args([&path, &expected, &copy])
        .output()
        .unwrap_or_else(|e| {
            panic!("cannot run python3 ({e}): install Python 3, then pip install safetensors numpy")
        });
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(3) {
        panic!("Python lacks a package for this test: pip install safetensors numpy\n{stderr}");
    }
    assert!(out.status.success(), "read_policy.py failed: {stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).expect("report JSON");
    assert_eq!(
        report["tensors"],
        json!(10),
        "6 layer tensors, 2 normaliser, 2 scale"
    );

    // safetensors' own writer orders tensors its way; causil reads it back identical.
    let (again, again_meta) = policy::file::load(&copy).expect("load the Python copy");
    assert_eq!((again, again_meta), (policy, meta));
}
