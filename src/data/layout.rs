//! Where each kind of file lives under the dataset directory (`data/` at the crate root by
//! default). This is the one place that knows the layout; everything else asks it.
//!
//! ```text
//! data/
//!   README.md                      formats, split, S, tiers, statistics
//!   sources/ego4d-goalstep/        goalstep_valid.json, goalstep_video_groups.tsv, LICENSE (MIT)
//!   sources/behavior-bddl/         synsets.csv + LICENSE_MIT, copied verbatim
//!   knowledge/vocabulary.json      hand-written: object concepts, placement and verb rules
//!   knowledge/substitutions.json   hand-written: functional classes (judge only)
//!   records.jsonl                  derived: one GoalStepRecord per line
//!   split.json                     derived (fixed seed): evaluation / retrieval videos
//!   scenes/silver/<video>.json     derived: silver SpatialAnnotation of every video
//!   scenes/gold/<video>.json       hand-reviewed: gold SpatialAnnotation, never written by build
//!   requirements/<video>.json      hand-written: TaskRequirements of every evaluation video
//!   lexicon.json                   derived: every object name of the spatial data
//!   pairs.jsonl                    derived: the 600 evaluation pairs, one per line
//!   schemas/<kind>.schema.json     generated from the Rust types
//! ```

use crate::data::DataError;
use std::path::{Path, PathBuf};

/// The kinds of dataset file, each with its own JSON Schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum FileKind {
    Record,
    Split,
    Vocabulary,
    Substitutions,
    Spatial,
    Requirements,
    Lexicon,
    Pair,
}

impl FileKind {
    pub const ALL: [FileKind; 8] = [
        FileKind::Record,
        FileKind::Split,
        FileKind::Vocabulary,
        FileKind::Substitutions,
        FileKind::Spatial,
        FileKind::Requirements,
        FileKind::Lexicon,
        FileKind::Pair,
    ];

    /// Base name of the kind's schema file under `schemas/`.
    pub fn schema_file(self) -> &'static str {
        match self {
            FileKind::Record => "record.schema.json",
            FileKind::Split => "split.schema.json",
            FileKind::Vocabulary => "vocabulary.schema.json",
            FileKind::Substitutions => "substitutions.schema.json",
            FileKind::Spatial => "spatial.schema.json",
            FileKind::Requirements => "requirements.schema.json",
            FileKind::Lexicon => "lexicon.schema.json",
            FileKind::Pair => "pair.schema.json",
        }
    }

    /// True for kinds stored one document per line.
    pub fn is_jsonl(self) -> bool {
        matches!(self, FileKind::Record | FileKind::Pair)
    }
}

/// Paths of the dataset files under one root directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    pub root: PathBuf,
}

impl Layout {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Layout { root: root.into() }
    }

    /// `data/` of the checkout this binary was built from (it may since have moved or been
    /// deleted: installed binaries resolve the directory with [`resolve_data_dir`]).
    pub fn default_root() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("data")
    }

    pub fn goalstep_source(&self) -> PathBuf {
        self.root.join("sources/ego4d-goalstep/goalstep_valid.json")
    }
    pub fn video_groups_source(&self) -> PathBuf {
        self.root
            .join("sources/ego4d-goalstep/goalstep_video_groups.tsv")
    }
    pub fn synsets_source(&self) -> PathBuf {
        self.root.join("sources/behavior-bddl/synsets.csv")
    }
    pub fn vocabulary(&self) -> PathBuf {
        self.root.join("knowledge/vocabulary.json")
    }
    pub fn substitutions(&self) -> PathBuf {
        self.root.join("knowledge/substitutions.json")
    }
    pub fn records(&self) -> PathBuf {
        self.root.join("records.jsonl")
    }
    pub fn split(&self) -> PathBuf {
        self.root.join("split.json")
    }
    pub fn silver_dir(&self) -> PathBuf {
        self.root.join("scenes/silver")
    }
    pub fn gold_dir(&self) -> PathBuf {
        self.root.join("scenes/gold")
    }
    pub fn silver(&self, video_id: &str) -> PathBuf {
        self.silver_dir().join(format!("{video_id}.json"))
    }
    pub fn gold(&self, video_id: &str) -> PathBuf {
        self.gold_dir().join(format!("{video_id}.json"))
    }
    pub fn requirements_dir(&self) -> PathBuf {
        self.root.join("requirements")
    }
    pub fn requirements(&self, video_id: &str) -> PathBuf {
        self.requirements_dir().join(format!("{video_id}.json"))
    }
    pub fn lexicon(&self) -> PathBuf {
        self.root.join("lexicon.json")
    }
    pub fn pairs(&self) -> PathBuf {
        self.root.join("pairs.jsonl")
    }
    pub fn schemas_dir(&self) -> PathBuf {
        self.root.join("schemas")
    }
    pub fn schema(&self, kind: FileKind) -> PathBuf {
        self.schemas_dir().join(kind.schema_file())
    }

    /// Every dataset file of a kind that exists now, sorted.
    pub fn files_of(&self, kind: FileKind) -> Result<Vec<PathBuf>, crate::data::DataError> {
        let single = |p: PathBuf| if p.exists() { vec![p] } else { vec![] };
        Ok(match kind {
            FileKind::Record => single(self.records()),
            FileKind::Split => single(self.split()),
            FileKind::Vocabulary => single(self.vocabulary()),
            FileKind::Substitutions => single(self.substitutions()),
            FileKind::Lexicon => single(self.lexicon()),
            FileKind::Pair => single(self.pairs()),
            FileKind::Spatial => {
                let mut files = json_files_in(&self.silver_dir())?;
                files.extend(json_files_in(&self.gold_dir())?);
                files
            }
            FileKind::Requirements => json_files_in(&self.requirements_dir())?,
        })
    }
}

/// The `*.json` files directly inside `dir`, sorted; empty when `dir` does not exist.
pub fn json_files_in(dir: &Path) -> Result<Vec<PathBuf>, crate::data::DataError> {
    if !dir.exists() {
        return Ok(vec![]);
    }
    let entries = std::fs::read_dir(dir).map_err(|e| crate::data::DataError::io(dir, e))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| crate::data::DataError::io(dir, e))?
            .path();
        if path.extension().is_some_and(|x| x == "json") {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// The environment variable naming the dataset directory.
pub const DATA_DIR_VAR: &str = "RETASK_DATA";

/// The dataset directory to use: `flag` when given, else `$RETASK_DATA`, else the checkout's
/// `data/` ([`Layout::default_root`]) when it holds a dataset. An error lists what was tried.
pub fn resolve_data_dir(flag: Option<&Path>) -> Result<PathBuf, DataError> {
    resolve_data_dir_with(flag, std::env::var_os(DATA_DIR_VAR).map(PathBuf::from))
}

/// [`resolve_data_dir`] with the variable's value passed in (for tests).
pub fn resolve_data_dir_with(
    flag: Option<&Path>,
    variable: Option<PathBuf>,
) -> Result<PathBuf, DataError> {
    let candidates = [
        (flag.map(Path::to_path_buf), "--data"),
        (variable, DATA_DIR_VAR),
        (
            Some(Layout::default_root()),
            "the checkout retask was built from",
        ),
    ];
    let mut tried = Vec::new();
    for (dir, origin) in candidates {
        let Some(dir) = dir else { continue };
        let layout = Layout::new(&dir);
        if layout.records().is_file() || layout.goalstep_source().is_file() {
            return Ok(dir);
        }
        tried.push(format!("{} ({origin})", dir.display()));
        // An explicit choice that is wrong is an error, not a reason to look elsewhere.
        if origin != "the checkout retask was built from" {
            break;
        }
    }
    Err(DataError::Source {
        path: PathBuf::from(tried.first().map(String::as_str).unwrap_or("data")),
        problem: format!(
            "no Goalstep-Spatial dataset found (tried: {}); pass --data DIR or set {DATA_DIR_VAR} \
             to a directory holding records.jsonl (or, to build one, sources/ego4d-goalstep/) — the \
             `data/` folder of a retask checkout",
            tried.join(", ")
        ),
    })
}

#[cfg(test)]
mod resolve_tests {
    use super::*;

    #[test]
    fn the_flag_wins_then_the_variable_then_the_checkout() {
        let checkout = Layout::default_root();
        let other = tempfile::tempdir().unwrap();
        std::fs::write(other.path().join("records.jsonl"), "").unwrap();
        let flag = other.path();
        assert_eq!(resolve_data_dir_with(Some(flag), None).unwrap(), flag);
        assert_eq!(
            resolve_data_dir_with(None, Some(flag.to_path_buf())).unwrap(),
            flag
        );
        assert_eq!(resolve_data_dir_with(None, None).unwrap(), checkout);
    }

    #[test]
    fn a_wrong_explicit_directory_is_an_error_naming_it() {
        let empty = tempfile::tempdir().unwrap();
        let err = resolve_data_dir_with(Some(empty.path()), None)
            .unwrap_err()
            .to_string();
        assert!(err.contains(&empty.path().display().to_string()), "{err}");
        assert!(
            err.contains("--data") && err.contains(DATA_DIR_VAR),
            "{err}"
        );
        let err = resolve_data_dir_with(None, Some(empty.path().into()))
            .unwrap_err()
            .to_string();
        assert!(err.contains("(RETASK_DATA)"), "{err}");
    }
}
