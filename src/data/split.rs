//! The fixed split of the records: evaluation videos (with gold graphs, task requirements and
//! augmented pairs) and retrieval videos (the documents of the goal-step and spatial vector
//! databases). Stored in `data/split.json`; how it is drawn is documented in `data/README.md`
//! and implemented in `crate::data::build::split`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The split file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Split {
    /// One paragraph saying how the split was drawn.
    pub rule: String,
    /// Seed of the draw.
    pub seed: u64,
    /// Video uids of the evaluation videos, sorted.
    pub eval: Vec<String>,
    /// Video uids of the retrieval videos, sorted.
    pub retrieval: Vec<String>,
}

impl Split {
    pub fn is_eval(&self, video_id: &str) -> bool {
        self.eval
            .binary_search_by(|v| v.as_str().cmp(video_id))
            .is_ok()
    }
}
