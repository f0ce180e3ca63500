//! Helpers shared by the `data_*` tests: a scratch copy of the committed dataset. Each test
//! crate uses a subset, hence the `dead_code` allowance.

use std::path::{Path, PathBuf};

/// The committed dataset directory.
pub fn committed() -> PathBuf {
    retask::data::Dataset::default_dir()
}

/// Copies `from` into `to` recursively.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// A temporary copy of the committed dataset; dropped with the returned guard.
pub fn scratch_copy() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    copy_dir(&committed(), &data);
    (dir, data)
}

/// The first gold annotation file, sorted by name.
pub fn first_gold(data: &Path) -> PathBuf {
    let mut files: Vec<PathBuf> = std::fs::read_dir(data.join("scenes/gold"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files.into_iter().next().unwrap()
}
