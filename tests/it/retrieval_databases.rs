//! The goal-step and spatial databases: retrieval, persistence, and the dataset split.

use crate::support::embed::default_embedder;
use retask::data::{Dataset, Edge, ObjectCategory, ObjectNode, Relation, SceneGraph};
use retask::engine::embed::Embedder;
use retask::index::IndexError;
use retask::retrieval::{
    retrieval_documents, DocumentStep, GoalStepDocument, RetrievalDatabases, RetrievalError,
    SpatialDocument, DEFAULT_K,
};
use std::sync::Arc;

fn goal_step(video_id: &str, goal: &str, category: &str, steps: &[&str]) -> GoalStepDocument {
    GoalStepDocument {
        video_id: video_id.into(),
        goal_description: goal.into(),
        goal_category: category.into(),
        steps: steps
            .iter()
            .map(|s| DocumentStep {
                description: s.to_string(),
                substeps: vec![],
            })
            .collect(),
    }
}

fn scene(objects: &[(&str, &str)], placements: &[(&str, &str)]) -> SceneGraph {
    let id = |name: &str| name.replace(' ', "_");
    SceneGraph {
        nodes: objects
            .iter()
            .map(|(name, state)| ObjectNode {
                id: id(name),
                name: name.to_string(),
                category: ObjectCategory::Other,
                initial_state: state.to_string(),
                final_state: Some(state.to_string()),
            })
            .collect(),
        edges: placements
            .iter()
            .map(|(from, to)| Edge {
                from: id(from),
                relation: Relation::On,
                to: id(to),
            })
            .collect(),
    }
}

fn spatial(video_id: &str, initial: SceneGraph) -> SpatialDocument {
    SpatialDocument {
        video_id: video_id.into(),
        initial,
        changes: vec![],
    }
}

fn small_databases(embedder: Arc<dyn Embedder>) -> RetrievalDatabases {
    let goal_steps = vec![
        goal_step(
            "omelet",
            "Make an omelette",
            "COOKING:MAKE_OMELET",
            &["crack eggs", "whisk eggs", "fry the eggs in a pan"],
        ),
        goal_step(
            "laundry",
            "Do the laundry",
            "LAUNDRY:WASH_CLOTHES",
            &[
                "load the washing machine",
                "add detergent",
                "hang the clothes",
            ],
        ),
        goal_step(
            "bread",
            "Bake bread",
            "BAKING:MAKE_BREAD",
            &["mix flour and water", "knead the dough", "bake in the oven"],
        ),
        goal_step(
            "salad",
            "Make a salad",
            "COOKING:MAKE_SALAD",
            &["wash lettuce", "slice tomatoes", "toss with dressing"],
        ),
    ];
    let spatials = vec![
        spatial(
            "omelet",
            scene(
                &[("egg", "whole"), ("frying pan", "clean"), ("stove", "off")],
                &[("frying pan", "stove")],
            ),
        ),
        spatial(
            "laundry",
            scene(
                &[
                    ("washing machine", "off"),
                    ("detergent", "full"),
                    ("shirt", "dirty"),
                ],
                &[],
            ),
        ),
        spatial(
            "bread",
            scene(
                &[
                    ("flour", "packaged"),
                    ("oven", "off"),
                    ("rolling pin", "clean"),
                ],
                &[],
            ),
        ),
        spatial(
            "salad",
            scene(
                &[("lettuce", "whole"), ("tomato", "whole"), ("bowl", "clean")],
                &[("bowl", "counter")],
            ),
        ),
    ];
    RetrievalDatabases::from_documents(goal_steps, spatials, embedder, &mut |_| {})
        .expect("build the databases")
}

#[test]
fn each_documents_own_text_retrieves_it_first() {
    let databases = small_databases(Arc::new(default_embedder(2)));
    for document in databases.goal_step().documents() {
        let hits = databases
            .query_goal_step(&document.text(), DEFAULT_K)
            .unwrap();
        assert_eq!(hits.len(), 3);
        assert_eq!(hits[0].document.video_id, document.video_id);
        assert!(
            hits[0].score > 0.999 && hits[0].score > hits[1].score,
            "{}",
            hits[0].score
        );
    }
    for document in databases.spatial().documents() {
        let hits = databases.f_s(&document.initial, DEFAULT_K).unwrap();
        assert_eq!(hits[0].document.video_id, document.video_id);
        assert!(hits[0].score > 0.999);
    }
}

#[test]
fn retrievers_rank_the_related_activity_first() {
    let databases = small_databases(Arc::new(default_embedder(1)));
    let actions: Vec<String> = [
        "break two eggs into a bowl",
        "beat the eggs",
        "cook them in a skillet",
    ]
    .map(String::from)
    .into();
    let hits = databases.f_gs(&actions, 2).unwrap();
    assert_eq!(hits.len(), 2);
    assert_eq!(hits[0].document.video_id, "omelet");
    let query = scene(
        &[
            ("washing machine", "on"),
            ("laundry basket", "full"),
            ("detergent", "open"),
        ],
        &[],
    );
    assert_eq!(
        databases.f_s(&query, 1).unwrap()[0].document.video_id,
        "laundry"
    );
}

#[test]
fn saved_databases_load_and_answer_identically() {
    let embedder: Arc<dyn Embedder> = Arc::new(default_embedder(2));
    let databases = small_databases(embedder.clone());
    let dir = tempfile::tempdir().unwrap();
    databases.save(dir.path()).unwrap();
    let loaded = RetrievalDatabases::load(dir.path(), embedder).unwrap();
    let actions = vec![
        "knead the dough".to_string(),
        "put it in the oven".to_string(),
    ];
    let scores = |db: &RetrievalDatabases| -> Vec<(String, f32)> {
        db.f_gs(&actions, 4)
            .unwrap()
            .into_iter()
            .map(|h| (h.document.video_id, h.score))
            .collect()
    };
    assert_eq!(scores(&databases), scores(&loaded));
    assert_eq!(
        loaded.spatial().documents(),
        databases.spatial().documents()
    );
}

#[test]
fn databases_built_with_another_embedder_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    small_databases(Arc::new(default_embedder(1)))
        .save(dir.path())
        .unwrap();
    let other = Arc::new(default_embedder(1).with_model_id("some-other-embedder"));
    let err = RetrievalDatabases::load(dir.path(), other)
        .err()
        .expect("load must fail");
    assert!(
        matches!(
            err,
            RetrievalError::Index(IndexError::EmbedderMismatch { .. })
        ),
        "{err}"
    );
    let missing =
        RetrievalDatabases::load(&dir.path().join("absent"), Arc::new(default_embedder(1)))
            .err()
            .unwrap();
    assert!(
        matches!(missing, RetrievalError::Index(IndexError::Missing { .. })),
        "{missing}"
    );
}

#[test]
fn the_dataset_feeds_only_its_retrieval_records_and_each_finds_itself() {
    let dataset = Dataset::load_default().expect("load the committed dataset");
    let (goal_steps, spatials) = retrieval_documents(&dataset).unwrap();
    let ids: Vec<&str> = goal_steps.iter().map(|d| d.video_id.as_str()).collect();
    let expected: Vec<&str> = dataset.split.retrieval.iter().map(String::as_str).collect();
    assert_eq!(ids, expected);
    assert!(ids.iter().all(|id| !dataset.split.is_eval(id)));
    assert_eq!(
        spatials
            .iter()
            .map(|d| d.video_id.as_str())
            .collect::<Vec<_>>(),
        expected
    );

    let dir = tempfile::tempdir().unwrap();
    let embedder: Arc<dyn Embedder> = Arc::new(default_embedder(2));
    let mut reports = Vec::new();
    let (databases, built) =
        RetrievalDatabases::open_or_build(dir.path(), &dataset, embedder.clone(), &mut |p| {
            reports.push(p)
        })
        .unwrap();
    assert!(built);
    let last = reports.last().unwrap();
    assert_eq!((last.done, last.total), (spatials.len(), spatials.len()));
    for document in databases.goal_step().documents() {
        let top = &databases.query_goal_step(&document.text(), 1).unwrap()[0];
        // Itself, or a record with exactly the same text.
        assert_eq!(
            top.document.text(),
            document.text(),
            "{}",
            document.video_id
        );
    }
    for document in databases.spatial().documents() {
        let top = &databases.f_s(&document.initial, 1).unwrap()[0];
        assert_eq!(
            top.document.text(),
            document.text(),
            "{}",
            document.video_id
        );
    }
    // A second run finds the saved databases current and does not rebuild.
    let (_, rebuilt) =
        RetrievalDatabases::open_or_build(dir.path(), &dataset, embedder, &mut |_| {}).unwrap();
    assert!(!rebuilt);
}
