//! The `retask` binary, run as a user runs it.

use std::ffi::OsStr;
use std::process::{Command, Output};

/// Runs `retask` with `args` and returns its output; fails the test, with the command's
/// stderr, when it exits non-zero.
pub fn retask_ok<I, S>(args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let args: Vec<_> = args.into_iter().map(|a| a.as_ref().to_owned()).collect();
    let out = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(&args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "retask {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}
