//! [`Dataset`]: everything under the dataset directory, loaded into typed values. This is the
//! entry point for the rest of the crate (retrieval databases, the transfer pipeline, the
//! evaluation): `Dataset::load_default()` reads the committed `data/` folder.
//!
//! Loading parses files into their Rust types; it does not run the schema or semantic checks
//! (that is `crate::data::check`, behind `retask data check`).

use crate::data::goalstep::GoalStepRecord;
use crate::data::io::{read_json, read_jsonl};
use crate::data::layout::{json_files_in, Layout};
use crate::data::lexicon::Lexicon;
use crate::data::pairs::EvalPair;
use crate::data::requirements::TaskRequirements;
use crate::data::scene::{SpatialAnnotation, Tier};
use crate::data::split::Split;
use crate::data::substitution::SubstitutionKnowledge;
use crate::data::vocabulary::ObjectVocabulary;
use crate::data::DataError;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The whole Goalstep-Spatial dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub layout: Layout,
    /// One record per video, in source order.
    pub records: Vec<GoalStepRecord>,
    pub split: Split,
    pub vocabulary: ObjectVocabulary,
    pub substitutions: SubstitutionKnowledge,
    pub lexicon: Lexicon,
    /// Silver annotation of every video, by video id.
    pub silver: BTreeMap<String, SpatialAnnotation>,
    /// Gold annotation of (at least) every evaluation video, by video id.
    pub gold: BTreeMap<String, SpatialAnnotation>,
    /// Task requirements of every evaluation video, by video id.
    pub requirements: BTreeMap<String, TaskRequirements>,
    /// The evaluation pairs, in file order (by source video, then level).
    pub pairs: Vec<EvalPair>,
}

impl Dataset {
    /// The committed dataset directory, `data/` at the crate root.
    pub fn default_dir() -> PathBuf {
        Layout::default_root()
    }

    /// Loads the committed dataset.
    pub fn load_default() -> Result<Dataset, DataError> {
        Dataset::load(Dataset::default_dir())
    }

    /// Loads the dataset under `dir`.
    pub fn load(dir: impl AsRef<Path>) -> Result<Dataset, DataError> {
        let layout = Layout::new(dir.as_ref());
        Ok(Dataset {
            records: read_jsonl(&layout.records())?,
            split: read_json(&layout.split())?,
            vocabulary: read_json(&layout.vocabulary())?,
            substitutions: read_json(&layout.substitutions())?,
            lexicon: read_json(&layout.lexicon())?,
            silver: load_annotations(&layout.silver_dir(), Tier::Silver)?,
            gold: load_annotations(&layout.gold_dir(), Tier::Gold)?,
            requirements: load_keyed(&layout.requirements_dir(), |r: &TaskRequirements| {
                r.video_id.clone()
            })?,
            pairs: read_jsonl(&layout.pairs())?,
            layout,
        })
    }

    /// The record of a video.
    pub fn record(&self, video_id: &str) -> Option<&GoalStepRecord> {
        self.records.iter().find(|r| r.video_id == video_id)
    }

    /// The best annotation of a video: gold when there is one, else silver.
    pub fn spatial(&self, video_id: &str) -> Option<&SpatialAnnotation> {
        self.gold
            .get(video_id)
            .or_else(|| self.silver.get(video_id))
    }

    /// The evaluation records, in split order.
    pub fn eval_records(&self) -> impl Iterator<Item = &GoalStepRecord> {
        self.split.eval.iter().filter_map(|id| self.record(id))
    }

    /// The records that feed the retrieval databases, in split order.
    pub fn retrieval_records(&self) -> impl Iterator<Item = &GoalStepRecord> {
        self.split.retrieval.iter().filter_map(|id| self.record(id))
    }

    /// The six pairs of one source video, by level.
    pub fn pairs_of<'a>(&'a self, video_id: &'a str) -> impl Iterator<Item = &'a EvalPair> {
        self.pairs
            .iter()
            .filter(move |p| p.source_video == video_id)
    }

    /// The annotation each video is used with: gold where there is one, else silver.
    pub fn best_annotations(&self) -> BTreeMap<String, &SpatialAnnotation> {
        best_annotations(&self.silver, &self.gold)
    }

    /// The pair with this id.
    pub fn pair(&self, pair_id: &str) -> Option<&EvalPair> {
        self.pairs.iter().find(|p| p.pair_id == pair_id)
    }
}

/// Gold where there is one, else silver, by video id.
pub fn best_annotations<'a>(
    silver: &'a BTreeMap<String, SpatialAnnotation>,
    gold: &'a BTreeMap<String, SpatialAnnotation>,
) -> BTreeMap<String, &'a SpatialAnnotation> {
    let mut best: BTreeMap<String, &SpatialAnnotation> =
        silver.iter().map(|(k, v)| (k.clone(), v)).collect();
    best.extend(gold.iter().map(|(k, v)| (k.clone(), v)));
    best
}

fn load_annotations(
    dir: &Path,
    tier: Tier,
) -> Result<BTreeMap<String, SpatialAnnotation>, DataError> {
    let map = load_keyed(dir, |a: &SpatialAnnotation| a.video_id.clone())?;
    for (id, annotation) in &map {
        if annotation.tier != tier {
            return Err(DataError::semantic(
                dir.join(format!("{id}.json")),
                "/tier",
                format!(
                    "file is in the {tier:?} directory but says tier {:?}",
                    annotation.tier
                ),
            ));
        }
    }
    Ok(map)
}

/// Reads every `*.json` in `dir` and keys it; the file stem must equal the key.
pub(crate) fn load_keyed<T: serde::de::DeserializeOwned>(
    dir: &Path,
    key: impl Fn(&T) -> String,
) -> Result<BTreeMap<String, T>, DataError> {
    let mut map = BTreeMap::new();
    for path in json_files_in(dir)? {
        let value: T = read_json(&path)?;
        let id = key(&value);
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        if stem != id {
            return Err(DataError::semantic(
                &path,
                "/video_id",
                format!("file is named `{stem}.json` but its video_id is `{id}`; rename one"),
            ));
        }
        map.insert(id, value);
    }
    Ok(map)
}
