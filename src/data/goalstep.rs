//! Goal-step records: one per Ego4D GoalStep video, reformatted as the paper describes (video
//! id, goal description, goal category, steps and sub-steps), and the action sequence S that the
//! transfer pipeline consumes.
//!
//! # The action sequence S
//!
//! S is the list of the video's *step* descriptions in time order, where
//! 1. steps the annotators marked `irrelevant` to the goal are left out (they are detours such as
//!    checking a phone in the middle of cooking), and
//! 2. consecutive remaining steps with the same description (compared case-insensitively, ignoring
//!    whitespace and a trailing full stop) are merged into one action, because Ego4D splits a
//!    step into several segments when the camera wearer pauses it.
//!
//! Sub-steps are not part of S: they are the finer level that the scene-graph changes align to.
//! A record whose steps are all irrelevant has an empty S.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// How the Ego4D annotators judged a step's relevance to its parent goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Relevance {
    Essential,
    Optional,
    Irrelevant,
    Unsure,
}

/// A sub-step: the finest level of the Ego4D GoalStep hierarchy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SubStep {
    /// Free-text description written by the annotator, e.g. "slice the onion".
    pub description: String,
    /// Ego4D step taxonomy label, e.g. "Cook on a stovetop: Turn on the stovetop".
    pub category: String,
    /// Start time in seconds from the start of the video.
    pub start: f64,
    /// End time in seconds from the start of the video.
    pub end: f64,
    pub relevance: Relevance,
    /// True when this segment resumes a sub-step that was interrupted earlier.
    pub continued: bool,
}

/// A step of a video, with its sub-steps in time order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// Free-text description, e.g. "Toast bread".
    pub description: String,
    /// Ego4D step taxonomy label (shared with sub-steps).
    pub category: String,
    /// Start time in seconds from the start of the video.
    pub start: f64,
    /// End time in seconds from the start of the video.
    pub end: f64,
    pub relevance: Relevance,
    /// True when this segment resumes a step that was interrupted earlier.
    pub continued: bool,
    /// Sub-steps in time order; often empty for short steps.
    pub substeps: Vec<SubStep>,
}

/// One video of Ego4D GoalStep, reformatted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GoalStepRecord {
    /// Ego4D video uid.
    pub video_id: String,
    /// Ego4D goal category, `SCENARIO:GOAL`, e.g. "COOKING:MAKE_OMELET".
    pub goal_category: String,
    /// Free-text goal, e.g. "Make omelette".
    pub goal_description: String,
    /// Start of the annotated goal segment, in seconds.
    pub start: f64,
    /// End of the annotated goal segment, in seconds.
    pub end: f64,
    /// Steps in time order.
    pub steps: Vec<Step>,
}

/// One action of S and the steps it was merged from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Action {
    /// The step description of the first merged step, trimmed.
    pub text: String,
    /// Indices into [`GoalStepRecord::steps`] of the merged steps (consecutive, at least one).
    pub steps: Vec<usize>,
}

/// The key under which two step descriptions count as the same action.
pub fn action_key(description: &str) -> String {
    let lowered = description.trim().to_lowercase();
    let collapsed = lowered.split_whitespace().collect::<Vec<_>>().join(" ");
    collapsed.trim_end_matches('.').trim_end().to_string()
}

impl GoalStepRecord {
    /// The scenario part of the goal category (`COOKING` in `COOKING:MAKE_OMELET`).
    pub fn scenario(&self) -> &str {
        self.goal_category
            .split_once(':')
            .map_or(self.goal_category.as_str(), |(s, _)| s)
    }

    /// Length of the annotated goal segment in seconds.
    pub fn duration_seconds(&self) -> f64 {
        (self.end - self.start).max(0.0)
    }

    /// The action sequence S with the provenance of every action (see the module docs).
    pub fn actions(&self) -> Vec<Action> {
        let mut actions: Vec<Action> = Vec::new();
        let mut last_key: Option<String> = None;
        for (index, step) in self.steps.iter().enumerate() {
            if step.relevance == Relevance::Irrelevant {
                continue;
            }
            let key = action_key(&step.description);
            match actions.last_mut() {
                Some(last) if last_key.as_deref() == Some(key.as_str()) => last.steps.push(index),
                _ => actions.push(Action {
                    text: step.description.trim().to_string(),
                    steps: vec![index],
                }),
            }
            last_key = Some(key);
        }
        actions
    }

    /// The action sequence S = [s_0, ..., s_n] as plain text.
    pub fn action_sequence(&self) -> Vec<String> {
        self.actions().into_iter().map(|a| a.text).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(description: &str, relevance: Relevance) -> Step {
        Step {
            description: description.into(),
            category: "c".into(),
            start: 0.0,
            end: 1.0,
            relevance,
            continued: false,
            substeps: vec![],
        }
    }

    #[test]
    fn merges_consecutive_duplicates_and_drops_irrelevant_steps() {
        let record = GoalStepRecord {
            video_id: "v".into(),
            goal_category: "COOKING:X".into(),
            goal_description: "x".into(),
            start: 0.0,
            end: 1.0,
            steps: vec![
                step("Knead dough.", Relevance::Essential),
                step("knead  dough", Relevance::Optional),
                step("check phone", Relevance::Irrelevant),
                step("Knead dough", Relevance::Essential),
                step("Bake bread", Relevance::Unsure),
            ],
        };
        let actions = record.actions();
        assert_eq!(record.action_sequence(), ["Knead dough.", "Bake bread"]);
        // The irrelevant step between two identical steps does not split them.
        assert_eq!(actions[0].steps, [0, 1, 3]);
    }
}
