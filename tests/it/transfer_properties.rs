//! Random scenes, tasks and plans: validation and the executor never panic, and the
//! executor's world keeps its invariants (one place per object, hands and places agree, no
//! placement cycles, the trace replays to what was recorded).

use proptest::prelude::*;
use retask::data::scene::{Edge, ObjectCategory, Relation};
use retask::transfer::executor::{execute, FindingKind, Origin, Outcome, Place, WorldState};
use retask::transfer::plan::{Action, DropRelation, Plan, Primitive, Product, StepPlan};
use retask::transfer::{ObjectId, Scene, SceneNode, TransferTask};

/// Few ids, so that duplicates, cycles and collisions with products happen often.
const IDS: &[&str] = &["a", "b", "c", "d", "e", "fridge_1", "knife_1", ""];
const NAMES: &[&str] = &[
    "fridge",
    "knife",
    "egg",
    "stove",
    "frying pan",
    "bowl",
    "counter",
    "drawer",
    "sink",
    "kettle",
    "salt",
    "jar",
    "blender",
    "towel",
    "water",
    "mystery thing",
];
const STATES: &[&str] = &["open", "closed", "on", "off", "packaged", "raw", "lit", ""];
/// Product ids: new ones, one that is also a scene id, an empty one.
const PRODUCTS: &[&str] = &["dough", "sauce", "a", ""];

fn id() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => proptest::sample::select(IDS).prop_map(str::to_owned),
        1 => "[a-z_]{0,4}",
    ]
}

fn object_id() -> impl Strategy<Value = ObjectId> {
    prop_oneof![
        4 => id(),
        1 => proptest::sample::select(PRODUCTS).prop_map(str::to_owned),
    ]
    .prop_map(ObjectId::from)
}

fn node() -> impl Strategy<Value = SceneNode> {
    (
        id(),
        prop_oneof![
            3 => proptest::sample::select(NAMES).prop_map(str::to_owned),
            1 => "[a-z ]{0,8}",
        ],
        proptest::option::of(proptest::sample::select(&ObjectCategory::ALL[..])),
        proptest::option::of(proptest::sample::select(STATES).prop_map(str::to_owned)),
        proptest::option::weighted(0.1, "[a-z]{0,4}"),
    )
        .prop_map(
            |(id, name, category, initial_state, final_state)| SceneNode {
                id,
                name,
                category,
                initial_state,
                final_state,
            },
        )
}

fn edge() -> impl Strategy<Value = Edge> {
    (
        id(),
        proptest::sample::select(vec![Relation::In, Relation::On, Relation::Holds]),
        id(),
    )
        .prop_map(|(from, relation, to)| Edge { from, relation, to })
}

fn scene() -> impl Strategy<Value = Scene> {
    (
        proptest::collection::vec(node(), 0..10),
        proptest::collection::vec(edge(), 0..12),
    )
        .prop_map(|(nodes, edges)| Scene { nodes, edges })
}

fn primitive() -> impl Strategy<Value = Primitive> {
    let relation = proptest::sample::select(vec![DropRelation::On, DropRelation::In]);
    let action = proptest::sample::select(Action::ALL);
    prop_oneof![
        object_id().prop_map(|object| Primitive::Move { object }),
        object_id().prop_map(|object| Primitive::Take { object }),
        (object_id(), relation, object_id()).prop_map(|(object, relation, target)| {
            Primitive::Drop {
                object,
                relation,
                target,
            }
        }),
        (object_id(), action).prop_map(|(object, action)| Primitive::Interact { object, action }),
    ]
}

fn product() -> impl Strategy<Value = Product> {
    (
        proptest::sample::select(PRODUCTS),
        "[a-z ]{0,6}",
        proptest::option::of(object_id()),
    )
        .prop_map(|(id, name, vessel)| Product {
            id: ObjectId::from(id),
            name,
            vessel,
        })
}

fn plan() -> impl Strategy<Value = Plan> {
    proptest::collection::vec(
        (
            0usize..8,
            proptest::collection::vec(product(), 0..3),
            proptest::collection::vec(primitive(), 0..10),
        )
            .prop_map(|(step, makes, primitives)| StepPlan {
                step,
                description: String::new(),
                makes,
                primitives,
            }),
        0..6,
    )
    .prop_map(|steps| Plan { steps })
}

/// One place per object (by construction), and everything else agrees with it.
fn check_world(world: &WorldState) -> Result<(), TestCaseError> {
    for hand in retask::transfer::executor::Hand::BOTH {
        if let Some(held) = world.agent.hands.get(hand) {
            let object = world.objects.get(held);
            prop_assert!(object.is_some(), "{held} is held but does not exist");
            prop_assert_eq!(&object.unwrap().place, &Place::Held(hand));
        }
    }
    for (id, object) in &world.objects {
        if let Place::Held(hand) = object.place {
            prop_assert_eq!(world.agent.hands.get(hand), Some(id), "{} is held", id);
        }
        if let Some(carrier) = object.place.carrier() {
            prop_assert!(
                world.objects.contains_key(carrier),
                "{id} on unknown {carrier}"
            );
        }
        let chain = world.carriers(id);
        prop_assert!(chain.len() < world.objects.len().max(1), "{id}: cycle");
        prop_assert!(chain.iter().all(|(c, _)| *c != id), "{id} carries itself");
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn scene_problems_never_panic_and_sound_scenes_keep_their_edges(scene in scene()) {
        let problems = scene.problems();
        let world = retask::transfer::executor::execute(&scene, &Plan::default()).initial;
        check_world(&world)?;
        if problems.is_empty() {
            for edge in &scene.edges {
                let placed = &world.objects[edge.placed()];
                prop_assert_eq!(placed.place.carrier().map(|c| c.as_str()), Some(edge.carrier()));
            }
        }
        for problem in &problems {
            prop_assert!(problem.pointer.starts_with("/nodes/") || problem.pointer.starts_with("/edges/"));
        }
    }

    #[test]
    fn task_validation_never_panics(
        source_sequence in proptest::collection::vec("[a-z ]{0,6}", 0..4),
        source_scene in scene(),
        target_scene in scene(),
    ) {
        let task = TransferTask { id: None, source_sequence, source_scene, target_scene };
        let verdict = task.validate();
        let text = serde_json::to_string(&task).unwrap();
        let back: TransferTask = serde_json::from_str(&text).unwrap();
        prop_assert_eq!(back.validate(), verdict.clone());
        if let Err(problems) = verdict {
            prop_assert!(!problems.is_empty());
            prop_assert!(problems.iter().all(|p| p.pointer.starts_with('/')));
        }
    }

    #[test]
    fn the_executor_never_panics_and_keeps_its_invariants(scene in scene(), plan in plan()) {
        let _ = plan.problems(&scene);
        let execution = execute(&scene, &plan);
        prop_assert_eq!(&execute(&scene, &plan), &execution, "not deterministic");
        check_world(&execution.initial)?;
        let states = execution.replay();
        for (_, world) in &states {
            check_world(world)?;
        }
        // The replayed agent is the recorded one.
        let recorded: Vec<_> = execution.steps.iter().flat_map(|s| &s.primitives).map(|p| &p.agent).collect();
        let replayed: Vec<_> = states.iter().filter(|(p, _)| p.primitive.is_some()).map(|(_, w)| &w.agent).collect();
        prop_assert_eq!(recorded, replayed);
        // Outcomes, findings and changes agree.
        for run in execution.steps.iter().flat_map(|s| &s.primitives) {
            match run.outcome {
                Outcome::Done => prop_assert!(run.finding.is_none()),
                Outcome::Redundant => {
                    prop_assert_eq!(run.finding.as_ref().map(|f| f.kind), Some(FindingKind::AdditionalStep));
                    prop_assert!(run.changes.is_empty());
                }
                Outcome::Failed => {
                    prop_assert!(run.finding.as_ref().is_some_and(|f| f.kind.is_failure()));
                    prop_assert!(run.changes.is_empty());
                }
            }
        }
        for step in &execution.steps {
            prop_assert_eq!(step.executable, !step.findings().any(|f| f.kind.is_failure()));
        }
        prop_assert_eq!(execution.executable_steps, execution.steps.iter().filter(|s| s.executable).count());
        prop_assert_eq!(execution.executable, execution.failures().next().is_none());
        // Products never take a scene id, and stay marked as made.
        if let Some((_, last)) = states.last() {
            for (id, object) in &last.objects {
                let in_scene = scene.node(id).is_some();
                prop_assert_eq!(object.origin == Origin::Scene, in_scene, "{}", id);
            }
        }
        let _ = serde_json::to_string(&execution).unwrap();
    }
}
