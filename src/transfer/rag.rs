//! The retrieval augmentation p_rag = f_gs(S) ⊕ f_s(G): the top k goal-step documents for S
//! and the top k spatial documents for G (k = 3, the paper's), rendered into the
//! core-representation prompts (Φc, Φp) of the RAG variants.
//!
//! Retrieved documents can be long (a 177-step record with its sub-steps, a spatial document
//! with one graph change per sub-step), so the rendering has a token budget (default
//! [`DEFAULT_TOKEN_BUDGET`]): half for the goal-step documents, half for the spatial ones,
//! shared out in rank order, each document's leftover passing to the next. What is cut, in
//! this order: a goal-step document keeps its goal and category, then as many steps as fit,
//! then sub-steps (cut first); a spatial document keeps object names up to half of its share,
//! then graph changes (each "description (object → state, object in place)"), then more
//! object names. [`RetrievedContext::cut`] says what was left out of each document, and the
//! result and trace carry it.

use crate::retrieval::{
    scene_text, GoalStepDocument, RetrievalDatabases, RetrievalError, Retrieved, SpatialDocument,
};
use crate::transfer::render::one_line;
use crate::transfer::scene::Scene;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Tokens the rendered p_rag may take, unless configured otherwise.
pub const DEFAULT_TOKEN_BUDGET: usize = 600;

/// How to retrieve and render p_rag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct RetrievalOptions {
    /// Documents per database (the paper's top 3).
    pub k: usize,
    /// Tokens the rendering may take in all.
    pub token_budget: usize,
}

impl Default for RetrievalOptions {
    fn default() -> Self {
        RetrievalOptions {
            k: crate::retrieval::DEFAULT_K,
            token_budget: DEFAULT_TOKEN_BUDGET,
        }
    }
}

/// One retrieved goal-step document as rendered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RenderedGoalStep {
    pub video_id: String,
    /// Cosine similarity to S.
    pub score: f32,
    pub goal: String,
    pub category: String,
    pub steps: String,
    pub substeps: String,
    pub steps_shown: usize,
    pub steps_total: usize,
    pub substeps_shown: usize,
    pub substeps_total: usize,
}

/// One retrieved spatial document as rendered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RenderedSpatial {
    pub video_id: String,
    /// Cosine similarity to G.
    pub score: f32,
    pub objects: String,
    pub changes: String,
    pub objects_shown: usize,
    pub objects_total: usize,
    pub changes_shown: usize,
    pub changes_total: usize,
}

/// p_rag for one task: what was retrieved, what the prompt shows and what was cut.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RetrievedContext {
    pub goal_step: Vec<RenderedGoalStep>,
    pub spatial: Vec<RenderedSpatial>,
    /// The token budget the rendering was cut to.
    pub token_budget: usize,
    /// One line per document that lost something, e.g. `goal-step 2 (0a01978c): 31 of 45
    /// steps, 12 of 12 sub-steps cut`.
    pub cut: Vec<String>,
}

/// The text f_s(G) is queried with: the same text spatial documents are embedded from.
pub fn scene_query(scene: &Scene) -> String {
    fn name<'a>(scene: &'a Scene, id: &'a str) -> &'a str {
        scene.node(id).map_or(id, |n| n.name.as_str())
    }
    scene_text(
        scene
            .nodes
            .iter()
            .map(|n| (n.name.as_str(), n.initial_state.as_deref())),
        scene.edges.iter().map(|e| {
            (
                name(scene, &e.from),
                e.relation.as_str(),
                name(scene, &e.to),
            )
        }),
    )
}

/// The top documents of both databases: f_gs(S) and f_s(G).
pub type Hits = (
    Vec<Retrieved<GoalStepDocument>>,
    Vec<Retrieved<SpatialDocument>>,
);

/// Queries both databases for a task's S and G.
pub fn retrieve(
    databases: &RetrievalDatabases,
    sequence: &[String],
    source: &Scene,
    k: usize,
) -> Result<Hits, RetrievalError> {
    let goal_step = databases.f_gs(sequence, k)?;
    let spatial = databases.query_spatial(&scene_query(source), k)?;
    Ok((goal_step, spatial))
}

/// Adds pieces to a list while they fit a token allowance.
struct Filler<'a> {
    count: &'a dyn Fn(&str) -> usize,
    used: usize,
}

impl Filler<'_> {
    /// The leading pieces whose tokens (plus one separator each) fit in `allowance - used`.
    fn take<'p>(&mut self, pieces: &'p [String], allowance: usize) -> &'p [String] {
        let mut n = 0;
        for piece in pieces {
            let cost = (self.count)(piece) + 1;
            if self.used + cost > allowance {
                break;
            }
            self.used += cost;
            n += 1;
        }
        &pieces[..n]
    }
}

fn readable_category(category: &str) -> String {
    category.to_lowercase().replace('_', " ").replace(':', ": ")
}

fn short_id(video_id: &str) -> &str {
    video_id.get(..8).unwrap_or(video_id)
}

fn change_text(document: &SpatialDocument, index: usize) -> Option<String> {
    let change = &document.changes[index];
    let name = |id: &str| {
        document
            .initial
            .node(id)
            .map_or(id.to_owned(), |n| n.name.clone())
    };
    let mut parts: Vec<String> = change
        .state_changes
        .iter()
        .map(|s| format!("{} → {}", name(&s.object), s.to.replace('_', " ")))
        .collect();
    parts.extend(change.placements.iter().map(|e| {
        format!(
            "{} {} {}",
            name(e.placed()),
            match e.relation {
                crate::data::Relation::On => "on",
                _ => "in",
            },
            name(e.carrier())
        )
    }));
    if parts.is_empty() {
        return None;
    }
    Some(format!(
        "{} ({})",
        one_line(&change.description),
        parts.join(", ")
    ))
}

/// Renders retrieved documents into at most `budget` tokens as counted by `count` (see the
/// module docs for what is cut first).
pub fn render(
    goal_step: &[Retrieved<GoalStepDocument>],
    spatial: &[Retrieved<SpatialDocument>],
    budget: usize,
    count: &dyn Fn(&str) -> usize,
) -> RetrievedContext {
    let mut cut = Vec::new();
    let half = budget / 2;
    let mut filler = Filler { count, used: 0 };
    let mut rendered_goal_step = Vec::new();
    for (rank, hit) in goal_step.iter().enumerate() {
        let d = &hit.document;
        let allowance = filler.used + (half - filler.used.min(half)) / (goal_step.len() - rank);
        let goal = one_line(&d.goal_description);
        let category = readable_category(&d.goal_category);
        filler.used += count(&goal) + count(&category) + 6;
        let steps: Vec<String> = d.steps.iter().map(|s| one_line(&s.description)).collect();
        let substeps: Vec<String> = d
            .steps
            .iter()
            .flat_map(|s| s.substeps.iter().map(|x| one_line(x)))
            .collect();
        let shown_steps = filler.take(&steps, allowance).len();
        let shown_substeps = if shown_steps == steps.len() {
            filler.take(&substeps, allowance).len()
        } else {
            0
        };
        if shown_steps < steps.len() || shown_substeps < substeps.len() {
            cut.push(format!(
                "goal-step {} ({}): {} of {} steps, {} of {} sub-steps cut",
                rank + 1,
                short_id(&d.video_id),
                steps.len() - shown_steps,
                steps.len(),
                substeps.len() - shown_substeps,
                substeps.len()
            ));
        }
        rendered_goal_step.push(RenderedGoalStep {
            video_id: d.video_id.clone(),
            score: hit.score,
            goal,
            category,
            steps: steps[..shown_steps].join("; "),
            substeps: substeps[..shown_substeps].join("; "),
            steps_shown: shown_steps,
            steps_total: steps.len(),
            substeps_shown: shown_substeps,
            substeps_total: substeps.len(),
        });
    }
    let goal_used = filler.used;
    let mut filler = Filler { count, used: 0 };
    let spatial_budget = budget - goal_used.min(budget);
    let mut rendered_spatial = Vec::new();
    for (rank, hit) in spatial.iter().enumerate() {
        let d = &hit.document;
        let share = (spatial_budget - filler.used.min(spatial_budget)) / (spatial.len() - rank);
        let start = filler.used;
        let allowance = start + share;
        let objects: Vec<String> = d.initial.nodes.iter().map(|n| one_line(&n.name)).collect();
        let changes: Vec<String> = (0..d.changes.len())
            .filter_map(|i| change_text(d, i))
            .collect();
        let mut shown_objects = filler.take(&objects, start + share / 2).len();
        let shown_changes = filler.take(&changes, allowance).len();
        shown_objects += filler.take(&objects[shown_objects..], allowance).len();
        if shown_objects < objects.len() || shown_changes < changes.len() {
            cut.push(format!(
                "spatial {} ({}): {} of {} objects, {} of {} changes cut",
                rank + 1,
                short_id(&d.video_id),
                objects.len() - shown_objects,
                objects.len(),
                changes.len() - shown_changes,
                changes.len()
            ));
        }
        rendered_spatial.push(RenderedSpatial {
            video_id: d.video_id.clone(),
            score: hit.score,
            objects: objects[..shown_objects].join(", "),
            changes: changes[..shown_changes].join("; "),
            objects_shown: shown_objects,
            objects_total: objects.len(),
            changes_shown: shown_changes,
            changes_total: changes.len(),
        });
    }
    RetrievedContext {
        goal_step: rendered_goal_step,
        spatial: rendered_spatial,
        token_budget: budget,
        cut,
    }
}

/// A token count for budgeting when the model cannot count: about four characters a token.
pub fn estimate_tokens(text: &str) -> usize {
    text.len().div_ceil(4)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{GraphChange, ObjectCategory, ObjectNode, SceneGraph, StateChange};
    use crate::retrieval::DocumentStep;

    fn goal_step(steps: usize, substeps: usize) -> Retrieved<GoalStepDocument> {
        Retrieved {
            score: 0.9,
            document: GoalStepDocument {
                video_id: "0a01978c-xxxx".into(),
                goal_description: "Make pancake".into(),
                goal_category: "COOKING:MAKE_PANCAKE".into(),
                steps: (0..steps)
                    .map(|i| DocumentStep {
                        description: format!("flip pancake number {i}"),
                        substeps: (0..substeps).map(|j| format!("sub {i}.{j}")).collect(),
                    })
                    .collect(),
            },
        }
    }

    fn spatial(objects: usize) -> Retrieved<SpatialDocument> {
        let nodes: Vec<ObjectNode> = (0..objects)
            .map(|i| ObjectNode {
                id: format!("o{i}"),
                name: format!("object {i}"),
                category: ObjectCategory::Tool,
                initial_state: "clean".into(),
                final_state: "used".into(),
            })
            .collect();
        Retrieved {
            score: 0.8,
            document: SpatialDocument {
                video_id: "grp-4730xx".into(),
                changes: (0..objects)
                    .map(|i| GraphChange {
                        step: i,
                        substep: None,
                        description: format!("use object {i}"),
                        participants: vec![format!("o{i}")],
                        state_changes: vec![StateChange {
                            object: format!("o{i}"),
                            from: "clean".into(),
                            to: "used".into(),
                        }],
                        placements: vec![],
                    })
                    .collect(),
                initial: SceneGraph {
                    nodes,
                    edges: vec![],
                },
            },
        }
    }

    #[test]
    fn short_documents_are_shown_whole() {
        let context = render(&[goal_step(3, 1)], &[spatial(2)], 600, &estimate_tokens);
        assert!(context.cut.is_empty(), "{:?}", context.cut);
        assert_eq!(context.goal_step[0].steps_shown, 3);
        assert_eq!(context.goal_step[0].substeps_shown, 3);
        assert_eq!(
            context.spatial[0].changes,
            "use object 0 (object 0 → used); use object 1 (object 1 → used)"
        );
    }

    #[test]
    fn long_documents_are_cut_to_the_budget_and_the_cut_is_reported() {
        let docs = [goal_step(60, 3), goal_step(5, 0), goal_step(80, 2)];
        let spatial_docs = [spatial(50), spatial(50), spatial(50)];
        let count = |t: &str| estimate_tokens(t);
        let context = render(&docs, &spatial_docs, 400, &count);
        let total: usize = context
            .goal_step
            .iter()
            .map(|d| count(&d.goal) + count(&d.category) + count(&d.steps) + count(&d.substeps))
            .chain(
                context
                    .spatial
                    .iter()
                    .map(|d| count(&d.objects) + count(&d.changes)),
            )
            .sum();
        assert!(total <= 400, "rendered {total} tokens");
        assert!(context.goal_step[0].steps_shown < 60);
        assert_eq!(context.goal_step[0].substeps_shown, 0, "sub-steps go first");
        assert_eq!(
            context.goal_step[1].steps_shown, 5,
            "a short document stays whole"
        );
        assert!(context.spatial[0].objects_shown > 0 && context.spatial[0].changes_shown > 0);
        assert!(context
            .cut
            .iter()
            .any(|c| c.starts_with("goal-step 1 (0a01978c)")));
        assert!(context
            .cut
            .iter()
            .any(|c| c.starts_with("spatial 3 (grp-4730)")));
    }
}
