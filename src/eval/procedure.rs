//! The optional LLM judge of criterion (2) of the paper's raters — "follows an appropriate
//! procedure to accomplish the core activity" — for `retask eval --judge-model`.
//!
//! Reference-guided: the judge sees the recorded goal (the Ego4D goal description), the
//! source sequence S, the core activity the system predicted (when it predicted one) and the
//! target steps S_t with the objects each uses. Its answer is constrained to a verdict and a
//! one-line reason. It is told that substitute objects are fine: whether the objects exist is
//! the rule judge's business. The dataset's judging knowledge is never shown to it (the same
//! rule as the pipeline's prompts, checked by `tests/it/architecture.rs`).
//!
//! All judgements of a batch are decoded together through
//! [`TextGenerator::generate_batch`].

use crate::engine::json::parse_json_generation;
use crate::engine::{GenerateOptions, GenerateRequest, Message, SamplingOptions, TextGenerator};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// The judge's verdict word.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Judgement {
    Appropriate,
    Inappropriate,
}

/// The judge's answer.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ProcedureAnswer {
    pub verdict: Judgement,
    /// One line.
    pub reason: String,
}

/// What the judge is shown about one transfer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcedureCase {
    /// The recorded goal, e.g. "Make omelette".
    pub goal: String,
    pub source_steps: Vec<String>,
    /// The system's predicted core activity ("cook steak"), when it predicted one.
    pub core_activity: Option<String>,
    /// S_t's performed steps as `text [object names]`.
    pub target_steps: Vec<String>,
}

const SYSTEM: &str = "You check plans for a household robot. A person did an activity in \
their own kitchen; the robot must do the same activity in another kitchen, with the objects \
found there. Using different but suitable objects is fine. Judge only whether the robot's \
steps, in this order, are an appropriate procedure to accomplish the activity.";

/// The longest reason, in characters.
const MAX_REASON: usize = 120;

/// The answer's schema: the verdict, then a reason of one short line.
pub fn schema() -> Value {
    json!({
        "type": "object",
        "properties": {
            "verdict": {"type": "string", "enum": ["appropriate", "inappropriate"]},
            "reason": {"type": "string", "minLength": 3, "maxLength": MAX_REASON,
                       "pattern": "^[^\\n]*$"}
        },
        "required": ["verdict", "reason"],
        "additionalProperties": false
    })
}

fn numbered(steps: &[String]) -> String {
    if steps.is_empty() {
        return "(no steps)".to_owned();
    }
    steps
        .iter()
        .enumerate()
        .map(|(i, s)| format!("{}. {s}", i + 1))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The judge's messages for one case.
pub fn messages(case: &ProcedureCase) -> Vec<Message> {
    let mut user = format!(
        "Activity: {}\n\nWhat the person did:\n{}\n",
        case.goal,
        numbered(&case.source_steps)
    );
    if let Some(c) = &case.core_activity {
        user.push_str(&format!("\nCore activity: {c}\n"));
    }
    user.push_str(&format!(
        "\nThe robot's steps in the other kitchen [objects used]:\n{}\n\nDo the robot's steps \
         accomplish the activity with an appropriate procedure? Answer `appropriate` or \
         `inappropriate` and give a one-line reason.",
        numbered(&case.target_steps)
    ));
    vec![Message::system(SYSTEM), Message::user(user)]
}

/// The request for one case (greedy; `seed` for completeness).
pub fn request(case: &ProcedureCase, seed: u64) -> GenerateRequest {
    GenerateRequest::chat(
        messages(case),
        GenerateOptions {
            max_tokens: 96,
            sampling: SamplingOptions {
                seed,
                ..SamplingOptions::greedy()
            },
            json_schema: Some(schema()),
            ..GenerateOptions::default()
        },
    )
}

/// Judges every case in one batched call. A case whose answer does not parse gets an error
/// string instead of a verdict (counted as a failed procedure by the caller, and reported).
pub fn judge_batch(
    generator: &mut dyn TextGenerator,
    cases: &[ProcedureCase],
    seed: u64,
) -> Vec<Result<ProcedureAnswer, String>> {
    if cases.is_empty() {
        return Vec::new();
    }
    let requests: Vec<GenerateRequest> = cases.iter().map(|c| request(c, seed)).collect();
    match generator.generate_batch(&requests) {
        Ok(generations) => generations
            .iter()
            .map(|g| {
                let value = parse_json_generation(g).map_err(|e| e.to_string())?;
                serde_json::from_value(value).map_err(|e| e.to_string())
            })
            .collect(),
        Err(e) => cases.iter().map(|_| Err(e.to_string())).collect(),
    }
}
