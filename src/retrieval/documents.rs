//! The documents of the two databases and the exact text each one is embedded from.
//!
//! The text functions are the contract between building and querying: a query is embedded
//! with the same function as the documents it is compared with ([`scene_graph_text`] for both
//! sides of f_s; [`steps_text`] for the query of f_gs and the steps part of
//! [`goal_step_text`]), so like is compared with like.

use crate::data::{GoalStepRecord, GraphChange, SceneGraph, SpatialAnnotation};
use serde::{Deserialize, Serialize};

/// An action of a goal-step document with the sub-steps of the steps it was merged from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DocumentStep {
    pub description: String,
    pub substeps: Vec<String>,
}

/// A goal-step document: what f_gs returns for one video (the paper's goal description, goal
/// category, steps and sub-steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalStepDocument {
    pub video_id: String,
    pub goal_description: String,
    pub goal_category: String,
    /// The record's action sequence S (relevant steps, repeats merged), each with its sub-steps.
    pub steps: Vec<DocumentStep>,
}

impl GoalStepDocument {
    pub fn from_record(record: &GoalStepRecord) -> Self {
        let steps = record
            .actions()
            .into_iter()
            .map(|action| DocumentStep {
                substeps: action
                    .steps
                    .iter()
                    .flat_map(|&i| {
                        record.steps[i]
                            .substeps
                            .iter()
                            .map(|s| s.description.trim().to_owned())
                    })
                    .collect(),
                description: action.text,
            })
            .collect();
        Self {
            video_id: record.video_id.clone(),
            goal_description: record.goal_description.trim().to_owned(),
            goal_category: record.goal_category.clone(),
            steps,
        }
    }

    /// The text this document is embedded from: [`goal_step_text`].
    pub fn text(&self) -> String {
        goal_step_text(self)
    }
}

/// A spatial document: what f_s returns for one video (its initial scene graph and the graph
/// changes of its sub-steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpatialDocument {
    pub video_id: String,
    pub initial: SceneGraph,
    pub changes: Vec<GraphChange>,
}

impl SpatialDocument {
    pub fn from_annotation(annotation: &SpatialAnnotation) -> Self {
        Self {
            video_id: annotation.video_id.clone(),
            initial: annotation.initial.clone(),
            changes: annotation.changes.clone(),
        }
    }

    /// The text this document is embedded from: [`scene_graph_text`] of the initial graph.
    /// The changes are not embedded: the query is an initial graph alone.
    pub fn text(&self) -> String {
        scene_graph_text(&self.initial)
    }
}

/// The text of a goal-step document, four lines in this order:
///
/// ```text
/// Goal: <goal description>
/// Category: <goal category, lower case, `_` as spaces>      e.g. "cooking: make omelet"
/// Steps: <action 1>; <action 2>; ...                         (= steps_text)
/// Sub-steps: <sub-step 1>; <sub-step 2>; ...                 (omitted when there are none)
/// ```
///
/// Most specific last: when a long record exceeds the embedder's token limit, truncation
/// drops trailing sub-steps first, and the goal and the steps, which the query S resembles,
/// are always seen.
pub fn goal_step_text(document: &GoalStepDocument) -> String {
    let actions: Vec<String> = document
        .steps
        .iter()
        .map(|s| s.description.clone())
        .collect();
    let mut text = format!(
        "Goal: {}\nCategory: {}\n{}",
        document.goal_description,
        readable_category(&document.goal_category),
        steps_text(&actions)
    );
    let substeps: Vec<&str> = document
        .steps
        .iter()
        .flat_map(|s| s.substeps.iter().map(String::as_str))
        .collect();
    if !substeps.is_empty() {
        text.push_str("\nSub-steps: ");
        text.push_str(&substeps.join("; "));
    }
    text
}

/// An action sequence written on one line or several: actions separated by `;` or new
/// lines, trimmed, empty ones dropped (`retask index query --db goalstep --text`).
pub fn parse_action_list(text: &str) -> Vec<String> {
    text.split([';', '\n'])
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect()
}

/// The text of an action sequence S, the query of f_gs: `Steps: <s_0>; <s_1>; ...`.
pub fn steps_text(actions: &[String]) -> String {
    let trimmed: Vec<&str> = actions.iter().map(|a| a.trim()).collect();
    format!("Steps: {}", trimmed.join("; "))
}

/// The text of a scene graph, both the query of f_s and what spatial documents embed:
///
/// ```text
/// Objects: <name> (<initial state>), <name> (<initial state>), ...   (node order)
/// Placements: <from> <in|on|holds> <to>; ...                        (edge order, names)
/// ```
///
/// Only the initial state of each object is written: a final state describes the end of
/// the activity, not the space.
pub fn scene_graph_text(graph: &SceneGraph) -> String {
    let objects: Vec<String> = graph
        .nodes
        .iter()
        .map(|n| format!("{} ({})", n.name, n.initial_state.replace('_', " ")))
        .collect();
    let name = |id: &str| graph.node(id).map_or(id.to_owned(), |n| n.name.clone());
    let placements: Vec<String> = graph
        .edges
        .iter()
        .map(|e| format!("{} {} {}", name(&e.from), e.relation.as_str(), name(&e.to)))
        .collect();
    let mut text = format!("Objects: {}", objects.join(", "));
    if !placements.is_empty() {
        text.push_str("\nPlacements: ");
        text.push_str(&placements.join("; "));
    }
    text
}

/// `COOKING:MAKE_OMELET` → `cooking: make omelet`: the upper-case, underscored label
/// tokenises into fragments, the plain words into the words the model knows.
fn readable_category(category: &str) -> String {
    category.to_lowercase().replace('_', " ").replace(':', ": ")
}
