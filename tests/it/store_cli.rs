//! `retask models ...` end to end, as a user runs it. Environment variables (`HF_ENDPOINT`,
//! `HF_HOME`, `RETASK_HOME`) are set on the child process only, so tests stay independent.

use std::process::{Command, Output};

use crate::support::store::{sha256_hex, tiny_gguf, HubServer};

fn retask(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_retask"));
    cmd.args(args)
        .env_remove("HF_ENDPOINT")
        .env_remove("RETASK_HOME");
    for (key, value) in env {
        cmd.env(key, value);
    }
    cmd.output().expect("run retask")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn list_and_verify_on_an_empty_store_named_by_flag_or_environment() {
    let tmp = tempfile::tempdir().unwrap();
    let home = tmp.path().join("store");
    let home = home.to_str().unwrap();

    let by_flag = retask(&["models", "list", "--home", home], &[]);
    assert!(by_flag.status.success(), "{}", text(&by_flag.stderr));
    let listing = text(&by_flag.stdout);
    assert!(listing.contains(&format!("store: {home}")), "{listing}");
    for id in ["smollm2-135m-instruct", "gemma3-270m", "all-minilm-l6-v2"] {
        let line = listing
            .lines()
            .find(|l| l.starts_with(id))
            .unwrap_or_else(|| panic!("{listing}"));
        assert!(
            line.contains("not installed") && line.contains(home),
            "{line}"
        );
    }

    let by_env = retask(&["models", "list"], &[("RETASK_HOME", home)]);
    assert_eq!(text(&by_env.stdout), listing);

    let verify = retask(&["models", "verify", "--home", home], &[]);
    assert!(verify.status.success());
    assert!(text(&verify.stdout).contains("no models are installed"));
}

#[test]
fn unknown_ids_fail_with_the_known_ids() {
    let tmp = tempfile::tempdir().unwrap();
    let home = tmp.path().to_str().unwrap();
    let out = retask(&["models", "pull", "no-such-model", "--home", home], &[]);
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(
        err.contains("unknown model `no-such-model`") && err.contains("gemma3-270m"),
        "{err}"
    );
}

#[test]
fn pull_by_hub_repo_and_file_then_list_and_verify_honouring_hf_endpoint_and_hf_home() {
    let tmp = tempfile::tempdir().unwrap();
    let home = tmp.path().join("store");
    let hf_home = tmp.path().join("hf");
    let (home, hf_home) = (home.to_str().unwrap(), hf_home.to_str().unwrap());
    let server = HubServer::start();
    let gguf = tiny_gguf("phi3", 8 * 1024);
    server.serve("me/Phi-Tiny-GGUF", "v1", "phi-tiny.gguf", gguf.clone());
    let env = [
        ("HF_ENDPOINT", server.endpoint()),
        ("HF_HOME", hf_home.to_string()),
    ];
    let env: Vec<(&str, &str)> = env.iter().map(|(k, v)| (*k, v.as_str())).collect();

    let pull = retask(
        &[
            "models",
            "pull",
            "--hub",
            "me/Phi-Tiny-GGUF",
            "--file",
            "phi-tiny.gguf",
            "--revision",
            "v1",
            "--id",
            "phi-tiny",
            "--home",
            home,
        ],
        &env,
    );
    assert!(pull.status.success(), "{}", text(&pull.stderr));
    let installed = std::path::Path::new(home).join("models/phi-tiny/phi-tiny.gguf");
    assert_eq!(std::fs::read(&installed).unwrap(), gguf);
    // hf-hub used HF_HOME for its cache.
    assert!(std::path::Path::new(hf_home)
        .join("hub/models--me--Phi-Tiny-GGUF")
        .is_dir());

    let list = text(&retask(&["models", "list", "--home", home], &[]).stdout);
    let line = list
        .lines()
        .find(|l| l.starts_with("phi-tiny "))
        .unwrap_or_else(|| panic!("{list}"));
    assert!(
        line.contains("phi3") && line.contains("installed"),
        "{line}"
    );

    let verify = retask(&["models", "verify", "phi-tiny", "--home", home], &[]);
    assert!(verify.status.success(), "{}", text(&verify.stderr));
    assert!(text(&verify.stdout).contains("ok"));

    // Damage is reported with a non-zero exit and the command that repairs it.
    std::fs::write(&installed, vec![0u8; gguf.len()]).unwrap();
    let verify = retask(&["models", "verify", "--home", home], &[]);
    assert!(!verify.status.success());
    assert!(text(&verify.stdout).contains("SHA256 MISMATCH"));
    assert!(
        text(&verify.stderr).contains("retask models pull phi-tiny"),
        "{}",
        text(&verify.stderr)
    );

    // The recorded sha256 is the one of the first download.
    let manifest =
        std::fs::read_to_string(std::path::Path::new(home).join("manifest.toml")).unwrap();
    assert!(manifest.contains(&sha256_hex(&gguf)), "{manifest}");
}
