//! Helpers for the model-store tests: a stand-in Hugging Face hub on 127.0.0.1 and tiny
//! synthetic GGUF files.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Cursor, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use candle_core::quantized::gguf_file;
use sha2::{Digest, Sha256};

/// A small but valid GGUF file: header metadata only (no tensors), padded with `padding`
/// bytes of description text so downloads are long enough to be cut in the middle.
pub fn tiny_gguf(architecture: &str, padding: usize) -> Vec<u8> {
    let description: String = (0..padding)
        .map(|i| (b'a' + (i * 7 % 26) as u8) as char)
        .collect();
    let arch = gguf_file::Value::String(architecture.to_string());
    let name = gguf_file::Value::String(format!("tiny {architecture} test model"));
    let desc = gguf_file::Value::String(description);
    let mut out = Cursor::new(Vec::new());
    gguf_file::write(
        &mut out,
        &[
            ("general.architecture", &arch),
            ("general.name", &name),
            ("general.description", &desc),
        ],
        &[],
    )
    .expect("writing a GGUF header to memory cannot fail");
    out.into_inner()
}

/// Flips the bits of the byte at `offset`, writing in place (the size stays the same).
pub fn flip_byte_in_place(path: &std::path::Path, offset: u64) {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .unwrap();
    let mut byte = [0u8];
    file.seek(SeekFrom::Start(offset)).unwrap();
    file.read_exact(&mut byte).unwrap();
    file.seek(SeekFrom::Start(offset)).unwrap();
    file.write_all(&[!byte[0]]).unwrap();
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// The commit every served repo claims to be at (hf-hub stores snapshots under it).
pub const COMMIT: &str = "0123456789abcdef0123456789abcdef01234567";

#[derive(Default)]
struct HubState {
    /// URL path (`/{repo}/resolve/{revision}/{file}`) -> file bytes.
    files: Mutex<HashMap<String, Arc<Vec<u8>>>>,
    /// `METHOD PATH [range]` of every request, in arrival order.
    log: Mutex<Vec<String>>,
    /// When set, the next body download (not hf-hub's `bytes=0-0` probe) is cut after this
    /// many bytes by closing the connection.
    cut_next_body_after: Mutex<Option<usize>>,
    stop: AtomicBool,
}

/// An HTTP server that answers the requests hf-hub 0.4's sync API makes: `GET
/// /{repo}/resolve/{revision}/{file}` with `Range: bytes=0-0` for metadata (it reads `ETag`,
/// `X-Repo-Commit` and the size from `Content-Range`), then `Range: bytes={start}-` for the body
/// (start > 0 when it resumes a `.part` file).
pub struct HubServer {
    port: u16,
    state: Arc<HubState>,
    thread: Option<JoinHandle<()>>,
}

impl HubServer {
    pub fn start() -> HubServer {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1");
        let port = listener.local_addr().unwrap().port();
        let state = Arc::new(HubState::default());
        let thread_state = state.clone();
        let thread = std::thread::spawn(move || {
            for stream in listener.incoming() {
                if thread_state.stop.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                let state = thread_state.clone();
                std::thread::spawn(move || handle(stream, &state));
            }
        });
        HubServer {
            port,
            state,
            thread: Some(thread),
        }
    }

    /// The value for `HF_ENDPOINT`.
    pub fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    pub fn serve(&self, repo: &str, revision: &str, file: &str, bytes: Vec<u8>) {
        let path = format!("/{repo}/resolve/{revision}/{file}");
        self.state
            .files
            .lock()
            .unwrap()
            .insert(path, Arc::new(bytes));
    }

    pub fn cut_next_body_after(&self, bytes: usize) {
        *self.state.cut_next_body_after.lock().unwrap() = Some(bytes);
    }

    pub fn requests(&self) -> Vec<String> {
        self.state.log.lock().unwrap().clone()
    }
}

impl Drop for HubServer {
    fn drop(&mut self) {
        self.state.stop.store(true, Ordering::SeqCst);
        let _ = TcpStream::connect(("127.0.0.1", self.port));
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn handle(mut stream: TcpStream, state: &HubState) {
    let mut reader = BufReader::new(stream.try_clone().expect("clone stream"));
    let mut request_line = String::new();
    if reader.read_line(&mut request_line).is_err() {
        return;
    }
    let mut range = None;
    loop {
        let mut line = String::new();
        if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
            break;
        }
        if let Some((name, value)) = line.split_once(':') {
            if name.eq_ignore_ascii_case("range") {
                range = Some(value.trim().to_string());
            }
        }
    }
    let mut parts = request_line.split_whitespace();
    let method = parts.next().unwrap_or("").to_string();
    let path = parts.next().unwrap_or("").to_string();
    state.log.lock().unwrap().push(format!(
        "{method} {path} {}",
        range.as_deref().unwrap_or("-")
    ));

    let Some(bytes) = state.files.lock().unwrap().get(&path).cloned() else {
        let body = b"Entry not found";
        let _ = write!(
            stream,
            "HTTP/1.1 404 Not Found\r\nX-Error-Code: EntryNotFound\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            body.len()
        );
        let _ = stream.write_all(body);
        return;
    };
    let total = bytes.len();
    let (start, end) = match range.as_deref().and_then(parse_range) {
        Some((start, end)) => (start.min(total), end.map_or(total, |e| (e + 1).min(total))),
        None => (0, total),
    };
    let status = if range.is_some() {
        "206 Partial Content"
    } else {
        "200 OK"
    };
    let _ = write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Length: {}\r\nContent-Range: bytes {start}-{}/{total}\r\n\
         ETag: \"{}\"\r\nX-Repo-Commit: {COMMIT}\r\nAccept-Ranges: bytes\r\nConnection: close\r\n\r\n",
        end - start,
        end.saturating_sub(1),
        sha256_hex(&bytes),
    );
    if method == "HEAD" {
        return;
    }
    let is_probe = range.as_deref() == Some("bytes=0-0");
    let cut = if is_probe {
        None
    } else {
        state.cut_next_body_after.lock().unwrap().take()
    };
    match cut {
        Some(after) => {
            let _ = stream.write_all(&bytes[start..(start + after).min(end)]);
            let _ = stream.flush();
            let _ = stream.shutdown(Shutdown::Both);
        }
        None => {
            let _ = stream.write_all(&bytes[start..end]);
        }
    }
}

/// `bytes=START-` or `bytes=START-END`.
fn parse_range(value: &str) -> Option<(usize, Option<usize>)> {
    let spec = value.strip_prefix("bytes=")?;
    let (start, end) = spec.split_once('-')?;
    let start = start.parse().ok()?;
    let end = if end.is_empty() {
        None
    } else {
        Some(end.parse().ok()?)
    };
    Some((start, end))
}
