//! The files the commands read and write: outputs are replaced only when they are regular
//! files (never a device, a directory or a FIFO) and never when they are also an input of
//! the command, and always atomically (a temporary file next to the target, flushed to
//! disk, then renamed over it, so a full disk or a signal leaves the old file or none,
//! never half of one; the temporary files of processes that died, even by SIGKILL, are
//! removed by the next output written next to them); inputs must be regular files of a
//! bounded size; an exclusive lock keeps two processes off one file.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// SHA-256 of some bytes, as 16 hex digits (64 bits; names a model or a file).
pub fn short_hash(bytes: &[u8]) -> String {
    use sha2::Digest;
    let digest = sha2::Sha256::digest(bytes);
    digest[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// Checks that `path` may be written: it does not exist, or it is a regular file and
/// `force` is set. A directory, device, FIFO or socket is never replaced.
pub fn check_output(path: &Path, force: bool) -> Result<()> {
    use std::os::unix::ffi::OsStrExt;
    if path.as_os_str().as_bytes().ends_with(b"/") {
        return Err(Error::file(
            path,
            "names a folder (it ends with /): give the output's file name",
        ));
    }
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

/// Checks that the output `output` is none of `inputs` (the same file under any name: a
/// link, another path), which writing it would destroy, `--force` or not.
pub fn check_not_input(output: &Path, inputs: &[&Path]) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let Ok(out) = fs::metadata(output) else {
        // Not there (yet): it is no input. Any other problem shows when it is written.
        return Ok(());
    };
    for input in inputs {
        let same = fs::metadata(input)
            .is_ok_and(|meta| (meta.dev(), meta.ino()) == (out.dev(), out.ino()));
        if same {
            return Err(Error::file(
                output,
                format!(
                    "is also an input of this command ({}): writing it would destroy what \
                     is read; name another output",
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

/// Checks that a file to append to, `path`, is missing or a regular file (appending to a
/// device or a FIFO loses what is written, or blocks).
pub fn check_appendable(path: &Path) -> Result<()> {
    match fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(path, e)),
        Ok(meta) if !meta.is_file() => Err(Error::file(
            path,
            format!(
                "is {}, not a regular file: refusing to write to it",
                kind(&meta.file_type())
            ),
        )),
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

/// Whether `file` is a temporary file of [`tmp_path`] for the target named `name`.
fn is_tmp_of(file: &std::ffi::OsStr, name: &std::ffi::OsStr) -> bool {
    let (Some(file), Some(name)) = (file.to_str(), name.to_str()) else {
        return false;
    };
    let Some(rest) = file.strip_prefix(".tmp-") else {
        return false;
    };
    let mut parts = rest.splitn(3, '-');
    let digits =
        |p: Option<&str>| p.is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
    digits(parts.next()) && digits(parts.next()) && parts.next() == Some(name)
}

/// How long a temporary file must have been left unmodified before it may be taken for a
/// dead process's: a writer creates its file an instant before it locks it.
const STALE_AFTER: std::time::Duration = std::time::Duration::from_secs(10);

/// Removes the temporary files of `target` left by processes that died before finishing
/// them (a SIGKILL, a crash, a second interrupt): those whose lock nobody holds (every
/// writer holds its temporary file's lock, and the system drops it with the process) and
/// that were not modified for [`STALE_AFTER`]. Best effort: what cannot be read or removed
/// stays.
fn remove_stale_tmp(target: &Path) {
    let (Some(name), Some(dir)) = (target.file_name(), target.parent()) else {
        return;
    };
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        if !is_tmp_of(&entry.file_name(), name) {
            continue;
        }
        let old = (entry.metadata().and_then(|m| m.modified()))
            .is_ok_and(|t| t.elapsed().is_ok_and(|age| age > STALE_AFTER));
        if !old {
            continue;
        }
        let path = entry.path();
        let Ok(file) = fs::OpenOptions::new().read(true).open(&path) else {
            continue;
        };
        if file.try_lock().is_ok() {
            let _ = fs::remove_file(&path);
        }
    }
}

/// The one way an output is written: into a temporary file next to its target (named by
/// [`tmp_path`]), which [`Pending::commit`] flushes to disk and renames over the target.
/// Dropped uncommitted (an error, a panic), the temporary file is removed; the file's lock,
/// held while it is written, tells a later writer whether its process died.
pub struct Pending {
    tmp: PathBuf,
    target: PathBuf,
    committed: bool,
    /// The temporary file, locked.
    lock: fs::File,
}

impl Pending {
    /// Creates the temporary file for `target` (empty, locked), after removing the
    /// temporary files of `target` that dead processes left.
    pub fn new(target: &Path) -> Result<Pending> {
        remove_stale_tmp(target);
        let tmp = tmp_path(target)?;
        let lock = fs::File::create(&tmp).map_err(|e| match target.parent() {
            Some(dir) if e.kind() == std::io::ErrorKind::NotFound => Error::file(
                target,
                format!("cannot be created: there is no folder {}", dir.display()),
            ),
            _ => Error::io(target, e),
        })?;
        let pending = Pending {
            tmp,
            target: target.to_path_buf(),
            committed: false,
            lock,
        };
        // Dropped on an error, `pending` removes the file.
        pending.lock.lock().map_err(|e| Error::io(target, e))?;
        Ok(pending)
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

/// Parses `text`, the JSON metadata of a file that `what` names ("the recording info"),
/// whose `format_version` must be `version`: a layout of another version is refused by its
/// number before any other field is read.
pub fn versioned_json<T: serde::de::DeserializeOwned>(
    text: &str,
    what: &str,
    version: u32,
) -> std::result::Result<T, String> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("{what} is not valid JSON: {e}"))?;
    match value.get("format_version").and_then(|v| v.as_u64()) {
        Some(v) if v == u64::from(version) => {}
        Some(v) => {
            return Err(format!(
                "{what} has format version {v}, which is not supported: causil {} reads version \
                 {version}",
                env!("CARGO_PKG_VERSION")
            ))
        }
        None => return Err(format!("{what} has no format_version")),
    }
    serde_json::from_value(value).map_err(|e| format!("{what} is malformed: {e}"))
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
