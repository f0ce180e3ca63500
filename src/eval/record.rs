//! The evaluation's output format: one [`EvalRecord`] per line of `results.jsonl`, one per
//! pair × system × model × seed × prompt version. Every field but the timings is a function of
//! the command, the model file, the seed and the templates, so two runs of the same command give
//! byte-identical records once timings are dropped.
//!
//! The format is versioned ([`FORMAT_VERSION`]) and has a JSON Schema
//! ([`EvalRecord::json_schema`], `retask eval schema results`); the HTML report reads it.

use crate::transfer::result::TransferResult;
use crate::transfer::stages::{CoreActivity, TargetSequence};
use crate::transfer::variant::Variant;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The version of [`EvalRecord`] and [`crate::eval::summary::Summary`]; bumped on any change
/// a reader must know about.
pub const FORMAT_VERSION: u32 = 1;

/// What produced a target sequence: one of the paper's five architectures, or the no-LLM floor.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
pub enum System {
    Direct,
    Goal,
    GoalRag,
    Property,
    PropertyRag,
    /// No model: keep each step whose objects exist in G_t, replace a missing object by a
    /// target object of the same lexicon class, drop the step when there is none
    /// ([`crate::eval::baseline`]).
    RuleBaseline,
}

impl System {
    /// The five architectures, then the baseline: the row order of every table.
    pub const ALL: [System; 6] = [
        System::Direct,
        System::Goal,
        System::GoalRag,
        System::Property,
        System::PropertyRag,
        System::RuleBaseline,
    ];

    pub fn as_str(self) -> &'static str {
        match self.variant() {
            Some(v) => v.as_str(),
            None => "rule-baseline",
        }
    }

    /// The pipeline variant, `None` for the baseline.
    pub fn variant(self) -> Option<Variant> {
        match self {
            System::Direct => Some(Variant::Direct),
            System::Goal => Some(Variant::Goal),
            System::GoalRag => Some(Variant::GoalRag),
            System::Property => Some(Variant::Property),
            System::PropertyRag => Some(Variant::PropertyRag),
            System::RuleBaseline => None,
        }
    }

    pub fn from_variant(variant: Variant) -> System {
        match variant {
            Variant::Direct => System::Direct,
            Variant::Goal => System::Goal,
            Variant::GoalRag => System::GoalRag,
            Variant::Property => System::Property,
            Variant::PropertyRag => System::PropertyRag,
        }
    }

    /// The row label of the paper's tables.
    pub fn label(self) -> &'static str {
        match self {
            System::Direct => "Direct",
            System::Goal => "Goal (no RAG)",
            System::GoalRag => "Goal (RAG)",
            System::Property => "Property (no RAG)",
            System::PropertyRag => "Property (RAG)",
            System::RuleBaseline => "Rule baseline (no LLM)",
        }
    }
}

impl std::fmt::Display for System {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A system name that is not one of the six.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown variant `{0}`; the variants are direct, goal, goal-rag, property, property-rag, \
     rule-baseline (or `all`)"
)]
pub struct UnknownSystem(pub String);

impl std::str::FromStr for System {
    type Err = UnknownSystem;

    fn from_str(name: &str) -> Result<System, UnknownSystem> {
        System::ALL
            .into_iter()
            .find(|s| s.as_str() == name.trim())
            .ok_or_else(|| UnknownSystem(name.to_owned()))
    }
}

/// What identifies a record: a run skips every key its `results.jsonl` already has.
#[derive(
    Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
pub struct RecordKey {
    pub pair_id: String,
    pub system: System,
    /// Lowercase hex sha256 of the model file (`none` for the rule baseline).
    pub model_sha256: String,
    pub seed: u64,
    /// sha256 of the compiled-in prompt templates ([`crate::eval::prompt_hash`]).
    pub prompt_hash: String,
}

/// One judged criterion.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Criterion {
    pub pass: bool,
    /// Why it failed, one sentence each (empty when it passed).
    pub problems: Vec<String>,
}

impl Criterion {
    pub fn from_problems(problems: Vec<String>) -> Criterion {
        Criterion {
            pass: problems.is_empty(),
            problems,
        }
    }
}

/// How one required role of the task was filled.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RoleFill {
    pub role: String,
    /// The target object (name) that fills it in S_t, if one does.
    pub filled_by: Option<String>,
    /// The target objects that could have filled it.
    pub candidates: Vec<String>,
    /// Whether S_t must fill it: S itself performs the role in G (an object of G that the
    /// role admits is used by S, by the same reading as S_t's). A role the source procedure
    /// never performs (the bowl of a video whose steps only slice) is listed, not required.
    /// Records judged before this field existed required every role.
    #[serde(default = "required_by_default", skip_serializing_if = "is_required")]
    pub required: bool,
    /// Ingredients S uses for the role that G_t has, and S_t leaves out: a required role with
    /// one fails although a substitute fills it (hand labels failed transfers that drop the
    /// spinach of a chopping video from a kitchen that has spinach).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub left_out: Vec<String>,
}

fn required_by_default() -> bool {
    true
}

fn is_required(required: &bool) -> bool {
    *required
}

/// The roles criterion: every required role (one S performs) filled by an acceptable object.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RolesVerdict {
    pub pass: bool,
    pub roles: Vec<RoleFill>,
}

impl RolesVerdict {
    /// The required roles no object fills, in requirement order.
    pub fn unfilled(&self) -> Vec<&str> {
        self.roles
            .iter()
            .filter(|r| r.required && r.filled_by.is_none())
            .map(|r| r.role.as_str())
            .collect()
    }

    /// What failed, in words: the unfilled roles and the left-out ingredients.
    pub fn problems(&self) -> String {
        let mut parts = Vec::new();
        let unfilled = self.unfilled();
        if !unfilled.is_empty() {
            parts.push(format!("unfilled: {}", unfilled.join(", ")));
        }
        let left_out: Vec<String> = self
            .roles
            .iter()
            .filter(|r| r.required && !r.left_out.is_empty())
            .map(|r| format!("{} ({})", r.left_out.join(", "), r.role))
            .collect();
        if !left_out.is_empty() {
            parts.push(format!(
                "left out though G_t has them: {}",
                left_out.join(", ")
            ));
        }
        parts.join("; ")
    }
}

/// The executable criterion, from the executor's run of the decomposed plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ExecVerdict {
    /// Every step executable, and at least one step performed.
    pub pass: bool,
    /// ProgPrompt's Exec: the share of executable steps (`None` with no steps).
    pub exec_share: Option<f64>,
    /// Failures by executor finding kind (`unknown_object`, `unmet_precondition`, ...).
    pub failure_kinds: BTreeMap<String, usize>,
    /// The first failure, as the executor words it.
    pub first_failure: Option<String>,
}

/// The optional LLM judgement of the procedure.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ProcedureVerdict {
    pub pass: bool,
    /// One line.
    pub reason: String,
    /// The judge model's id and file sha256.
    pub model: String,
    pub model_sha256: String,
}

/// Every criterion, and the success they make.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Verdict {
    pub grounded: Criterion,
    pub roles: RolesVerdict,
    /// `None` for the rule baseline, which makes no plan (it is judged on grounded and roles).
    pub executable: Option<ExecVerdict>,
    /// Present only when a judge model was given.
    pub procedure: Option<ProcedureVerdict>,
    /// grounded ∧ roles ∧ executable (∧ procedure when present); false when the transfer
    /// failed.
    pub success: bool,
}

impl Verdict {
    /// The rule judge's own verdict, grounded ∧ roles ∧ executable, without the procedure
    /// judge's (which `success` includes when there is one).
    pub fn rule_success(&self) -> bool {
        match &self.procedure {
            None => self.success,
            Some(_) => {
                self.grounded.pass
                    && self.roles.pass
                    && self.executable.as_ref().is_none_or(|e| e.pass)
            }
        }
    }

    /// The first criterion that failed, in the order grounded, roles, executable, procedure
    /// (the order of the labelling guideline), with the judge's own words for it; `None` for a
    /// success.
    pub fn first_failure(&self) -> Option<(&'static str, String)> {
        if !self.grounded.pass {
            return Some(("grounded", self.grounded.problems.join("; ")));
        }
        if !self.roles.pass {
            return Some(("roles", self.roles.problems()));
        }
        if let Some(exec) = self.executable.as_ref().filter(|e| !e.pass) {
            let why = exec.first_failure.clone();
            return Some((
                "executable",
                why.unwrap_or_else(|| "no step performed".into()),
            ));
        }
        if let Some(procedure) = self.procedure.as_ref().filter(|p| !p.pass) {
            return Some(("procedure", procedure.reason.clone()));
        }
        // A failed transfer has no passing criterion to blame but is no success.
        (!self.success).then(|| ("transfer", "the chain produced no S_t".to_owned()))
    }
}

/// The core activity a system predicted (for `direct`, the separately inferred one), judged.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ActivityVerdict {
    pub predicted: CoreActivity,
    /// True when the predicted activity can be carried out in G_t
    /// ([`crate::eval::activity::feasibility`]); the paper's per-variant filter.
    pub feasible: bool,
    /// Why not, when not.
    pub infeasible_because: Option<String>,
    /// The record's reference activity (its requirements' `activity`).
    pub reference: String,
    pub verb_match: bool,
    pub noun_match: bool,
}

impl ActivityVerdict {
    /// Verb and noun both match the reference.
    pub fn correct(&self) -> bool {
        self.verb_match && self.noun_match
    }
}

/// Token counts of every call a record's chain made (shared calls counted where computed).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Tokens {
    pub prompt: usize,
    /// Prompt tokens served from the prefix cache.
    pub reused: usize,
    /// Decoded tokens (sampled or forced).
    pub generated: usize,
    /// Of those, forced by the grammar.
    pub forced: usize,
    /// Calls made, and calls answered from another variant's identical call.
    pub calls: usize,
    pub shared_calls: usize,
}

/// Seconds; the only fields that differ between identical runs.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Timings {
    /// Prompt processing of computed calls.
    pub prompt: f64,
    /// Decoding of computed calls.
    pub decode: f64,
    pub retrieval: f64,
    pub executor: f64,
    /// The rule judge and, when given, the procedure judge.
    pub judge: f64,
}

/// One line of `results.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EvalRecord {
    /// [`FORMAT_VERSION`].
    pub format: u32,
    pub key: RecordKey,
    /// The model's id (manifest id or file name); `none` for the rule baseline.
    pub model: String,
    pub source_video: String,
    /// Source-object inclusion level of the pair, percent (0, 20, ..., 100).
    pub level: u8,
    /// Share of S's objects present in G_t.
    pub inclusion_ratio: f64,
    /// Filter (a), model-independent: every required role of the task has an acceptable
    /// object in G_t.
    pub feasible: bool,
    /// The roles that have none.
    pub unmet_roles: Vec<String>,
    /// Actions in S.
    pub source_actions: usize,
    /// Performed steps of S_t (0 when the transfer failed).
    pub target_actions: usize,
    /// The predicted core activity, judged (absent for the baseline or when Φc failed).
    pub activity: Option<ActivityVerdict>,
    /// Every intermediate representation, S_t, the plan and the executor's verdict.
    pub transfer: Option<TransferResult>,
    /// The baseline's S_t.
    pub baseline: Option<TargetSequence>,
    /// Why the transfer produced nothing, when it did not.
    pub error: Option<String>,
    pub verdict: Verdict,
    pub tokens: Tokens,
    pub seconds: Timings,
}

impl EvalRecord {
    /// The JSON Schema of a `results.jsonl` line.
    pub fn json_schema() -> serde_json::Value {
        schemars::schema_for!(EvalRecord).to_value()
    }

    /// The S_t that was judged.
    pub fn target_sequence(&self) -> Option<&TargetSequence> {
        self.transfer
            .as_ref()
            .map(|t| &t.target_sequence)
            .or(self.baseline.as_ref())
    }

    /// Passes the paper's per-variant filter (b): the system's own predicted core activity is
    /// feasible in G_t. The baseline predicts none and is filtered by (a).
    pub fn feasible_by_prediction(&self) -> bool {
        match &self.activity {
            Some(a) => a.feasible,
            None => self.key.system == System::RuleBaseline && self.feasible,
        }
    }

    /// The record without what depends on how the run was scheduled rather than on what it
    /// computed: timings, and how many prompt tokens came from the prefix cache (which varies
    /// with the batch size and with what ran before). The rest must be identical between runs
    /// of the same command, model file and seed.
    pub fn reproducible_part(&self) -> EvalRecord {
        let mut r = self.clone();
        r.seconds = Timings::default();
        r.tokens.reused = 0;
        if let Some(t) = r.transfer.as_mut() {
            for c in &mut t.calls {
                c.prompt_seconds = 0.0;
                c.decode_seconds = 0.0;
                c.reused_prompt_tokens = 0;
            }
            t.retrieval_seconds = 0.0;
            t.executor_seconds = 0.0;
        }
        r
    }
}
