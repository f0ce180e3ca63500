//! `results.jsonl`, crash-safe: one record a line, appended and fsynced one line at a time.
//!
//! A process killed mid-write (Ctrl-C, kill -9, power loss) leaves at most one torn last line,
//! without its newline; [`ResultsFile::open`] cuts it off, so the next run redoes that one
//! record and nothing is lost or duplicated. A complete line that does not parse is an error
//! naming the file and line (someone edited the file), never silently dropped.

use crate::eval::error::EvalError;
use crate::eval::record::{EvalRecord, RecordKey};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The file name inside an output directory.
pub const RESULTS_FILE: &str = "results.jsonl";

/// Replaces the records of a results file with `records`, atomically: written to a temporary
/// file beside it, made durable, then renamed over it, so a crash leaves the old file or the
/// new one, never a mix.
pub fn replace_records(path: &Path, records: &[EvalRecord]) -> Result<(), EvalError> {
    // Not under a run that is appending to it: its records would go to the replaced file.
    if let Ok(current) = File::open(path) {
        lock(&current, path, false)?;
    }
    let temporary = path.with_extension("jsonl.tmp");
    let mut text = String::new();
    for record in records {
        text.push_str(&serde_json::to_string(record).expect("records serialize"));
        text.push('\n');
    }
    let write = || -> std::io::Result<()> {
        let mut file = File::create(&temporary)?;
        file.write_all(text.as_bytes())?;
        file.sync_all()?;
        std::fs::rename(&temporary, path)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            File::open(dir)?.sync_all()?;
        }
        Ok(())
    };
    write().map_err(EvalError::io(path))
}

/// Takes the advisory lock of an open results file (`exclusive` for a writer), or
/// [`EvalError::Busy`] when another process holds it. The lock goes with the file handle.
fn lock(file: &File, path: &Path, exclusive: bool) -> Result<(), EvalError> {
    let taken = if exclusive {
        file.try_lock()
    } else {
        file.try_lock_shared()
    };
    match taken {
        Ok(()) => Ok(()),
        Err(std::fs::TryLockError::WouldBlock) => Err(EvalError::Busy {
            path: path.to_owned(),
        }),
        // A file system without locks still runs; it only loses this guard.
        Err(std::fs::TryLockError::Error(e)) if e.kind() == std::io::ErrorKind::Unsupported => {
            Ok(())
        }
        Err(std::fs::TryLockError::Error(e)) => Err(EvalError::io(path)(e)),
    }
}

/// Reads every record of a results file (a missing file has none). A torn last line (no
/// newline) is skipped; `torn` says where it starts.
pub fn read_records(path: &Path) -> Result<(Vec<EvalRecord>, Option<u64>), EvalError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), None)),
        Err(e) => return Err(EvalError::io(path)(e)),
    };
    let mut records = Vec::new();
    let mut offset = 0u64;
    let mut torn = None;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        if !line.ends_with('\n') {
            torn = Some(offset);
            break;
        }
        offset += line.len() as u64;
        if line.trim().is_empty() {
            continue;
        }
        let record: EvalRecord = serde_json::from_str(line).map_err(|e| EvalError::Parse {
            path: path.to_owned(),
            line: i + 1,
            message: format!(
                "not an evaluation record ({e}); remove the line or the file to redo it"
            ),
        })?;
        records.push(record);
    }
    Ok((records, torn))
}

/// An open results file: what it holds, and an append handle.
pub struct ResultsFile {
    path: PathBuf,
    file: File,
    records: BTreeMap<RecordKey, EvalRecord>,
}

impl ResultsFile {
    /// Opens (creating) `dir/results.jsonl`, cutting off a torn last line.
    /// The file stays locked (an advisory exclusive lock) while this is open: a second
    /// writer is refused ([`EvalError::Busy`]) instead of appending beside it or cutting off
    /// its half-written line as torn.
    pub fn open(dir: &Path) -> Result<ResultsFile, EvalError> {
        std::fs::create_dir_all(dir).map_err(EvalError::io(dir))?;
        let path = dir.join(RESULTS_FILE);
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .write(true)
            .truncate(false)
            .open(&path)
            .map_err(EvalError::io(&path))?;
        lock(&file, &path, true)?;
        let (records, torn) = read_records(&path)?;
        if let Some(at) = torn {
            file.set_len(at).map_err(EvalError::io(&path))?;
            file.sync_all().map_err(EvalError::io(&path))?;
        }
        file.seek(SeekFrom::End(0)).map_err(EvalError::io(&path))?;
        let mut map = BTreeMap::new();
        for r in records {
            // A duplicate key (two runs appending at once) keeps the first.
            map.entry(r.key.clone()).or_insert(r);
        }
        Ok(ResultsFile {
            path,
            file,
            records: map,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn contains(&self, key: &RecordKey) -> bool {
        self.records.contains_key(key)
    }

    pub fn get(&self, key: &RecordKey) -> Option<&EvalRecord> {
        self.records.get(key)
    }

    /// Every record, in key order.
    pub fn records(&self) -> impl Iterator<Item = &EvalRecord> {
        self.records.values()
    }

    /// Appends one record as one line and makes it durable before returning.
    pub fn append(&mut self, record: EvalRecord) -> Result<(), EvalError> {
        if self.records.contains_key(&record.key) {
            return Ok(());
        }
        let mut line = serde_json::to_string(&record).expect("records serialize");
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|()| self.file.sync_data())
            .map_err(EvalError::io(&self.path))?;
        self.records.insert(record.key.clone(), record);
        Ok(())
    }
}
