//! The files the commands read and write: outputs are replaced only when they are regular
//! files (never a device, a directory or a FIFO), and always atomically (a temporary file
//! next to the target, flushed to disk, then renamed over it, so a full disk or a signal
//! leaves the old file or none, never half of one); inputs must be regular files of a
//! bounded size; an exclusive lock keeps two processes off one file. Tensors are stored in
//! safetensors files ([`TensorsOut`], [`TensorFile`]).

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use safetensors::tensor::{Metadata, TensorInfo};
use safetensors::{Dtype, SafeTensorError, SafeTensors, View};

use crate::error::{Error, Result};

/// Checks that `path` may be written: it does not exist, or it is a regular file and
/// `force` is set. A directory, device, FIFO or socket is never replaced.
pub fn check_output(path: &Path, force: bool) -> Result<()> {
    match fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(path, e)),
        Ok(meta) if !meta.file_type().is_file() => Err(Error::file(
            path,
            format!(
                "exists and is {}, not a regular file: refusing to replace it",
                kind(&meta.file_type())
            ),
        )),
        Ok(_) if !force => Err(Error::file(path, "exists: pass --force to overwrite it")),
        Ok(_) => Ok(()),
    }
}

/// Checks that `path` is a regular file of at most `limit` bytes, as `what` (e.g. "a
/// policy file") holds at most (a device such as /dev/zero reports no length and never
/// ends); returns its length.
pub fn check_input(path: &Path, limit: u64, what: &str) -> Result<u64> {
    let meta = fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(Error::file(
            path,
            format!("is {}, not a regular file", kind(&meta.file_type())),
        ));
    }
    if meta.len() > limit {
        return Err(Error::file(
            path,
            format!(
                "{} bytes is more than {what} holds (limit {limit})",
                meta.len()
            ),
        ));
    }
    Ok(meta.len())
}

/// What a file type is, in words.
fn kind(t: &fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_symlink() {
        "a symbolic link"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else {
        "a regular file"
    }
}

/// A fresh temporary name next to `path`, `.tmp-<pid>-<n>-<name>`: unique among
/// processes and within this one, hidden, and ending like `path` (plotters picks the
/// image format from the extension).
fn tmp_path(path: &Path) -> Result<PathBuf> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = path
        .file_name()
        .ok_or_else(|| Error::file(path, "not a file path"))?;
    let mut tmp = std::ffi::OsString::from(format!(
        ".tmp-{}-{}-",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    tmp.push(name);
    Ok(path.with_file_name(tmp))
}

/// The one way an output is written: into a temporary file next to its target (named by
/// [`tmp_path`]), which [`Pending::commit`] flushes to disk and renames over the target.
/// Dropped uncommitted (an error, a panic), the temporary file is removed.
pub struct Pending {
    tmp: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl Pending {
    /// A temporary path for `target`; nothing is created yet.
    pub fn new(target: &Path) -> Result<Pending> {
        Ok(Pending {
            tmp: tmp_path(target)?,
            target: target.to_path_buf(),
            committed: false,
        })
    }

    /// Where to write the file.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Flushes the written file to disk and renames it over the target.
    pub fn commit(&mut self) -> Result<()> {
        let file = fs::File::open(&self.tmp).map_err(|e| Error::io(&self.tmp, e))?;
        file.sync_all().map_err(|e| Error::io(&self.target, e))?;
        fs::rename(&self.tmp, &self.target).map_err(|e| Error::io(&self.target, e))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        if !self.committed {
            // Best effort: the file may not exist, and the error that matters is elsewhere.
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `path` atomically through `write`, which creates the file at the temporary
/// path it is given (see [`Pending`]).
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let mut pending = Pending::new(path)?;
    write(pending.path())?;
    pending.commit()
}

/// Writes `bytes` to `path` atomically (see [`Pending`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |tmp| {
        let mut file = fs::File::create(tmp).map_err(|e| Error::io(tmp, e))?;
        file.write_all(bytes).map_err(|e| Error::io(path, e))
    })
}

/// Reads `path`, a regular file of at most `limit` bytes (see [`check_input`]).
pub fn read_input(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>> {
    check_input(path, limit, what)?;
    fs::read(path).map_err(|e| Error::io(path, e))
}

/// A number type of causil's tensor files, stored exactly.
pub trait Element: bytemuck::Pod {
    /// Its safetensors dtype.
    const DTYPE: Dtype;
}

impl Element for f32 {
    const DTYPE: Dtype = Dtype::F32;
}

impl Element for i64 {
    const DTYPE: Dtype = Dtype::I64;
}

// safetensors stores little-endian numbers, which the files hold as memory does.
const _: () = assert!(
    cfg!(target_endian = "little"),
    "causil's tensor files assume a little-endian machine"
);

/// Tensors and metadata to write as one [safetensors](https://huggingface.co/docs/safetensors)
/// file (through the `safetensors` crate), the numbers borrowed or owned until written.
#[derive(Default)]
pub struct TensorsOut<'a> {
    tensors: Vec<(String, RawTensor<'a>)>,
    metadata: HashMap<String, String>,
}

/// One tensor to write: dtype, shape and bytes.
struct RawTensor<'a> {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Cow<'a, [u8]>,
}

impl View for &RawTensor<'_> {
    fn dtype(&self) -> Dtype {
        self.dtype
    }

    fn shape(&self) -> &[usize] {
        &self.shape
    }

    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }

    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

impl<'a> TensorsOut<'a> {
    /// Adds tensor `name` of `shape` (row-major) holding `values` (a slice, borrowed, or a
    /// vector).
    pub fn add<T: Element>(
        &mut self,
        name: String,
        shape: &[usize],
        values: impl Into<Cow<'a, [T]>>,
    ) {
        let bytes = match values.into() {
            Cow::Borrowed(v) => Cow::Borrowed(bytemuck::cast_slice(v)),
            Cow::Owned(v) => Cow::Owned(bytemuck::cast_slice(&v).to_vec()),
        };
        assert_eq!(
            bytes.len(),
            shape.iter().product::<usize>() * size_of::<T>(),
            "tensor {name}: the values do not fill shape {shape:?}"
        );
        let shape = shape.to_vec();
        let dtype = T::DTYPE;
        self.tensors.push((
            name,
            RawTensor {
                dtype,
                shape,
                bytes,
            },
        ));
    }

    /// Sets the `__metadata__` entry `key` (causil's are JSON text).
    pub fn meta(&mut self, key: &str, value: String) {
        self.metadata.insert(key.into(), value);
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> std::result::Result<Vec<u8>, String> {
        let tensors = self.tensors.iter().map(|(name, t)| (name.as_str(), t));
        safetensors::serialize(tensors, Some(self.metadata.clone())).map_err(|e| e.to_string())
    }

    /// Writes the file to `path` atomically ([`write_atomic`]).
    pub fn write(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes().map_err(|p| Error::file(path, p))?)
    }
}

/// A parsed safetensors file: its tensors' names, dtypes and shapes, its `__metadata__`,
/// and the numbers, read on demand.
pub struct TensorFile<'a> {
    header: Metadata,
    data: &'a [u8],
}

impl<'a> TensorFile<'a> {
    /// Parses a file's bytes through the `safetensors` crate, which checks the header (its
    /// length and JSON) and that the tensors' data ranges are contiguous, of their shapes'
    /// sizes, and end with the file. Problems come in words, without the path.
    pub fn parse(bytes: &'a [u8]) -> std::result::Result<TensorFile<'a>, String> {
        let (n, header) = SafeTensors::read_metadata(bytes).map_err(|e| describe(bytes, e))?;
        let data = &bytes[8 + n..];
        Ok(TensorFile { header, data })
    }

    /// The `__metadata__` entry `key`.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.header
            .metadata()
            .as_ref()?
            .get(key)
            .map(String::as_str)
    }

    /// The tensors' names, sorted.
    pub fn names(&self) -> Vec<String> {
        let mut names = self.header.offset_keys();
        names.sort();
        names
    }

    /// Tensor `name`'s shape, if the file holds it.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.header.info(name).map(|info| info.shape.as_slice())
    }

    /// Tensor `name`'s numbers, checked to be of type `T` and of `shape`.
    pub fn values<T: Element>(
        &self,
        name: &str,
        shape: &[usize],
    ) -> std::result::Result<Vec<T>, String> {
        let info = (self.header.info(name)).ok_or_else(|| format!("tensor {name} is missing"))?;
        if info.dtype != T::DTYPE {
            return Err(format!(
                "tensor {name} has dtype {:?}; expected {:?}",
                info.dtype,
                T::DTYPE
            ));
        }
        if info.shape != shape {
            return Err(format!(
                "tensor {name} has shape {:?}, expected {shape:?}",
                info.shape
            ));
        }
        // `parse` checked that the range lies in the data and fits the shape.
        let bytes = &self.data[info.data_offsets.0..info.data_offsets.1];
        let mut values = vec![T::zeroed(); bytes.len() / size_of::<T>()];
        bytemuck::cast_slice_mut(&mut values).copy_from_slice(bytes);
        Ok(values)
    }
}

/// The safetensors crate's error on `bytes`, in words that say what is wrong where.
fn describe(bytes: &[u8], error: SafeTensorError) -> String {
    use SafeTensorError as E;
    let n = bytes
        .first_chunk::<8>()
        .map_or(0, |b| u64::from_le_bytes(*b) as usize);
    let header = || {
        bytes
            .get(8..)
            .map_or(&[][..], |rest| &rest[..n.min(rest.len())])
    };
    match error {
        E::HeaderTooSmall => format!(
            "truncated: {} bytes, too short for the 8-byte header length (not a safetensors file?)",
            bytes.len()
        ),
        E::HeaderTooLarge => format!(
            "header length {n} exceeds the limit of 100000000 bytes (not a safetensors file?)"
        ),
        E::InvalidHeaderLength => format!(
            "truncated: the header length says {n} bytes, but only {} follow",
            bytes.len() - 8
        ),
        E::InvalidHeader(_) | E::InvalidHeaderDeserialization(_)
            if header().first() != Some(&b'{') =>
        {
            "the header does not start with '{' (not a safetensors file?)".into()
        }
        E::InvalidHeaderDeserialization(e) => {
            format!("the header is not a JSON object of safetensors entries: {e} (corrupt file?)")
        }
        E::InvalidOffset(name) => format!(
            "tensor {name}'s data does not start where the previous tensor's ends: it \
             overlaps another's, leaves a gap or lies beyond the data"
        ),
        E::MetadataIncompleteBuffer => {
            let need = serde_json::from_slice::<Metadata>(header()).map_or(0, |h| h.data_len());
            let have = bytes.len() - 8 - n;
            if have < need {
                format!("truncated: the tensors take {need} bytes, but {have} follow the header")
            } else {
                format!(
                    "{} bytes after the last tensor's data (corrupt file?)",
                    have - need
                )
            }
        }
        E::TensorInvalidInfo => {
            // Which tensor: the one whose data range is not its shape's size.
            let entries: serde_json::Map<String, serde_json::Value> =
                serde_json::from_slice(header()).unwrap_or_default();
            let misfit = entries.into_iter().find_map(|(name, entry)| {
                let info: TensorInfo = serde_json::from_value(entry).ok()?;
                let span = info.data_offsets.1.checked_sub(info.data_offsets.0)?;
                let size = (info.shape.iter())
                    .try_fold(info.dtype.bitsize(), |acc, &d| acc.checked_mul(d))?
                    / 8;
                (size != span).then(|| {
                    format!(
                        "tensor {name} has shape {:?} ({size} bytes of {:?}), but its \
                         data_offsets span {span} bytes",
                        info.shape, info.dtype
                    )
                })
            });
            misfit.unwrap_or_else(|| E::TensorInvalidInfo.to_string())
        }
        other => other.to_string(),
    }
}

/// An exclusive lock on a file, held until dropped. Fails at once, with a message naming
/// `what`, if another process holds it.
pub struct Lock {
    _file: fs::File,
}

impl Lock {
    /// Locks `path` (created if missing; its contents are untouched).
    pub fn acquire(path: &Path, what: &str) -> Result<Lock> {
        let file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        match file.try_lock() {
            Ok(()) => Ok(Lock { _file: file }),
            Err(fs::TryLockError::WouldBlock) => Err(Error::file(
                path,
                format!("{what} is in use by another causil process (it holds this file's lock)"),
            )),
            Err(fs::TryLockError::Error(e)) => Err(Error::io(path, e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_are_replaced_only_when_regular_and_forced() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("f");
        assert!(check_output(&file, false).is_ok());
        fs::write(&file, b"x").unwrap();
        assert!(check_output(&file, false)
            .unwrap_err()
            .to_string()
            .contains("--force"));
        assert!(check_output(&file, true).is_ok());
        let err = check_output(dir.path(), true).unwrap_err().to_string();
        assert!(err.contains("a directory"), "{err}");
        let err = check_output(Path::new("/dev/null"), true)
            .unwrap_err()
            .to_string();
        assert!(err.contains("a device"), "{err}");
    }

    #[test]
    fn a_failed_atomic_write_leaves_the_old_file_and_no_litter() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("out.png");
        fs::write(&file, b"old").unwrap();
        let err = write_atomic_with(&file, |tmp| {
            assert!(tmp.to_string_lossy().ends_with("out.png"));
            fs::write(tmp, b"half").unwrap();
            Err(Error::Invalid("disk full".into()))
        });
        assert!(err.is_err());
        assert_eq!(fs::read(&file).unwrap(), b"old");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
        write_atomic(&file, b"new").unwrap();
        assert_eq!(fs::read(&file).unwrap(), b"new");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_lock_is_exclusive_until_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("results.jsonl");
        let held = Lock::acquire(&path, "the results file").unwrap();
        let err = Lock::acquire(&path, "the results file")
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("another causil process"), "{err}");
        drop(held);
        assert!(Lock::acquire(&path, "the results file").is_ok());
    }
}
