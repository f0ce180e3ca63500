//! The one error type of the dataset code. Every variant names the file it is about and, where
//! it applies, the JSON path inside it, so that `retask data check` can print errors a person can
//! act on without reading the code.

use std::path::PathBuf;

/// Anything that can go wrong while reading, validating or building the dataset.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or directory could not be read or written.
    #[error("{path}: {cause}")]
    Io {
        path: PathBuf,
        /// Kept out of the error chain on purpose: it is already part of the message.
        cause: std::io::Error,
    },
    /// A file is not valid JSON, or does not have the shape of its Rust type.
    #[error("{path}{}: {message}", line_suffix(*line))]
    Parse {
        path: PathBuf,
        /// 1-based line for JSONL files and for serde's position in JSON files.
        line: Option<usize>,
        message: String,
    },
    /// A file violates its JSON Schema (`data/schemas/`).
    #[error("{path}{}: at {}: {problem}", line_suffix(*line), pointer_text(pointer))]
    Schema {
        path: PathBuf,
        /// 1-based line of the document in a JSONL file.
        line: Option<usize>,
        /// JSON pointer to the offending value (`""` is the document root).
        pointer: String,
        problem: String,
    },
    /// A file is well-formed but inconsistent: a dangling edge, a duplicate id, a record that
    /// does not exist, an object mentioned by the action sequence but missing from the graph.
    #[error("{path}{}: at {}: {problem}", line_suffix(*line), pointer_text(pointer))]
    Semantic {
        path: PathBuf,
        /// 1-based line of the document in a JSONL file.
        line: Option<usize>,
        pointer: String,
        problem: String,
    },
    /// A source file (Ego4D GoalStep, BEHAVIOR synsets, hand-written knowledge) cannot be used.
    #[error("{path}: {problem}")]
    Source { path: PathBuf, problem: String },
    /// `data check` found problems; each is listed in `errors`.
    #[error("{} problem(s) in the dataset:\n{}", errors.len(), errors.iter().map(|e| format!("  {e}")).collect::<Vec<_>>().join("\n"))]
    Invalid { errors: Vec<DataError> },
}

impl DataError {
    /// Wraps an I/O error with the path it happened on.
    pub fn io(path: impl Into<PathBuf>, cause: std::io::Error) -> Self {
        DataError::Io {
            path: path.into(),
            cause,
        }
    }

    /// A semantic problem at a JSON pointer of a file.
    pub fn semantic(
        path: impl Into<PathBuf>,
        pointer: impl Into<String>,
        problem: impl Into<String>,
    ) -> Self {
        DataError::Semantic {
            path: path.into(),
            line: None,
            pointer: pointer.into(),
            problem: problem.into(),
        }
    }

    /// The same error located at a line of a JSONL file.
    pub fn at_line(mut self, at: usize) -> Self {
        match &mut self {
            DataError::Schema { line, .. }
            | DataError::Semantic { line, .. }
            | DataError::Parse { line, .. } => *line = Some(at),
            _ => {}
        }
        self
    }
}

fn line_suffix(line: Option<usize>) -> String {
    line.map(|l| format!(" line {l}")).unwrap_or_default()
}

fn pointer_text(pointer: &str) -> &str {
    if pointer.is_empty() {
        "(document root)"
    } else {
        pointer
    }
}
