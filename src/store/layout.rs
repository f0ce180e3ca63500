//! Where things live on disk, and the two primitives that keep the store consistent: a
//! per-model lock and an atomic install from a staging directory.
//!
//! ```text
//! <root>/manifest.toml      models recorded by `retask models pull --hub`
//! <root>/models/<id>/       installed files of one model (appears atomically)
//! <root>/tmp/<id>@<pid>.*   staging areas of pulls in progress (same filesystem as models/)
//! <root>/locks/<id>.lock    held while a model is pulled, so parallel pulls never collide
//! <root>/locks/@manifest.lock  held while the local manifest is rewritten
//! ```

use std::ffi::OsString;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use super::error::StoreError;

/// The store root from the environment: `RETASK_HOME`, else `$XDG_CACHE_HOME/retask`, else
/// `$HOME/.cache/retask`. `var` reads one variable (a parameter so tests need not touch the
/// process environment).
pub fn default_root(var: impl Fn(&str) -> Option<OsString>) -> Result<PathBuf, StoreError> {
    let non_empty = |name: &str| var(name).filter(|v| !v.is_empty()).map(PathBuf::from);
    if let Some(home) = non_empty("RETASK_HOME") {
        return Ok(home);
    }
    if let Some(cache) = non_empty("XDG_CACHE_HOME") {
        return Ok(cache.join("retask"));
    }
    if let Some(home) = non_empty("HOME") {
        return Ok(home.join(".cache").join("retask"));
    }
    Err(StoreError::NoHomeDirectory)
}

/// Paths inside one store root.
#[derive(Debug, Clone)]
pub struct Layout {
    root: PathBuf,
}

impl Layout {
    /// Creates the root and its subdirectories if needed.
    pub fn create(root: PathBuf) -> Result<Layout, StoreError> {
        let layout = Layout { root };
        for dir in [layout.models_dir(), layout.tmp_dir(), layout.locks_dir()] {
            std::fs::create_dir_all(&dir)
                .map_err(StoreError::io("cannot create store directory", &dir))?;
        }
        Ok(layout)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn local_manifest(&self) -> PathBuf {
        self.root.join("manifest.toml")
    }

    pub fn models_dir(&self) -> PathBuf {
        self.root.join("models")
    }

    pub fn model_dir(&self, id: &str) -> PathBuf {
        self.models_dir().join(id)
    }

    pub fn tmp_dir(&self) -> PathBuf {
        self.root.join("tmp")
    }

    fn locks_dir(&self) -> PathBuf {
        self.root.join("locks")
    }

    /// Takes model `id`'s exclusive lock, waiting for another process that holds it. The lock
    /// is released when the guard is dropped. A process must not take the same lock twice.
    pub fn lock(&self, id: &str) -> Result<LockGuard, StoreError> {
        self.lock_file(self.locks_dir().join(format!("{id}.lock")))
    }

    /// Takes the lock that serialises changes of the local manifest.
    pub fn lock_manifest(&self) -> Result<LockGuard, StoreError> {
        // `@` cannot occur in an id, so no model's lock has this name.
        self.lock_file(self.locks_dir().join("@manifest.lock"))
    }

    fn lock_file(&self, path: PathBuf) -> Result<LockGuard, StoreError> {
        let file = File::options()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&path)
            .map_err(StoreError::io("cannot open lock file", &path))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                eprintln!(
                    "waiting for another retask process that holds {}",
                    path.display()
                );
                file.lock().map_err(StoreError::io("cannot lock", &path))?;
            }
            Err(std::fs::TryLockError::Error(err)) => {
                return Err(StoreError::io("cannot lock", &path)(err));
            }
        }
        Ok(LockGuard { _file: file })
    }

    /// A fresh staging directory for a pull of `id`. Call only while holding `id`'s lock: it
    /// first removes staging areas that earlier, interrupted pulls of `id` left behind.
    pub fn staging(&self, id: &str) -> Result<Staging, StoreError> {
        let tmp = self.tmp_dir();
        // `@` cannot occur in an id, so this prefix matches no other model's staging areas.
        let prefix = format!("{id}@");
        if let Ok(entries) = std::fs::read_dir(&tmp) {
            for entry in entries.flatten() {
                if entry.file_name().to_string_lossy().starts_with(&prefix) {
                    let _ = remove_any(&entry.path());
                }
            }
        }
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.subsec_nanos())
            .unwrap_or(0);
        let dir = tmp.join(format!("{id}@{}.{nanos}", std::process::id()));
        let files = dir.join("files");
        let scratch = dir.join("scratch");
        for d in [&files, &scratch] {
            std::fs::create_dir_all(d)
                .map_err(StoreError::io("cannot create staging directory", d))?;
        }
        Ok(Staging {
            dir,
            files,
            scratch,
        })
    }

    /// Moves the staged files into `models/<id>/` in one rename, replacing an older install.
    /// Call only while holding `id`'s lock.
    pub fn install(&self, staging: &Staging, id: &str) -> Result<PathBuf, StoreError> {
        let target = self.model_dir(id);
        if target.exists() {
            // A directory cannot be renamed over a non-empty one: move the old install aside
            // first (inside tmp/, so the staging cleanup removes it if we die right here).
            let old = staging.dir.join("replaced");
            std::fs::rename(&target, &old).map_err(StoreError::io("cannot move aside", &target))?;
        }
        std::fs::rename(&staging.files, &target)
            .map_err(StoreError::io("cannot install into", &target))?;
        Ok(target)
    }
}

/// The exclusive lock returned by [`Layout::lock`]; unlocks on drop.
#[derive(Debug)]
pub struct LockGuard {
    _file: File,
}

/// A pull's private working area under `<root>/tmp/`, removed when dropped.
#[derive(Debug)]
pub struct Staging {
    dir: PathBuf,
    /// The files as they will appear in `models/<id>/`.
    pub files: PathBuf,
    /// Downloads (wheels) that are not part of the install.
    pub scratch: PathBuf,
}

impl Drop for Staging {
    fn drop(&mut self) {
        let _ = remove_any(&self.dir);
    }
}

fn remove_any(path: &Path) -> std::io::Result<()> {
    if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<OsString> + 'a {
        move |name| {
            pairs
                .iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| OsString::from(v))
        }
    }

    #[test]
    fn root_precedence_is_retask_home_then_xdg_then_home() {
        let all = [
            ("RETASK_HOME", "/r"),
            ("XDG_CACHE_HOME", "/x"),
            ("HOME", "/h"),
        ];
        assert_eq!(default_root(env(&all)).unwrap(), PathBuf::from("/r"));
        assert_eq!(
            default_root(env(&all[1..])).unwrap(),
            PathBuf::from("/x/retask")
        );
        assert_eq!(
            default_root(env(&all[2..])).unwrap(),
            PathBuf::from("/h/.cache/retask")
        );
        assert_eq!(
            default_root(env(&[("RETASK_HOME", ""), ("HOME", "/h")])).unwrap(),
            PathBuf::from("/h/.cache/retask")
        );
        assert!(default_root(env(&[])).is_err());
    }

    #[test]
    fn install_replaces_an_old_install_and_staging_cleans_up() {
        let tmp = tempfile::tempdir().unwrap();
        let layout = Layout::create(tmp.path().join("store")).unwrap();
        for content in ["old", "new"] {
            let _lock = layout.lock("m").unwrap();
            let staging = layout.staging("m").unwrap();
            std::fs::write(staging.files.join("f"), content).unwrap();
            let dir = layout.install(&staging, "m").unwrap();
            assert_eq!(std::fs::read_to_string(dir.join("f")).unwrap(), content);
        }
        assert_eq!(std::fs::read_dir(layout.tmp_dir()).unwrap().count(), 0);
    }
}
