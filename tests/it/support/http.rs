//! Real HTTP servers for the `remote_*` and `serve_*` tests, run as child processes on
//! 127.0.0.1 and stopped when their guard drops (a failing test included): `retask serve` from
//! this build, and llama.cpp's `llama-server` built by `scripts/llama-cpp.sh`.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// A server process; killed (if still running) when dropped.
pub struct ChildServer {
    child: Child,
    /// `http://127.0.0.1:PORT/v1`.
    pub base_url: String,
    log: Arc<Mutex<Vec<String>>>,
}

impl ChildServer {
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Everything the server wrote to stderr so far, for failure messages.
    pub fn log(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }

    /// Sends SIGINT (what Ctrl-C sends) and waits up to `timeout` for the exit status.
    pub fn interrupt(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let sent = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status()
            .expect("run kill");
        assert!(sent.success(), "kill -INT failed");
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Collects a child's stderr lines on a thread (so the pipe never fills) and passes each to
/// `on_line` as well.
fn drain_stderr(
    child: &mut Child,
    on_line: impl Fn(&str) + Send + 'static,
) -> Arc<Mutex<Vec<String>>> {
    let log = Arc::new(Mutex::new(Vec::new()));
    let stderr = child.stderr.take().expect("stderr is piped");
    let lines = log.clone();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            on_line(&line);
            lines.lock().unwrap().push(line);
        }
    });
    log
}

/// Starts `retask serve` on a free loopback port with `args` added, and waits until it listens.
pub fn retask_serve(args: &[&str]) -> ChildServer {
    let mut child = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args([
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--threads",
            "2",
        ])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start retask serve");
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let tx = Mutex::new(tx);
    let log = drain_stderr(&mut child, move |line| {
        if let Some(rest) = line.split("listening on ").nth(1) {
            let url = rest.split_whitespace().next().unwrap_or("").to_owned();
            let _ = tx.lock().unwrap().send(url);
        }
    });
    let mut server = ChildServer {
        child,
        base_url: String::new(),
        log,
    };
    match rx.recv_timeout(Duration::from_secs(300)) {
        Ok(url) => server.base_url = url,
        Err(_) => panic!("retask serve did not start listening:\n{}", server.log()),
    }
    server
}

/// The `llama-server` binary: `$LLAMA_SERVER`, else built (or found in its cache) by
/// `scripts/llama-cpp.sh`.
pub fn llama_server_binary() -> PathBuf {
    static BINARY: OnceLock<PathBuf> = OnceLock::new();
    BINARY
        .get_or_init(|| {
            if let Some(path) = std::env::var_os("LLAMA_SERVER") {
                let path = PathBuf::from(path);
                assert!(
                    path.is_file(),
                    "LLAMA_SERVER={} does not exist",
                    path.display()
                );
                return path;
            }
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/llama-cpp.sh");
            assert!(
                script.is_file(),
                "{} is missing; set LLAMA_SERVER to a llama-server binary",
                script.display()
            );
            let out = Command::new("bash")
                .arg(&script)
                .arg("llama-server")
                .stderr(Stdio::inherit())
                .output()
                .expect("run scripts/llama-cpp.sh");
            assert!(
                out.status.success(),
                "scripts/llama-cpp.sh llama-server failed"
            );
            let path = PathBuf::from(String::from_utf8(out.stdout).unwrap().trim());
            assert!(path.is_file(), "llama-cpp.sh printed {}", path.display());
            path
        })
        .clone()
}

/// A port nobody listens on right now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts `llama-server` on `model` (a GGUF file) with `slots` parallel slots and its
/// Prometheus counters at `/metrics`, and waits until its `/health` answers 200.
pub fn llama_server(model: &Path, slots: usize) -> ChildServer {
    let port = free_port();
    let mut child = Command::new(llama_server_binary())
        .arg("-m")
        .arg(model)
        .args(["--host", "127.0.0.1", "--port", &port.to_string()])
        .args(["-t", "2", "-c", &(2048 * slots).to_string()])
        .args([
            "-np",
            &slots.to_string(),
            "--jinja",
            "--no-webui",
            "--metrics",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start llama-server");
    let log = drain_stderr(&mut child, |_| {});
    let mut server = ChildServer {
        child,
        base_url: format!("http://127.0.0.1:{port}/v1"),
        log,
    };
    let health = format!("http://127.0.0.1:{port}/health");
    let deadline = Instant::now() + Duration::from_secs(180);
    loop {
        if let Ok(r) = ureq::get(&health).timeout(Duration::from_secs(5)).call() {
            if r.status() == 200 {
                break;
            }
        }
        if let Some(status) = server.child.try_wait().unwrap() {
            panic!("llama-server exited ({status}):\n{}", server.log());
        }
        assert!(
            Instant::now() < deadline,
            "llama-server did not become healthy:\n{}",
            server.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    server
}

/// A request's status and JSON body (`Value::Null` when the body is not JSON).
pub fn request(method: &str, url: &str, key: Option<&str>, body: Option<&str>) -> (u16, Value) {
    let mut req = ureq::request(method, url).timeout(Duration::from_secs(300));
    if let Some(key) = key {
        req = req.set("Authorization", &format!("Bearer {key}"));
    }
    let result = match body {
        Some(body) => req
            .set("Content-Type", "application/json")
            .send_string(body),
        None => req.call(),
    };
    let response = match result {
        Ok(r) => r,
        Err(ureq::Error::Status(_, r)) => r,
        Err(e) => panic!("{method} {url}: {e}"),
    };
    let status = response.status();
    let text = response.into_string().unwrap_or_default();
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}
