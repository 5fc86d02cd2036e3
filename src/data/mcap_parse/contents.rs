//! The records of a recording gathered into its info and episodes: schemas, channels,
//! messages in order, each episode checked whole.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;

use serde::de::DeserializeOwned;

use super::{op, record_at, Fields, Parsed, MAX_CHUNK_BYTES, MAX_MESSAGE_BYTES};
use crate::data::messages::{
    EpisodeMessage, Numbered, StateMessage, StepMessage, EPISODE_TOPIC, INFO_KEY, METADATA_NAME,
    STATE_TOPIC, STEP_TOPIC, TOPICS,
};
use crate::data::{Episode, RecordingInfo, FORMAT_VERSION};

/// A schema record: its name and encoding (the schema text itself is not needed).
#[derive(Debug, PartialEq)]
struct Schema {
    name: String,
    encoding: String,
}

/// A channel record.
#[derive(Debug, PartialEq)]
struct Channel {
    topic: String,
    schema_id: u16,
    message_encoding: String,
}

/// What the data section holds, gathered record by record.
#[derive(Default)]
pub(super) struct Contents {
    schemas: HashMap<u16, Schema>,
    channels: HashMap<u16, Channel>,
    /// The `causil` metadata record's entries.
    metadata: Option<BTreeMap<String, String>>,
    /// The messages of each of the recording's topics, in file order, decoded as they are
    /// read (their JSON text is not kept: it is several times the compressed file).
    steps: Decoded<StepMessage>,
    states: Decoded<StateMessage>,
    episodes: Decoded<EpisodeMessage>,
}

/// The messages of one topic, decoded in file order, up to the first that does not decode.
struct Decoded<T> {
    values: Vec<T>,
    /// Messages seen, the undecodable ones included.
    seen: usize,
    /// The first message that does not decode: reported once the info and the topics are
    /// checked, so that a file's first problem is named as if all were decoded at the end.
    error: Option<String>,
}

impl<T> Default for Decoded<T> {
    fn default() -> Self {
        Decoded {
            values: Vec::new(),
            seen: 0,
            error: None,
        }
    }
}

impl<T: DeserializeOwned> Decoded<T> {
    fn push(&mut self, topic: &str, data: &[u8]) {
        if self.error.is_none() {
            match serde_json::from_slice(data) {
                Ok(value) => self.values.push(value),
                Err(e) => {
                    let i = self.seen;
                    self.error = Some(format!("{topic} message {i} is not a valid record: {e}"));
                }
            }
        }
        self.seen += 1;
    }

    fn into_values(self) -> Parsed<Vec<T>> {
        match self.error {
            Some(problem) => Err(problem),
            None => Ok(self.values),
        }
    }
}

impl Contents {
    /// A chunk: decompresses it (bounded) and checks its size and CRC, then reads its records.
    pub(super) fn chunk(&mut self, body: &[u8]) -> Parsed<()> {
        let mut fields = Fields::new(body, "chunk");
        let _message_start_time = fields.u64()?;
        let _message_end_time = fields.u64()?;
        let uncompressed_size = fields.u64()?;
        let uncompressed_crc = fields.u32()?;
        let compression = fields.string()?;
        let compressed_size = fields.u64()?;
        let data = fields.take(compressed_size)?;
        if uncompressed_size > MAX_CHUNK_BYTES {
            return Err(format!(
                "it claims {uncompressed_size} bytes uncompressed, more than the limit of \
                 {MAX_CHUNK_BYTES}"
            ));
        }
        let records = match compression.as_str() {
            "zstd" => {
                let broken = |e: std::io::Error| format!("it does not decompress (zstd: {e})");
                let mut decoder = zstd::stream::read::Decoder::with_buffer(data).map_err(broken)?;
                let mut out = Vec::new();
                (&mut decoder)
                    .take(uncompressed_size)
                    .read_to_end(&mut out)
                    .map_err(broken)?;
                // Output beyond the stated size is an error too.
                if decoder.read(&mut [0]).unwrap_or(0) != 0 {
                    return Err(format!(
                        "it decompresses to more than its stated {uncompressed_size} bytes"
                    ));
                }
                out
            }
            "" => data.to_vec(),
            other => return Err(format!("it uses compression {other:?}; causil reads zstd")),
        };
        if records.len() as u64 != uncompressed_size {
            return Err(format!(
                "it holds {} bytes, but states {uncompressed_size}",
                records.len()
            ));
        }
        if uncompressed_crc != 0 && crc32fast::hash(&records) != uncompressed_crc {
            return Err("its CRC check fails (the file is damaged)".into());
        }
        let mut pos = 0;
        while pos < records.len() {
            let (op, body, next) = record_at(&records, pos)
                .map_err(|_| format!("it ends inside the record at byte {pos} of its contents"))?;
            match op {
                op::SCHEMA | op::CHANNEL | op::MESSAGE => self.record(op, body)?,
                op => {
                    return Err(format!(
                        "it holds a record of type {op:#04x}, not allowed there"
                    ))
                }
            }
            pos = next;
        }
        Ok(())
    }

    /// A data-section record outside the summary; records this reader does not need
    /// (indexes, attachments, records of unknown type) are skipped.
    pub(super) fn record(&mut self, op: u8, body: &[u8]) -> Parsed<()> {
        match op {
            op::SCHEMA => {
                let mut fields = Fields::new(body, "schema");
                let id = fields.u16()?;
                let schema = Schema {
                    name: fields.string()?,
                    encoding: fields.string()?,
                };
                fields.bytes()?;
                if id == 0 {
                    return Err("a schema record has the reserved id 0".into());
                }
                insert_once(&mut self.schemas, id, schema, "schema")
            }
            op::CHANNEL => {
                let mut fields = Fields::new(body, "channel");
                let id = fields.u16()?;
                let channel = Channel {
                    schema_id: fields.u16()?,
                    topic: fields.string()?,
                    message_encoding: fields.string()?,
                };
                fields.string_map()?;
                insert_once(&mut self.channels, id, channel, "channel")
            }
            op::MESSAGE => {
                let mut fields = Fields::new(body, "message");
                let channel_id = fields.u16()?;
                let _sequence = fields.u32()?;
                let _log_time = fields.u64()?;
                let _publish_time = fields.u64()?;
                let channel = self.channels.get(&channel_id).ok_or_else(|| {
                    format!("a message is on channel {channel_id}, which is not defined before it")
                })?;
                // Messages on other topics (annotations, say) are not ours to read.
                if let Some(topic) = TOPICS.iter().find(|t| **t == channel.topic) {
                    if fields.buf.len() > MAX_MESSAGE_BYTES {
                        return Err(format!(
                            "a {topic} message of {} bytes, more than any causil message \
                             (limit {MAX_MESSAGE_BYTES})",
                            fields.buf.len()
                        ));
                    }
                    match *topic {
                        STEP_TOPIC => self.steps.push(topic, fields.buf),
                        STATE_TOPIC => self.states.push(topic, fields.buf),
                        _ => self.episodes.push(topic, fields.buf),
                    }
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// A metadata record; keeps the `causil` one.
    pub(super) fn metadata(&mut self, body: &[u8]) -> Parsed<()> {
        let mut fields = Fields::new(body, "metadata");
        let name = fields.string()?;
        let entries = fields.string_map()?;
        if name == METADATA_NAME && self.metadata.replace(entries).is_some() {
            return Err(format!(
                "the file has two {METADATA_NAME:?} metadata records"
            ));
        }
        Ok(())
    }

    /// Checks the info and topics, decodes the messages and assembles the episodes.
    pub(super) fn into_recording(self) -> Parsed<(RecordingInfo, Vec<Episode>)> {
        let info = self.info()?;
        for topic in TOPICS {
            self.check_topic(topic)?;
        }
        let steps = self.steps.into_values()?;
        let states = self.states.into_values()?;
        let records = self.episodes.into_values()?;
        let episodes = assemble(&info, steps, states, records)?;
        Ok((info, episodes))
    }

    /// The recording info from the `causil` metadata, after its format version.
    fn info(&self) -> Parsed<RecordingInfo> {
        let metadata = self.metadata.as_ref().ok_or(format!(
            "the MCAP file has no {METADATA_NAME:?} metadata record: it is not a causil recording"
        ))?;
        let json = metadata.get(INFO_KEY).ok_or(format!(
            "the {METADATA_NAME:?} metadata has no {INFO_KEY:?} entry"
        ))?;
        let info: RecordingInfo =
            crate::files::versioned_json(json, "the recording info", FORMAT_VERSION)?;
        info.check()?;
        Ok(info)
    }

    /// Checks that `topic` has a channel of JSON messages with a JSON Schema.
    fn check_topic(&self, topic: &str) -> Parsed<()> {
        let channel = self
            .channels
            .values()
            .find(|c| c.topic == topic)
            .ok_or_else(|| {
                format!(
                    "the file has no {topic} topic (a causil recording has {})",
                    TOPICS.join(", ")
                )
            })?;
        if channel.message_encoding != "json" {
            return Err(format!(
                "topic {topic} holds {:?} messages, not json",
                channel.message_encoding
            ));
        }
        match self.schemas.get(&channel.schema_id) {
            None => Err(format!("topic {topic} has no schema")),
            Some(schema) if schema.encoding != "jsonschema" => Err(format!(
                "topic {topic}'s schema {:?} is encoded as {:?}, not jsonschema",
                schema.name, schema.encoding
            )),
            Some(_) => Ok(()),
        }
    }
}

/// Inserts a schema or channel record; a repeated id must repeat the same record.
fn insert_once<T: PartialEq>(
    map: &mut HashMap<u16, T>,
    id: u16,
    value: T,
    what: &str,
) -> Parsed<()> {
    match map.get(&id) {
        Some(old) if *old != value => Err(format!("{what} {id} is defined twice, differently")),
        Some(_) => Ok(()),
        None => {
            map.insert(id, value);
            Ok(())
        }
    }
}

/// Puts the messages together into episodes: episode k's `/episode` record closes the
/// next `steps` `/step` and `/state` messages, which must be numbered k and t = 0, 1, ...
fn assemble(
    info: &RecordingInfo,
    steps: Vec<StepMessage>,
    states: Vec<StateMessage>,
    records: Vec<EpisodeMessage>,
) -> Parsed<Vec<Episode>> {
    let mut steps = steps.into_iter();
    let mut states = states.into_iter();
    let mut episodes = Vec::new();
    let mut sizes = None;
    for (k, record) in records.into_iter().enumerate() {
        if record.episode != k {
            return Err(format!(
                "{EPISODE_TOPIC} record {k} is numbered {}: episodes must be numbered 0, 1, 2, ...",
                record.episode
            ));
        }
        let mut records = Vec::new();
        for t in 0..record.steps {
            let step = next_message(&mut steps, STEP_TOPIC, (k, t), record.steps)?;
            let state = next_message(&mut states, STATE_TOPIC, (k, t), record.steps)?;
            let step = step
                .into_record(state)
                .map_err(|p| format!("episode {k} step {t}: {p}"))?;
            records.push(step);
        }
        let episode = record
            .into_episode(records)
            .map_err(|p| format!("episode {k}: {p}"))?;
        let found = episode
            .check(info, sizes)
            .map_err(|p| format!("episode {k}: {p}"))?;
        sizes = Some(found);
        episodes.push(episode);
    }
    no_message_left(steps, STEP_TOPIC)?;
    no_message_left(states, STATE_TOPIC)?;
    if episodes.is_empty() {
        return Err("the recording holds no episodes".into());
    }
    Ok(episodes)
}

/// The next message of `topic`, which must be for `(episode, t)` of an episode of `steps`.
fn next_message<T: Numbered>(
    messages: &mut impl Iterator<Item = T>,
    topic: &str,
    (episode, t): (usize, usize),
    steps: usize,
) -> Parsed<T> {
    match messages.next() {
        Some(m) if m.numbered() == (episode, t) => Ok(m),
        Some(m) => {
            let (e, u) = m.numbered();
            Err(format!(
                "episode {episode} step {t} has no {topic} message: the next one is for \
                 episode {e} step {u}"
            ))
        }
        None => Err(format!(
            "episode {episode} has {steps} steps, but the {topic} messages end at its step {t}"
        )),
    }
}

/// Checks that no message of `topic` follows the last `/episode` record.
fn no_message_left<T: Numbered>(mut messages: impl Iterator<Item = T>, topic: &str) -> Parsed<()> {
    match messages.next() {
        Some(m) => {
            let (e, t) = m.numbered();
            Err(format!(
                "a {topic} message for episode {e} step {t} follows the last {EPISODE_TOPIC} \
                 record (an episode that was never closed)"
            ))
        }
        None => Ok(()),
    }
}
