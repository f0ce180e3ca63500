//! The transfer view's data: one [`TransferView`] per pair × variant, built from the task
//! (S, G, G_t) and what the pipeline made of it, serialised as JSON into the page and drawn
//! by `assets/report.js`.
//!
//! Everything the page shows is decided here, in Rust, where it is unit-tested: which
//! property values were kept, emptied or substituted, which objects a step swapped
//! (`pan → pot`), which source objects the target lacks, which target objects S_t uses. The
//! script only lays it out and replays the executor's recorded changes (the same
//! [`crate::transfer::executor::state::WorldState::apply`] rules; the browser test checks
//! that its final state equals [`Execution::replay`]'s).

use crate::data::scene::{ObjectCategory, Relation};
use crate::transfer::display::replacement_parts;
use crate::transfer::executor::{Execution, Finding};
use crate::transfer::result::TransferResult;
use crate::transfer::scene::{Scene, SceneNode};
use crate::transfer::stages::{CoreActivity, CoreProperty, Decision, TargetSequence, EMPTY};
use crate::transfer::task::TransferTask;
use serde::Serialize;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};

/// One transfer as the page draws it.
#[derive(Debug, Clone, Serialize)]
pub struct TransferView {
    /// The pair (or task) id.
    pub pair: Option<String>,
    pub variant: String,
    pub model: String,
    /// The pair's source-object inclusion ratio, for dataset pairs.
    pub inclusion: Option<f64>,
    pub verdict: VerdictView,
    pub core_activity: Option<CoreActivity>,
    /// P → P_cp → P_t, one row per entry of P (empty for variants without properties).
    pub properties: Vec<PropertyRow>,
    /// Source step beside target step, in S_t's order (dropped and added steps included).
    pub steps: Vec<SequenceRow>,
    pub source_scene: SceneView,
    pub target_scene: SceneView,
    pub plan: PlanView,
    /// Earlier S_t that failed in the executor and were rewritten.
    pub refinements: Vec<RefinementView>,
    pub calls: Vec<CallView>,
    /// Why the transfer produced nothing, when it did not.
    pub error: Option<String>,
}

/// The judge's verdict (from an evaluation run; empty for a single transfer).
#[derive(Debug, Clone, Default, Serialize)]
pub struct VerdictView {
    pub success: Option<bool>,
    pub criteria: Vec<CriterionView>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CriterionView {
    pub name: String,
    pub pass: bool,
    /// Why it failed, when it did.
    pub detail: Option<String>,
}

/// What the target did with one entry of P.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PropertyStatus {
    /// P_cp kept the value.
    Kept,
    /// P_cp emptied it and P_t found no alternative.
    Emptied,
    /// P_cp emptied it and P_t filled in another value.
    Substituted,
}

#[derive(Debug, Clone, Serialize)]
pub struct PropertyRow {
    /// `verb` or `noun`: which dictionary of P.
    pub group: &'static str,
    pub key: String,
    pub kind: String,
    pub p: String,
    pub p_cp: String,
    pub p_t: String,
    pub status: PropertyStatus,
}

/// One source step and what S_t made of it.
#[derive(Debug, Clone, Serialize)]
pub struct SequenceRow {
    /// Index into S; `None` for an added step.
    pub source: Option<usize>,
    pub source_text: Option<String>,
    pub decision: Decision,
    pub target_text: Option<String>,
    /// Ids of the target objects the step uses.
    pub objects: Vec<String>,
    /// Source objects the source step names and the target step does not (`pan`) ...
    pub removed: Vec<String>,
    /// ... and target objects it uses that the source step does not name (`pot`).
    pub added: Vec<String>,
    pub makes: Vec<String>,
}

/// A scene graph as nested places.
#[derive(Debug, Clone, Serialize)]
pub struct SceneView {
    pub objects: Vec<SceneObject>,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SceneObject {
    pub id: String,
    pub name: String,
    /// The object it is in or on (`holds` edges read the other way round).
    pub carrier: Option<String>,
    /// `in` or `on`.
    pub relation: Option<&'static str>,
    /// Furniture and large appliances: drawn as places others stand in or on.
    pub place: bool,
    pub state: Option<String>,
    pub mark: Option<Mark>,
    /// The other side of a substitution (`→ pot` in G, `for pan` in G_t).
    pub note: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mark {
    /// A source object the target scene has nothing of that name for.
    Missing,
    /// A source object S_t replaced by a target object.
    Substituted,
    /// A target object S_t uses.
    Used,
    /// A target object S_t uses in place of a source object.
    Substitute,
}

/// The plan and the executor's trace, for the stepper.
#[derive(Debug, Clone, Serialize)]
pub struct PlanView {
    /// The world before the first step (the executor's `WorldState`, as JSON).
    pub initial: Value,
    /// Ids of objects that cannot be carried: drawn as places.
    pub fixed: Vec<String>,
    pub steps: Vec<StepView>,
    pub executable: bool,
    pub executable_steps: usize,
    /// Where the first failure is.
    pub first_failure: Option<FailureAt>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct FailureAt {
    pub step: usize,
    pub primitive: Option<usize>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StepView {
    pub description: String,
    /// The changes that make the step's products (the executor's `Change`s, as JSON).
    pub made: Vec<Value>,
    pub findings: Vec<FindingView>,
    pub primitives: Vec<PrimitiveView>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PrimitiveView {
    /// The paper's notation: `drop(egg_1, in, pan_1)`.
    pub text: String,
    /// Every object id it names.
    pub ids: Vec<String>,
    /// `done`, `redundant` or `failed`.
    pub outcome: Value,
    pub finding: Option<FindingView>,
    pub changes: Vec<Value>,
}

#[derive(Debug, Clone, Serialize)]
pub struct FindingView {
    pub kind: Value,
    pub message: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct RefinementView {
    pub round: usize,
    pub steps: usize,
    pub executable_steps: usize,
    pub first_failure: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CallView {
    pub stage: String,
    pub round: usize,
    pub computed: bool,
    pub prompt_tokens: usize,
    pub reused_prompt_tokens: usize,
    pub generated_tokens: usize,
    pub seconds: f64,
}

fn to_value<T: Serialize>(value: &T) -> Value {
    // Serialising the crate's own plain data types cannot fail.
    serde_json::to_value(value).unwrap_or(Value::Null)
}

impl TransferView {
    /// The view of one pipeline result for its task (`retask transfer --html`).
    pub fn of_result(task: &TransferTask, result: &TransferResult) -> TransferView {
        let mut view = TransferView::of_sequence(
            task,
            result.variant.as_str(),
            &result.model,
            &result.target_sequence,
        );
        view.core_activity = result.core_activity.clone();
        view.properties = property_rows(
            result.core_property.as_ref(),
            result.common_property.as_ref(),
            result.target_property.as_ref(),
        );
        view.plan = PlanView::of(&result.execution);
        view.refinements = result
            .refinements
            .iter()
            .map(|a| RefinementView {
                round: a.round,
                steps: a.execution.steps.len(),
                executable_steps: a.execution.executable_steps,
                first_failure: a.execution.first_failure().map(Finding::to_string),
            })
            .collect();

        view.calls = result
            .calls
            .iter()
            .map(|c| CallView {
                stage: c.stage.as_str().to_owned(),
                round: c.round,
                computed: c.computed,
                prompt_tokens: c.prompt_tokens,
                reused_prompt_tokens: c.reused_prompt_tokens,
                generated_tokens: c.generated_tokens,
                seconds: c.seconds(),
            })
            .collect();
        view
    }

    /// The view of a target sequence without a plan (the rule baseline's, or none at all for a
    /// failed transfer): sequences and scenes only.
    pub fn of_sequence(
        task: &TransferTask,
        variant: &str,
        model: &str,
        sequence: &TargetSequence,
    ) -> TransferView {
        let steps = sequence_rows(task, sequence);
        let (source_scene, target_scene) = scene_views(task, sequence, &steps);
        TransferView {
            pair: task.id.clone(),
            variant: variant.to_owned(),
            model: model.to_owned(),
            inclusion: None,
            verdict: VerdictView::default(),
            core_activity: None,
            properties: Vec::new(),
            steps,
            source_scene,
            target_scene,
            plan: PlanView::empty(&task.target_scene),
            refinements: Vec::new(),
            calls: Vec::new(),
            error: None,
        }
    }
}

/// P → P_cp → P_t. Entries are matched by position within each dictionary (Φcp and Φtp
/// keep P's keys and order).
pub fn property_rows(
    p: Option<&CoreProperty>,
    p_cp: Option<&CoreProperty>,
    p_t: Option<&CoreProperty>,
) -> Vec<PropertyRow> {
    let Some(p) = p else {
        return Vec::new();
    };
    let value_at = |q: Option<&CoreProperty>, d: usize, i: usize| -> Option<String> {
        q.and_then(|q| {
            q.dictionaries()
                .get(d)
                .and_then(|(_, e)| e.get(i))
                .map(|e| e.value.clone())
        })
    };
    let mut rows = Vec::new();
    for (d, (group, entries)) in p.dictionaries().into_iter().enumerate() {
        for (i, entry) in entries.iter().enumerate() {
            let cp = value_at(p_cp, d, i).unwrap_or_else(|| entry.value.clone());
            let t = value_at(p_t, d, i).unwrap_or_else(|| cp.clone());
            let status = if cp != EMPTY && cp == entry.value {
                PropertyStatus::Kept
            } else if t != EMPTY && !t.is_empty() && t != entry.value {
                PropertyStatus::Substituted
            } else if t == entry.value {
                PropertyStatus::Kept
            } else {
                PropertyStatus::Emptied
            };
            rows.push(PropertyRow {
                group,
                key: entry.key.clone(),
                kind: to_value(&entry.kind).as_str().unwrap_or("").to_owned(),
                p: entry.value.clone(),
                p_cp: cp,
                p_t: t,
                status,
            });
        }
    }
    rows
}

fn sequence_rows(task: &TransferTask, sequence: &TargetSequence) -> Vec<SequenceRow> {
    sequence
        .steps
        .iter()
        .map(|step| {
            let source_text = step
                .source
                .and_then(|i| task.source_sequence.get(i))
                .cloned();
            let (removed, added) = match (step.decision, &source_text) {
                (Decision::Modify | Decision::Keep, Some(source)) => {
                    replacement_parts(source, &step.text, &step.objects, task)
                }
                _ => (Vec::new(), Vec::new()),
            };
            SequenceRow {
                source: step.source,
                source_text,
                decision: step.decision,
                target_text: (step.decision != Decision::Drop).then(|| step.text.clone()),
                objects: step.objects.clone(),
                removed,
                added,
                makes: step.makes.clone(),
            }
        })
        .collect()
}

fn lower(name: &str) -> String {
    name.trim().to_lowercase()
}

/// Both scenes with their marks: in G, objects the target has nothing of that name for
/// (missing) and objects a step replaced (substituted, `→ pot`); in G_t, objects S_t uses and
/// the ones it uses in place of a source object (`for pan`).
fn scene_views(
    task: &TransferTask,
    sequence: &TargetSequence,
    rows: &[SequenceRow],
) -> (SceneView, SceneView) {
    let target_names: BTreeSet<String> = task
        .target_scene
        .nodes
        .iter()
        .map(|n| lower(&n.name))
        .collect();
    // source name -> target names that replaced it, and the reverse.
    let mut replaced_by: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut stands_for: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for row in rows {
        for r in &row.removed {
            for a in &row.added {
                replaced_by.entry(r.clone()).or_default().insert(a.clone());
                stands_for.entry(a.clone()).or_default().insert(r.clone());
            }
        }
    }
    let used: BTreeSet<&str> = sequence
        .performed()
        .flat_map(|s| s.objects.iter().map(String::as_str))
        .collect();
    let join = |set: &BTreeSet<String>| set.iter().cloned().collect::<Vec<_>>().join(", ");
    let source = scene_view(&task.source_scene, |node| {
        let name = lower(&node.name);
        if let Some(to) = replaced_by.get(&name) {
            (Some(Mark::Substituted), Some(format!("→ {}", join(to))))
        } else if !target_names.contains(&name) {
            (Some(Mark::Missing), None)
        } else {
            (None, None)
        }
    });
    let target = scene_view(&task.target_scene, |node| {
        let name = lower(&node.name);
        match (used.contains(node.id.as_str()), stands_for.get(&name)) {
            (true, Some(from)) => (Some(Mark::Substitute), Some(format!("for {}", join(from)))),
            (true, None) => (Some(Mark::Used), None),
            (false, _) => (None, None),
        }
    });
    (source, target)
}

fn scene_view(
    scene: &Scene,
    marker: impl Fn(&SceneNode) -> (Option<Mark>, Option<String>),
) -> SceneView {
    let objects = scene
        .nodes
        .iter()
        .map(|node| {
            let edge = scene.placement_of(&node.id);
            let (mark, note) = marker(node);
            SceneObject {
                id: node.id.clone(),
                name: node.name.clone(),
                carrier: edge.map(|e| e.carrier().to_owned()),
                relation: edge.map(|e| match e.relation {
                    Relation::On => "on",
                    Relation::In | Relation::Holds => "in",
                }),
                place: matches!(
                    node.category,
                    Some(ObjectCategory::Furniture | ObjectCategory::Appliance)
                ),
                state: node.initial_state.clone(),
                mark,
                note,
            }
        })
        .collect();
    SceneView { objects }
}

impl PlanView {
    /// The executor's failure kinds in this plan, each once, in plan order.
    pub fn failure_kinds(&self) -> Vec<String> {
        let mut kinds: Vec<String> = Vec::new();
        let findings = self.steps.iter().flat_map(|s| {
            s.findings
                .iter()
                .chain(s.primitives.iter().filter_map(|p| p.finding.as_ref()))
        });
        for f in findings {
            if let Some(kind) = f.kind.as_str().filter(|k| *k != "additional_step") {
                if !kinds.iter().any(|k| k == kind) {
                    kinds.push(kind.to_owned());
                }
            }
        }
        kinds
    }

    /// A plan with no steps over the target scene (nothing was decomposed).
    fn empty(target: &Scene) -> PlanView {
        let execution = crate::transfer::executor::execute(target, &Default::default());
        PlanView::of(&execution)
    }

    pub fn of(execution: &Execution) -> PlanView {
        let finding = |f: &Finding| FindingView {
            kind: to_value(&f.kind),
            message: f.message.clone(),
        };
        PlanView {
            initial: to_value(&execution.initial),
            fixed: execution
                .affordances
                .iter()
                .filter(|(_, a)| !a.portable)
                .map(|(id, _)| id.to_string())
                .collect(),
            steps: execution
                .steps
                .iter()
                .map(|s| StepView {
                    description: s.description.clone(),
                    made: s.made.iter().map(to_value).collect(),
                    findings: s.findings.iter().map(finding).collect(),
                    primitives: s
                        .primitives
                        .iter()
                        .map(|p| PrimitiveView {
                            text: p.primitive.to_string(),
                            ids: p.primitive.ids().iter().map(|id| id.to_string()).collect(),
                            outcome: to_value(&p.outcome),
                            finding: p.finding.as_ref().map(finding),
                            changes: p.changes.iter().map(to_value).collect(),
                        })
                        .collect(),
                })
                .collect(),
            executable: execution.executable,
            executable_steps: execution.executable_steps,
            first_failure: execution.first_failure().map(|f| FailureAt {
                // The trace's steps are indexed by position in `steps`; the finding by the
                // step's index in S_t.
                step: execution
                    .steps
                    .iter()
                    .position(|s| s.step == f.at.step)
                    .unwrap_or(0),
                primitive: f.at.primitive,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::stages::{PropertyEntry, TargetStep, ValueKind};
    use serde_json::json;

    fn task() -> TransferTask {
        serde_json::from_value(json!({
            "id": "steak",
            "source_sequence": ["take the frying pan", "add pepper", "fry the steak in the frying pan"],
            "source_scene": {
                "nodes": [
                    {"id": "counter", "name": "counter", "category": "furniture"},
                    {"id": "pan", "name": "frying pan", "category": "tool"},
                    {"id": "pepper", "name": "pepper", "category": "ingredient"},
                    {"id": "steak", "name": "steak", "category": "ingredient"}
                ],
                "edges": [{"from": "pan", "relation": "on", "to": "counter"},
                          {"from": "pepper", "relation": "on", "to": "counter"}]
            },
            "target_scene": {
                "nodes": [
                    {"id": "cabinet_1", "name": "cabinet", "category": "furniture"},
                    {"id": "pot_1", "name": "pot", "category": "tool"},
                    {"id": "steak_1", "name": "steak", "category": "ingredient"},
                    {"id": "salt_1", "name": "salt"}
                ],
                "edges": [{"from": "cabinet_1", "relation": "holds", "to": "pot_1"}]
            }
        }))
        .unwrap()
    }

    fn step(source: Option<usize>, decision: Decision, text: &str, objects: &[&str]) -> TargetStep {
        TargetStep {
            source,
            decision,
            text: text.into(),
            objects: objects.iter().map(|s| s.to_string()).collect(),
            makes: Vec::new(),
        }
    }

    fn sequence() -> TargetSequence {
        TargetSequence {
            steps: vec![
                step(Some(0), Decision::Modify, "take the pot", &["pot_1"]),
                step(Some(1), Decision::Drop, "", &[]),
                step(
                    Some(2),
                    Decision::Modify,
                    "fry the steak in the pot",
                    &["steak_1", "pot_1"],
                ),
                step(None, Decision::Add, "serve", &[]),
            ],
        }
    }

    #[test]
    fn steps_show_what_was_swapped_dropped_and_added() {
        let view = TransferView::of_sequence(&task(), "direct", "m", &sequence());
        let rows = &view.steps;
        assert_eq!(rows[0].removed, ["frying pan"]);
        assert_eq!(rows[0].added, ["pot"]);
        assert_eq!(rows[1].decision, Decision::Drop);
        assert_eq!(rows[1].target_text, None);
        assert_eq!(rows[1].source_text.as_deref(), Some("add pepper"));
        assert!(rows[2].removed == ["frying pan"] && rows[2].added == ["pot"]);
        assert_eq!(rows[3].source, None);
        assert!(rows[3].removed.is_empty() && rows[3].added.is_empty());
    }

    #[test]
    fn scenes_mark_missing_substituted_and_used_objects() {
        let view = TransferView::of_sequence(&task(), "direct", "m", &sequence());
        let mark = |scene: &SceneView, id: &str| {
            let o = scene.objects.iter().find(|o| o.id == id).unwrap();
            (o.mark, o.note.clone())
        };
        let g = &view.source_scene;
        assert_eq!(
            mark(g, "pan"),
            (Some(Mark::Substituted), Some("→ pot".into()))
        );
        assert_eq!(mark(g, "pepper"), (Some(Mark::Missing), None));
        assert_eq!(mark(g, "steak"), (None, None));
        assert_eq!(mark(g, "counter").0, Some(Mark::Missing));
        let gt = &view.target_scene;
        assert_eq!(
            mark(gt, "pot_1"),
            (Some(Mark::Substitute), Some("for frying pan".into()))
        );
        assert_eq!(mark(gt, "steak_1"), (Some(Mark::Used), None));
        assert_eq!(mark(gt, "salt_1"), (None, None));
        // `cabinet holds pot` places the pot in the cabinet; furniture is drawn as a place.
        let pot = gt.objects.iter().find(|o| o.id == "pot_1").unwrap();
        assert_eq!(
            (pot.carrier.as_deref(), pot.relation),
            (Some("cabinet_1"), Some("in"))
        );
        assert!(
            gt.objects
                .iter()
                .find(|o| o.id == "cabinet_1")
                .unwrap()
                .place
        );
        // No plan: the stepper shows the scene before the activity and nothing else.
        assert!(view.plan.steps.is_empty() && view.plan.executable == view.plan.steps.is_empty());
        assert_eq!(
            view.plan.initial["objects"]["pot_1"]["place"],
            json!({"in": "cabinet_1"})
        );
    }

    fn property(verb: [(&str, &str); 2], noun: [(&str, &str); 2]) -> CoreProperty {
        let entries = |pairs: [(&str, &str); 2]| {
            pairs
                .iter()
                .map(|(k, v)| PropertyEntry {
                    key: k.to_string(),
                    kind: ValueKind::Object,
                    value: v.to_string(),
                })
                .collect()
        };
        CoreProperty {
            verb: entries(verb),
            noun: entries(noun),
        }
    }

    #[test]
    fn properties_are_kept_emptied_or_substituted() {
        let p = property(
            [("vessel", "frying pan"), ("heat", "stove")],
            [("food", "steak"), ("spice", "pepper")],
        );
        let p_cp = property(
            [("vessel", EMPTY), ("heat", "stove")],
            [("food", "steak"), ("spice", EMPTY)],
        );
        let p_t = property(
            [("vessel", "pot"), ("heat", "stove")],
            [("food", "steak"), ("spice", EMPTY)],
        );
        let rows = property_rows(Some(&p), Some(&p_cp), Some(&p_t));
        let status: Vec<(&str, PropertyStatus)> =
            rows.iter().map(|r| (r.key.as_str(), r.status)).collect();
        assert_eq!(
            status,
            [
                ("vessel", PropertyStatus::Substituted),
                ("heat", PropertyStatus::Kept),
                ("food", PropertyStatus::Kept),
                ("spice", PropertyStatus::Emptied),
            ]
        );
        assert_eq!((rows[0].group, rows[3].group), ("verb", "noun"));
        assert_eq!(rows[0].p_t, "pot");
        assert!(property_rows(None, None, None).is_empty());
    }
}
