//! The rule judge, the activity judgements and the rule baseline on hand-made sequences over a
//! real pair of the dataset: for each criterion a sequence that passes and one that fails for
//! the reason the criterion names.

use retask::data::{Dataset, EvalPair};
use retask::eval::activity::{feasibility, matches_reference};
use retask::eval::baseline;
use retask::eval::judge::Judge;
use retask::transfer::executor::execute;
use retask::transfer::plan::{Action, Plan, Primitive, StepPlan};
use retask::transfer::stages::{CoreActivity, Decision, TargetSequence, TargetStep};
use retask::transfer::task::TransferTask;
use std::collections::BTreeMap;
use std::sync::OnceLock;

/// "Make deep fried dish": potatoes and squid rings fried in a pan; at level 100 every source
/// object is in the target.
const PAIR: &str = "002c3b5c-ed86-4af3-99a1-4b497b7c8a86@100";

fn dataset() -> &'static Dataset {
    static DATA: OnceLock<Dataset> = OnceLock::new();
    DATA.get_or_init(|| Dataset::load_default().expect("the committed dataset loads"))
}

/// The pair, with three objects added to its target: since dataset v2 a target keeps only its
/// base kitchen's own fixtures (this one has no stove), and products made before the video
/// (`mixture`) and the second seafood (`shrimp`) are no longer sampled into it. Each test below
/// needs a kitchen where the deep-fried dish can be made, and a substitute for the squid, so
/// the scene is fixed here rather than taken from whatever the builder samples.
fn pair() -> EvalPair {
    use retask::data::scene::{Edge, ObjectCategory, ObjectNode, Relation};
    let mut pair = dataset().pair(PAIR).expect("pair exists").clone();
    let node = |id: &str, category, state: &str| ObjectNode {
        id: id.into(),
        name: id.into(),
        category,
        initial_state: state.into(),
        final_state: None,
    };
    let scene = &mut pair.target_scene;
    for (id, category, state) in [
        ("stove", ObjectCategory::Appliance, "off"),
        ("shrimp", ObjectCategory::Ingredient, "raw"),
        ("mixture", ObjectCategory::Product, "prepared"),
    ] {
        assert!(
            scene.nodes.iter().all(|n| n.id != id),
            "{PAIR}'s target has {id} now: drop it from the additions"
        );
        scene.nodes.push(node(id, category, state));
    }
    scene.edges.push(Edge {
        from: "shrimp".into(),
        relation: Relation::In,
        to: "fridge".into(),
    });
    pair
}

/// The pair with the named objects removed from its target scene.
fn without(names: &[&str]) -> (EvalPair, TransferTask) {
    let mut pair = pair();
    pair.target_scene
        .nodes
        .retain(|n| !names.contains(&n.name.as_str()));
    let ids: Vec<String> = pair
        .target_scene
        .nodes
        .iter()
        .map(|n| n.id.clone())
        .collect();
    pair.target_scene
        .edges
        .retain(|e| ids.contains(&e.from) && ids.contains(&e.to));
    let task = TransferTask::from_eval_pair(dataset(), &pair).expect("still a valid task");
    (pair, task)
}

fn step(text: &str, objects: &[&str]) -> TargetStep {
    TargetStep {
        source: None,
        decision: Decision::Modify,
        text: text.to_owned(),
        objects: objects.iter().map(|s| s.to_string()).collect(),
        makes: Vec::new(),
    }
}

/// A sequence a careful reader accepts: every role filled with an object the kitchen has.
fn good_sequence() -> TargetSequence {
    TargetSequence {
        steps: vec![
            step(
                "Peel and chop the potatoes",
                &["potato", "knife", "cutting_board"],
            ),
            step("Coat the squid rings in flour", &["squid", "flour", "bowl"]),
            step(
                "Heat oil in the frying pan on the stove",
                &["oil", "frying_pan", "stove"],
            ),
            step(
                "Fry the potatoes and the squid",
                &["potato", "squid", "frying_pan"],
            ),
        ],
    }
}

fn verdict(
    pair: &EvalPair,
    task: &TransferTask,
    sequence: &TargetSequence,
) -> retask::eval::Verdict {
    let judge = Judge::new(dataset());
    let requirements = judge.requirements(pair).expect("requirements exist");
    judge.judge(
        pair,
        requirements,
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        sequence,
        &BTreeMap::new(),
        None,
    )
}

/// The verdict's entry for `role`.
fn role<'v>(v: &'v retask::eval::Verdict, role: &str) -> &'v retask::eval::record::RoleFill {
    v.roles
        .roles
        .iter()
        .find(|r| r.role == role)
        .unwrap_or_else(|| panic!("no role {role} in {:?}", v.roles))
}

#[test]
fn a_sequence_with_available_objects_filling_every_role_passes_grounded_and_roles() {
    let pair = pair();
    let task = TransferTask::from_eval_pair(dataset(), &pair).unwrap();
    let v = verdict(&pair, &task, &good_sequence());
    assert!(v.grounded.pass, "{:?}", v.grounded.problems);
    assert!(v.roles.pass, "{:?}", v.roles.roles);
    assert!(v.success, "no plan given: success is grounded and roles");
    let fat = role(&v, "fat");
    assert_eq!(fat.filled_by.as_deref(), Some("oil"));
}

#[test]
fn grounded_fails_on_an_object_the_target_lacks_named_in_the_text_or_listed_by_id() {
    let (pair, task) = without(&["frying pan"]);
    let mut sequence = good_sequence();
    sequence.steps[2] = step("Heat oil in the frying pan on the stove", &["oil", "stove"]);
    let v = verdict(&pair, &task, &sequence);
    assert!(!v.grounded.pass);
    assert!(
        v.grounded
            .problems
            .iter()
            .any(|p| p.contains("`frying pan`")),
        "{:?}",
        v.grounded.problems
    );

    let pair = self::pair();
    let task = TransferTask::from_eval_pair(dataset(), &pair).unwrap();
    let mut sequence = good_sequence();
    sequence.steps[0].objects.push("pan_7".into());
    let v = verdict(&pair, &task, &sequence);
    assert!(!v.grounded.pass);
    assert!(
        v.grounded.problems[0].contains("`pan_7`"),
        "{:?}",
        v.grounded.problems
    );
    // A product is grounded from the step that makes it on, not before.
    let mut sequence = good_sequence();
    sequence.steps[1].objects.push("made:batter".into());
    sequence.steps[2].objects.push("made:batter".into());
    sequence.steps[2].makes.push("made:batter".into());
    let v = verdict(&pair, &task, &sequence);
    assert_eq!(v.grounded.problems.len(), 1, "{:?}", v.grounded.problems);
    assert!(v.grounded.problems[0].starts_with("step 2 "));
}

#[test]
fn roles_fail_when_a_required_role_is_left_unfilled_and_accept_a_substitute() {
    let pair = pair();
    let task = TransferTask::from_eval_pair(dataset(), &pair).unwrap();
    let mut sequence = good_sequence();
    sequence.steps[2] = step("Heat the frying pan on the stove", &["frying_pan", "stove"]);
    let v = verdict(&pair, &task, &sequence);
    assert!(v.grounded.pass, "{:?}", v.grounded.problems);
    assert!(!v.roles.pass);
    let unfilled = v.roles.unfilled();
    assert_eq!(unfilled, ["fat"]);
    assert!(!v.success);

    // A pot is an acceptable frying vessel.
    let (pair, task) = without(&["frying pan"]);
    let mut sequence = good_sequence();
    sequence.steps[2] = step("Heat oil in the pot on the stove", &["oil", "pot", "stove"]);
    sequence.steps[3] = step(
        "Fry the potatoes and the squid",
        &["potato", "squid", "pot"],
    );
    let v = verdict(&pair, &task, &sequence);
    assert!(v.grounded.pass && v.roles.pass, "{v:?}");
}

/// Hand labels (results/labels/) accepted "toast the bread in the pan" in kitchens with a
/// stove and a frying pan, where the judge once asked for both by name: a shorter form of a
/// name, and the objects a step's verb needs, count as used.
#[test]
fn roles_count_objects_a_step_names_by_a_shorter_form_or_its_verb_needs() {
    let pair = pair();
    let task = TransferTask::from_eval_pair(dataset(), &pair).unwrap();
    let implicit = TargetSequence {
        steps: vec![
            step("Peel and chop the potatoes", &["potato"]),
            step("Coat the squid rings in flour", &["squid", "flour"]),
            step("Heat oil in the pan", &["oil"]),
            step("Fry the potatoes and the squid", &["potato", "squid"]),
        ],
    };
    let v = verdict(&pair, &task, &implicit);
    assert!(v.grounded.pass, "{:?}", v.grounded.problems);
    assert!(v.roles.pass, "{:?}", v.roles.roles);
    let filled = |role: &str| {
        v.roles
            .roles
            .iter()
            .find(|r| r.role == role)
            .and_then(|r| r.filled_by.clone())
    };
    assert_eq!(filled("heat_source").as_deref(), Some("stove"));
    assert_eq!(filled("frying_vessel").as_deref(), Some("frying pan"));

    // Nothing heats without a verb that needs heat: putting food in a pan uses no stove.
    let mut cold = implicit.clone();
    cold.steps[2] = step("Pour oil in the pan", &["oil"]);
    cold.steps[3] = step(
        "Put the potatoes and the squid in the pan",
        &["potato", "squid"],
    );
    let v = verdict(&pair, &task, &cold);
    let unfilled = v.roles.unfilled();
    assert_eq!(unfilled, ["heat_source"], "{:?}", v.roles.roles);
}

#[test]
fn executable_follows_the_executor_and_counts_failure_kinds() {
    let pair = pair();
    let task = TransferTask::from_eval_pair(dataset(), &pair).unwrap();
    let plan = |primitives: Vec<Primitive>| Plan {
        steps: vec![StepPlan {
            step: 0,
            description: "Take a potato from the cabinet".into(),
            makes: Vec::new(),
            primitives,
        }],
    };
    let good = plan(vec![
        Primitive::move_to("cabinet"),
        Primitive::interact("cabinet", Action::Open),
        Primitive::take("potato"),
    ]);
    let verdict = Judge::executable(&execute(&task.target_scene, &good));
    assert!(verdict.pass, "{:?}", verdict.first_failure);
    assert_eq!(verdict.exec_share, Some(1.0));
    assert!(verdict.failure_kinds.is_empty());

    // Taking from a closed cabinet, from afar.
    let bad = plan(vec![Primitive::take("potato")]);
    let verdict = Judge::executable(&execute(&task.target_scene, &bad));
    assert!(!verdict.pass);
    assert_eq!(verdict.exec_share, Some(0.0));
    assert_eq!(
        verdict.failure_kinds.get("unmet_precondition"),
        Some(&1),
        "{verdict:?}"
    );
    assert!(verdict.first_failure.is_some());
    // No steps at all is not an executable transfer.
    let empty = Judge::executable(&execute(&task.target_scene, &Plan::default()));
    assert!(!empty.pass);
}

#[test]
fn a_predicted_activity_is_feasible_only_where_the_target_can_host_it() {
    let c = |verb: &str, noun: &str| CoreActivity {
        verb: verb.into(),
        noun: noun.into(),
    };
    let requirements = &dataset().requirements[&pair().source_video];
    let pair = pair();
    let task = TransferTask::from_eval_pair(dataset(), &pair).unwrap();
    let check = |pair: &EvalPair, task: &TransferTask, activity: &CoreActivity| {
        feasibility(
            activity,
            &task.source_scene,
            &task.target_scene,
            pair,
            requirements,
            dataset(),
        )
    };
    assert_eq!(check(&pair, &task, &c("fry", "squid")), Ok(()));
    // No squid, but shrimp fills the seafood role.
    let (p, t) = without(&["squid"]);
    assert_eq!(check(&p, &t, &c("fry", "squid")), Ok(()));
    // No seafood of any kind and no fish: the role cannot be filled.
    let (p, t) = without(&["squid", "shrimp", "fish", "liver", "meat", "ham", "sausage"]);
    let err = check(&p, &t, &c("fry", "squid")).unwrap_err();
    assert!(err.contains("seafood"), "{err}");
    // Nothing that heats: frying is impossible whatever is fried.
    let (p, t) = without(&["stove", "microwave"]);
    let err = check(&p, &t, &c("fry", "potato")).unwrap_err();
    assert!(err.contains("heats"), "{err}");
    // A verb the executor does not know needs nothing.
    assert_eq!(check(&p, &t, &c("serve", "potato")), Ok(()));
}

#[test]
fn a_predicted_activity_matches_the_reference_by_base_form_action_group_and_class() {
    let lexicon = &dataset().lexicon;
    let reference = "fry potatoes and squid rings";
    let c = |verb: &str, noun: &str| CoreActivity {
        verb: verb.into(),
        noun: noun.into(),
    };
    assert_eq!(
        matches_reference(&c("fry", "potato"), reference, lexicon),
        (true, true)
    );
    assert_eq!(
        matches_reference(&c("frying", "squid"), reference, lexicon),
        (true, true)
    );
    // Cooking is frying's action group; shrimp is squid's lexicon class.
    assert_eq!(
        matches_reference(&c("cook", "shrimp"), reference, lexicon),
        (true, true)
    );
    assert_eq!(
        matches_reference(&c("use", "phone"), reference, lexicon),
        (false, false)
    );
    assert_eq!(
        matches_reference(&c("wash", "potato"), reference, lexicon),
        (false, true)
    );
}

#[test]
fn the_rule_baseline_keeps_substitutes_and_drops_what_it_cannot_place() {
    let (pair, task) = without(&["potato"]);
    let sequence = baseline::transfer(
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        &dataset().lexicon,
    );
    assert_eq!(sequence.steps.len(), task.source_sequence.len());
    let chop = sequence
        .steps
        .iter()
        .find(|s| task.source_sequence[s.source.unwrap()] == "Chop potatoes")
        .unwrap();
    // Carrot is the target's first root vegetable.
    assert_eq!(chop.decision, Decision::Modify);
    assert_eq!(chop.text, "Chop carrot");
    assert_eq!(chop.objects, ["carrot"]);
    // Every object the baseline lists is a target object: it is grounded by construction.
    let v = verdict(&pair, &task, &sequence);
    assert!(v.grounded.pass, "{:?}", v.grounded.problems);

    // Squid and shrimp are the target's only seafood: with both gone, the squid steps go.
    let (_, task) = without(&["squid", "shrimp"]);
    let sequence = baseline::transfer(
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        &dataset().lexicon,
    );
    let squid = sequence
        .steps
        .iter()
        .find(|s| task.source_sequence[s.source.unwrap()] == "Saute marinated squid rings")
        .unwrap();
    assert_eq!(squid.decision, Decision::Drop);
    assert!(squid.text.is_empty() && squid.objects.is_empty());
}

/// "Chopping vegetables" (S: cut a green pepper, slice fenugreek and spinach, prepare a
/// cucumber). Its requirements also list the video's bowl and peeler, which no step of S
/// touches.
const CHOPPING: &str = "77362fa3-e23a-4942-bd53-7d58b23b979b";

fn dataset_pair(id: &str) -> (EvalPair, TransferTask) {
    let pair = dataset().pair(id).expect("pair exists").clone();
    let task = TransferTask::from_eval_pair(dataset(), &pair).expect("a valid task");
    (pair, task)
}

/// Only the roles S performs are required: S copied into a kitchen holding every vegetable and
/// a knife passes roles although no step uses a bowl (hand labels accepted such copies, the
/// judge that required every listed role did not); leaving out every cut fails on the cutting
/// tool, which S's cuts do use.
#[test]
fn roles_require_only_what_the_source_procedure_performs() {
    let (pair, task) = dataset_pair(&format!("{CHOPPING}@100"));
    let judge = Judge::new(dataset());
    let requirements = judge.requirements(&pair).unwrap();
    let performed =
        judge.roles_performed_by_source(requirements, &task.source_sequence, &task.source_scene);
    assert!(performed.contains("cutting_tool"), "{performed:?}");
    assert!(performed.contains("vegetables"), "{performed:?}");
    assert!(!performed.contains("container"), "{performed:?}");

    let copy = baseline::transfer(
        &task.source_sequence,
        &task.source_scene,
        &task.target_scene,
        &dataset().lexicon,
    );
    let v = verdict(&pair, &task, &copy);
    assert!(v.roles.pass, "{:?}", v.roles.roles);
    let container = role(&v, "container");
    assert!(!container.required && container.filled_by.is_none());

    let no_cuts = TargetSequence {
        steps: vec![step(
            "Put the cucumber on the counter",
            &["cucumber", "counter"],
        )],
    };
    let v = verdict(&pair, &task, &no_cuts);
    assert!(!v.roles.pass);
    assert!(
        v.roles.unfilled().contains(&"cutting_tool"),
        "{:?}",
        v.roles
    );
    assert!(!v.roles.unfilled().contains(&"container"), "{:?}", v.roles);
}

/// A step text is read with the object vocabulary's surface forms: "green pepper" is the bell
/// pepper, so "Cut green pepper." is grounded in a kitchen with a bell pepper and not in one
/// without (the lexicon alone has no "green pepper", and let the step through).
#[test]
fn grounded_reads_surface_forms_as_the_objects_they_name() {
    let cut = TargetSequence {
        steps: vec![step("Cut green pepper.", &[])],
    };
    let (with_pepper, task) = dataset_pair(&format!("{CHOPPING}@100"));
    assert!(task
        .target_scene
        .nodes
        .iter()
        .any(|n| n.name == "bell pepper"));
    let v = verdict(&with_pepper, &task, &cut);
    assert!(v.grounded.pass, "{:?}", v.grounded.problems);

    let (without, task) = dataset_pair(&format!("{CHOPPING}@040"));
    assert!(task
        .target_scene
        .nodes
        .iter()
        .all(|n| !n.name.contains("pepper")));
    let v = verdict(&without, &task, &cut);
    assert!(!v.grounded.pass);
    assert!(
        v.grounded.problems[0].contains("green pepper"),
        "{:?}",
        v.grounded.problems
    );
}

/// "Pan-fry steak with peas": S is "break green pea.", "Prepare steak.".
const STEAK: &str = "110352df-c7a3-4fec-a707-42936d101c28";

fn from_source(k: usize, decision: Decision, text: &str, objects: &[&str]) -> TargetStep {
    TargetStep {
        source: Some(k),
        decision,
        ..step(text, objects)
    }
}

fn dropped(k: usize) -> TargetStep {
    from_source(k, Decision::Drop, "", &[])
}

/// A role is filled only by a step that does what S did with the role's object: one kept or
/// modified from a step of S that used it, or one S_t adds. Hand labels failed SmolLM2's
/// "break green pea." bound to the steak, with "Prepare steak." dropped, which a judge that
/// counted any mention of the steak let through.
#[test]
fn roles_count_an_object_only_in_a_step_doing_what_the_source_did_with_it() {
    let (pair, task) = dataset_pair(&format!("{STEAK}@080"));
    assert_eq!(task.source_sequence, ["break green pea.", "Prepare steak."]);
    let steak_unfilled = |sequence: &TargetSequence| {
        let v = verdict(&pair, &task, sequence);
        v.roles.unfilled().contains(&"steak")
    };
    let misbound = TargetSequence {
        steps: vec![
            from_source(0, Decision::Keep, "break green pea.", &["peas", "steak"]),
            dropped(1),
        ],
    };
    assert!(steak_unfilled(&misbound));
    assert!(!verdict(&pair, &task, &misbound).roles.pass);

    let kept = TargetSequence {
        steps: vec![
            from_source(0, Decision::Keep, "break green pea.", &["peas"]),
            from_source(1, Decision::Keep, "Prepare steak.", &["steak"]),
        ],
    };
    assert!(!steak_unfilled(&kept));
    assert!(verdict(&pair, &task, &kept).roles.pass);

    // A step S_t adds may fill any role: "Fry the steak" in place of the dropped one.
    let added = TargetSequence {
        steps: vec![
            from_source(0, Decision::Keep, "break green pea.", &["peas"]),
            dropped(1),
            step("Fry the steak in the frying pan", &["steak", "frying_pan"]),
        ],
    };
    assert!(!steak_unfilled(&added));
}

/// An ingredient S uses for a role and G_t has must stay in S_t: hand labels failed transfers
/// of the chopping video that drop the spinach and the fenugreek from a kitchen that has both,
/// although the bell pepper left in fills the vegetables role.
#[test]
fn roles_fail_when_s_t_leaves_out_an_ingredient_the_target_has() {
    let (pair, task) = dataset_pair(&format!("{CHOPPING}@100"));
    assert_eq!(task.source_sequence.len(), 5, "{:?}", task.source_sequence);
    let steps = |keep_spinach: bool| TargetSequence {
        steps: vec![
            from_source(
                0,
                Decision::Keep,
                "Cut green pepper.",
                &["bell_pepper", "knife"],
            ),
            from_source(
                1,
                Decision::Keep,
                "Slice fenugreek.",
                &["fenugreek", "knife"],
            ),
            if keep_spinach {
                from_source(2, Decision::Keep, "Slice spinach.", &["spinach", "knife"])
            } else {
                dropped(2)
            },
            dropped(3),
            from_source(4, Decision::Keep, "Prepare cucumber.", &["cucumber"]),
        ],
    };
    let v = verdict(&pair, &task, &steps(false));
    assert!(v.grounded.pass, "{:?}", v.grounded.problems);
    assert!(!v.roles.pass);
    assert!(v.roles.unfilled().is_empty(), "{:?}", v.roles);
    let vegetables = role(&v, "vegetables");
    assert_eq!(vegetables.left_out, ["spinach"]);
    assert!(
        v.roles.problems().contains("spinach"),
        "{}",
        v.roles.problems()
    );

    // Slicing the fenugreek once, as S does twice, leaves nothing out.
    let v = verdict(&pair, &task, &steps(true));
    assert!(v.roles.pass, "{:?}", v.roles);
}
