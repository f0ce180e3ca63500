//! The text every retrieval document and query is embedded from: which fields, in which order.

use retask::data::{
    Edge, GoalStepRecord, GraphChange, ObjectCategory, ObjectNode, Relation, Relevance, SceneGraph,
    SpatialAnnotation, Step, SubStep, Tier,
};
use retask::retrieval::{scene_graph_text, steps_text, GoalStepDocument, SpatialDocument};

fn substep(description: &str) -> SubStep {
    SubStep {
        description: description.into(),
        category: "Cook: fry".into(),
        start: 0.0,
        end: 1.0,
        relevance: Relevance::Essential,
        continued: false,
    }
}

fn step(description: &str, relevance: Relevance, substeps: &[&str]) -> Step {
    Step {
        description: description.into(),
        category: "Cook: fry".into(),
        start: 0.0,
        end: 1.0,
        relevance,
        continued: false,
        substeps: substeps.iter().map(|s| substep(s)).collect(),
    }
}

pub fn omelet_record() -> GoalStepRecord {
    GoalStepRecord {
        video_id: "v-omelet".into(),
        goal_category: "COOKING:MAKE_OMELET".into(),
        goal_description: " Make omelette ".into(),
        start: 0.0,
        end: 60.0,
        steps: vec![
            step(
                "Crack eggs",
                Relevance::Essential,
                &["crack an egg ", "crack another egg"],
            ),
            step("Check the phone", Relevance::Irrelevant, &["unlock phone"]),
            step("Whisk eggs.", Relevance::Essential, &[]),
            step("whisk eggs", Relevance::Optional, &["whisk again"]),
            step("Fry the omelette", Relevance::Essential, &[]),
        ],
    }
}

fn node(id: &str, name: &str, category: ObjectCategory, state: &str) -> ObjectNode {
    ObjectNode {
        id: id.into(),
        name: name.into(),
        category,
        initial_state: state.into(),
        final_state: Some("used".into()),
    }
}

pub fn kitchen_scene() -> SceneGraph {
    SceneGraph {
        nodes: vec![
            node("egg", "egg", ObjectCategory::Ingredient, "whole"),
            node("fridge", "fridge", ObjectCategory::Appliance, "on"),
            node("jar", "jar", ObjectCategory::Container, "closed"),
            node("salt", "salt", ObjectCategory::Ingredient, "available"),
            node("omelet", "omelet", ObjectCategory::Product, "to_be_made"),
        ],
        edges: vec![
            Edge {
                from: "egg".into(),
                relation: Relation::In,
                to: "fridge".into(),
            },
            Edge {
                from: "jar".into(),
                relation: Relation::Holds,
                to: "salt".into(),
            },
        ],
    }
}

#[test]
fn a_goal_step_document_keeps_the_action_sequence_with_its_substeps() {
    let document = GoalStepDocument::from_record(&omelet_record());
    assert_eq!(document.video_id, "v-omelet");
    assert_eq!(document.goal_description, "Make omelette");
    let steps: Vec<(&str, Vec<&str>)> = document
        .steps
        .iter()
        .map(|s| {
            (
                s.description.as_str(),
                s.substeps.iter().map(String::as_str).collect(),
            )
        })
        .collect();
    // The irrelevant step is gone and the two "whisk eggs" segments are one action, whose
    // sub-steps are those of both.
    assert_eq!(
        steps,
        vec![
            ("Crack eggs", vec!["crack an egg", "crack another egg"]),
            ("Whisk eggs.", vec!["whisk again"]),
            ("Fry the omelette", vec![]),
        ]
    );
}

#[test]
fn goal_step_text_is_goal_category_steps_then_substeps() {
    let document = GoalStepDocument::from_record(&omelet_record());
    assert_eq!(
        document.text(),
        "Goal: Make omelette\n\
         Category: cooking: make omelet\n\
         Steps: Crack eggs; Whisk eggs.; Fry the omelette\n\
         Sub-steps: crack an egg; crack another egg; whisk again"
    );
    // The query of f_gs is the steps line alone, built the same way.
    let actions = omelet_record().action_sequence();
    assert_eq!(
        steps_text(&actions),
        "Steps: Crack eggs; Whisk eggs.; Fry the omelette"
    );
}

#[test]
fn a_record_without_substeps_has_no_substep_line() {
    let mut record = omelet_record();
    record.steps.iter_mut().for_each(|s| s.substeps.clear());
    assert!(!GoalStepDocument::from_record(&record)
        .text()
        .contains("Sub-steps"));
}

#[test]
fn scene_text_lists_objects_with_initial_states_then_placements_by_name() {
    assert_eq!(
        scene_graph_text(&kitchen_scene()),
        "Objects: egg (whole), fridge (on), jar (closed), salt (available), omelet (to be made)\n\
         Placements: egg in fridge; jar holds salt"
    );
}

#[test]
fn a_spatial_document_embeds_its_initial_graph_and_carries_its_changes() {
    let annotation = SpatialAnnotation {
        video_id: "v-omelet".into(),
        tier: Tier::Silver,
        initial: kitchen_scene(),
        action_objects: vec![vec!["egg".into()]],
        changes: vec![GraphChange {
            step: 0,
            substep: Some(0),
            description: "crack an egg".into(),
            participants: vec!["egg".into()],
            state_changes: vec![],
            placements: vec![],
        }],
        notes: None,
    };
    let document = SpatialDocument::from_annotation(&annotation);
    assert_eq!(document.text(), scene_graph_text(&kitchen_scene()));
    assert_eq!(document.changes, annotation.changes);
    assert_eq!(document.video_id, "v-omelet");
}
