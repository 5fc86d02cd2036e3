//! Recordings that must be refused, each with an error that names the file and says
//! what is wrong: truncated, corrupted, foreign and inconsistent files (refused writes:
//! `recorder_refuses`; fuzzed damage: `recordings_fuzzed`).

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs;
use std::io::BufWriter;
use std::path::Path;
use std::sync::Arc;

use causil::data::Recording;
use causil::env::lqg::{Lqg, LqgConfig};
use causil::env::{Env, EnvName};

use super::data::{assert_mentions, open_err, record_lqg};

/// The top-level MCAP records of a file: (opcode, byte range of the whole record).
pub(super) fn records(file: &[u8]) -> Vec<(u8, std::ops::Range<usize>)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= file.len() - 8 {
        let len = u64::from_le_bytes(file[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((file[pos], pos..pos + 9 + len));
        pos += 9 + len;
    }
    out
}

#[test]
fn truncated_and_corrupted_files_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let good = fs::read(record_lqg(&dir.path().join("good.mcap"), 2, 1)).unwrap();
    let damaged = dir.path().join("damaged.mcap");
    for keep in [good.len() / 2, good.len() - 3, good.len() - 40, 100] {
        fs::write(&damaged, &good[..keep]).unwrap();
        assert_mentions(&open_err(&damaged), &damaged, &["truncated"]);
    }
    let all = records(&good);
    let chunk = all.iter().find(|(op, _)| *op == 0x06).unwrap().1.clone();
    for offset in [chunk.len() / 2, chunk.len() - 10] {
        let mut bytes = good.clone();
        bytes[chunk.start + offset] ^= 0x5a;
        fs::write(&damaged, &bytes).unwrap();
        let message = open_err(&damaged);
        assert_mentions(&message, &damaged, &["the chunk at byte"]);
        assert!(
            message.contains("CRC") || message.contains("decompress"),
            "{message}"
        );
    }
    // A damaged summary (the statistics record) is caught by the summary CRC.
    let stats = all.iter().find(|(op, _)| *op == 0x0B).unwrap().1.clone();
    let mut bytes = good.clone();
    bytes[stats.start + 12] ^= 0x01;
    fs::write(&damaged, &bytes).unwrap();
    assert_mentions(&open_err(&damaged), &damaged, &["summary", "CRC"]);
}

#[test]
fn non_mcap_and_empty_files_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.mcap");
    fs::write(
        &text,
        "these are not the demonstrations you are looking for",
    )
    .unwrap();
    assert_mentions(&open_err(&text), &text, &["not an MCAP file"]);
    let empty = dir.path().join("empty.mcap");
    fs::write(&empty, "").unwrap();
    assert_mentions(&open_err(&empty), &empty, &["empty"]);
    let missing = dir.path().join("missing.mcap");
    assert_mentions(&open_err(&missing), &missing, &["No such file"]);
}

#[test]
fn a_recording_from_another_environment_is_refused_by_check_env() {
    let dir = tempfile::tempdir().unwrap();
    let path = record_lqg(&dir.path().join("lqg.mcap"), 1, 0);
    let recording = Recording::open(&path).unwrap();
    let lqg = EnvName::Lqg.make(None).unwrap();
    recording.check_env(lqg.spec()).unwrap();
    let cheetah = EnvName::HalfCheetah.make(None).unwrap();
    let message = recording.check_env(cheetah.spec()).unwrap_err().to_string();
    let expected = format!("recorded on lqg (model {}", lqg.spec().model_hash);
    assert_mentions(
        &message,
        &path,
        &[&expected, "but the environment is half-cheetah"],
    );
    // Another LQG system (other constants) is another model.
    let other = Lqg::new(LqgConfig {
        r: 1.0,
        ..LqgConfig::default()
    });
    let message = recording.check_env(other.spec()).unwrap_err().to_string();
    assert_mentions(&message, &path, &[&other.spec().model_hash]);
}

/// A change to a valid recording, made by copying it with the `mcap` crate.
#[derive(Default)]
pub(super) struct Edit {
    /// Leave out the `causil` metadata record.
    pub(super) drop_metadata: bool,
    /// Change the recording info JSON.
    pub(super) info: Option<fn(&mut serde_json::Value)>,
    /// Leave out every message of this topic.
    pub(super) drop_topic: Option<&'static str>,
    /// Write this topic without a schema.
    pub(super) no_schema: Option<&'static str>,
    /// Change message `n` of a topic: (topic, n, its new JSON text or None to leave it out).
    pub(super) message: Option<(&'static str, usize, MessageEdit)>,
}

/// A message's JSON text to its replacement (None: leave the message out).
pub(super) type MessageEdit = fn(&str) -> Option<String>;

pub(super) fn rewrite(src: &Path, dst: &Path, edit: &Edit) {
    let bytes = fs::read(src).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut out = mcap::Writer::new(BufWriter::new(fs::File::create(dst).unwrap())).unwrap();
    for index in &summary.metadata_indexes {
        let mut metadata = mcap::read::metadata(&bytes, index).unwrap();
        if let Some(change) = edit.info {
            let mut info: serde_json::Value =
                serde_json::from_str(&metadata.metadata["info"]).unwrap();
            change(&mut info);
            metadata.metadata.insert("info".into(), info.to_string());
        }
        if !edit.drop_metadata {
            out.write_metadata(&metadata).unwrap();
        }
    }
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let mut message = message.unwrap();
        let topic = message.channel.topic.clone();
        let n = counts.entry(topic.clone()).or_default();
        *n += 1;
        if edit.drop_topic == Some(topic.as_str()) {
            continue;
        }
        if edit.no_schema == Some(topic.as_str()) {
            let mut channel = (*message.channel).clone();
            channel.schema = None;
            message.channel = Arc::new(channel);
        }
        if let Some((t, i, change)) = edit.message {
            if t == topic && i == *n - 1 {
                match change(std::str::from_utf8(&message.data).unwrap()) {
                    Some(text) => message.data = Cow::Owned(text.into_bytes()),
                    None => continue,
                }
            }
        }
        out.write(&message).unwrap();
    }
    out.finish().unwrap();
}

/// Edits a JSON message's value through a closure.
pub(super) fn json_edit(text: &str, change: impl FnOnce(&mut serde_json::Value)) -> Option<String> {
    let mut value: serde_json::Value = serde_json::from_str(text).unwrap();
    change(&mut value);
    Some(value.to_string())
}

#[test]
fn foreign_and_inconsistent_recordings_are_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let good = record_lqg(&dir.path().join("good.mcap"), 2, 3);
    // The copy itself reads back: the edits below are what breaks it.
    let copy = dir.path().join("copy.mcap");
    rewrite(&good, &copy, &Edit::default());
    let copied = Recording::open(&copy).unwrap();
    assert_eq!(
        copied,
        Recording {
            path: copy.clone(),
            hash: copied.hash.clone(),
            ..Recording::open(&good).unwrap()
        }
    );
    let cases: Vec<(&str, Edit, &[&str])> = vec![
        (
            "missing /state topic",
            Edit {
                drop_topic: Some("/state"),
                ..Edit::default()
            },
            &["no /state topic"],
        ),
        (
            "schema-less topic",
            Edit {
                no_schema: Some("/episode"),
                ..Edit::default()
            },
            &["topic /episode has no schema"],
        ),
        (
            "foreign file",
            Edit {
                drop_metadata: true,
                ..Edit::default()
            },
            &["no \"causil\" metadata record", "not a causil recording"],
        ),
        (
            "dimensions of another env",
            Edit {
                info: Some(|v| v["env"] = "half-cheetah".into()),
                ..Edit::default()
            },
            &["obs_dim 2 and act_dim 1, but the half-cheetah has 17 and 6"],
        ),
        (
            "action box of another length",
            Edit {
                info: Some(|v| {
                    v["act_low"] = serde_json::json!([-1.0, -1.0]);
                    v["act_high"] = serde_json::json!([1.0, 1.0]);
                }),
                ..Edit::default()
            },
            &["action box", "is not 1 ordered pairs of bounds"],
        ),
        (
            "action box upside down",
            Edit {
                info: Some(|v| {
                    v["act_low"] = serde_json::json!([1.0]);
                    v["act_high"] = serde_json::json!([-1.0]);
                }),
                ..Edit::default()
            },
            &["is not 1 ordered pairs of bounds"],
        ),
        (
            "future format",
            Edit {
                info: Some(|v| v["format_version"] = 2.into()),
                ..Edit::default()
            },
            &["the recording info has format version 2, which is not supported"],
        ),
        (
            "info without a field",
            Edit {
                info: Some(|v| {
                    v.as_object_mut().unwrap().remove("obs_dim");
                }),
                ..Edit::default()
            },
            &["recording info is malformed", "obs_dim"],
        ),
        (
            "a step without obs",
            Edit {
                message: Some(("/step", 3, |m| {
                    json_edit(m, |v| {
                        v.as_object_mut().unwrap().remove("obs");
                    })
                })),
                ..Edit::default()
            },
            &[
                "/step message 3 is not a valid record",
                "missing field `obs`",
            ],
        ),
        (
            "a message that is not JSON",
            Edit {
                message: Some(("/episode", 0, |_| Some("{\"episode\": 0,".into()))),
                ..Edit::default()
            },
            &["/episode message 0 is not a valid record"],
        ),
        (
            "a short observation",
            Edit {
                message: Some(("/step", 4, |m| {
                    json_edit(m, |v| v["obs"] = serde_json::json!([1.0]))
                })),
                ..Edit::default()
            },
            &["episode 0: step 4: obs has 1 numbers, expected 2"],
        ),
        (
            "a state of another size",
            Edit {
                message: Some(("/state", 250, |m| {
                    json_edit(m, |v| v["qpos"] = serde_json::json!([1.0, 2.0]))
                })),
                ..Edit::default()
            },
            &["episode 1: step 50: qpos has 2 numbers, expected 1"],
        ),
        (
            "a number out of range",
            Edit {
                message: Some(("/step", 0, |m| {
                    Some(m.replacen("\"obs\":[", "\"obs\":[1e999,", 1))
                })),
                ..Edit::default()
            },
            &[
                "/step message 0 is not a valid record",
                "number out of range",
            ],
        ),
        (
            "a missing step",
            Edit {
                message: Some(("/step", 7, |_| None)),
                ..Edit::default()
            },
            &["episode 0 step 7 has no /step message", "episode 0 step 8"],
        ),
        (
            "a missing state",
            Edit {
                message: Some(("/state", 399, |_| None)),
                ..Edit::default()
            },
            &["episode 1 has 200 steps, but the /state messages end at its step 199"],
        ),
        (
            "an unclosed episode",
            Edit {
                message: Some(("/episode", 1, |_| None)),
                ..Edit::default()
            },
            &["a /step message for episode 1 step 0 follows the last /episode record"],
        ),
        (
            "an episode numbered out of order",
            Edit {
                message: Some(("/episode", 0, |m| json_edit(m, |v| v["episode"] = 5.into()))),
                ..Edit::default()
            },
            &["/episode record 0 is numbered 5"],
        ),
        (
            "a wrong reward total",
            Edit {
                message: Some(("/step", 2, |m| {
                    json_edit(m, |v| v["reward"]["total"] = 1e6.into())
                })),
                ..Edit::default()
            },
            &["episode 0 step 2: the reward total 1000000 is not the sum of its terms"],
        ),
        (
            "an action whose square overflows f32",
            Edit {
                message: Some(("/step", 5, |m| {
                    json_edit(m, |v| v["action"] = serde_json::json!([1e20]))
                })),
                ..Edit::default()
            },
            &[
                "episode 0: step 5: action[0] is 100000000000000000000, too large",
                "f32 squared errors",
            ],
        ),
        (
            "a message far larger than any causil message",
            Edit {
                message: Some(("/step", 1, |m| {
                    json_edit(m, |v| v["obs"] = serde_json::json!(vec![0.0; 400_000]))
                })),
                ..Edit::default()
            },
            &["a /step message of", "limit 1048576"],
        ),
        (
            "an episode sum that does not match its steps",
            Edit {
                message: Some(("/episode", 1, |m| {
                    json_edit(m, |v| v["terminated"] = true.into())
                })),
                ..Edit::default()
            },
            &[
                "episode 1: the episode record (200 steps, terminated true",
                "does not match its steps (200 steps, terminated false",
            ],
        ),
    ];
    for (name, edit, parts) in cases {
        let file: String = name
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect();
        let path = dir.path().join(format!("{file}.mcap"));
        rewrite(&good, &path, &edit);
        let message = open_err(&path);
        assert_mentions(&message, &path, parts);
        println!("{name}: {message}");
    }
}
