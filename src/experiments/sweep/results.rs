//! Results files: read, append, merge.

use super::*;

/// A row with the file and line it was read from.
pub(super) struct Located {
    pub(super) row: Row,
    pub(super) path: PathBuf,
    pub(super) line: usize,
}

/// An incomplete last line (a write killed midway): its number and byte offset.
pub(super) struct Torn {
    pub(super) line: usize,
    offset: u64,
}

/// Reads every row of a results file. An incomplete last line is returned apart; any other
/// line that is not a row is an error naming it. A missing file holds no rows.
pub(super) fn read_located(path: &Path) -> Result<(Vec<Located>, Option<Torn>)> {
    let bytes = match fs::read(path) {
        Ok(bytes) => bytes,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), None)),
        Err(e) => return Err(Error::io(path, e)),
    };
    let mut rows = Vec::new();
    let mut torn = None;
    let mut offset = 0;
    for (i, line) in bytes.split_inclusive(|&b| b == b'\n').enumerate() {
        let complete = line.ends_with(b"\n");
        let body = line.strip_suffix(b"\n").unwrap_or(line);
        if !body.iter().all(u8::is_ascii_whitespace) {
            match serde_json::from_slice::<Row>(body) {
                Ok(row) => rows.push(Located {
                    row,
                    path: path.to_path_buf(),
                    line: i + 1,
                }),
                Err(_) if !complete => {
                    torn = Some(Torn {
                        line: i + 1,
                        offset,
                    })
                }
                Err(e) => {
                    return Err(Error::file(
                        path,
                        format!("line {}: not a sweep results row: {e}", i + 1),
                    ))
                }
            }
        }
        offset += line.len() as u64;
    }
    Ok((rows, torn))
}

/// Reads a results file that must exist and be complete: its rows in file order
/// (duplicates included). An incomplete last line (a sweep killed while writing it) is an
/// error: resuming the sweep on the file drops it.
fn read_complete(path: &Path) -> Result<Vec<Located>> {
    if !path.is_file() {
        return Err(Error::file(path, "no such results file"));
    }
    let (rows, torn) = read_located(path)?;
    if let Some(torn) = torn {
        return Err(Error::file(
            path,
            format!(
                "line {} is incomplete (a sweep was killed while writing it): resume the sweep \
                 on this file to drop it",
                torn.line
            ),
        ));
    }
    Ok(rows)
}

/// Reads a results file: its rows in file order (duplicates included); see
/// [`read_complete`] for what is refused.
pub fn read_results(path: &Path) -> Result<Vec<Row>> {
    Ok(read_complete(path)?.into_iter().map(|l| l.row).collect())
}

/// How two setups differ, field by field.
pub(super) fn setup_differences(a: &Setup, b: &Setup) -> String {
    let (a, b) = (serde_json::to_value(a), serde_json::to_value(b));
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) = (a, b) else {
        return "they differ".into();
    };
    a.iter()
        .filter(|(k, v)| b.get(*k) != Some(v))
        .map(|(k, v)| {
            format!(
                "{k} {v} vs {}",
                b.get(k).unwrap_or(&serde_json::Value::Null)
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The error for two rows of one key with different setups.
fn conflict(key: &CellKey, a: (&Path, usize, &Setup), b: (&Path, usize, &Setup)) -> Error {
    Error::Invalid(format!(
        "conflicting results for cell {key}: {} line {} and {} line {} were made with \
         different setups ({}); keep such results in separate files",
        a.0.display(),
        a.1,
        b.0.display(),
        b.1,
        setup_differences(a.2, b.2)
    ))
}

/// Rows by key, in order of first appearance; a repeated key with the same setup is
/// dropped (counted), with another setup an error naming both lines.
pub(super) struct Index {
    pub(super) rows: Vec<Located>,
    by_id: HashMap<String, usize>,
    duplicates: usize,
}

impl Index {
    pub(super) fn new(rows: Vec<Located>) -> Result<Index> {
        let mut index = Index {
            rows: Vec::new(),
            by_id: HashMap::new(),
            duplicates: 0,
        };
        for row in rows {
            index.insert(row)?;
        }
        Ok(index)
    }

    fn insert(&mut self, new: Located) -> Result<()> {
        let id = new.row.key.id();
        if let Some(&i) = self.by_id.get(&id) {
            let old = &self.rows[i];
            if old.row.setup != new.row.setup {
                return Err(conflict(
                    &new.row.key,
                    (&old.path, old.line, &old.row.setup),
                    (&new.path, new.line, &new.row.setup),
                ));
            }
            self.duplicates += 1;
            return Ok(());
        }
        self.by_id.insert(id, self.rows.len());
        self.rows.push(new);
        Ok(())
    }

    pub(super) fn get(&self, key: &CellKey) -> Option<&Located> {
        self.by_id.get(&key.id()).map(|&i| &self.rows[i])
    }
}

/// What a merge did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MergeReport {
    /// Rows read from all inputs.
    pub read: usize,
    /// Rows written (one per key).
    pub written: usize,
    /// Repeated keys dropped.
    pub duplicates: usize,
}

/// Joins results files (e.g. a sweep's shards) into `output`: one row per key, the first
/// met; two rows of one key with different setups are an error naming both. `output`
/// (which may be one of the inputs) is replaced atomically; an existing one only with
/// `force`.
pub fn merge(inputs: &[PathBuf], output: &Path, force: bool) -> Result<MergeReport> {
    if inputs.is_empty() {
        return Err(Error::Invalid(
            "merge needs at least one results file".into(),
        ));
    }
    crate::files::check_output(output, force)?;
    let mut all = Vec::new();
    for input in inputs {
        all.extend(read_complete(input)?);
    }
    let read = all.len();
    let index = Index::new(all)?;
    let mut text = Vec::new();
    for located in &index.rows {
        text.extend(serde_json::to_vec(&located.row).map_err(|e| Error::Invalid(e.to_string()))?);
        text.push(b'\n');
    }
    crate::files::write_atomic(output, &text)?;
    Ok(MergeReport {
        read,
        written: index.rows.len(),
        duplicates: index.duplicates,
    })
}

/// Locks the results file `path` (creating it and its folder) for one sweep; a path that
/// is not a regular file (a device, a directory) is refused before anything is written.
pub(super) fn lock_results(path: &Path) -> Result<crate::files::Lock> {
    crate::files::check_appendable(path)?;
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    crate::files::Lock::acquire(
        path,
        "this results file (give each concurrent sweep or shard its own --results, and join \
         them with `causil sweep merge`)",
    )
}

/// The results file, open for appending one row at a time.
pub(super) struct ResultsLog {
    path: PathBuf,
    file: File,
}

impl ResultsLog {
    /// Opens (or creates) `path` for appending. A torn last line is cut off; a last line
    /// without its newline gets one.
    pub(super) fn open(path: &Path, torn: Option<&Torn>) -> Result<ResultsLog> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        let io = |e| Error::io(path, e);
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if let Some(torn) = torn {
            file.set_len(torn.offset).map_err(io)?;
        }
        let len = file.metadata().map_err(io)?.len();
        if len > 0 {
            use std::io::{Read, Seek, SeekFrom};
            let mut last = [0u8];
            file.seek(SeekFrom::Start(len - 1)).map_err(io)?;
            file.read_exact(&mut last).map_err(io)?;
            if last[0] != b'\n' {
                file.write_all(b"\n").map_err(io)?;
            }
        }
        Ok(ResultsLog {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one row as one line, and syncs it to disk: all or nothing, as a write that
    /// fails midway (a full disk) is cut off again, leaving the file as it was.
    pub(super) fn append(&mut self, row: &Row) -> Result<()> {
        row.check()?;
        let mut line = serde_json::to_vec(row).map_err(|e| Error::Invalid(e.to_string()))?;
        line.push(b'\n');
        let io = |e| Error::io(&self.path, e);
        let len = self.file.metadata().map_err(io)?.len();
        let written = self
            .file
            .write_all(&line)
            .and_then(|()| self.file.sync_data());
        if let Err(e) = written {
            // Best effort: if even this fails, the reader treats the torn line as a
            // killed write and the next sweep on the file drops it.
            let _ = self.file.set_len(len).and_then(|()| self.file.sync_data());
            return Err(io(e));
        }
        Ok(())
    }
}
