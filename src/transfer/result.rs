//! What a transfer produces: every intermediate representation, the final S_t, its
//! primitives and the executor's verdict, the rewrites, and how each stage's call went.
//!
//! [`TransferResult`] is a public interface: `retask transfer --json` prints one per line, the
//! evaluation and the HTML report read it, and its JSON Schema (`retask transfer
//! --result-schema`) is committed as `examples/schemas/transfer-result.schema.json` (a test
//! keeps the file equal to the type). Fields are added, never renamed or removed, without
//! saying so in the commit that does it.

use super::executor::Execution;
use super::plan::Plan;
use super::rag::RetrievedContext;
use super::stages::target_sequence::ProductCandidate;
use super::stages::{CoreActivity, CoreProperty, Stage, TargetSequence};
use super::trace::CallRecord;
use super::variant::Variant;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How one stage call of a variant's chain was served.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StageUse {
    pub stage: Stage,
    /// 0 for a first Φts or decomposition, n for the n-th refinement round.
    pub round: usize,
    /// False when another variant of the same task made the identical call (same rendered
    /// prompt, model and seed) and this chain reused its answer.
    pub computed: bool,
    pub prompt_tokens: usize,
    pub reused_prompt_tokens: usize,
    pub generated_tokens: usize,
    pub forced_tokens: usize,
    pub prompt_seconds: f64,
    pub decode_seconds: f64,
}

impl StageUse {
    pub(crate) fn from_record(record: &CallRecord, computed: bool) -> StageUse {
        StageUse {
            stage: record.stage,
            round: record.round,
            computed,
            prompt_tokens: record.prompt_tokens,
            reused_prompt_tokens: record.reused_prompt_tokens,
            generated_tokens: record.generated_tokens,
            forced_tokens: record.forced_tokens,
            prompt_seconds: record.prompt_seconds,
            decode_seconds: record.decode_seconds,
        }
    }

    pub fn seconds(&self) -> f64 {
        self.prompt_seconds + self.decode_seconds
    }
}

/// One S_t with its primitives and the executor's verdict on them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Attempt {
    /// 0 for the first S_t, n for the n-th rewrite.
    pub round: usize,
    pub target_sequence: TargetSequence,
    pub plan: Plan,
    pub execution: Execution,
}

/// The result of one variant on one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TransferResult {
    /// The task's id (the pair id for dataset pairs).
    pub task: Option<String>,
    pub variant: Variant,
    pub model: String,
    /// p_rag, for the retrieval variants.
    pub retrieval: Option<RetrievedContext>,
    /// C (all variants but `direct`).
    pub core_activity: Option<CoreActivity>,
    /// P, P_cp, P_t (the property variants).
    pub core_property: Option<CoreProperty>,
    pub common_property: Option<CoreProperty>,
    pub target_property: Option<CoreProperty>,
    /// The products Φts could make (ids `made:...`).
    pub products: Vec<ProductCandidate>,
    /// The final target sequence S_t.
    pub target_sequence: TargetSequence,
    /// Its decomposition into primitives.
    pub plan: Plan,
    /// The executor's verdict on `plan`.
    pub execution: Execution,
    /// The earlier S_t that failed in the executor and were rewritten, in round order.
    pub refinements: Vec<Attempt>,
    /// Every call of this variant's chain, in order.
    pub calls: Vec<StageUse>,
    /// Seconds spent querying the retrieval databases (shared by the task's RAG variants).
    pub retrieval_seconds: f64,
    /// Seconds spent in the executor, all rounds.
    pub executor_seconds: f64,
}

impl TransferResult {
    /// The JSON Schema of a result as `retask transfer --json` prints it.
    pub fn json_schema() -> serde_json::Value {
        schemars::schema_for!(TransferResult).to_value()
    }
}
