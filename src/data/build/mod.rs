//! `retask data build`: regenerates every derived file of the dataset from the sources.
//!
//! Reads `sources/` (Ego4D GoalStep, BEHAVIOR-1K synsets), `knowledge/` (vocabulary,
//! substitutions), the gold annotations and the task requirements; writes `records.jsonl`,
//! `split.json`, `scenes/silver/`, `lexicon.json`, `pairs.jsonl` and `schemas/`. It never
//! writes `scenes/gold/`, `requirements/` or `knowledge/`: those are written by people.
//! Files whose content would not change are left untouched.

pub mod augment;
pub mod lexicon;
pub mod silver;
pub mod split;
pub mod text;

use crate::data::dataset::{best_annotations, load_keyed, Dataset};
use crate::data::ego4d::read_goalstep;
use crate::data::io::{read_json, to_compact_pretty, to_jsonl, write_if_changed};
use crate::data::layout::{json_files_in, Layout};
use crate::data::pairs::EvalPair;
use crate::data::requirements::TaskRequirements;
use crate::data::scene::{SpatialAnnotation, Tier};
use crate::data::schema::write_schemas;
use crate::data::substitution::SubstitutionKnowledge;
use crate::data::vocabulary::ObjectVocabulary;
use crate::data::DataError;
use augment::{build_pairs, AugmentError, AugmentInputs};
use lexicon::{compile_lexicon, Synsets};
use silver::SilverBuilder;
use std::collections::BTreeMap;
use std::path::Path;

/// Seed of the evaluation / retrieval split.
pub const DEFAULT_SPLIT_SEED: u64 = 5;
/// Seed of the target-scene augmentation.
pub const DEFAULT_PAIRS_SEED: u64 = 600;

/// The seeds of a build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BuildConfig {
    pub split_seed: u64,
    pub pairs_seed: u64,
}

impl Default for BuildConfig {
    fn default() -> Self {
        BuildConfig {
            split_seed: DEFAULT_SPLIT_SEED,
            pairs_seed: DEFAULT_PAIRS_SEED,
        }
    }
}

/// What a build did.
#[derive(Debug, Clone, Default)]
pub struct BuildReport {
    pub records: usize,
    /// Source repairs (see [`crate::data::ego4d`]).
    pub resorted_videos: usize,
    pub missing_relevance: usize,
    pub eval_videos: usize,
    pub retrieval_videos: usize,
    pub silver: usize,
    pub gold: usize,
    pub requirements: usize,
    pub lexicon_entries: usize,
    pub pairs: usize,
    /// Why the pairs were not rebuilt, when they were not.
    pub pairs_skipped: Option<String>,
    /// Files written because their content changed.
    pub files_changed: usize,
}

/// Ego4D video groups (`goalstep_video_groups.tsv`): video uid → group index.
pub fn read_video_groups(path: &Path) -> Result<BTreeMap<String, usize>, DataError> {
    let text = crate::data::io::read_text(path)?;
    let mut groups = BTreeMap::new();
    for (index, line) in text.lines().skip(1).enumerate() {
        let Some((_, list)) = line.split_once('\t') else {
            continue;
        };
        for uid in list.split('\'').skip(1).step_by(2) {
            groups.insert(uid.to_string(), index);
        }
    }
    Ok(groups)
}

/// Regenerates all derived files under `layout` (see the module docs).
pub fn build(layout: &Layout, config: &BuildConfig) -> Result<BuildReport, DataError> {
    let mut report = BuildReport::default();
    let (records, conversion) = read_goalstep(&layout.goalstep_source())?;
    report.records = records.len();
    report.resorted_videos = conversion.resorted_videos;
    report.missing_relevance = conversion.missing_relevance;
    let mut files_changed = usize::from(write_if_changed(&layout.records(), &to_jsonl(&records))?);

    let split =
        split::draw_split(&records, config.split_seed).ok_or_else(|| DataError::Source {
            path: layout.goalstep_source(),
            problem: format!(
                "fewer than {} records have {}..={} actions; cannot draw the evaluation split",
                split::EVAL_SIZE,
                split::MIN_ACTIONS,
                split::MAX_ACTIONS
            ),
        })?;
    report.eval_videos = split.eval.len();
    report.retrieval_videos = split.retrieval.len();
    files_changed += usize::from(write_if_changed(
        &layout.split(),
        &to_compact_pretty(&split),
    )?);

    let vocabulary: ObjectVocabulary = read_json(&layout.vocabulary())?;
    let builder = SilverBuilder::new(&vocabulary, &layout.vocabulary())?;
    let mut silver = BTreeMap::new();
    for record in &records {
        let annotation = builder.annotate(record);
        files_changed += usize::from(write_if_changed(
            &layout.silver(&record.video_id),
            &to_compact_pretty(&annotation),
        )?);
        silver.insert(record.video_id.clone(), annotation);
    }
    report.silver = silver.len();
    // Silver files of videos that are no longer records would be stale.
    for path in json_files_in(&layout.silver_dir())? {
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        if !silver.contains_key(stem) {
            std::fs::remove_file(&path).map_err(|e| DataError::io(&path, e))?;
            files_changed += 1;
        }
    }

    let gold: BTreeMap<String, SpatialAnnotation> =
        load_keyed(&layout.gold_dir(), |a: &SpatialAnnotation| {
            a.video_id.clone()
        })?;
    if let Some((id, _)) = gold.iter().find(|(_, a)| a.tier != Tier::Gold) {
        return Err(DataError::semantic(
            layout.gold(id),
            "/tier",
            "a gold file must say tier gold",
        ));
    }
    report.gold = gold.len();
    let annotations = best_annotations(&silver, &gold);

    let synsets = Synsets::read(&layout.synsets_source())?;
    let lexicon = compile_lexicon(annotations.values().copied(), &vocabulary, &synsets)?;
    report.lexicon_entries = lexicon.entries.len();
    files_changed += usize::from(write_if_changed(
        &layout.lexicon(),
        &to_compact_pretty(&lexicon),
    )?);

    let requirements: BTreeMap<String, TaskRequirements> =
        load_keyed(&layout.requirements_dir(), |r: &TaskRequirements| {
            r.video_id.clone()
        })?;
    report.requirements = requirements.len();
    let substitutions: SubstitutionKnowledge = read_json(&layout.substitutions())?;
    let groups = read_video_groups(&layout.video_groups_source())?;
    let inputs = AugmentInputs {
        eval: &split.eval,
        annotations: &annotations,
        requirements: &requirements,
        lexicon: &lexicon,
        vocabulary: &vocabulary,
        substitutions: &substitutions,
        video_groups: &groups,
        seed: config.pairs_seed,
    };
    match build_pairs(&inputs) {
        Ok(pairs) => {
            report.pairs = pairs.len();
            files_changed += usize::from(write_if_changed(&layout.pairs(), &to_jsonl(&pairs))?);
        }
        Err(e @ (AugmentError::MissingRequirements(_) | AugmentError::MissingAnnotation(_))) => {
            report.pairs_skipped = Some(e.to_string());
        }
        Err(e) => {
            return Err(DataError::Source {
                path: layout.pairs(),
                problem: e.to_string(),
            })
        }
    }

    files_changed += write_schemas(layout)?;
    report.files_changed = files_changed;
    Ok(report)
}

/// The pairs a build would write for a loaded dataset and seed (used by tests to check
/// determinism and that the committed pairs are current).
pub fn derive_pairs(dataset: &Dataset, seed: u64) -> Result<Vec<EvalPair>, DataError> {
    let annotations = dataset.best_annotations();
    let groups = read_video_groups(&dataset.layout.video_groups_source())?;
    let inputs = AugmentInputs {
        eval: &dataset.split.eval,
        annotations: &annotations,
        requirements: &dataset.requirements,
        lexicon: &dataset.lexicon,
        vocabulary: &dataset.vocabulary,
        substitutions: &dataset.substitutions,
        video_groups: &groups,
        seed,
    };
    build_pairs(&inputs).map_err(|e| DataError::Source {
        path: dataset.layout.pairs(),
        problem: e.to_string(),
    })
}
