//! Reading recordings back, validating everything on the way.
//!
//! The MCAP records are walked by a small bounds-checked parser rather than the `mcap`
//! crate's readers. mcap 0.26's `sans_io::LinearReader` bounds record and chunk lengths and
//! checks the chunk, data and summary CRCs, and a reader built on it passed the tests of
//! tests/it/data.rs and tests/it/hostile.rs, but the crate decodes records
//! (`mcap::parse_record`) with binrw 0.15, which reserves a string's stated length (up to
//! 4 GiB) before reading it: one damaged length in a metadata, schema or channel record then
//! aborts the process under a memory limit instead of returning an error (hostile.rs now has
//! that case). That reader also reads the records inside chunks as if they stood outside, so
//! it cannot refuse a record that a chunk may not hold (metadata, another chunk), and it
//! ignores an uncompressed chunk's stated size. Here no length from the file allocates more
//! than the bytes it describes, and chunks decompress into at most [`MAX_CHUNK_BYTES`] and
//! must match their stated size and CRC.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use super::messages::{
    EpisodeMessage, Numbered, StateMessage, StepMessage, EPISODE_TOPIC, INFO_KEY, METADATA_NAME,
    STATE_TOPIC, STEP_TOPIC, TOPICS,
};
use super::{Episode, RecordingInfo, FORMAT_VERSION};
use crate::data::rollout::episode_seeds;
use crate::env::EnvSpec;
use crate::error::{Error, Result};
use crate::policy::file::RecordedEpisodes;

/// A recording read back and validated: complete, consistent episodes only.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// The file it was read from.
    pub path: PathBuf,
    /// The file's [`short_hash`](crate::files::short_hash), of the bytes that were parsed.
    pub hash: String,
    /// The configuration it was recorded with.
    pub info: RecordingInfo,
    /// The episodes, in order (at least one).
    pub episodes: Vec<Episode>,
}

impl Recording {
    /// Reads and validates a recording. Every problem (not MCAP, truncated, corrupt, foreign,
    /// another format version, missing topics, malformed or inconsistent messages) is an
    /// [`Error::File`] naming the file (a file that cannot be read at all: [`Error::Io`]);
    /// arbitrary bytes never panic or hang.
    pub fn open(path: impl AsRef<Path>) -> Result<Recording> {
        let path = path.as_ref();
        crate::files::check_input(path, MAX_FILE_BYTES, "a recording")?;
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        // The parser checks everything explicitly; a panic would be a bug in it, and still
        // only means that this file cannot be read.
        let parsed = panic::catch_unwind(AssertUnwindSafe(|| parse(&bytes))).unwrap_or_else(|_| {
            Err("the reader failed on malformed data (a causil bug: please report it)".into())
        });
        let (info, episodes) = parsed.map_err(|problem| Error::file(path, problem))?;
        Ok(Recording {
            path: path.to_path_buf(),
            hash: crate::files::short_hash(&bytes),
            info,
            episodes,
        })
    }

    /// The same recording holding only the episodes at `indices` (in that order).
    pub fn subset(&self, indices: impl IntoIterator<Item = usize>) -> Recording {
        Recording {
            path: self.path.clone(),
            hash: self.hash.clone(),
            info: self.info.clone(),
            episodes: indices
                .into_iter()
                .map(|i| self.episodes[i].clone())
                .collect(),
        }
    }

    /// Its episodes as those of one `record` run, if they are: episode k at index k with the
    /// seeds `episode_seeds(info.seed, k)` (not a file written by other means).
    pub fn recorded_episodes(&self) -> Option<RecordedEpisodes> {
        let of_the_run = self.episodes.iter().enumerate().all(|(k, e)| {
            e.index == k && (e.env_seed, e.noise_seed) == episode_seeds(self.info.seed, k as u64)
        });
        of_the_run.then_some(RecordedEpisodes {
            seed: self.info.seed,
            count: self.episodes.len(),
        })
    }

    /// How many of its episodes are among `episodes` (the same reset and noise seeds: the
    /// same initial state and noise draws).
    pub fn shared_with(&self, episodes: &RecordedEpisodes) -> usize {
        let theirs: std::collections::HashSet<(u64, u64)> = (0..episodes.count as u64)
            .map(|k| episode_seeds(episodes.seed, k))
            .collect();
        self.episodes
            .iter()
            .filter(|e| theirs.contains(&(e.env_seed, e.noise_seed)))
            .count()
    }

    /// Checks that this recording was made on `spec`'s environment (name, model hash and
    /// sizes).
    pub fn check_env(&self, spec: &EnvSpec) -> Result<()> {
        self.info
            .check_env(spec)
            .map_err(|problem| Error::file(&self.path, problem))
    }

    /// Steps in all episodes.
    pub fn steps(&self) -> usize {
        self.episodes.iter().map(|e| e.steps.len()).sum()
    }
}

/// Problem text: the reader's internal error, wrapped into [`Error::File`] by `open`.
type Parsed<T> = std::result::Result<T, String>;

/// The MCAP magic bytes, at both ends of the file.
const MAGIC: &[u8] = mcap::MAGIC;
/// The largest decompressed chunk accepted (this tool writes chunks of about 1 MiB, as
/// the other MCAP writers do by default).
const MAX_CHUNK_BYTES: u64 = 64 << 20;
/// The largest message accepted on causil's topics (a step of the ant with its full state
/// is about 2 KiB): a larger one would cost memory out of proportion before its error.
const MAX_MESSAGE_BYTES: usize = 1 << 20;
/// The largest recording read (it is read whole; a thousand ant episodes take ~1 GB).
const MAX_FILE_BYTES: u64 = 16 << 30;

mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const METADATA: u8 = 0x0C;
    pub const DATA_END: u8 = 0x0F;
}

/// Parses a whole file into its info and episodes.
fn parse(file: &[u8]) -> Parsed<(RecordingInfo, Vec<Episode>)> {
    if file.is_empty() {
        return Err("the file is empty".into());
    }
    if !file.starts_with(MAGIC) {
        return Err("not an MCAP file (it does not start with the MCAP magic bytes)".into());
    }
    let mut contents = Contents::default();
    let mut pos = MAGIC.len();
    let mut in_summary = false;
    loop {
        let (op, body, next) = record_at(file, pos)?;
        if pos == MAGIC.len() && op != op::HEADER {
            return Err("the MCAP file does not begin with a header record".into());
        }
        match op {
            op::FOOTER => {
                check_footer(file, body, next)?;
                break;
            }
            op::DATA_END => in_summary = true,
            // The summary repeats schemas and channels and indexes the data: not needed.
            _ if in_summary => {}
            op::CHUNK => contents
                .chunk(body)
                .map_err(|problem| format!("the chunk at byte {pos}: {problem}"))?,
            op::METADATA => contents.metadata(body)?,
            op => contents.record(op, body)?,
        }
        pos = next;
    }
    contents.into_recording()
}

/// The record at `pos`: its opcode, its body and where the next record starts.
fn record_at(file: &[u8], pos: usize) -> Parsed<(u8, &[u8], usize)> {
    let rest = &file[pos..];
    if rest.is_empty() {
        return Err(format!(
            "the file is truncated: it ends at byte {pos} without an MCAP footer \
             (was the recording cut off before it was finished?)"
        ));
    }
    let mut fields = Fields::new(rest, "record");
    let (op, len) = match (fields.u8(), fields.u64()) {
        (Ok(op), Ok(len)) => (op, len),
        _ => {
            return Err(format!(
                "the file is truncated: it ends inside the record at byte {pos}"
            ))
        }
    };
    let body = fields.take(len).map_err(|_| {
        format!(
            "the file is truncated or damaged: the record at byte {pos} claims {len} bytes, \
             only {} remain",
            rest.len() - 9
        )
    })?;
    Ok((op, body, pos + 9 + body.len()))
}

/// Checks the footer's closing magic and the summary CRC.
fn check_footer(file: &[u8], body: &[u8], next: usize) -> Parsed<()> {
    if &file[next..] != MAGIC {
        return Err(
            "the file is truncated or damaged: its footer is not followed by the closing MCAP magic"
                .into(),
        );
    }
    let mut fields = Fields::new(body, "footer");
    let summary_start = fields.u64()?;
    let _summary_offset_start = fields.u64()?;
    let summary_crc = fields.u32()?;
    // The CRC covers the summary up to the footer's CRC field.
    let crc_end = file.len() - MAGIC.len() - 4;
    if summary_start == 0 || summary_crc == 0 {
        return Ok(());
    }
    let summary = usize::try_from(summary_start)
        .ok()
        .and_then(|start| file.get(start..crc_end))
        .ok_or("the footer points outside the file (it is damaged)")?;
    if crc32fast::hash(summary) != summary_crc {
        return Err("the summary section fails its CRC check (the file is damaged)".into());
    }
    Ok(())
}

/// A bounds-checked little-endian reader over one record's body.
struct Fields<'a> {
    buf: &'a [u8],
    /// What is being read, for error messages.
    what: &'static str,
}

impl<'a> Fields<'a> {
    fn new(buf: &'a [u8], what: &'static str) -> Self {
        Fields { buf, what }
    }

    fn take(&mut self, len: u64) -> Parsed<&'a [u8]> {
        match usize::try_from(len) {
            Ok(len) if len <= self.buf.len() => {
                let (head, tail) = self.buf.split_at(len);
                self.buf = tail;
                Ok(head)
            }
            _ => Err(format!("a {} record is cut short", self.what)),
        }
    }

    fn array<const N: usize>(&mut self) -> Parsed<[u8; N]> {
        let bytes = self.take(N as u64)?;
        let mut array = [0; N];
        array.copy_from_slice(bytes);
        Ok(array)
    }

    fn u8(&mut self) -> Parsed<u8> {
        Ok(self.array::<1>()?[0])
    }

    fn u16(&mut self) -> Parsed<u16> {
        self.array().map(u16::from_le_bytes)
    }

    fn u32(&mut self) -> Parsed<u32> {
        self.array().map(u32::from_le_bytes)
    }

    fn u64(&mut self) -> Parsed<u64> {
        self.array().map(u64::from_le_bytes)
    }

    /// A byte array prefixed by its u32 length.
    fn bytes(&mut self) -> Parsed<&'a [u8]> {
        let len = self.u32()?;
        self.take(len.into())
    }

    fn string(&mut self) -> Parsed<String> {
        let bytes = self.bytes()?;
        String::from_utf8(bytes.to_vec())
            .map_err(|_| format!("a {} record holds a string that is not UTF-8", self.what))
    }

    /// A string-to-string map prefixed by its u32 length in bytes.
    fn string_map(&mut self) -> Parsed<BTreeMap<String, String>> {
        let mut entries = Fields::new(self.bytes()?, self.what);
        let mut map = BTreeMap::new();
        while !entries.buf.is_empty() {
            let key = entries.string()?;
            let value = entries.string()?;
            map.insert(key, value);
        }
        Ok(map)
    }
}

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
struct Contents {
    schemas: HashMap<u16, Schema>,
    channels: HashMap<u16, Channel>,
    /// The `causil` metadata record's entries.
    metadata: Option<BTreeMap<String, String>>,
    /// The raw JSON messages of each of the recording's topics, in file order.
    messages: HashMap<&'static str, Vec<Vec<u8>>>,
}

impl Contents {
    /// A chunk: decompresses it (bounded) and checks its size and CRC, then reads its records.
    fn chunk(&mut self, body: &[u8]) -> Parsed<()> {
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
    fn record(&mut self, op: u8, body: &[u8]) -> Parsed<()> {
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
                    let data = fields.buf.to_vec();
                    self.messages.entry(topic).or_default().push(data);
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// A metadata record; keeps the `causil` one.
    fn metadata(&mut self, body: &[u8]) -> Parsed<()> {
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
    fn into_recording(mut self) -> Parsed<(RecordingInfo, Vec<Episode>)> {
        let info = self.info()?;
        for topic in TOPICS {
            self.check_topic(topic)?;
        }
        let steps: Vec<StepMessage> = self.decode(STEP_TOPIC)?;
        let states: Vec<StateMessage> = self.decode(STATE_TOPIC)?;
        let records: Vec<EpisodeMessage> = self.decode(EPISODE_TOPIC)?;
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
        let value: serde_json::Value = serde_json::from_str(json)
            .map_err(|e| format!("the recording info is not JSON: {e}"))?;
        match value.get("format_version").and_then(|v| v.as_u64()) {
            Some(v) if v == u64::from(FORMAT_VERSION) => {}
            Some(v) => {
                return Err(format!(
                    "format version {v} is not supported: causil {} reads version {FORMAT_VERSION}",
                    env!("CARGO_PKG_VERSION")
                ))
            }
            None => return Err("the recording info has no format_version".into()),
        }
        let info: RecordingInfo = serde_json::from_value(value)
            .map_err(|e| format!("the recording info does not parse: {e}"))?;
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

    /// Decodes the messages of `topic`.
    fn decode<T: DeserializeOwned>(&mut self, topic: &str) -> Parsed<Vec<T>> {
        let raw = self.messages.remove(topic).unwrap_or_default();
        raw.iter()
            .enumerate()
            .map(|(i, data)| {
                serde_json::from_slice(data)
                    .map_err(|e| format!("{topic} message {i} is not a valid record: {e}"))
            })
            .collect()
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
