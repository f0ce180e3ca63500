//! The symbolic executor on hand-written kitchens: correct plans pass, and every precondition
//! fails with the right kind, step and primitive (one table row each).

use retask::transfer::executor::{
    execute, Execution, FindingKind, Outcome, Place, Position, Simulation,
};
use retask::transfer::{Plan, Primitive, Scene, StepPlan};
use serde_json::json;

/// A kitchen: ids end in `_1` so that hints ("did you mean egg_1?") can be tested.
fn kitchen() -> Scene {
    serde_json::from_value(json!({
        "nodes": [
            {"id": "counter_1", "name": "counter", "category": "furniture"},
            {"id": "table_1", "name": "table", "category": "furniture"},
            {"id": "stove_1", "name": "stove", "category": "appliance", "initial_state": "off"},
            {"id": "fridge_1", "name": "fridge", "category": "appliance", "initial_state": "on"},
            {"id": "cabinet_1", "name": "cabinet", "category": "furniture", "initial_state": "closed"},
            {"id": "drawer_1", "name": "drawer", "category": "furniture", "initial_state": "closed"},
            {"id": "sink_1", "name": "sink", "category": "furniture"},
            {"id": "egg_1", "name": "egg", "category": "ingredient", "initial_state": "raw"},
            {"id": "milk_1", "name": "milk", "category": "ingredient", "initial_state": "packaged"},
            {"id": "ham_1", "name": "ham", "category": "ingredient"},
            {"id": "bread_1", "name": "bread", "category": "ingredient"},
            {"id": "tomato_1", "name": "tomato", "category": "ingredient"},
            {"id": "oil_1", "name": "olive oil", "category": "ingredient"},
            {"id": "salt_1", "name": "salt", "category": "ingredient"},
            {"id": "jar_1", "name": "jar", "category": "container"},
            {"id": "frying_pan_1", "name": "frying pan", "category": "tool"},
            {"id": "knife_1", "name": "knife", "category": "tool"},
            {"id": "spoon_1", "name": "spoon", "category": "tool"},
            {"id": "cutting_board_1", "name": "cutting board", "category": "tool"},
            {"id": "kettle_1", "name": "kettle", "category": "appliance", "initial_state": "off"},
            {"id": "blender_1", "name": "blender", "category": "appliance", "initial_state": "off"},
            {"id": "bowl_1", "name": "bowl", "category": "container"},
            {"id": "plate_1", "name": "plate", "category": "container"},
            {"id": "mug_1", "name": "mug", "category": "container"}
        ],
        "edges": [
            {"from": "egg_1", "relation": "in", "to": "fridge_1"},
            {"from": "milk_1", "relation": "in", "to": "fridge_1"},
            {"from": "ham_1", "relation": "in", "to": "fridge_1"},
            {"from": "frying_pan_1", "relation": "in", "to": "cabinet_1"},
            {"from": "knife_1", "relation": "in", "to": "drawer_1"},
            {"from": "spoon_1", "relation": "in", "to": "drawer_1"},
            {"from": "cutting_board_1", "relation": "on", "to": "counter_1"},
            {"from": "tomato_1", "relation": "on", "to": "cutting_board_1"},
            {"from": "bread_1", "relation": "on", "to": "counter_1"},
            {"from": "oil_1", "relation": "on", "to": "counter_1"},
            {"from": "jar_1", "relation": "on", "to": "counter_1"},
            {"from": "jar_1", "relation": "holds", "to": "salt_1"},
            {"from": "kettle_1", "relation": "on", "to": "counter_1"},
            {"from": "blender_1", "relation": "on", "to": "counter_1"},
            {"from": "bowl_1", "relation": "on", "to": "counter_1"},
            {"from": "plate_1", "relation": "on", "to": "table_1"},
            {"from": "mug_1", "relation": "on", "to": "table_1"}
        ]
    }))
    .unwrap()
}

/// A plan from steps written in the paper's notation.
fn plan(steps: &[&[&str]]) -> Plan {
    Plan {
        steps: steps
            .iter()
            .enumerate()
            .map(|(i, primitives)| StepPlan {
                step: i,
                description: format!("step {}", i + 1),
                makes: Vec::new(),
                primitives: primitives
                    .iter()
                    .map(|p| p.parse::<Primitive>().unwrap())
                    .collect(),
            })
            .collect(),
    }
}

fn assert_clean(execution: &Execution) {
    let findings: Vec<String> = execution.findings().map(ToString::to_string).collect();
    assert!(
        execution.executable && findings.is_empty(),
        "{execution}\n{findings:#?}"
    );
    assert_eq!(execution.executable_share(), Some(1.0));
}

#[test]
fn frying_an_egg_executes() {
    let scene = kitchen();
    let execution = execute(
        &scene,
        &plan(&[
            &[
                "move(cabinet_1)",
                "interact(cabinet_1, open)",
                "take(frying_pan_1)",
                "move(stove_1)",
                "drop(frying_pan_1, on, stove_1)",
            ],
            &["interact(stove_1, switch_on)"],
            &[
                "move(fridge_1)",
                "interact(fridge_1, open)",
                "take(egg_1)",
                "interact(fridge_1, close)",
            ],
            &[
                "move(stove_1)",
                "interact(egg_1, crack)",
                "drop(egg_1, in, frying_pan_1)",
            ],
            &["interact(egg_1, fry)"],
            // The egg goes onto the plate straight out of the held pan.
            &[
                "take(frying_pan_1)",
                "move(plate_1)",
                "drop(egg_1, on, plate_1)",
            ],
        ]),
    );
    assert_clean(&execution);
    let (_, last) = execution.replay().pop().unwrap();
    let egg = &last.objects["egg_1"];
    assert_eq!(egg.place, Place::On("plate_1".into()));
    assert_eq!(egg.states, ["raw", "cracked", "fried"]);
    assert_eq!(last.objects["stove_1"].on, Some(true));
    assert_eq!(last.objects["fridge_1"].open, Some(false));
    assert_eq!(last.agent.hands.right.as_deref(), Some("frying_pan_1"));
}

#[test]
fn boiling_water_in_a_kettle_makes_and_uses_a_product() {
    let scene = kitchen();
    let mut plan = plan(&[
        &[
            "move(kettle_1)",
            "take(kettle_1)",
            "move(sink_1)",
            "interact(kettle_1, fill)",
        ],
        &[
            "move(counter_1)",
            "drop(kettle_1, on, counter_1)",
            "interact(kettle_1, switch_on)",
            "interact(boiled_water, boil)",
        ],
        &[
            "take(kettle_1)",
            "move(mug_1)",
            "drop(boiled_water, in, mug_1)",
        ],
    ]);
    plan.steps[1].makes = serde_json::from_value(
        json!([{"id": "boiled_water", "name": "boiled water", "in": "kettle_1"}]),
    )
    .unwrap();
    let execution = execute(&scene, &plan);
    assert_clean(&execution);
    assert_eq!(execution.steps[1].made.len(), 1);
    let (_, last) = execution.replay().pop().unwrap();
    let water = &last.objects["boiled_water"];
    assert_eq!(water.place, Place::In("mug_1".into()));
    assert_eq!(
        water.origin,
        retask::transfer::executor::Origin::Made { step: 1 }
    );
    assert_eq!(water.states, ["boiled"]);
    assert_eq!(
        last.objects["kettle_1"].origin,
        retask::transfer::executor::Origin::Scene
    );
}

#[test]
fn a_ham_sandwich_executes() {
    let scene = kitchen();
    let execution = execute(
        &scene,
        &plan(&[
            &[
                "move(drawer_1)",
                "interact(drawer_1, open)",
                "take(knife_1)",
            ],
            &["move(bread_1)", "interact(bread_1, slice)"],
            &["move(fridge_1)", "interact(fridge_1, open)", "take(ham_1)"],
            &["move(bread_1)", "drop(ham_1, on, bread_1)"],
            &[
                "take(bread_1)",
                "move(plate_1)",
                "drop(bread_1, on, plate_1)",
            ],
        ]),
    );
    assert_clean(&execution);
    let (_, last) = execution.replay().pop().unwrap();
    // The ham travelled with the bread it lies on.
    assert_eq!(last.objects["ham_1"].place, Place::On("bread_1".into()));
    assert_eq!(last.objects["bread_1"].place, Place::On("plate_1".into()));
    assert!(last.near("ham_1"));
}

#[test]
fn dough_is_made_in_its_bowl_and_used_by_later_steps() {
    let scene = kitchen();
    let mut plan = plan(&[
        // The making step may already handle its product.
        &["move(bowl_1)", "interact(dough, knead)"],
        &["take(dough)", "move(table_1)", "drop(dough, on, table_1)"],
        // A product made without `in` appears on the place the agent is near.
        &["take(batter)"],
    ]);
    plan.steps[0].makes =
        serde_json::from_value(json!([{"id": "dough", "name": "dough", "in": "bowl_1"}])).unwrap();
    plan.steps[2].makes =
        serde_json::from_value(json!([{"id": "batter", "name": "batter"}])).unwrap();
    let execution = execute(&scene, &plan);
    assert_clean(&execution);
    let states = execution.replay();
    let start_of_step_3 = states
        .iter()
        .find(|(p, _)| p.step == 2 && p.primitive.is_none())
        .unwrap();
    assert_eq!(
        start_of_step_3.1.objects["batter"].place,
        Place::On("table_1".into())
    );
}

/// One failure case: a plan, and the first failure's kind, position (1-based step and
/// primitive) and a part of its message.
struct Case {
    name: &'static str,
    steps: &'static [&'static [&'static str]],
    kind: FindingKind,
    step: usize,
    primitive: usize,
    message: &'static str,
}

const FAILURES: &[Case] = &[
    Case {
        name: "take an unknown id, with a hint",
        steps: &[&["move(counter_1)", "take(egg)"]],
        kind: FindingKind::UnknownObject,
        step: 1,
        primitive: 2,
        message: "did you mean egg_1?",
    },
    Case {
        name: "move to an unknown id",
        steps: &[&["move(garage_9)"]],
        kind: FindingKind::UnknownObject,
        step: 1,
        primitive: 1,
        message: "garage_9 is not an object of the target scene",
    },
    Case {
        name: "take something fixed",
        steps: &[&["move(counter_1)", "take(counter_1)"]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 2,
        message: "counter_1 (counter) cannot be carried",
    },
    Case {
        name: "take without moving there",
        steps: &[&["take(bread_1)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 1,
        message: "you have not moved anywhere yet, so bread_1 is out of reach; move(bread_1) first",
    },
    Case {
        name: "take from elsewhere",
        steps: &[&["move(table_1)"], &["take(bread_1)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 2,
        primitive: 1,
        message: "you are at table_1, not near bread_1; move(bread_1) first",
    },
    Case {
        name: "take out of a closed fridge",
        steps: &[&["move(fridge_1)", "take(egg_1)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "egg_1 is inside fridge_1, which is closed; interact(fridge_1, open) first",
    },
    Case {
        name: "take with both hands full",
        steps: &[&[
            "move(counter_1)",
            "take(bread_1)",
            "take(bowl_1)",
            "take(oil_1)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 4,
        message: "both hands are full (bread_1 and bowl_1); drop one of them first",
    },
    Case {
        name: "drop what is not held",
        steps: &[&["move(counter_1)", "drop(bread_1, in, bowl_1)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "you are not holding bread_1; take(bread_1) first",
    },
    Case {
        name: "drop onto something out of reach",
        steps: &[
            &["move(bread_1)", "take(bread_1)"],
            &["drop(bread_1, on, plate_1)"],
        ],
        kind: FindingKind::UnmetPrecondition,
        step: 2,
        primitive: 1,
        message: "move(plate_1) first",
    },
    Case {
        name: "drop into a closed fridge",
        steps: &[&[
            "move(bread_1)",
            "take(bread_1)",
            "move(fridge_1)",
            "drop(bread_1, in, fridge_1)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 4,
        message: "fridge_1 is closed; interact(fridge_1, open) first",
    },
    Case {
        name: "drop into something without an inside",
        steps: &[&[
            "move(bread_1)",
            "take(bread_1)",
            "drop(bread_1, in, counter_1)",
        ]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 3,
        message:
            "counter_1 (counter) has no inside to put things in; use drop(bread_1, on, counter_1)",
    },
    Case {
        name: "drop into itself",
        steps: &[&["move(bowl_1)", "take(bowl_1)", "drop(bowl_1, in, bowl_1)"]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 3,
        message: "bowl_1 cannot be put in itself",
    },
    Case {
        name: "drop onto what it carries",
        steps: &[&[
            "move(cutting_board_1)",
            "take(cutting_board_1)",
            "drop(cutting_board_1, on, tomato_1)",
        ]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 3,
        message: "tomato_1 is in or on cutting_board_1",
    },
    Case {
        name: "open what does not open",
        steps: &[&["move(plate_1)", "interact(plate_1, open)"]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 2,
        message: "open needs something that opens, and plate_1 (plate) is not",
    },
    Case {
        name: "switch what has no switch",
        steps: &[&["move(bowl_1)", "interact(bowl_1, switch_on)"]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 2,
        message: "something with a switch",
    },
    Case {
        name: "open from afar",
        steps: &[&["interact(fridge_1, open)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 1,
        message: "move(fridge_1) first",
    },
    Case {
        name: "open with both hands full",
        steps: &[&[
            "move(counter_1)",
            "take(bread_1)",
            "take(bowl_1)",
            "move(fridge_1)",
            "interact(fridge_1, open)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 5,
        message: "both hands are full",
    },
    Case {
        name: "switch on from afar",
        steps: &[&["move(counter_1)", "interact(stove_1, switch_on)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "you are at counter_1, not near stove_1; move(stove_1) first",
    },
    Case {
        name: "cut without a knife in hand",
        steps: &[&["move(tomato_1)", "interact(tomato_1, chop)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "chop needs a knife, scissors or a slicer in hand; take(knife_1) first",
    },
    Case {
        name: "cut what is not food",
        steps: &[&["move(bowl_1)", "interact(bowl_1, cut)"]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 2,
        message: "cut needs food, and bowl_1 (bowl) is not",
    },
    Case {
        name: "stir without a spoon",
        steps: &[&["move(bowl_1)", "interact(bowl_1, stir)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "take(spoon_1) first",
    },
    Case {
        name: "cook off the heat",
        steps: &[&[
            "move(fridge_1)",
            "interact(fridge_1, open)",
            "take(egg_1)",
            "interact(egg_1, fry)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 4,
        message: "to fry egg_1 it must be on or in a heat source that is on",
    },
    Case {
        name: "cook on a stove that is off",
        steps: &[&[
            "move(bread_1)",
            "take(bread_1)",
            "move(stove_1)",
            "drop(bread_1, on, stove_1)",
            "interact(bread_1, toast)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 5,
        message: "stove_1 is off; interact(stove_1, switch_on) first",
    },
    Case {
        name: "blend outside the blender",
        steps: &[&["move(tomato_1)", "interact(tomato_1, blend)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "put it in blender_1 first",
    },
    Case {
        name: "blend in a blender that is off",
        steps: &[&[
            "move(tomato_1)",
            "take(tomato_1)",
            "drop(tomato_1, in, blender_1)",
            "interact(tomato_1, blend)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 4,
        message: "blender_1 is off",
    },
    Case {
        name: "pour what is not in hand",
        steps: &[&["move(oil_1)", "interact(oil_1, pour)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "pour needs oil_1 in hand; take(oil_1) first",
    },
    Case {
        name: "pour from a closed package",
        steps: &[&[
            "move(fridge_1)",
            "interact(fridge_1, open)",
            "take(milk_1)",
            "interact(milk_1, pour)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 4,
        message: "milk_1 is closed; interact(milk_1, open) first",
    },
    Case {
        name: "fill away from the sink",
        steps: &[&[
            "move(kettle_1)",
            "take(kettle_1)",
            "interact(kettle_1, fill)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 3,
        message: "bring kettle_1 to sink_1 (move(sink_1)) first",
    },
    Case {
        name: "fill what has no inside",
        steps: &[&["move(counter_1)", "interact(counter_1, fill)"]],
        kind: FindingKind::Affordance,
        step: 1,
        primitive: 2,
        message: "fill needs something with an inside",
    },
    Case {
        name: "season without the seasoning in hand",
        steps: &[&["move(bread_1)", "interact(bread_1, season)"]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 2,
        message: "season needs the seasoning in hand",
    },
    Case {
        name: "crack an egg that is not in hand",
        steps: &[&[
            "move(fridge_1)",
            "interact(fridge_1, open)",
            "interact(egg_1, crack)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 3,
        message: "crack needs egg_1 in hand",
    },
    Case {
        name: "knead with both hands full",
        steps: &[&[
            "move(counter_1)",
            "take(bowl_1)",
            "take(oil_1)",
            "interact(bread_1, knead)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 4,
        message: "both hands are full",
    },
    Case {
        name: "cut inside a closed fridge",
        steps: &[&[
            "move(drawer_1)",
            "interact(drawer_1, open)",
            "take(knife_1)",
            "move(fridge_1)",
            "interact(ham_1, slice)",
        ]],
        kind: FindingKind::UnmetPrecondition,
        step: 1,
        primitive: 5,
        message: "ham_1 is inside fridge_1, which is closed",
    },
    Case {
        name: "wrong order: the fridge was closed again before taking",
        steps: &[
            &["move(fridge_1)", "interact(fridge_1, open)"],
            &["interact(fridge_1, close)"],
            &["take(egg_1)"],
        ],
        kind: FindingKind::WrongOrder,
        step: 3,
        primitive: 1,
        message: "(this held until step 2, primitive 1 interact(fridge_1, close))",
    },
    Case {
        name: "wrong order: the agent walked away",
        steps: &[&["move(counter_1)", "move(table_1)", "take(bread_1)"]],
        kind: FindingKind::WrongOrder,
        step: 1,
        primitive: 3,
        message: "move(bread_1) first (this held until step 1, primitive 2 move(table_1))",
    },
    Case {
        name: "wrong order: the bread was put down before it was carried over",
        steps: &[&[
            "move(bread_1)",
            "take(bread_1)",
            "drop(bread_1, in, bowl_1)",
            "move(plate_1)",
            "drop(bread_1, on, plate_1)",
        ]],
        kind: FindingKind::WrongOrder,
        step: 1,
        primitive: 5,
        message: "take(bread_1) first (this held until step 1, primitive 3",
    },
    Case {
        name: "wrong order: the knife was put back before cutting",
        steps: &[&[
            "move(drawer_1)",
            "interact(drawer_1, open)",
            "take(knife_1)",
            "drop(knife_1, in, drawer_1)",
            "move(tomato_1)",
            "interact(tomato_1, cut)",
        ]],
        kind: FindingKind::WrongOrder,
        step: 1,
        primitive: 6,
        message: "take(knife_1) first (this held until step 1, primitive 4",
    },
    Case {
        name: "wrong order: the stove was switched off before frying",
        steps: &[&[
            "move(bread_1)",
            "take(bread_1)",
            "move(stove_1)",
            "drop(bread_1, on, stove_1)",
            "interact(stove_1, switch_on)",
            "interact(stove_1, switch_off)",
            "interact(bread_1, toast)",
        ]],
        kind: FindingKind::WrongOrder,
        step: 1,
        primitive: 7,
        message: "stove_1 is off",
    },
];

#[test]
fn each_precondition_fails_with_its_kind_step_and_primitive() {
    let scene = kitchen();
    for case in FAILURES {
        let execution = execute(&scene, &plan(case.steps));
        let first = execution
            .first_failure()
            .unwrap_or_else(|| panic!("{}: no failure\n{execution}", case.name));
        assert_eq!(
            (first.kind, first.at),
            (
                case.kind,
                Position {
                    step: case.step - 1,
                    primitive: Some(case.primitive - 1)
                }
            ),
            "{}: {first}",
            case.name
        );
        assert!(
            first.message.contains(case.message),
            "{}: `{}` does not say `{}`",
            case.name,
            first.message,
            case.message
        );
        assert_eq!(
            first.kind == FindingKind::WrongOrder,
            first.undone_at.is_some(),
            "{}",
            case.name
        );
        assert!(!execution.executable, "{}", case.name);
        let step = &execution.steps[case.step - 1];
        assert!(!step.executable, "{}", case.name);
        assert_eq!(
            step.primitives[case.primitive - 1].outcome,
            Outcome::Failed,
            "{}",
            case.name
        );
    }
}

#[test]
fn a_missing_tool_heat_or_water_in_the_scene_is_an_affordance_failure() {
    let scene: Scene = serde_json::from_value(json!({
        "nodes": [
            {"id": "table", "name": "table", "category": "furniture"},
            {"id": "carrot", "name": "carrot", "category": "ingredient"},
            {"id": "bowl", "name": "bowl", "category": "container"}
        ],
        "edges": [
            {"from": "carrot", "relation": "on", "to": "table"},
            {"from": "bowl", "relation": "on", "to": "table"}
        ]
    }))
    .unwrap();
    for (primitive, says) in [
        (
            "interact(carrot, cut)",
            "nothing in this scene can cut carrot",
        ),
        (
            "interact(carrot, boil)",
            "nothing in this scene can boil carrot",
        ),
        (
            "interact(bowl, fill)",
            "this scene has no sink, tap or water",
        ),
    ] {
        let execution = execute(&scene, &plan(&[&["move(table)", primitive]]));
        let first = execution.first_failure().unwrap();
        assert_eq!(first.kind, FindingKind::Affordance, "{first}");
        assert!(first.message.contains(says), "{first}");
    }
}

#[test]
fn effects_that_already_hold_are_warnings_not_failures() {
    let scene = kitchen();
    let execution = execute(
        &scene,
        &plan(&[
            &["move(counter_1)", "move(bread_1)"],
            &["interact(stove_1, switch_off)"],
            &[
                "drop(bread_1, on, counter_1)",
                "take(bread_1)",
                "take(bread_1)",
            ],
            &[
                "move(fridge_1)",
                "interact(fridge_1, open)",
                "interact(fridge_1, open)",
            ],
            &["move(bread_1)"],
        ]),
    );
    assert!(execution.executable, "{execution}");
    let warnings: Vec<(Position, &str)> = execution
        .warnings()
        .map(|w| (w.at, w.message.as_str()))
        .collect();
    let at = |step: usize, primitive: usize| Position {
        step,
        primitive: Some(primitive),
    };
    assert_eq!(
        warnings,
        [
            (at(0, 1), "you are already near bread_1 (at counter_1)"),
            // Before it moved anywhere the agent still reaches nothing, but the stove is off.
            (at(1, 0), "stove_1 is already off"),
            (at(2, 0), "bread_1 is already on counter_1"),
            (at(2, 2), "you are already holding bread_1"),
            (at(3, 2), "fridge_1 is already open"),
            (
                at(4, 0),
                "bread_1 is already in your hands; no need to move to it"
            ),
        ]
    );
    assert!(execution
        .warnings()
        .all(|w| w.kind == FindingKind::AdditionalStep));
    let redundant = execution
        .steps
        .iter()
        .flat_map(|s| &s.primitives)
        .filter(|p| p.outcome == Outcome::Redundant)
        .count();
    assert_eq!(redundant, 6);
}

#[test]
fn execution_continues_after_a_failure_and_counts_executable_steps() {
    let scene = kitchen();
    let execution = execute(
        &scene,
        &plan(&[
            &["move(bread_1)", "take(bread_1)"],
            // Fails: the fridge is closed. The failed take changes nothing ...
            &["move(fridge_1)", "take(egg_1)"],
            // ... so the egg is not held here either.
            &["drop(egg_1, on, counter_1)"],
            &["move(plate_1)", "drop(bread_1, on, plate_1)"],
        ]),
    );
    let failed: Vec<usize> = execution
        .steps
        .iter()
        .filter(|s| !s.executable)
        .map(|s| s.step)
        .collect();
    assert_eq!(failed, [1, 2]);
    assert_eq!(execution.executable_steps, 2);
    assert_eq!(execution.executable_share(), Some(0.5));
    assert_eq!(execution.failures().count(), 2);
    assert_eq!(
        execution.first_failure().unwrap().to_string(),
        "step 2, primitive 2 take(egg_1): egg_1 is inside fridge_1, which is closed; \
         interact(fridge_1, open) first"
    );
    let text = execution.to_string();
    assert!(text.starts_with("executable: 2 of 4 steps"), "{text}");
    assert!(
        text.contains("[unmet precondition] step 3, primitive 1"),
        "{text}"
    );
}

#[test]
fn products_that_cannot_be_made_are_findings_of_their_step() {
    let scene = kitchen();
    let mut plan = plan(&[&["interact(sauce, stir)"], &[], &[], &[]]);
    let makes = |value| serde_json::from_value(value).unwrap();
    plan.steps[1].makes = makes(json!([{"id": "sauce", "name": "sauce", "in": "bowl_1"}]));
    plan.steps[2].makes = makes(json!([
        {"id": "egg_1", "name": "egg"},
        {"id": "sauce", "name": "more sauce"}
    ]));
    plan.steps[3].makes = makes(json!([{"id": "gravy", "name": "gravy", "in": "gravy_boat"}]));
    let execution = execute(&scene, &plan);
    let findings: Vec<(FindingKind, Position, &str)> = execution
        .findings()
        .map(|f| (f.kind, f.at, f.message.as_str()))
        .collect();
    let start = |step| Position {
        step,
        primitive: None,
    };
    assert_eq!(findings.len(), 4, "{execution}");
    assert_eq!(findings[0].0, FindingKind::UnmetPrecondition);
    assert_eq!(findings[0].1.primitive, Some(0));
    assert!(
        findings[0].2.contains("sauce is made by step 2"),
        "{execution}"
    );
    assert_eq!(
        (findings[1].0, findings[1].1),
        (FindingKind::InvalidProduct, start(2))
    );
    assert!(findings[1].2.contains("already the id of the scene's egg"));
    assert_eq!(
        (findings[2].0, findings[2].1),
        (FindingKind::InvalidProduct, start(2))
    );
    assert!(findings[2].2.contains("made twice"));
    assert_eq!(
        (findings[3].0, findings[3].1),
        (FindingKind::UnknownObject, start(3))
    );
    // The scene's egg is untouched; the product with an unknown vessel is made anyway.
    let (_, last) = execution.replay().pop().unwrap();
    assert_eq!(last.objects["egg_1"].name, "egg");
    assert_eq!(last.objects["gravy"].place, Place::Free);
    assert_eq!(
        execution
            .steps
            .iter()
            .map(|s| s.executable)
            .collect::<Vec<_>>(),
        [false, true, false, false]
    );
}

#[test]
fn hand_written_scenes_without_categories_or_known_names_still_execute() {
    // No categories at all, and only `worktop` is in the name table.
    let scene: Scene = serde_json::from_value(json!({
        "nodes": [
            {"id": "Worktop", "name": "worktop"},
            {"id": "obj-7", "name": "santoku"},
            {"id": "obj-8", "name": "kohlrabi"},
            {"id": "obj-9", "name": "zapper"}
        ],
        "edges": [
            {"from": "obj-7", "relation": "on", "to": "Worktop"},
            {"from": "obj-8", "relation": "on", "to": "Worktop"},
            {"from": "obj-9", "relation": "on", "to": "Worktop"}
        ]
    }))
    .unwrap();
    let execution = execute(
        &scene,
        &plan(&[&[
            "move(Worktop)",
            "take(obj-7)",
            "interact(obj-8, cut)",
            "interact(obj-9, switch_on)",
            "drop(obj-7, on, Worktop)",
            "take(obj-8)",
            "drop(obj-8, in, obj-9)",
            "interact(obj-8, cook)",
        ]]),
    );
    assert_clean(&execution);
}

#[test]
fn the_trace_replays_to_the_recorded_agent_and_serialises() {
    let scene = kitchen();
    let plan = plan(&[
        &[
            "move(drawer_1)",
            "interact(drawer_1, open)",
            "take(knife_1)",
        ],
        &[
            "move(tomato_1)",
            "interact(tomato_1, dice)",
            "interact(tomato_1, fry)",
        ],
    ]);
    let execution = execute(&scene, &plan);
    let replayed = execution.replay();
    let recorded: Vec<_> = execution
        .steps
        .iter()
        .flat_map(|s| s.primitives.iter().map(|p| &p.agent))
        .collect();
    let after_primitives: Vec<_> = replayed
        .iter()
        .filter(|(p, _)| p.primitive.is_some())
        .map(|(_, w)| &w.agent)
        .collect();
    assert_eq!(after_primitives, recorded);
    let value = serde_json::to_value(&execution).unwrap();
    let back: Execution = serde_json::from_value(value.clone()).unwrap();
    assert_eq!(back, execution);
    // The schema describes the document.
    let schema = retask::engine::json::schema_of::<Execution>();
    let validator = jsonschema::validator_for(&schema).unwrap();
    assert!(validator.is_valid(&value));
    assert_eq!(
        value["steps"][1]["primitives"][2]["finding"]["kind"],
        "unmet_precondition"
    );
}

#[test]
fn a_simulation_runs_step_by_step_like_execute() {
    let scene = kitchen();
    let plan = plan(&[
        &["move(fridge_1)", "interact(fridge_1, open)", "take(milk_1)"],
        &[
            "interact(milk_1, open)",
            "move(bowl_1)",
            "interact(milk_1, pour)",
        ],
    ]);
    let mut simulation = Simulation::new(&scene);
    for step in &plan.steps {
        let run = simulation.run_step(step);
        assert!(run.executable, "{run:?}");
    }
    assert!(simulation.world().held("milk_1"));
    assert_eq!(simulation.finish(), execute(&scene, &plan));
}

#[test]
fn every_dataset_target_scene_runs_and_keeps_its_placements() {
    let dataset = retask::data::Dataset::load_default().unwrap();
    let mut fridges = 0;
    for pair in &dataset.pairs {
        let scene = Scene::from(&pair.target_scene).initial_only();
        // Visit every object and try to take it: nothing may panic, and the initial world
        // has every edge of the (sound) scene.
        let steps: Vec<StepPlan> = scene
            .nodes
            .iter()
            .enumerate()
            .map(|(i, node)| StepPlan {
                step: i,
                description: node.name.clone(),
                makes: Vec::new(),
                primitives: vec![
                    Primitive::move_to(node.id.as_str()),
                    Primitive::take(node.id.as_str()),
                ],
            })
            .collect();
        let execution = execute(&scene, &Plan { steps });
        for edge in &scene.edges {
            let place = &execution.initial.objects[edge.placed()].place;
            assert_eq!(
                place.carrier().map(|c| c.as_str()),
                Some(edge.carrier()),
                "{}: {edge:?}",
                pair.pair_id
            );
        }
        for node in &scene.nodes {
            let a = &execution.affordances[node.id.as_str()];
            match node.name.as_str() {
                "fridge" => {
                    fridges += 1;
                    assert_eq!(a.opens, Some(false));
                    assert!(!a.portable);
                }
                "counter" | "table" | "stove" | "sink" => assert!(!a.portable, "{}", node.name),
                "knife" => assert!(a.has_tool(retask::transfer::executor::ToolClass::Cutting)),
                _ => {}
            }
        }
    }
    assert!(fridges > 100);
}
