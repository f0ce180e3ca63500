//! The hub path of the model store, offline: a stand-in hub on 127.0.0.1 serves small
//! synthetic GGUF files in the hub's URL layout, and the store pulls them through hf-hub.
//! Every test has its own server, hf-hub cache and store, passed explicitly (no environment
//! variables), so the tests run in parallel without interfering.

use std::path::PathBuf;

use crate::support::store::{flip_byte_in_place, sha256_hex, tiny_gguf, HubServer};
use retask::store::{
    FileStatus, HubFile, HubModelRequest, HubSettings, ModelEntry, ModelFile, ModelKind,
    PullOptions, SourceKind, Store, StoreError,
};

const REPO: &str = "test-org/tiny-llama-GGUF";
const FILE: &str = "tiny-llama.Q4_0.gguf";

struct Fixture {
    _tmp: tempfile::TempDir,
    server: HubServer,
    store: Store,
    hf_cache: PathBuf,
}

impl Fixture {
    fn new() -> Fixture {
        let tmp = tempfile::tempdir().unwrap();
        let store = Store::open(tmp.path().join("store")).unwrap();
        Fixture {
            hf_cache: tmp.path().join("hf-home").join("hub"),
            server: HubServer::start(),
            store,
            _tmp: tmp,
        }
    }

    fn opts(&self) -> PullOptions {
        PullOptions {
            source: Some(SourceKind::Hub),
            hub: HubSettings {
                endpoint: Some(self.server.endpoint()),
                cache_dir: self.hf_cache.clone(),
                retries: 0,
            },
            python: PathBuf::from("python3"),
            progress: false,
        }
    }

    /// Records `tiny` (id `tiny`) in the store's local manifest with the sha256 of `expected`.
    fn register(&self, expected: &[u8]) {
        self.store
            .register(ModelEntry {
                id: "tiny".into(),
                kind: ModelKind::Llm,
                architecture: "llama".into(),
                summary: None,
                files: vec![ModelFile {
                    name: FILE.into(),
                    size: expected.len() as u64,
                    sha256: sha256_hex(expected),
                    hub: Some(HubFile {
                        repo: REPO.into(),
                        file: FILE.into(),
                        revision: "main".into(),
                    }),
                    pypi: vec![],
                }],
            })
            .unwrap();
    }

    fn assert_nothing_installed(&self) {
        assert!(matches!(
            self.store.resolve("tiny"),
            Err(StoreError::NotInstalled { .. })
        ));
        assert!(!self.store.root().join("models").join("tiny").exists());
        let leftovers: Vec<_> = std::fs::read_dir(self.store.root().join("tmp"))
            .unwrap()
            .collect();
        assert!(leftovers.is_empty(), "staging left behind: {leftovers:?}");
    }

    /// Files in hf-hub's blob store, without its lock and partial-download files.
    fn cached_blobs(&self) -> Vec<PathBuf> {
        let blobs = self
            .hf_cache
            .join("models--test-org--tiny-llama-GGUF")
            .join("blobs");
        let Ok(entries) = std::fs::read_dir(blobs) else {
            return vec![];
        };
        entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_none())
            .collect()
    }
}

fn body_downloads(requests: &[String]) -> Vec<&String> {
    requests
        .iter()
        .filter(|r| !r.ends_with("bytes=0-0"))
        .collect()
}

#[test]
fn pull_through_hub_verifies_installs_and_is_a_no_op_when_repeated() {
    let fx = Fixture::new();
    let gguf = tiny_gguf("llama", 64 * 1024);
    fx.server.serve(REPO, "main", FILE, gguf.clone());
    fx.register(&gguf);

    let model = fx.store.pull("tiny", &fx.opts()).unwrap();
    assert_eq!(model.kind, ModelKind::Llm);
    assert_eq!(model.path, fx.store.root().join("models/tiny").join(FILE));
    assert_eq!(std::fs::read(&model.path).unwrap(), gguf);
    assert!(fx.store.verify("tiny").unwrap().is_ok());
    assert_eq!(fx.store.resolve("tiny").unwrap(), model);
    let requests = fx.server.requests();
    assert_eq!(body_downloads(&requests).len(), 1, "{requests:?}");

    // Installed and verified: a second pull and an ensure fetch nothing.
    assert_eq!(fx.store.pull("tiny", &fx.opts()).unwrap(), model);
    assert_eq!(fx.store.ensure("tiny").unwrap(), model);
    assert_eq!(fx.server.requests(), requests);
}

#[test]
fn hub_sha256_mismatch_is_an_error_installs_nothing_and_evicts_the_bad_blob() {
    let fx = Fixture::new();
    let gguf = tiny_gguf("llama", 16 * 1024);
    let mut tampered = gguf.clone();
    let last = tampered.len() - 1;
    tampered[last] ^= 0x01;
    fx.server.serve(REPO, "main", FILE, tampered);
    fx.register(&gguf);

    let err = fx.store.pull("tiny", &fx.opts()).unwrap_err();
    match &err {
        StoreError::HashMismatch {
            expected,
            actual,
            file,
            ..
        } => {
            assert_eq!(expected, &sha256_hex(&gguf));
            assert_ne!(actual, expected);
            assert_eq!(file, FILE);
        }
        other => panic!("expected a sha256 mismatch, got {other}"),
    }
    assert!(err.to_string().contains(REPO), "{err}");
    fx.assert_nothing_installed();
    assert!(
        fx.cached_blobs().is_empty(),
        "bad blob kept: {:?}",
        fx.cached_blobs()
    );

    // Once the hub serves the right bytes, the same pull succeeds.
    fx.server.serve(REPO, "main", FILE, gguf.clone());
    let model = fx.store.pull("tiny", &fx.opts()).unwrap();
    assert_eq!(std::fs::read(model.path).unwrap(), gguf);
}

#[test]
fn interrupted_hub_download_is_an_error_and_a_retry_resumes_it() {
    let fx = Fixture::new();
    let gguf = tiny_gguf("llama", 256 * 1024);
    fx.server.serve(REPO, "main", FILE, gguf.clone());
    fx.register(&gguf);
    let cut = 100_000;
    fx.server.cut_next_body_after(cut);

    let err = fx.store.pull("tiny", &fx.opts()).unwrap_err();
    assert!(
        matches!(err, StoreError::Hub { .. }),
        "expected a hub error, got {err}"
    );
    fx.assert_nothing_installed();

    let model = fx.store.pull("tiny", &fx.opts()).unwrap();
    assert_eq!(std::fs::read(&model.path).unwrap(), gguf);
    assert!(fx.store.verify("tiny").unwrap().is_ok());

    // hf-hub kept the partial file and asked only for the rest.
    let requests = fx.server.requests();
    let bodies = body_downloads(&requests);
    assert_eq!(bodies.len(), 2, "{requests:?}");
    assert!(bodies[0].ends_with("bytes=0-"), "{requests:?}");
    let resumed_from: usize = bodies[1]
        .rsplit("bytes=")
        .next()
        .and_then(|r| r.strip_suffix('-'))
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("second download is not a resumed range: {requests:?}"));
    assert!(resumed_from > 0 && resumed_from <= cut, "{requests:?}");
}

#[test]
fn missing_hub_file_is_an_error_naming_the_repo() {
    let fx = Fixture::new();
    fx.register(&tiny_gguf("llama", 10));
    let err = fx.store.pull("tiny", &fx.opts()).unwrap_err();
    let text = err.to_string();
    assert!(text.contains(REPO) && text.contains(FILE), "{text}");
    fx.assert_nothing_installed();
}

#[test]
fn a_hub_gguf_named_by_repo_and_file_is_recorded_with_its_sha256_and_architecture() {
    let fx = Fixture::new();
    let repo = "someone/Qwen3-Tiny-GGUF";
    let file = "Qwen3-Tiny-Q4_K_M.gguf";
    let gguf = tiny_gguf("qwen3", 32 * 1024);
    fx.server.serve(repo, "main", file, gguf.clone());
    let request = HubModelRequest {
        repo: repo.into(),
        file: file.into(),
        revision: "main".into(),
        id: None,
    };

    let model = fx.store.pull_hub_file(&request, &fx.opts()).unwrap();
    assert_eq!(model.id, "qwen3-tiny-q4_k_m");
    assert_eq!(model.architecture.as_deref(), Some("qwen3"));
    assert_eq!(std::fs::read(&model.path).unwrap(), gguf);

    let listed = fx.store.list().unwrap();
    let entry = listed.iter().find(|m| m.id == "qwen3-tiny-q4_k_m").unwrap();
    assert!(entry.installed);
    assert_eq!(entry.architecture, "qwen3");
    let manifest = std::fs::read_to_string(fx.store.root().join("manifest.toml")).unwrap();
    assert!(manifest.contains(&sha256_hex(&gguf)), "{manifest}");

    // Recorded now: asking again verifies against the recorded sha256 and downloads nothing.
    let before = fx.server.requests();
    assert_eq!(fx.store.pull_hub_file(&request, &fx.opts()).unwrap(), model);
    assert_eq!(fx.server.requests(), before);
    assert_eq!(fx.store.resolve("qwen3-tiny-q4_k_m").unwrap(), model);

    // A byte flipped in place (the install shares its inode with hf-hub's cached blob, so both
    // are damaged) is detected, and the next pull downloads the file again.
    flip_byte_in_place(&model.path, gguf.len() as u64 / 2);
    let report = fx.store.verify(&model.id).unwrap();
    assert!(
        matches!(report.files[0].status, FileStatus::HashMismatch { .. }),
        "{report}"
    );
    let before = body_downloads(&fx.server.requests()).len();
    fx.store.pull(&model.id, &fx.opts()).unwrap();
    assert!(fx.store.verify(&model.id).unwrap().is_ok());
    assert_eq!(body_downloads(&fx.server.requests()).len(), before + 1);
}

#[test]
fn a_hub_file_that_is_not_gguf_is_rejected_and_not_recorded() {
    let fx = Fixture::new();
    fx.server.serve(
        "someone/broken",
        "main",
        "broken.gguf",
        b"not a gguf file at all".to_vec(),
    );
    let request = HubModelRequest {
        repo: "someone/broken".into(),
        file: "broken.gguf".into(),
        revision: "main".into(),
        id: Some("broken".into()),
    };
    let err = fx.store.pull_hub_file(&request, &fx.opts()).unwrap_err();
    assert!(matches!(err, StoreError::NotGguf { .. }), "{err}");
    assert!(!fx.store.root().join("manifest.toml").exists());
    assert!(!fx.store.root().join("models/broken").exists());

    let taken = HubModelRequest {
        id: Some("gemma3-270m".into()),
        ..request
    };
    assert!(matches!(
        fx.store.pull_hub_file(&taken, &fx.opts()),
        Err(StoreError::IdTaken { .. })
    ));
}
