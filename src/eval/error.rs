//! What can go wrong in an evaluation, each naming the file, line or field and the fix.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error(
        "{}: pair `{pair_id}` is not in the dataset's pairs.jsonl; list pair ids such as \
         `<video uid>@040`, one a line",
        path.display()
    )]
    UnknownPair { path: PathBuf, pair_id: String },
    #[error("--shard `{0}`: write K/N with 1 <= K <= N, e.g. --shard 2/4")]
    Shard(String),
    #[error(
        "no task requirements for source video `{video}` (pair `{pair_id}`); add \
         data/requirements/{video}.json or run `retask data check`"
    )]
    MissingRequirements { video: String, pair_id: String },
    #[error("{0}")]
    Mismatch(String),
    #[error(
        "{}: no evaluation records; run `retask eval --out {}` first",
        dir.display(),
        dir.display()
    )]
    Empty { dir: PathBuf },
    /// Boxed: a task error is large, and every function of the evaluation returns this type.
    #[error(transparent)]
    Task(Box<crate::transfer::task::TaskError>),
    #[error(
        "{}: another process (a `retask eval` or `eval merge` into this directory) is writing \
         it; wait for it to end or stop it — one run per --out directory, and each shard its own",
        path.display()
    )]
    Busy { path: PathBuf },
    /// A file that parses but lacks what it must hold (the message names the field).
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error("cannot draw {}: {message}", path.display())]
    Plot { path: PathBuf, message: String },
}

impl From<crate::transfer::task::TaskError> for EvalError {
    fn from(e: crate::transfer::task::TaskError) -> EvalError {
        EvalError::Task(Box::new(e))
    }
}

impl EvalError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> EvalError {
        let path = path.into();
        move |source| EvalError::Io { path, source }
    }
}
