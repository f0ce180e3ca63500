//! Pulling model files from a Hugging Face hub through `hf-hub`'s blocking API.
//!
//! hf-hub keeps its own cache (`$HF_HOME/hub`, shared with Python tools) and resumes an
//! interrupted download from its `.part` file; we then link (or copy) the cached blob into the
//! staging directory, hashing it on the way. A blob that fails the manifest's sha256 is evicted
//! from hf-hub's cache, so the next attempt downloads it again instead of reusing bad bytes.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use hf_hub::api::sync::ApiBuilder;
use hf_hub::{Cache, Repo, RepoType};

use super::error::StoreError;
use super::manifest::HubFile;
use super::progress::{self, HubProgress};
use super::verify::{sha256_file, HashingWriter};

/// How to reach the hub and where its cache lives.
#[derive(Debug, Clone)]
pub struct HubSettings {
    /// Base URL of the hub; `None` uses hf-hub's default (the public hub).
    pub endpoint: Option<String>,
    /// hf-hub's cache directory (`$HF_HOME/hub`).
    pub cache_dir: PathBuf,
    /// How often hf-hub retries (resuming) a download that broke off.
    pub retries: usize,
}

impl HubSettings {
    /// `HF_ENDPOINT` and `HF_HOME` as hf-hub and the Python tools read them.
    pub fn from_env() -> HubSettings {
        HubSettings {
            endpoint: std::env::var("HF_ENDPOINT").ok().filter(|e| !e.is_empty()),
            cache_dir: Cache::from_env().path().clone(),
            retries: 2,
        }
    }
}

/// A file fetched into hf-hub's cache and placed into the staging directory.
pub struct HubDelivery {
    pub sha256: String,
    pub size: u64,
    /// Whether hf-hub's cache already held the file (nothing was downloaded).
    pub from_cache: bool,
    /// hf-hub's snapshot entry (a symlink to the blob), for [`evict`].
    cache_entry: PathBuf,
}

impl HubDelivery {
    /// Removes the file from hf-hub's cache (blob and snapshot link).
    pub fn evict(&self) {
        if let Ok(blob) = std::fs::canonicalize(&self.cache_entry) {
            let _ = std::fs::remove_file(blob);
        }
        let _ = std::fs::remove_file(&self.cache_entry);
    }
}

/// Fetches `hub` to `dest` and applies `check` (size and sha256). A file that fails the check
/// is evicted from hf-hub's cache; when it came from the cache rather than the network (the
/// cached blob was damaged), it is downloaded once more and checked again.
pub fn fetch_checked(
    settings: &HubSettings,
    hub: &HubFile,
    dest: &Path,
    show_progress: bool,
    check: impl Fn(&HubDelivery) -> Result<(), StoreError>,
) -> Result<HubDelivery, StoreError> {
    let delivery = fetch(settings, hub, dest, show_progress)?;
    let Err(err) = check(&delivery) else {
        return Ok(delivery);
    };
    delivery.evict();
    if !delivery.from_cache {
        return Err(err);
    }
    std::fs::remove_file(dest).map_err(StoreError::io("cannot remove", dest))?;
    let again = fetch(settings, hub, dest, show_progress)?;
    match check(&again) {
        Ok(()) => Ok(again),
        Err(err) => {
            again.evict();
            Err(err)
        }
    }
}

/// Fetches `hub` (from hf-hub's cache if it is there) and places it at `dest`.
pub fn fetch(
    settings: &HubSettings,
    hub: &HubFile,
    dest: &Path,
    show_progress: bool,
) -> Result<HubDelivery, StoreError> {
    let hub_error = |source: hf_hub::api::sync::ApiError| StoreError::Hub {
        repo: hub.repo.clone(),
        file: hub.file.clone(),
        revision: hub.revision.clone(),
        cause: Box::new(source),
    };
    let repo = Repo::with_revision(hub.repo.clone(), RepoType::Model, hub.revision.clone());
    let cache = Cache::new(settings.cache_dir.clone());
    let cached = cache.repo(repo.clone()).get(&hub.file);
    let from_cache = cached.is_some();
    let cache_entry = match cached {
        Some(cached) => cached,
        None => {
            let mut builder = ApiBuilder::from_cache(cache)
                .with_progress(false)
                .with_retries(settings.retries);
            if let Some(endpoint) = &settings.endpoint {
                builder = builder.with_endpoint(endpoint.trim_end_matches('/').to_string());
            }
            let api = builder.build().map_err(hub_error)?;
            let bar = progress::bytes(show_progress, 0, format!("download {}", hub.file));
            let result = api
                .repo(repo)
                .download_with_progress(&hub.file, HubProgress { bar: bar.clone() });
            bar.finish_and_clear();
            result.map_err(hub_error)?
        }
    };
    let blob = std::fs::canonicalize(&cache_entry)
        .map_err(StoreError::io("cannot resolve", &cache_entry))?;
    let (sha256, size) = link_or_copy_hashed(&blob, dest, show_progress)?;
    Ok(HubDelivery {
        sha256,
        size,
        from_cache,
        cache_entry,
    })
}

/// Hard-links `src` to `dest` (no second copy on disk) and hashes it; copies while hashing
/// when a link is impossible (another filesystem).
fn link_or_copy_hashed(
    src: &Path,
    dest: &Path,
    show_progress: bool,
) -> Result<(String, u64), StoreError> {
    let len = std::fs::metadata(src)
        .map_err(StoreError::io("cannot inspect", src))?
        .len();
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let bar = progress::bytes(show_progress, len, format!("verify {name}"));
    let result = if std::fs::hard_link(src, dest).is_ok() {
        sha256_file(dest, &bar)
    } else {
        let mut input = File::open(src).map_err(StoreError::io("cannot open", src))?;
        let out = File::create(dest).map_err(StoreError::io("cannot create", dest))?;
        let mut out = HashingWriter::new(BufWriter::with_capacity(1 << 20, out));
        std::io::copy(&mut bar.wrap_read(&mut input), &mut out)
            .map_err(StoreError::io("cannot copy to", dest))?;
        out.finish().map_err(StoreError::io("cannot write", dest))
    };
    bar.finish_and_clear();
    result
}
