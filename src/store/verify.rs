//! sha256 checks, always streaming: files are hashed while they are written (extraction, copy)
//! or read in fixed-size blocks, never loaded whole.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::error::StoreError;
use super::manifest::ModelFile;
use super::progress;

const BLOCK: usize = 1 << 20;

/// A writer that hashes and counts what passes through it.
pub struct HashingWriter<W> {
    inner: W,
    hasher: Sha256,
    written: u64,
}

impl<W: Write> HashingWriter<W> {
    pub fn new(inner: W) -> Self {
        HashingWriter {
            inner,
            hasher: Sha256::new(),
            written: 0,
        }
    }

    /// Flushes and returns (lowercase hex sha256, byte count) of everything written.
    pub fn finish(mut self) -> std::io::Result<(String, u64)> {
        self.inner.flush()?;
        Ok((hex(&self.hasher.finalize()), self.written))
    }
}

impl<W: Write> Write for HashingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.written += n as u64;
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Hashes a file in blocks, advancing `bar` as it goes. Returns (sha256 hex, size).
pub fn sha256_file(path: &Path, bar: &indicatif::ProgressBar) -> Result<(String, u64), StoreError> {
    let mut file = File::open(path).map_err(StoreError::io("cannot open", path))?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; BLOCK];
    let mut size = 0u64;
    loop {
        let n = file
            .read(&mut buf)
            .map_err(StoreError::io("cannot read", path))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        size += n as u64;
        bar.inc(n as u64);
    }
    Ok((hex(&hasher.finalize()), size))
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Compares what a source delivered with the manifest's size and sha256.
pub(crate) fn check_delivered(
    id: &str,
    file: &ModelFile,
    origin: &str,
    sha256: &str,
    size: u64,
) -> Result<(), StoreError> {
    if size != file.size {
        return Err(StoreError::SizeMismatch {
            id: id.to_string(),
            file: file.name.clone(),
            origin: origin.to_string(),
            expected: file.size,
            actual: size,
        });
    }
    if sha256 != file.sha256 {
        return Err(StoreError::HashMismatch {
            id: id.to_string(),
            file: file.name.clone(),
            origin: origin.to_string(),
            expected: file.sha256.clone(),
            actual: sha256.to_string(),
        });
    }
    Ok(())
}

/// The state of one installed file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FileStatus {
    Ok,
    Missing,
    SizeMismatch { expected: u64, actual: u64 },
    HashMismatch { expected: String, actual: String },
}

/// One file's line in a [`VerifyReport`].
#[derive(Debug, Clone)]
pub struct FileCheck {
    pub name: String,
    pub path: PathBuf,
    pub status: FileStatus,
}

/// The result of checking an installed model against its manifest entry.
#[derive(Debug, Clone)]
pub struct VerifyReport {
    pub id: String,
    pub files: Vec<FileCheck>,
}

impl VerifyReport {
    pub fn is_ok(&self) -> bool {
        self.files.iter().all(|f| f.status == FileStatus::Ok)
    }
}

impl std::fmt::Display for VerifyReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for check in &self.files {
            let status = match &check.status {
                FileStatus::Ok => "ok".to_string(),
                FileStatus::Missing => "MISSING".to_string(),
                FileStatus::SizeMismatch { expected, actual } => {
                    format!("SIZE MISMATCH (expected {expected} bytes, found {actual})")
                }
                FileStatus::HashMismatch { expected, actual } => {
                    format!("SHA256 MISMATCH (expected {expected}, found {actual})")
                }
            };
            writeln!(f, "{}  {}  {}", self.id, check.path.display(), status)?;
        }
        Ok(())
    }
}

/// Checks every file of a model directory: presence, size, then sha256 (streamed).
pub fn verify_dir(
    id: &str,
    dir: &Path,
    files: &[ModelFile],
    show_progress: bool,
) -> Result<VerifyReport, StoreError> {
    let mut checks = Vec::with_capacity(files.len());
    for file in files {
        let path = dir.join(&file.name);
        let status = match std::fs::metadata(&path) {
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => FileStatus::Missing,
            Err(err) => return Err(StoreError::io("cannot inspect", &path)(err)),
            Ok(meta) if meta.len() != file.size => FileStatus::SizeMismatch {
                expected: file.size,
                actual: meta.len(),
            },
            Ok(_) => {
                let bar =
                    progress::bytes(show_progress, file.size, format!("verify {}", file.name));
                let (sha, _) = sha256_file(&path, &bar)?;
                bar.finish_and_clear();
                if sha == file.sha256 {
                    FileStatus::Ok
                } else {
                    FileStatus::HashMismatch {
                        expected: file.sha256.clone(),
                        actual: sha,
                    }
                }
            }
        };
        checks.push(FileCheck {
            name: file.name.clone(),
            path,
            status,
        });
    }
    Ok(VerifyReport {
        id: id.to_string(),
        files: checks,
    })
}

/// The quick check used on every resolve: all files present with the manifest's sizes.
pub fn looks_installed(dir: &Path, files: &[ModelFile]) -> bool {
    files.iter().all(|file| {
        std::fs::metadata(dir.join(&file.name)).is_ok_and(|m| m.is_file() && m.len() == file.size)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hashing_writer_matches_known_digest() {
        let mut w = HashingWriter::new(Vec::new());
        w.write_all(b"abc").unwrap();
        let (sha, n) = w.finish().unwrap();
        assert_eq!(n, 3);
        assert_eq!(
            sha,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
