//! A small bounds-checked MCAP parser for causil's recordings: a whole file's bytes to its
//! info and episodes, every problem a sentence.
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

mod contents;

use std::collections::BTreeMap;

use super::{Episode, RecordingInfo};
use contents::Contents;

/// Problem text: the reader's internal error, wrapped into [`Error::File`] by `open`.
pub(super) type Parsed<T> = std::result::Result<T, String>;

/// The MCAP magic bytes, at both ends of the file.
const MAGIC: &[u8] = mcap::MAGIC;
/// The largest decompressed chunk accepted (this tool writes chunks of about 1 MiB, as
/// the other MCAP writers do by default).
const MAX_CHUNK_BYTES: u64 = 64 << 20;
/// The largest message accepted on causil's topics (a step of the ant with its full state
/// is about 2 KiB): a larger one would cost memory out of proportion before its error.
const MAX_MESSAGE_BYTES: usize = 1 << 20;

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
pub(super) fn parse(file: &[u8]) -> Parsed<(RecordingInfo, Vec<Episode>)> {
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
