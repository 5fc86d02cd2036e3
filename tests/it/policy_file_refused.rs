//! Policy files that must be refused, each with an error that says what is wrong:
//! truncated and foreign files, tensors that disagree with their metadata or each other.

use std::path::Path;

use causil::policy;
use causil::Error;
use serde_json::{json, Map, Value};

use super::policy_file::{assert_mentions, header, saved_policy};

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

/// The message of the File error that loading `bytes` gives with the metadata's `key` set
/// to `value`.
fn load_error_with_meta(dir: &Path, bytes: &[u8], key: &str, value: Value) -> String {
    load_error(
        dir,
        &patch_meta(bytes, |m| {
            m.insert(key.into(), value);
        }),
    )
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

    let e = load_error_with_meta(dir.path(), &bytes, "format_version", json!(2));
    assert_mentions(
        &e,
        "the causil metadata has format version 2, which is not supported",
    );

    let e = load_error_with_meta(dir.path(), &bytes, "env", json!("hopper"));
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
    let e = load_error_with_meta(dir.path(), &bytes, "obs_dim", json!(18));
    assert_mentions(
        &e,
        "layers.0 takes 17 inputs, but the metadata says obs_dim 18",
    );
    let e = load_error_with_meta(
        dir.path(),
        &bytes,
        "net",
        json!({"hidden": [256, 128], "output": "tanh"}),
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
