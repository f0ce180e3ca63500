//! `retask data check`: every file against its JSON Schema, then the semantic rules the schemas
//! cannot express. Every problem names the file, the JSON pointer (and line, for JSONL) and
//! what is wrong; the check collects all problems instead of stopping at the first.
//!
//! Semantic rules:
//! - records: unique video ids;
//! - split: eval and retrieval are disjoint, sorted, cover every record, eval has 100 videos;
//! - vocabulary: unique names and surface forms, known categories and synsets, places and
//!   implied tools that exist;
//! - substitutions: unique ids, every member matches some vocabulary class path;
//! - spatial annotations: the record exists; the graph has no missing, duplicate or dangling
//!   ids, no object placed twice, no cycle; every node has a final state; node names are vocabulary concepts of the same
//!   category; `action_objects` has one entry per action of S and names only nodes; changes
//!   point at existing steps, sub-steps and nodes; every evaluation video has a gold file;
//! - requirements: one per evaluation video; roles use known functional classes; their source
//!   objects are nodes of the gold graph that exist at the start and are acceptable for the role;
//! - lexicon: up to date with the annotations;
//! - pairs: 6 per evaluation video, unique ids, sound target graphs that follow the kitchen
//!   rules of [`crate::data::kitchen`] (every fixture of the base kitchen kept; every
//!   ingredient, product, tool and container placed, none on a floor, door or window; no final
//!   state, person, pet or generic name), no sampled object that is a source object, the six
//!   targets of a source distinct, stored inclusion ratios and feasibility equal to the
//!   recomputed ones.

use crate::data::build::lexicon::{compile_lexicon, Synsets};
use crate::data::build::silver::validate_vocabulary;
use crate::data::dataset::Dataset;
use crate::data::goalstep::GoalStepRecord;
use crate::data::kitchen;
use crate::data::layout::{FileKind, Layout};
use crate::data::lexicon::class_covers;
use crate::data::pairs::{EvalPair, LEVELS};
use crate::data::requirements::TaskRequirements;
use crate::data::scene::{SceneGraph, SpatialAnnotation};
use crate::data::schema::{stale_schemas, Validators};
use crate::data::split::Split;
use crate::data::substitution::SubstitutionKnowledge;
use crate::data::vocabulary::ObjectVocabulary;
use crate::data::DataError;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// What `data check` looked at and what it found.
#[derive(Debug, Default)]
pub struct CheckReport {
    /// Files validated against a schema (a JSONL file counts once).
    pub files: usize,
    /// Documents validated (one per JSON file, one per JSONL line).
    pub documents: usize,
    pub errors: Vec<DataError>,
}

impl CheckReport {
    pub fn is_ok(&self) -> bool {
        self.errors.is_empty()
    }

    /// `Ok` when clean, else every problem in one [`DataError::Invalid`].
    pub fn into_result(self) -> Result<CheckReport, DataError> {
        if self.errors.is_empty() {
            Ok(self)
        } else {
            Err(DataError::Invalid {
                errors: self.errors,
            })
        }
    }
}

/// Checks the dataset under `dir`: schemas first; semantic rules when every file parses.
pub fn check_dataset(dir: &Path) -> CheckReport {
    let layout = Layout::new(dir);
    let mut report = CheckReport::default();
    for kind in stale_schemas(&layout) {
        report.errors.push(DataError::semantic(
            layout.schema(kind),
            "",
            "schema is missing or differs from the Rust types; run `retask data build`",
        ));
    }
    let validators = Validators::new();
    for kind in FileKind::ALL {
        let files = match layout.files_of(kind) {
            Ok(files) => files,
            Err(e) => {
                report.errors.push(e);
                continue;
            }
        };
        if files.is_empty() {
            report.errors.push(DataError::Source {
                path: layout.root.clone(),
                problem: format!("no {kind:?} file; run `retask data build`"),
            });
        }
        for path in files {
            report.files += 1;
            report.documents += if kind.is_jsonl() {
                std::fs::read_to_string(&path)
                    .map(|t| crate::data::io::jsonl_lines(&t).count())
                    .unwrap_or(0)
            } else {
                1
            };
            report.errors.extend(validators.validate_file(kind, &path));
        }
    }
    if !report.errors.is_empty() {
        return report; // semantic rules assume well-formed files
    }
    match Dataset::load(dir) {
        Ok(dataset) => report.errors.extend(check_semantics(&dataset)),
        Err(e) => report.errors.push(e),
    }
    report
}

/// The semantic rules over a loaded dataset.
pub fn check_semantics(dataset: &Dataset) -> Vec<DataError> {
    let layout = &dataset.layout;
    let mut errors = Vec::new();
    errors.extend(check_records(&dataset.records, &layout.records()));
    errors.extend(check_split(
        &dataset.split,
        &dataset.records,
        &layout.split(),
    ));
    if let Err(DataError::Invalid { errors: e }) =
        validate_vocabulary(&dataset.vocabulary, &layout.vocabulary())
    {
        errors.extend(e);
    }
    match Synsets::read(&layout.synsets_source()) {
        Ok(synsets) => {
            for (i, concept) in dataset.vocabulary.objects.iter().enumerate() {
                if let Some(synset) = concept.synset.as_deref().filter(|s| !synsets.contains(s)) {
                    errors.push(DataError::semantic(
                        layout.vocabulary(),
                        format!("/objects/{i}/synset"),
                        format!("`{synset}` is not a BEHAVIOR-1K synset (sources/behavior-bddl/synsets.csv)"),
                    ));
                }
            }
            let annotations = dataset.best_annotations();
            match compile_lexicon(annotations.values().copied(), &dataset.vocabulary, &synsets) {
                Ok(lexicon) if lexicon != dataset.lexicon => errors.push(DataError::semantic(
                    layout.lexicon(),
                    "",
                    "lexicon is out of date with the scene graphs; run `retask data build`",
                )),
                Ok(_) => {}
                Err(e) => errors.push(e),
            }
        }
        Err(e) => errors.push(e),
    }
    errors.extend(check_substitutions(
        &dataset.substitutions,
        &dataset.vocabulary,
        &layout.substitutions(),
    ));
    let records: BTreeMap<&str, &GoalStepRecord> = dataset
        .records
        .iter()
        .map(|r| (r.video_id.as_str(), r))
        .collect();
    for (id, annotation) in &dataset.silver {
        errors.extend(check_annotation(
            annotation,
            records.get(id.as_str()).copied(),
            &dataset.vocabulary,
            &layout.silver(id),
        ));
    }
    for (id, annotation) in &dataset.gold {
        errors.extend(check_annotation(
            annotation,
            records.get(id.as_str()).copied(),
            &dataset.vocabulary,
            &layout.gold(id),
        ));
    }
    for id in &dataset.split.eval {
        if !dataset.gold.contains_key(id) {
            errors.push(DataError::semantic(
                layout.gold(id),
                "",
                "evaluation video has no gold annotation; review its silver file and write this one",
            ));
        }
        match (dataset.requirements.get(id), dataset.gold.get(id)) {
            (None, _) => errors.push(DataError::semantic(
                layout.requirements(id),
                "",
                "evaluation video has no task requirements; write this file",
            )),
            (Some(req), gold) => errors.extend(check_requirements(
                req,
                gold,
                &dataset.substitutions,
                &dataset.vocabulary,
                &layout.requirements(id),
            )),
        }
    }
    for id in dataset.requirements.keys() {
        if !dataset.split.is_eval(id) {
            errors.push(DataError::semantic(
                layout.requirements(id),
                "/video_id",
                "requirements exist only for evaluation videos; this one is not in split.eval",
            ));
        }
    }
    errors.extend(check_pairs(dataset));
    errors
}

fn check_records(records: &[GoalStepRecord], path: &Path) -> Vec<DataError> {
    let mut seen = BTreeMap::new();
    let mut errors = Vec::new();
    for (i, record) in records.iter().enumerate() {
        if record.video_id.trim().is_empty() {
            errors.push(DataError::semantic(path, "/video_id", "missing video id").at_line(i + 1));
        } else if let Some(first) = seen.insert(record.video_id.as_str(), i + 1) {
            errors.push(
                DataError::semantic(
                    path,
                    "/video_id",
                    format!(
                        "duplicate video id `{}` (first on line {first})",
                        record.video_id
                    ),
                )
                .at_line(i + 1),
            );
        }
    }
    errors
}

fn check_split(split: &Split, records: &[GoalStepRecord], path: &Path) -> Vec<DataError> {
    let mut errors = Vec::new();
    let all: BTreeSet<&str> = records.iter().map(|r| r.video_id.as_str()).collect();
    let eval: BTreeSet<&str> = split.eval.iter().map(String::as_str).collect();
    let retrieval: BTreeSet<&str> = split.retrieval.iter().map(String::as_str).collect();
    if split.eval.len() != crate::data::build::split::EVAL_SIZE {
        errors.push(DataError::semantic(
            path,
            "/eval",
            format!(
                "{} evaluation videos; the benchmark has 100",
                split.eval.len()
            ),
        ));
    }
    for (field, list) in [("eval", &split.eval), ("retrieval", &split.retrieval)] {
        if !list.windows(2).all(|w| w[0] < w[1]) {
            errors.push(DataError::semantic(
                path,
                format!("/{field}"),
                "ids must be sorted and unique",
            ));
        }
        for (i, id) in list.iter().enumerate() {
            if !all.contains(id.as_str()) {
                errors.push(DataError::semantic(
                    path,
                    format!("/{field}/{i}"),
                    format!("`{id}` is not a record of records.jsonl"),
                ));
            }
        }
    }
    for id in eval.intersection(&retrieval) {
        errors.push(DataError::semantic(
            path,
            "/retrieval",
            format!("`{id}` is in both eval and retrieval"),
        ));
    }
    for id in &all {
        if !eval.contains(id) && !retrieval.contains(id) {
            errors.push(DataError::semantic(
                path,
                "",
                format!("record `{id}` is in neither eval nor retrieval"),
            ));
        }
    }
    errors
}

fn check_substitutions(
    knowledge: &SubstitutionKnowledge,
    vocabulary: &ObjectVocabulary,
    path: &Path,
) -> Vec<DataError> {
    let mut errors = Vec::new();
    let mut seen = BTreeSet::new();
    for (i, class) in knowledge.classes.iter().enumerate() {
        if !seen.insert(class.id.as_str()) {
            errors.push(DataError::semantic(
                path,
                format!("/classes/{i}/id"),
                format!("duplicate id `{}`", class.id),
            ));
        }
        for (j, member) in class.members.iter().enumerate() {
            if !vocabulary
                .objects
                .iter()
                .any(|c| class_covers(member, &c.class_path))
            {
                errors.push(DataError::semantic(
                    path,
                    format!("/classes/{i}/members/{j}"),
                    format!("`{member}` matches no class path of the vocabulary"),
                ));
            }
        }
    }
    errors
}

/// Structural problems of a graph as errors of `path`, under the JSON pointer `prefix`.
pub fn graph_errors(graph: &SceneGraph, path: &Path, prefix: &str) -> Vec<DataError> {
    graph
        .problems()
        .into_iter()
        .map(|p| DataError::semantic(path, format!("{prefix}{}", p.pointer), p.problem))
        .collect()
}

/// The semantic rules for one spatial annotation file.
pub fn check_annotation(
    annotation: &SpatialAnnotation,
    record: Option<&GoalStepRecord>,
    vocabulary: &ObjectVocabulary,
    path: &Path,
) -> Vec<DataError> {
    let mut errors = graph_errors(&annotation.initial, path, "/initial");
    let Some(record) = record else {
        errors.push(DataError::semantic(
            path,
            "/video_id",
            format!("`{}` is not a record of records.jsonl", annotation.video_id),
        ));
        return errors;
    };
    let ids: BTreeSet<&str> = annotation
        .initial
        .nodes
        .iter()
        .map(|n| n.id.as_str())
        .collect();
    for (i, node) in annotation.initial.nodes.iter().enumerate() {
        if node.final_state.is_none() {
            errors.push(DataError::semantic(
                path,
                format!("/initial/nodes/{i}"),
                format!(
                    "`{}` has no `final_state`; a source graph records the state each object \
                     is in at the end of the video",
                    node.id
                ),
            ));
        }
        match vocabulary.concept(&node.name) {
            None => errors.push(DataError::semantic(
                path,
                format!("/initial/nodes/{i}/name"),
                format!(
                    "`{}` is not a concept of knowledge/vocabulary.json; use a canonical name or add it",
                    node.name
                ),
            )),
            Some(concept) if concept.category() != Some(node.category) => {
                errors.push(DataError::semantic(
                    path,
                    format!("/initial/nodes/{i}/category"),
                    format!(
                        "`{}` is {} in the vocabulary ({}), not {}",
                        node.name,
                        concept.category().map_or("?", |c| c.as_str()),
                        concept.class_path,
                        node.category
                    ),
                ))
            }
            Some(_) => {}
        }
    }
    let actions = record.actions();
    if annotation.action_objects.len() != actions.len() {
        errors.push(DataError::semantic(
            path,
            "/action_objects",
            format!(
                "{} entries, but the action sequence S has {} actions",
                annotation.action_objects.len(),
                actions.len()
            ),
        ));
    }
    for (a, objects) in annotation.action_objects.iter().enumerate() {
        for (j, id) in objects.iter().enumerate() {
            if !ids.contains(id.as_str()) {
                errors.push(DataError::semantic(
                    path,
                    format!("/action_objects/{a}/{j}"),
                    format!(
                        "action {a} mentions `{id}`, which is not a node of the initial graph; \
                         every object of S must be in G"
                    ),
                ));
            }
        }
    }
    for (c, change) in annotation.changes.iter().enumerate() {
        let at = format!("/changes/{c}");
        let step = record.steps.get(change.step);
        let exists = match (step, change.substep) {
            (None, _) => false,
            (Some(s), Some(u)) => u < s.substeps.len(),
            (Some(_), None) => true,
        };
        if !exists {
            errors.push(DataError::semantic(
                path,
                format!("{at}/step"),
                format!(
                    "step {} / sub-step {:?} does not exist in the record",
                    change.step, change.substep
                ),
            ));
        }
        let mut refs: Vec<(String, &str)> = change
            .participants
            .iter()
            .enumerate()
            .map(|(j, id)| (format!("{at}/participants/{j}"), id.as_str()))
            .collect();
        for (j, s) in change.state_changes.iter().enumerate() {
            refs.push((format!("{at}/state_changes/{j}/object"), &s.object));
        }
        for (j, e) in change.placements.iter().enumerate() {
            refs.push((format!("{at}/placements/{j}/from"), &e.from));
            refs.push((format!("{at}/placements/{j}/to"), &e.to));
        }
        for (pointer, id) in refs {
            if !ids.contains(id) {
                errors.push(DataError::semantic(
                    path,
                    pointer,
                    format!("dangling reference: `{id}` is not a node of the initial graph"),
                ));
            }
        }
    }
    errors
}

/// The semantic rules for one requirements file.
pub fn check_requirements(
    requirements: &TaskRequirements,
    gold: Option<&SpatialAnnotation>,
    knowledge: &SubstitutionKnowledge,
    vocabulary: &ObjectVocabulary,
    path: &Path,
) -> Vec<DataError> {
    let mut errors = Vec::new();
    if requirements.roles.is_empty() {
        errors.push(DataError::semantic(
            path,
            "/roles",
            "at least one role is required",
        ));
    }
    for (r, role) in requirements.roles.iter().enumerate() {
        let classes: Vec<_> = role
            .acceptable
            .iter()
            .enumerate()
            .filter_map(|(j, id)| {
                let class = knowledge.class(id);
                if class.is_none() {
                    errors.push(DataError::semantic(
                        path,
                        format!("/roles/{r}/acceptable/{j}"),
                        format!("`{id}` is not a class of knowledge/substitutions.json"),
                    ));
                }
                class
            })
            .collect();
        if role.source_objects.is_empty() {
            errors.push(DataError::semantic(
                path,
                format!("/roles/{r}/source_objects"),
                "name at least one source object that fills the role",
            ));
        }
        for (j, name) in role.source_objects.iter().enumerate() {
            let at = format!("/roles/{r}/source_objects/{j}");
            if let Some(gold) = gold {
                match gold.initial.nodes.iter().find(|n| &n.name == name) {
                    None => errors.push(DataError::semantic(
                        path,
                        &at,
                        format!("`{name}` is not a node of the gold graph"),
                    )),
                    // A role is filled by something the space offers, not by what the
                    // activity makes; name the product's ingredients instead.
                    Some(node) if !node.exists_initially() => errors.push(DataError::semantic(
                        path,
                        &at,
                        format!("`{name}` is made during the video (to_be_made); a role needs an object that exists at the start"),
                    )),
                    Some(_) => {}
                }
            }
            let admitted = vocabulary
                .concept(name)
                .is_some_and(|c| classes.iter().any(|k| k.admits(&c.class_path)));
            if !admitted {
                errors.push(DataError::semantic(
                    path,
                    &at,
                    format!(
                        "`{name}` is not admitted by any of the role's acceptable classes {:?}",
                        role.acceptable
                    ),
                ));
            }
        }
    }
    errors
}

fn check_pairs(dataset: &Dataset) -> Vec<DataError> {
    let path = dataset.layout.pairs();
    let mut errors = Vec::new();
    let mut seen = BTreeMap::new();
    for (i, pair) in dataset.pairs.iter().enumerate() {
        let line = i + 1;
        let err = |pointer: &str, problem: String| {
            DataError::semantic(&path, pointer, problem).at_line(line)
        };
        if let Some(first) = seen.insert(pair.pair_id.as_str(), line) {
            errors.push(err(
                "/pair_id",
                format!(
                    "duplicate pair id `{}` (first on line {first})",
                    pair.pair_id
                ),
            ));
        }
        if pair.pair_id != EvalPair::id_for(&pair.source_video, pair.level) {
            errors.push(err(
                "/pair_id",
                format!(
                    "expected `{}`",
                    EvalPair::id_for(&pair.source_video, pair.level)
                ),
            ));
        }
        if !LEVELS.contains(&pair.level) {
            errors.push(err(
                "/level",
                format!("{} is not one of {LEVELS:?}", pair.level),
            ));
        }
        if !dataset.split.is_eval(&pair.source_video) {
            errors.push(err("/source_video", "not an evaluation video".into()));
        }
        if pair.target_base_video == pair.source_video {
            errors.push(err(
                "/target_base_video",
                "the target must be a different kitchen".into(),
            ));
        }
        errors.extend(
            graph_errors(&pair.target_scene, &path, "/target_scene")
                .into_iter()
                .map(|e| e.at_line(line)),
        );
        match dataset.spatial(&pair.target_base_video) {
            None => errors.push(err(
                "/target_base_video",
                format!("`{}` has no spatial annotation", pair.target_base_video),
            )),
            Some(base) => errors.extend(
                kitchen::target_problems(
                    &pair.target_scene,
                    &base.initial,
                    &pair.added_source_objects,
                    &dataset.vocabulary,
                )
                .into_iter()
                .map(|p| err(&format!("/target_scene{}", p.pointer), p.problem)),
            ),
        }
        for (j, name) in pair.sampled_objects.iter().enumerate() {
            if pair.source_objects.contains(name) {
                errors.push(err(
                    &format!("/sampled_objects/{j}"),
                    format!("`{name}` is a source object; only the level adds source objects back"),
                ));
            }
        }
        let recomputed = pair.recomputed_inclusion_ratio();
        if (recomputed - pair.inclusion_ratio).abs() > 1e-9 {
            errors.push(err(
                "/inclusion_ratio",
                format!(
                    "stored {} but the target scene gives {recomputed}",
                    pair.inclusion_ratio
                ),
            ));
        }
        if let Some(req) = dataset.requirements.get(&pair.source_video) {
            let unmet: Vec<&str> =
                req.unmet_roles(&pair.target_scene, &dataset.lexicon, &dataset.substitutions);
            if unmet
                != pair
                    .unmet_roles
                    .iter()
                    .map(String::as_str)
                    .collect::<Vec<_>>()
                || pair.feasible != unmet.is_empty()
            {
                errors.push(err(
                    "/feasible",
                    format!(
                        "stored feasible={} unmet={:?}, recomputed unmet={unmet:?}",
                        pair.feasible, pair.unmet_roles
                    ),
                ));
            }
        }
    }
    for id in &dataset.split.eval {
        let of_source: Vec<(usize, &EvalPair)> = dataset
            .pairs
            .iter()
            .enumerate()
            .filter(|(_, p)| &p.source_video == id)
            .collect();
        for (k, (i, pair)) in of_source.iter().enumerate() {
            if let Some((_, twin)) = of_source[..k]
                .iter()
                .find(|(_, other)| other.target_scene == pair.target_scene)
            {
                errors.push(
                    DataError::semantic(
                        &path,
                        "/target_scene",
                        format!(
                            "the same target scene as `{}`; the six pairs of a source must differ",
                            twin.pair_id
                        ),
                    )
                    .at_line(i + 1),
                );
            }
        }
        let n = of_source.len();
        if n != LEVELS.len() {
            errors.push(DataError::semantic(
                &path,
                "",
                format!(
                    "evaluation video `{id}` has {n} pairs, expected {}",
                    LEVELS.len()
                ),
            ));
        }
    }
    errors
}
