//! The symbolic executor: runs a [`Plan`] of primitives over the target scene and says, for
//! every step and primitive, whether it can be executed and why not. Plain data in, verdict
//! out: no model, no randomness, and no judging knowledge (substitution knowledge and task
//! requirements are never read here).
//!
//! The paper validates executability without saying how; this module is the precise version,
//! in the spirit of VirtualHome's script executor (walk before you grab, open before you put
//! in, a free hand to grab or open).
//!
//! # The world
//!
//! - **Objects** are the target scene's nodes plus the products the plan makes
//!   ([`crate::transfer::plan::Product`]). Each has a place: it stands free, is held, or is
//!   `in` or `on` another object (the scene's `x in y` and `x on y`; `jar holds salt` reads as
//!   salt in the jar). Objects carried by a moved object move with it.
//! - **Affordances** (portable, has an inside, opens, switches, heats, blends, gives water,
//!   food, tool classes) come from the object's name, then its category, then permissive
//!   defaults; see [`affordance`]. Doors start closed (fridge, cabinet, drawer, oven) and
//!   switches off unless the scene's initial state says otherwise (`open`, `closed`,
//!   `packaged`, `on`, `off`).
//! - **The agent** has two hands and a location. `move(x)` puts it *near* the outermost
//!   carrier of x (the counter under the cutting board under the knife; the fridge around the
//!   egg): everything whose chain of carriers ends there is within reach, and so is
//!   everything held or carried by something held. Before its first `move` the agent is near
//!   nothing.
//! - An object is **reachable** when it is near and not inside (through `in` links) a closed
//!   object; the outermost such object is the one to open first.
//!
//! # The primitives
//!
//! Checks run in the order listed; the first that fails decides the finding.
//!
//! **`move(x)`** — x exists. *Additional step* when x is with the agent or the agent is
//! already near x. Effect: the agent is at x and near x's outermost carrier.
//!
//! **`take(x)`** — x exists; x is portable (*affordance*); *additional step* when x is held;
//! x is near; x is not inside a closed object; a hand is free (right first). Effect: x is in
//! that hand (taken out of whatever held it; what x carries comes along).
//!
//! **`drop(x, on|in, y)`** — x and y exist; x is not y and does not carry y (*affordance*);
//! for `in`, y has an inside (*affordance*: use `on`); *additional step* when x is not held
//! but already `on`/`in` y; x is held, or is in or on something held (tipping the contents of
//! a held kettle or bowl out: "pour the water into the cup" is `drop(water, in, cup)`); y is
//! near; y is not inside a closed object; for `in`, y is open if it opens. Effect: x is on or
//! in y and its hand, if it had one, is free.
//!
//! **`interact(x, action)`** — x exists; the action fits x (*affordance*, by group below);
//! *additional step* when an open, close or switch already holds; x is near; x is not inside
//! a closed object (except to switch, cook or blend: an oven bakes closed); then the group's
//! own needs. Effect: doors and switches change; every other action records its result state
//! on x ("chopped", "fried", [`Action::result_state`]).
//!
//! | group | fits | needs |
//! |---|---|---|
//! | open, close | what opens | `open`: a free hand |
//! | switch_on, switch_off | what has a switch | — |
//! | cut (slice, chop, dice, mince) | food | a held cutting tool (knife, scissors, slicer) |
//! | peel | food | a held peeler or knife, or x itself held |
//! | grate | food | a grater held or reachable |
//! | mash (grind, crush) | food | a held masher, fork or pestle |
//! | stir (mix, whisk, beat) | food or what has an inside | a held stirring tool (spoon, spatula, whisk, chopsticks) |
//! | pour | food or what has an inside | x held or in something held; x open if it opens |
//! | fill | what has an inside | a water source (sink, tap, water) reachable |
//! | wash (rinse) | anything | a water source reachable |
//! | wipe (dry) | anything | a held towel, cloth or sponge |
//! | cook (fry, boil, bake, heat, toast, grill, roast, simmer, steam) | food or what has an inside | x, or something x is in or on, heats and is on (or has no switch) |
//! | blend | food or what has an inside | x, or something x is in, blends and is on |
//! | season (sprinkle) | food | something held that is food or carries food (the salt, the jar of salt) |
//! | knead | food | a free hand |
//! | roll | food | a held rolling pin or mat |
//! | spread | food | a held knife, spatula, spoon or brush |
//! | squeeze, crack | food | x held or in something held |
//! | eat (drink, taste) | food | — |
//! | use (measure, weigh) | anything | — |
//!
//! A tool is never x itself. A needed tool, heat source or water source that the scene does
//! not have at all is an *affordance* failure ("nothing in this scene can cut"); one the scene
//! has but the plan has not brought into play is an *unmet precondition* whose message names
//! the object to use ("take(knife_1) first").
//!
//! # Products
//!
//! At the start of a step, each product it `makes` comes into being: inside its `in` object
//! (on it, if that has no inside), else on the place the agent is near, else standing free.
//! An empty id, a scene id or an id made before is an *invalid product* finding (the product
//! is not made; the scene object keeps its id); an unknown `in` object is an *unknown
//! object* finding (the product is made at the agent instead). Using a product before the
//! step that makes it is an *unmet precondition* naming that step.
//!
//! # Findings and the verdict
//!
//! A failed primitive changes nothing and execution **continues** with the next one, as a
//! simulator would; so later primitives that needed its effect fail too. A step is executable
//! when none of its primitives fails and its products are sound; [`Execution`] records the
//! verdict per step and ProgPrompt's Exec (the share of executable steps). A precondition
//! that fails now but held after some earlier primitive is *wrong order*, and the finding
//! names the primitive that undid it (`close(fridge_1)` before `take(milk_1)`); one that never
//! held is an *unmet precondition*. A full pair of hands is always an unmet precondition (drop
//! something first). Each finding's message says what would fix it, and its `Display` form
//! (`step 3, primitive 2 take(knife_1): ...`) numbers steps and primitives from 1 for people
//! and prompts.
//!
//! The trace keeps every primitive's outcome, changes and the agent after it, and the initial
//! world, so a report replays the plan ([`Execution::replay`]) without running anything.
//!
//! The executor assumes a scene that passed [`Scene::problems`] but never panics on one that
//! did not (see [`WorldState::from_scene`]).

pub mod affordance;
pub mod state;
pub mod trace;

pub use affordance::{Affordances, Basis, ToolClass};
pub use state::{AgentState, Change, Hand, Hands, ObjectState, Origin, Place, Root, WorldState};
pub use trace::{Execution, Finding, FindingKind, Outcome, Position, PrimitiveRun, StepRun};

use crate::data::lexicon::slug;
use crate::transfer::plan::{
    product_problem, Action, ActionGroup, DropRelation, ObjectId, Plan, Primitive, StepPlan,
};
use crate::transfer::scene::Scene;
use std::collections::{BTreeMap, BTreeSet};

/// Runs `plan` over `scene` from the scene's initial state.
pub fn execute(scene: &Scene, plan: &Plan) -> Execution {
    let mut simulation = Simulation::new(scene);
    simulation.expect_products(plan);
    for step in &plan.steps {
        simulation.run_step(step);
    }
    simulation.finish()
}

/// An execution in progress, one step at a time (for a caller that decomposes and checks
/// step by step); [`execute`] runs a whole plan.
pub struct Simulation<'a> {
    scene: &'a Scene,
    affordances: BTreeMap<ObjectId, Affordances>,
    initial: WorldState,
    world: WorldState,
    /// The world after each step start and primitive so far, with the position and the
    /// primitive's text; the first entry is the initial world.
    history: Vec<(Option<(Position, String)>, WorldState)>,
    steps: Vec<StepRun>,
    /// Products the plan makes later, by id, with the step that makes them.
    expected: BTreeMap<ObjectId, usize>,
    fallback: Affordances,
}

/// Why a primitive cannot run (before the history decides between unmet and wrong order).
enum Refusal<'s> {
    Kind(FindingKind, String),
    /// A precondition that the history may show held before.
    Unmet {
        message: String,
        holds: Box<dyn Fn(&WorldState) -> bool + 's>,
    },
}

/// What a primitive that can run does.
enum Effect {
    Changes(Vec<Change>),
    Redundant(String),
}

type Check<'s, T = ()> = Result<T, Refusal<'s>>;

fn refuse<'s, T>(kind: FindingKind, message: String) -> Check<'s, T> {
    Err(Refusal::Kind(kind, message))
}

fn unmet<'s, T>(message: String, holds: impl Fn(&WorldState) -> bool + 's) -> Check<'s, T> {
    Err(Refusal::Unmet {
        message,
        holds: Box::new(holds),
    })
}

impl<'a> Simulation<'a> {
    /// A simulation at the scene's initial state.
    pub fn new(scene: &'a Scene) -> Simulation<'a> {
        let mut affordances = BTreeMap::new();
        for node in &scene.nodes {
            affordances
                .entry(ObjectId::from(node.id.as_str()))
                .or_insert_with(|| {
                    Affordances::of(&node.name, node.category, node.initial_state.as_deref())
                });
        }
        let initial = WorldState::from_scene(scene, &affordances);
        Simulation {
            scene,
            affordances,
            world: initial.clone(),
            history: vec![(None, initial.clone())],
            initial,
            steps: Vec::new(),
            expected: BTreeMap::new(),
            fallback: Affordances::of("", None, None),
        }
    }

    /// Tells the simulation which products the plan makes in which step, so that using one
    /// too early says which step makes it.
    pub fn expect_products(&mut self, plan: &Plan) {
        for step in &plan.steps {
            for product in &step.makes {
                if self.scene.node(product.id.as_str()).is_none() {
                    self.expected.entry(product.id.clone()).or_insert(step.step);
                }
            }
        }
    }

    /// The world now.
    pub fn world(&self) -> &WorldState {
        &self.world
    }

    /// Runs one step and returns its record.
    pub fn run_step(&mut self, step: &StepPlan) -> &StepRun {
        let mut run = StepRun {
            step: step.step,
            description: step.description.clone(),
            made: Vec::new(),
            findings: Vec::new(),
            primitives: Vec::new(),
            executable: true,
        };
        self.make_products(step, &mut run);
        self.history.push((
            Some((
                Position {
                    step: step.step,
                    primitive: None,
                },
                String::new(),
            )),
            self.world.clone(),
        ));
        for (i, primitive) in step.primitives.iter().enumerate() {
            let at = Position {
                step: step.step,
                primitive: Some(i),
            };
            let (outcome, finding, changes) = self.run_primitive(at, primitive);
            for change in &changes {
                self.world.apply(change);
            }
            self.history
                .push((Some((at, primitive.to_string())), self.world.clone()));
            run.primitives.push(PrimitiveRun {
                primitive: primitive.clone(),
                outcome,
                finding,
                changes,
                agent: self.world.agent.clone(),
            });
        }
        let failed = run.findings().any(|f| f.kind.is_failure());
        run.executable = !failed;
        self.steps.push(run);
        self.steps.last().expect("just pushed")
    }

    /// The verdict on the steps run so far.
    pub fn finish(self) -> Execution {
        let executable_steps = self.steps.iter().filter(|s| s.executable).count();
        Execution {
            affordances: self.affordances,
            initial: self.initial,
            executable: executable_steps == self.steps.len(),
            executable_steps,
            steps: self.steps,
        }
    }

    fn make_products(&mut self, step: &StepPlan, run: &mut StepRun) {
        let finding = |kind, message| Finding {
            kind,
            at: Position {
                step: step.step,
                primitive: None,
            },
            primitive: None,
            message,
            undone_at: None,
        };
        for product in &step.makes {
            let made: BTreeSet<&str> = self
                .world
                .objects
                .iter()
                .filter(|(_, o)| matches!(o.origin, Origin::Made { .. }))
                .map(|(id, _)| id.as_str())
                .collect();
            if let Some(problem) = product_problem(product, self.scene, &made) {
                run.findings
                    .push(finding(FindingKind::InvalidProduct, problem));
                continue;
            }
            let at_agent = match &self.world.agent.near {
                Some(near) if !self.world.with_agent(near) => Place::On(near.clone()),
                _ => Place::Free,
            };
            let place = match &product.vessel {
                Some(vessel) if self.world.objects.contains_key(vessel) => {
                    if self.afford(vessel).has_inside {
                        Place::In(vessel.clone())
                    } else {
                        Place::On(vessel.clone())
                    }
                }
                Some(vessel) => {
                    run.findings.push(finding(
                        FindingKind::UnknownObject,
                        format!(
                            "product `{}` is made in `{vessel}`, which is not an object of the \
                             target scene nor a product made before; name an existing object or \
                             leave `in` out",
                            product.id
                        ),
                    ));
                    at_agent
                }
                None => at_agent,
            };
            let change = Change::Made {
                object: product.id.clone(),
                name: product.name.clone(),
                step: step.step,
                place,
            };
            self.affordances
                .insert(product.id.clone(), Affordances::product(&product.name));
            self.world.apply(&change);
            run.made.push(change);
        }
    }

    fn run_primitive(
        &self,
        at: Position,
        primitive: &Primitive,
    ) -> (Outcome, Option<Finding>, Vec<Change>) {
        let finding = |kind, message, undone_at| Finding {
            kind,
            at,
            primitive: Some(primitive.to_string()),
            message,
            undone_at,
        };
        match self.rules(primitive) {
            Ok(Effect::Changes(changes)) => (Outcome::Done, None, changes),
            Ok(Effect::Redundant(message)) => (
                Outcome::Redundant,
                Some(finding(FindingKind::AdditionalStep, message, None)),
                Vec::new(),
            ),
            Err(Refusal::Kind(kind, message)) => (
                Outcome::Failed,
                Some(finding(kind, message, None)),
                Vec::new(),
            ),
            Err(Refusal::Unmet { message, holds }) => {
                let (kind, message, undone_at) = match self.undone(&holds) {
                    Some((position, text)) => (
                        FindingKind::WrongOrder,
                        format!("{message} (this held until {})", describe(position, text)),
                        Some(position),
                    ),
                    None => (FindingKind::UnmetPrecondition, message, None),
                };
                (
                    Outcome::Failed,
                    Some(finding(kind, message, undone_at)),
                    Vec::new(),
                )
            }
        }
    }

    /// The position that undid a precondition which held at some earlier point: the entry
    /// after the latest state in which it held.
    fn undone(&self, holds: &dyn Fn(&WorldState) -> bool) -> Option<(Position, &str)> {
        let latest = self.history.iter().rposition(|(_, state)| holds(state))?;
        let (label, _) = self.history.get(latest + 1)?;
        label.as_ref().map(|(p, text)| (*p, text.as_str()))
    }

    fn afford(&self, id: &str) -> &Affordances {
        self.affordances.get(id).unwrap_or(&self.fallback)
    }

    fn rules(&self, primitive: &Primitive) -> Check<'_, Effect> {
        match primitive {
            Primitive::Move { object } => self.move_to(object),
            Primitive::Take { object } => self.take(object),
            Primitive::Drop {
                object,
                relation,
                target,
            } => self.put(object, *relation, target),
            Primitive::Interact { object, action } => self.interact(object, *action),
        }
    }

    // --- the primitives ---------------------------------------------------------------

    fn move_to(&self, x: &ObjectId) -> Check<'_, Effect> {
        self.exists(x)?;
        let Root::Object(near) = self.world.root(x) else {
            return Ok(Effect::Redundant(format!(
                "{x} is already in your hands; no need to move to it"
            )));
        };
        if self.world.agent.near.as_ref() == Some(&near) {
            return Ok(Effect::Redundant(format!(
                "you are already near {x}{}",
                if near == *x {
                    String::new()
                } else {
                    format!(" (at {near})")
                }
            )));
        }
        Ok(Effect::Changes(vec![Change::Moved {
            to: x.clone(),
            near,
        }]))
    }

    fn take(&self, x: &ObjectId) -> Check<'_, Effect> {
        self.exists(x)?;
        if !self.afford(x).portable {
            return refuse(
                FindingKind::Affordance,
                format!(
                    "{x} ({}) cannot be carried; move to it and use it where it is",
                    self.name(x)
                ),
            );
        }
        if self.world.held(x) {
            return Ok(Effect::Redundant(format!("you are already holding {x}")));
        }
        self.reachable(x)?;
        let hand = self.free_hand()?;
        Ok(Effect::Changes(vec![Change::Took {
            object: x.clone(),
            hand,
        }]))
    }

    fn put(&self, x: &ObjectId, relation: DropRelation, y: &ObjectId) -> Check<'_, Effect> {
        self.exists(x)?;
        self.exists(y)?;
        let rel = relation.as_str();
        if x == y {
            return refuse(
                FindingKind::Affordance,
                format!("{x} cannot be put {rel} itself"),
            );
        }
        if self.world.carries(x, y) {
            return refuse(
                FindingKind::Affordance,
                format!("{y} is in or on {x}, so {x} cannot be put {rel} {y}"),
            );
        }
        if relation == DropRelation::In && !self.afford(y).has_inside {
            return refuse(
                FindingKind::Affordance,
                format!(
                    "{y} ({}) has no inside to put things in; use drop({x}, on, {y})",
                    self.name(y)
                ),
            );
        }
        let already = match (&self.world.object(x).map(|o| &o.place), relation) {
            (Some(Place::In(c)), DropRelation::In) | (Some(Place::On(c)), DropRelation::On) => {
                c == y
            }
            _ => false,
        };
        if already && !self.world.held(x) {
            return Ok(Effect::Redundant(format!("{x} is already {rel} {y}")));
        }
        if !self.world.with_agent(x) {
            let x2 = x.clone();
            return unmet(
                format!("you are not holding {x}; take({x}) first"),
                move |s: &WorldState| s.with_agent(&x2),
            );
        }
        self.reachable(y)?;
        if relation == DropRelation::In {
            self.open_now(y)?;
        }
        Ok(Effect::Changes(vec![Change::Put {
            object: x.clone(),
            relation,
            target: y.clone(),
        }]))
    }

    fn interact(&self, x: &ObjectId, action: Action) -> Check<'_, Effect> {
        self.exists(x)?;
        let group = action.group();
        self.fits(x, action)?;
        let object = self.world.object(x);
        let redundant = match group {
            ActionGroup::Open => (object.and_then(|o| o.open) == Some(true)).then_some("open"),
            ActionGroup::Close => (object.and_then(|o| o.open) == Some(false)).then_some("closed"),
            ActionGroup::SwitchOn => (object.and_then(|o| o.on) == Some(true)).then_some("on"),
            ActionGroup::SwitchOff => (object.and_then(|o| o.on) == Some(false)).then_some("off"),
            _ => None,
        };
        if let Some(state) = redundant {
            return Ok(Effect::Redundant(format!("{x} is already {state}")));
        }
        match group {
            ActionGroup::SwitchOn
            | ActionGroup::SwitchOff
            | ActionGroup::Cook
            | ActionGroup::Blend => self.near(x)?,
            _ => self.reachable(x)?,
        }
        let verb = action.as_str();
        match group {
            ActionGroup::Open | ActionGroup::Knead => {
                self.free_hand()?;
            }
            ActionGroup::Cut => self.tool(ToolClass::Cutting, x, verb)?,
            ActionGroup::Peel => {
                if !self.world.with_agent(x) {
                    self.tool(ToolClass::Peeling, x, verb)?
                }
            }
            ActionGroup::Grate => {
                let stands_near = self.world.objects.keys().any(|o| {
                    o != x
                        && self.afford(o).has_tool(ToolClass::Grating)
                        && self.world.near(o)
                        && self.world.closed_around(o).is_none()
                });
                if !stands_near {
                    self.tool(ToolClass::Grating, x, verb)?
                }
            }
            ActionGroup::Mash => self.tool(ToolClass::Mashing, x, verb)?,
            ActionGroup::Stir => self.tool(ToolClass::Stirring, x, verb)?,
            ActionGroup::Roll => self.tool(ToolClass::Rolling, x, verb)?,
            ActionGroup::Spread => self.tool(ToolClass::Spreading, x, verb)?,
            ActionGroup::Wipe => self.tool(ToolClass::Wiping, x, verb)?,
            ActionGroup::Pour => {
                self.in_hand(x, verb)?;
                self.open_now(x)?;
            }
            ActionGroup::Squeeze | ActionGroup::Crack => self.in_hand(x, verb)?,
            ActionGroup::Fill | ActionGroup::Wash => self.water(x, verb)?,
            ActionGroup::Cook => self.powered(x, verb, Powered::Heats)?,
            ActionGroup::Blend => self.powered(x, verb, Powered::Blends)?,
            ActionGroup::Season => self.seasoning(x, verb)?,
            ActionGroup::Close
            | ActionGroup::SwitchOn
            | ActionGroup::SwitchOff
            | ActionGroup::Eat
            | ActionGroup::Use => {}
        }
        let change = match group {
            ActionGroup::Open => Change::Opened { object: x.clone() },
            ActionGroup::Close => Change::Closed { object: x.clone() },
            ActionGroup::SwitchOn => Change::SwitchedOn { object: x.clone() },
            ActionGroup::SwitchOff => Change::SwitchedOff { object: x.clone() },
            _ => match action.result_state() {
                Some(state) => Change::Became {
                    object: x.clone(),
                    state: state.into(),
                },
                None => return Ok(Effect::Changes(Vec::new())),
            },
        };
        Ok(Effect::Changes(vec![change]))
    }

    // --- checks -------------------------------------------------------------------------

    fn name<'s>(&'s self, id: &'s str) -> &'s str {
        self.world.object(id).map(|o| o.name.as_str()).unwrap_or(id)
    }

    /// x is an object now, or says why not.
    fn exists(&self, x: &ObjectId) -> Check<'_> {
        if self.world.objects.contains_key(x) {
            return Ok(());
        }
        if let Some(step) = self.expected.get(x) {
            return refuse(
                FindingKind::UnmetPrecondition,
                format!(
                    "{x} is made by step {}; it does not exist yet, so use it after that step",
                    step + 1
                ),
            );
        }
        let wanted = x.as_str().to_lowercase();
        let similar: Vec<&str> = self
            .world
            .objects
            .iter()
            .filter(|(id, o)| {
                let id = id.as_str().to_lowercase();
                o.name.to_lowercase() == wanted
                    || slug(&o.name) == wanted
                    || id.starts_with(&format!("{wanted}_"))
                    || wanted.starts_with(&format!("{id}_"))
            })
            .map(|(id, _)| id.as_str())
            .take(3)
            .collect();
        let hint = if similar.is_empty() {
            "use an id of the target scene or of a product a step makes".to_string()
        } else {
            format!("did you mean {}?", similar.join(" or "))
        };
        refuse(
            FindingKind::UnknownObject,
            format!("{x} is not an object of the target scene nor a product of the plan; {hint}"),
        )
    }

    /// The action fits the kind of object x is.
    fn fits(&self, x: &ObjectId, action: Action) -> Check<'_> {
        let a = self.afford(x);
        let object = self.world.object(x);
        let verb = action.as_str();
        let name = self.name(x);
        let (fits, what) = match action.group() {
            ActionGroup::Open | ActionGroup::Close => (
                object.and_then(|o| o.open).is_some(),
                "something that opens",
            ),
            ActionGroup::SwitchOn | ActionGroup::SwitchOff => (
                object.and_then(|o| o.on).is_some(),
                "something with a switch",
            ),
            ActionGroup::Stir | ActionGroup::Cook | ActionGroup::Blend | ActionGroup::Pour => {
                (a.food || a.has_inside, "food or a vessel")
            }
            ActionGroup::Fill => (a.has_inside, "something with an inside"),
            ActionGroup::Wash | ActionGroup::Wipe | ActionGroup::Use => (true, ""),
            ActionGroup::Cut
            | ActionGroup::Peel
            | ActionGroup::Grate
            | ActionGroup::Mash
            | ActionGroup::Season
            | ActionGroup::Knead
            | ActionGroup::Roll
            | ActionGroup::Spread
            | ActionGroup::Squeeze
            | ActionGroup::Crack
            | ActionGroup::Eat => (a.food, "food"),
        };
        if fits {
            Ok(())
        } else {
            refuse(
                FindingKind::Affordance,
                format!("{verb} needs {what}, and {x} ({name}) is not"),
            )
        }
    }

    /// x is within reach without moving.
    fn near(&self, x: &ObjectId) -> Check<'_> {
        if self.world.near(x) {
            return Ok(());
        }
        let where_ = match &self.world.agent.at {
            Some(at) => format!("you are at {at}, not near {x}"),
            None => format!("you have not moved anywhere yet, so {x} is out of reach"),
        };
        let x2 = x.clone();
        unmet(
            format!("{where_}; move({x}) first"),
            move |s: &WorldState| s.near(&x2),
        )
    }

    /// x is near and not shut inside anything.
    fn reachable(&self, x: &ObjectId) -> Check<'_> {
        self.near(x)?;
        match self.world.closed_around(x) {
            None => Ok(()),
            Some(closed) => {
                let (x2, c2) = (x.clone(), closed.clone());
                unmet(
                    format!(
                        "{x} is inside {closed}, which is closed; interact({closed}, open) first"
                    ),
                    move |s: &WorldState| s.near(&x2) && s.is_open(&c2) != Some(false),
                )
            }
        }
    }

    /// y is not closed (for putting things in, pouring from).
    fn open_now(&self, y: &ObjectId) -> Check<'_> {
        if self.world.is_open(y) != Some(false) {
            return Ok(());
        }
        let y2 = y.clone();
        unmet(
            format!("{y} is closed; interact({y}, open) first"),
            move |s: &WorldState| s.is_open(&y2) != Some(false),
        )
    }

    fn free_hand(&self) -> Check<'_, Hand> {
        match self.world.agent.hands.free() {
            Some(hand) => Ok(hand),
            None => {
                let held: Vec<String> = self
                    .world
                    .agent
                    .hands
                    .held()
                    .map(ObjectId::to_string)
                    .collect();
                refuse(
                    FindingKind::UnmetPrecondition,
                    format!(
                        "both hands are full ({}); drop one of them first",
                        held.join(" and ")
                    ),
                )
            }
        }
    }

    fn in_hand(&self, x: &ObjectId, verb: &str) -> Check<'_> {
        if self.world.with_agent(x) {
            return Ok(());
        }
        let x2 = x.clone();
        unmet(
            format!("{verb} needs {x} in hand; take({x}) first"),
            move |s: &WorldState| s.with_agent(&x2),
        )
    }

    fn holds_tool(&self, state: &WorldState, class: ToolClass, x: &str) -> bool {
        state
            .agent
            .hands
            .held()
            .any(|h| h.as_str() != x && self.afford(h).has_tool(class))
    }

    /// A held object (not x) of this tool class.
    fn tool(&self, class: ToolClass, x: &ObjectId, verb: &str) -> Check<'_> {
        if self.holds_tool(&self.world, class, x) {
            return Ok(());
        }
        let candidates: Vec<&ObjectId> = self
            .world
            .objects
            .keys()
            .filter(|o| *o != x && self.afford(o).has_tool(class))
            .collect();
        let Some(best) = self.best_candidate(&candidates) else {
            return refuse(
                FindingKind::Affordance,
                format!(
                    "nothing in this scene can {verb} {x}: it needs {} in hand, and the scene \
                     has none",
                    class.examples()
                ),
            );
        };
        let x2 = x.clone();
        unmet(
            format!(
                "{verb} needs {} in hand; take({best}) first",
                class.examples()
            ),
            move |s: &WorldState| self.holds_tool(s, class, &x2),
        )
    }

    /// The candidate to suggest: one within reach if any, one the name table knows before
    /// one allowed by default, then the first by id.
    fn best_candidate<'c>(&self, candidates: &[&'c ObjectId]) -> Option<&'c ObjectId> {
        candidates.iter().copied().min_by_key(|c| {
            (
                !self.world.near(c),
                self.afford(c).basis != Basis::Name,
                c.as_str().to_owned(),
            )
        })
    }

    fn water_near(&self, state: &WorldState, x: &str) -> bool {
        state.objects.keys().any(|o| {
            o.as_str() != x
                && self.afford(o).water
                && state.near(o)
                && state.closed_around(o).is_none()
        })
    }

    /// A sink, tap or water within reach.
    fn water(&self, x: &ObjectId, verb: &str) -> Check<'_> {
        if self.water_near(&self.world, x) {
            return Ok(());
        }
        let sources: Vec<&ObjectId> = self
            .world
            .objects
            .keys()
            .filter(|o| *o != x && self.afford(o).water)
            .collect();
        let Some(best) = self.best_candidate(&sources) else {
            return refuse(
                FindingKind::Affordance,
                format!("this scene has no sink, tap or water to {verb} {x} with"),
            );
        };
        let x2 = x.clone();
        unmet(
            format!(
                "{verb} needs a sink, a tap or water within reach; bring {x} to {best} \
                 (move({best})) first"
            ),
            move |s: &WorldState| self.water_near(s, &x2),
        )
    }

    /// x or one of its carriers heats (or blends) and is on.
    fn powered_by(&self, state: &WorldState, x: &str, power: Powered) -> bool {
        let mut chain = vec![ObjectId::from(x)];
        chain.extend(state.carriers(x).into_iter().map(|(c, _)| c.clone()));
        chain
            .iter()
            .any(|c| power.of(self.afford(c)) && state.is_on(c) != Some(false))
    }

    fn powered(&self, x: &ObjectId, verb: &str, power: Powered) -> Check<'_> {
        if self.powered_by(&self.world, x, power) {
            return Ok(());
        }
        let x2 = x.clone();
        let holds = move |s: &WorldState| self.powered_by(s, &x2, power);
        let mut chain = vec![x.clone()];
        chain.extend(self.world.carriers(x).into_iter().map(|(c, _)| c.clone()));
        if let Some(off) = chain.iter().find(|c| power.of(self.afford(c))) {
            return unmet(
                format!("{off} is off; interact({off}, switch_on) first"),
                holds,
            );
        }
        let sources: Vec<&ObjectId> = self
            .world
            .objects
            .keys()
            .filter(|o| power.of(self.afford(o)))
            .collect();
        // Suggest a fixed heat source (a stove, an oven) before a small appliance.
        let fixed: Vec<&ObjectId> = sources
            .iter()
            .copied()
            .filter(|o| !self.afford(o).portable)
            .collect();
        let best = self
            .best_candidate(&fixed)
            .or_else(|| self.best_candidate(&sources));
        let Some(best) = best else {
            return refuse(
                FindingKind::Affordance,
                format!(
                    "nothing in this scene can {verb} {x}: it has no {}",
                    power.examples()
                ),
            );
        };
        let how = match power {
            Powered::Heats => format!("put it (or the pan it is in) on or in {best}"),
            Powered::Blends => format!("put it in {best}"),
        };
        unmet(
            format!("to {verb} {x} it must be {}; {how} first", power.where_()),
            holds,
        )
    }

    fn holds_food(&self, state: &WorldState, x: &str) -> bool {
        state.agent.hands.held().any(|h| {
            h.as_str() != x
                && (self.afford(h).food
                    || state
                        .objects
                        .keys()
                        .any(|o| o.as_str() != x && self.afford(o).food && state.carries(h, o)))
        })
    }

    /// Something held that is food or carries food (the seasoning).
    fn seasoning(&self, x: &ObjectId, verb: &str) -> Check<'_> {
        if self.holds_food(&self.world, x) {
            return Ok(());
        }
        let x2 = x.clone();
        unmet(
            format!("{verb} needs the seasoning in hand (salt, pepper, spices); take it first"),
            move |s: &WorldState| self.holds_food(s, &x2),
        )
    }
}

/// What a cook or blend action needs from x or its carriers.
#[derive(Debug, Clone, Copy)]
enum Powered {
    Heats,
    Blends,
}

impl Powered {
    fn of(self, a: &Affordances) -> bool {
        match self {
            Powered::Heats => a.heats,
            Powered::Blends => a.blends,
        }
    }

    fn examples(self) -> &'static str {
        match self {
            Powered::Heats => "stove, oven, microwave, kettle or other heat source",
            Powered::Blends => "blender, mixer or food processor",
        }
    }

    fn where_(self) -> &'static str {
        match self {
            Powered::Heats => "on or in a heat source that is on",
            Powered::Blends => "in a blender or mixer that is on",
        }
    }
}

fn describe(position: Position, primitive: &str) -> String {
    if primitive.is_empty() {
        position.to_string()
    } else {
        format!("{position} {primitive}")
    }
}

#[cfg(test)]
mod tests {
    /// ARCHITECTURE.md's invariant: the executor runs no model and reads no judging
    /// knowledge. Its sources name neither the engine nor the judging modules (the needles
    /// are assembled here so that this test does not find itself).
    #[test]
    fn the_executor_reaches_no_model_and_no_judging_knowledge() {
        let sources = [
            ("mod.rs", include_str!("mod.rs")),
            ("affordance.rs", include_str!("affordance.rs")),
            ("state.rs", include_str!("state.rs")),
            ("trace.rs", include_str!("trace.rs")),
        ];
        let needles = [
            ["crate::", "engine"].concat(),
            ["Text", "Generator"].concat(),
            ["data::", "substitution"].concat(),
            ["data::", "requirements"].concat(),
            ["Data", "set"].concat(),
            ["Lexi", "con"].concat(),
        ];
        for (file, text) in sources {
            let code = text.split("#[cfg(test)]").next().unwrap_or(text);
            for needle in &needles {
                assert!(!code.contains(needle.as_str()), "{file} mentions {needle}");
            }
        }
    }
}
