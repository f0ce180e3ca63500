//! Evaluation pairs: a source video (its action sequence S and initial graph G) and an
//! augmented target scene G_t built from a different kitchen, as the paper's section
//! "Formulation of Space Pairs in Test Data" describes. 100 evaluation videos x 6 inclusion
//! levels = 600 pairs, stored in `data/pairs.jsonl` (one pair per line).

use crate::data::scene::SceneGraph;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The six levels of source-object inclusion, in percent.
pub const LEVELS: [u8; 6] = [0, 20, 40, 60, 80, 100];
/// Extra objects sampled from the lexicon into every target scene.
pub const SAMPLED_INGREDIENTS: usize = 30;
pub const SAMPLED_TOOLS: usize = 10;
pub const SAMPLED_FURNITURE: usize = 2;

/// One source–target pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EvalPair {
    /// `<source video uid>@<level>`, e.g. `9b58e3ab-...@040`.
    pub pair_id: String,
    /// Video uid of the source record (its S and gold graph are the source side).
    pub source_video: String,
    /// Video uid whose initial graph the target scene starts from (a different kitchen).
    pub target_base_video: String,
    /// Share of source objects added back, in percent: one of [`LEVELS`].
    pub level: u8,
    /// The augmented target initial scene graph G_t: the base kitchen's fixtures, its other
    /// objects, the added source objects and the sampled ones, with no final states (see
    /// [`crate::data::kitchen`] for what a target may contain).
    pub target_scene: SceneGraph,
    /// Canonical names of the source objects: objects of S and of the source graph that exist
    /// before the video (products it makes are left out), sorted.
    pub source_objects: Vec<String>,
    /// The source objects added back at this level, sorted: `level` % (rounded) of the portable
    /// source objects (everything but appliances and furniture, which the base kitchen
    /// provides, and people or pets).
    pub added_source_objects: Vec<String>,
    /// Names sampled from the lexicon (2 furniture items, 30 ingredients, 10 tools), in
    /// sampling order; never a source object, a generic name, a person or a pet.
    pub sampled_objects: Vec<String>,
    /// Canonical names of the objects the source action sequence mentions that exist before the
    /// video, sorted: the denominator of the inclusion ratio.
    pub sequence_objects: Vec<String>,
    /// Share of `sequence_objects` present (by name) in `target_scene`; 1.0 when S mentions
    /// no object.
    pub inclusion_ratio: f64,
    /// True when every required role of the source task has an acceptable object in the target.
    pub feasible: bool,
    /// The roles without an acceptable object (empty when feasible).
    pub unmet_roles: Vec<String>,
}

/// The share of `sequence_objects` whose name occurs in `scene`.
pub fn inclusion_ratio(sequence_objects: &[String], scene: &SceneGraph) -> f64 {
    if sequence_objects.is_empty() {
        return 1.0;
    }
    let present = sequence_objects
        .iter()
        .filter(|n| scene.has_name(n))
        .count();
    present as f64 / sequence_objects.len() as f64
}

impl EvalPair {
    /// The inclusion ratio recomputed from the stored target scene.
    pub fn recomputed_inclusion_ratio(&self) -> f64 {
        inclusion_ratio(&self.sequence_objects, &self.target_scene)
    }

    /// The pair id for a source video and level.
    pub fn id_for(source_video: &str, level: u8) -> String {
        format!("{source_video}@{level:03}")
    }
}
