//! Primitive plans: each target step of S_t decomposed into the four primitives of the paper,
//! `move(x)`, `take(x)`, `drop(x, on|in, y)` and `interact(x, action)`, over the ids of the
//! target scene G_t and the products the activity makes.
//!
//! These types are the interface between decomposition (which decodes a language model's output
//! into [`Primitive`]s under their JSON Schema) and the executor
//! ([`crate::transfer::executor`]), which runs a [`Plan`] over the target scene and says which
//! step and primitive fail and why. The rules each primitive and action follows are the
//! executor's specification and live in its module docs; this module says what a plan is.
//!
//! # Shape, and why it is this flat
//!
//! A primitive is one small JSON object tagged by its name, with the same first field in all
//! four:
//!
//! ```json
//! {"primitive": "move", "object": "fridge_1"}
//! {"primitive": "take", "object": "egg_1"}
//! {"primitive": "drop", "object": "egg_1", "relation": "in", "target": "frying_pan_1"}
//! {"primitive": "interact", "object": "stove_1", "action": "switch_on"}
//! ```
//!
//! Under a grammar a small model picks the tag from four words and then fills one to three
//! fields whose values are enums: object ids ([`ObjectId`], one `$defs/ObjectId` node in the
//! schema that the caller narrows to G_t's ids and the products made so far with
//! [`crate::engine::json::restrict_enum`]), `in`/`on`, and the closed set of [`Action`]s. `move`
//! names its destination `object` rather than `target` so that every primitive starts the same
//! way and the model never has to choose a field name.
//!
//! # Products made during the activity
//!
//! Dough, batter, boiled water or a sandwich do not exist in G_t before the activity. The step
//! that makes one lists it in [`StepPlan::makes`] as a [`Product`]: a new id (which must not be
//! an id of the scene or of an earlier product), a name, and optionally the object it is made
//! `in` (the bowl the dough is mixed in, the kettle the water boils in). A product exists from
//! the start of the step that makes it, so that step's own primitives may already handle it
//! ("knead the dough"), and every later step may use it like any scene object. It appears
//! inside its `in` object when one is given, and otherwise on the object the agent stands at
//! (or on its own, when the agent has not moved yet). Products stay distinguishable from scene
//! objects everywhere: the executor records each object's origin, and the trace records the
//! step that made each product.

use crate::transfer::scene::Scene;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::fmt;

/// The id of an object of the target scene or of a product the plan makes.
///
/// A newtype so that its JSON Schema is one definition (`$defs/ObjectId`) that a caller can
/// narrow to the ids that exist, instead of one string per field.
#[derive(
    Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(transparent)]
pub struct ObjectId(pub String);

impl ObjectId {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for ObjectId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl From<&str> for ObjectId {
    fn from(id: &str) -> ObjectId {
        ObjectId(id.to_owned())
    }
}

impl From<String> for ObjectId {
    fn from(id: String) -> ObjectId {
        ObjectId(id)
    }
}

impl AsRef<str> for ObjectId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

impl std::borrow::Borrow<str> for ObjectId {
    fn borrow(&self) -> &str {
        &self.0
    }
}

/// Where `drop` puts an object: on a surface or into something with an inside.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum DropRelation {
    // Resting on the target's surface: a pan on the stove, bread on a plate.
    On,
    // Inside the target: an egg in a pan, milk into a bowl, a knife in a drawer.
    In,
}

impl DropRelation {
    pub fn as_str(self) -> &'static str {
        match self {
            DropRelation::On => "on",
            DropRelation::In => "in",
        }
    }
}

/// One primitive action of the agent.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "primitive", rename_all = "snake_case", deny_unknown_fields)]
pub enum Primitive {
    /// Go to an object: the agent is then near it and near everything placed with it.
    Move { object: ObjectId },
    /// Pick an object up into a free hand.
    Take { object: ObjectId },
    /// Put a held object (or the contents of a held vessel) on or into a target.
    Drop {
        object: ObjectId,
        relation: DropRelation,
        target: ObjectId,
    },
    /// Do something to an object: open it, switch it on, cut it with a held knife, ...
    Interact { object: ObjectId, action: Action },
}

impl Primitive {
    /// The primitive's name as in the paper: `move`, `take`, `drop` or `interact`.
    pub fn name(&self) -> &'static str {
        match self {
            Primitive::Move { .. } => "move",
            Primitive::Take { .. } => "take",
            Primitive::Drop { .. } => "drop",
            Primitive::Interact { .. } => "interact",
        }
    }

    /// The object the primitive acts on (for `move`, its destination).
    pub fn object(&self) -> &ObjectId {
        match self {
            Primitive::Move { object }
            | Primitive::Take { object }
            | Primitive::Drop { object, .. }
            | Primitive::Interact { object, .. } => object,
        }
    }

    /// Every object id the primitive names, in order.
    pub fn ids(&self) -> Vec<&ObjectId> {
        match self {
            Primitive::Drop { object, target, .. } => vec![object, target],
            other => vec![other.object()],
        }
    }

    /// `move(x)`.
    pub fn move_to(object: impl Into<ObjectId>) -> Primitive {
        Primitive::Move {
            object: object.into(),
        }
    }

    /// `take(x)`.
    pub fn take(object: impl Into<ObjectId>) -> Primitive {
        Primitive::Take {
            object: object.into(),
        }
    }

    /// `drop(x, relation, y)`.
    pub fn drop(
        object: impl Into<ObjectId>,
        relation: DropRelation,
        target: impl Into<ObjectId>,
    ) -> Primitive {
        Primitive::Drop {
            object: object.into(),
            relation,
            target: target.into(),
        }
    }

    /// `interact(x, action)`.
    pub fn interact(object: impl Into<ObjectId>, action: Action) -> Primitive {
        Primitive::Interact {
            object: object.into(),
            action,
        }
    }
}

/// `move(fridge_1)`, `take(egg_1)`, `drop(egg_1, in, pan_1)`, `interact(stove_1, switch_on)`:
/// the paper's notation, used in messages and traces.
impl fmt::Display for Primitive {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Primitive::Move { object } => write!(f, "move({object})"),
            Primitive::Take { object } => write!(f, "take({object})"),
            Primitive::Drop {
                object,
                relation,
                target,
            } => write!(f, "drop({object}, {}, {target})", relation.as_str()),
            Primitive::Interact { object, action } => {
                write!(f, "interact({object}, {})", action.as_str())
            }
        }
    }
}

/// A primitive written in the paper's notation that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{text}` is not a primitive: {reason} (write move(x), take(x), drop(x, on|in, y) or interact(x, action))")]
pub struct ParsePrimitiveError {
    pub text: String,
    pub reason: String,
}

/// Parses the notation [`Primitive`]'s `Display` writes, for hand-written plans and tests.
impl std::str::FromStr for Primitive {
    type Err = ParsePrimitiveError;

    fn from_str(text: &str) -> Result<Primitive, ParsePrimitiveError> {
        let fail = |reason: String| ParsePrimitiveError {
            text: text.to_owned(),
            reason,
        };
        let trimmed = text.trim();
        let (name, rest) = trimmed
            .split_once('(')
            .ok_or_else(|| fail("no `(`".into()))?;
        let inner = rest
            .strip_suffix(')')
            .ok_or_else(|| fail("it does not end with `)`".into()))?;
        let args: Vec<&str> = inner.split(',').map(str::trim).collect();
        if args.iter().any(|a| a.is_empty()) {
            return Err(fail("an argument is empty".into()));
        }
        let arity = |n: usize| {
            if args.len() == n {
                Ok(())
            } else {
                Err(fail(format!(
                    "`{}` takes {n} argument(s), not {}",
                    name.trim(),
                    args.len()
                )))
            }
        };
        match name.trim() {
            "move" => arity(1).map(|_| Primitive::move_to(args[0])),
            "take" => arity(1).map(|_| Primitive::take(args[0])),
            "drop" => {
                arity(3)?;
                let relation = match args[1] {
                    "on" => DropRelation::On,
                    "in" => DropRelation::In,
                    other => return Err(fail(format!("`{other}` is neither `on` nor `in`"))),
                };
                Ok(Primitive::drop(args[0], relation, args[2]))
            }
            "interact" => {
                arity(2)?;
                let action = Action::parse(args[1])
                    .ok_or_else(|| fail(format!("`{}` is not an action", args[1])))?;
                Ok(Primitive::interact(args[0], action))
            }
            other => Err(fail(format!("unknown primitive `{other}`"))),
        }
    }
}

/// Defines [`Action`] from one table: variant, JSON name, and the state an object is in after
/// the action (`None` for actions that change a door or a switch, or nothing).
macro_rules! actions {
    ($(#[$meta:meta])* enum Action { $($variant:ident => $name:literal, $state:expr;)* }) => {
        $(#[$meta])*
        #[derive(
            Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize,
            JsonSchema,
        )]
        #[serde(rename_all = "snake_case")]
        pub enum Action {
            $($variant,)*
        }

        impl Action {
            /// Every action, in schema order.
            pub const ALL: &'static [Action] = &[$(Action::$variant,)*];

            /// The snake_case name used in JSON and in the paper's notation.
            pub fn as_str(self) -> &'static str {
                match self {
                    $(Action::$variant => $name,)*
                }
            }

            /// The state an object is in after the action ("chopped", "fried"), as the
            /// executor records it; `None` for actions that change a door or a switch instead,
            /// or nothing.
            pub fn result_state(self) -> Option<&'static str> {
                match self {
                    $(Action::$variant => $state,)*
                }
            }
        }
    };
}

actions! {
    /// The closed set of things `interact` can do. Several verbs share one rule (`slice`, `chop`,
    /// `dice` and `mince` are all cuts) so that a model can pick the verb its step says; the
    /// executor's module docs give each group's rule, summarised here:
    ///
    /// | group | verbs | needs (besides the agent near the object) |
    /// |---|---|---|
    /// | open | `open` / `close` | the object opens; `open` needs a free hand |
    /// | switch | `switch_on` / `switch_off` | the object has a switch |
    /// | cut | `cut` `slice` `chop` `dice` `mince` | food, a held cutting tool |
    /// | peel | `peel` | food, a held peeler or knife, or the food itself in hand |
    /// | grate | `grate` | food, a grater held or within reach |
    /// | mash | `mash` `grind` `crush` | food, a held masher, fork or pestle |
    /// | stir | `stir` `mix` `whisk` `beat` | food or a vessel, a held stirring tool |
    /// | pour | `pour` | the object held (or in a held vessel), open if it opens |
    /// | fill | `fill` | a vessel, a sink, tap or water within reach |
    /// | wash | `wash` `rinse` | a sink, tap or water within reach |
    /// | wipe | `wipe` `dry` | a held towel, cloth or sponge |
    /// | cook | `cook` `fry` `boil` `bake` `heat` `toast` `grill` `roast` `simmer` `steam` | food or a vessel, on or in a heat source that is on |
    /// | blend | `blend` | food or a vessel in a blender or mixer that is on |
    /// | season | `season` `sprinkle` | food, a held seasoning (food, or a vessel holding it) |
    /// | knead | `knead` | food, a free hand |
    /// | roll | `roll` | food, a held rolling pin or mat |
    /// | spread | `spread` | food, a held knife, spatula, spoon or brush |
    /// | squeeze, crack | `squeeze` `crack` | food, held |
    /// | eat | `eat` `drink` `taste` | food |
    /// | use | `use` `measure` `weigh` | nothing else (set a timer, weigh on a scale) |
    ///
    /// (The variants carry no doc comments so that the schema lists the values as one `enum`.)
    enum Action {
    Open => "open", None;
    Close => "close", None;
    SwitchOn => "switch_on", None;
    SwitchOff => "switch_off", None;
    Cut => "cut", Some("cut");
    Slice => "slice", Some("sliced");
    Chop => "chop", Some("chopped");
    Dice => "dice", Some("diced");
    Mince => "mince", Some("minced");
    Peel => "peel", Some("peeled");
    Grate => "grate", Some("grated");
    Mash => "mash", Some("mashed");
    Grind => "grind", Some("ground");
    Crush => "crush", Some("crushed");
    Stir => "stir", Some("stirred");
    Mix => "mix", Some("mixed");
    Whisk => "whisk", Some("whisked");
    Beat => "beat", Some("beaten");
    Pour => "pour", Some("poured");
    Fill => "fill", Some("filled");
    Wash => "wash", Some("washed");
    Rinse => "rinse", Some("rinsed");
    Wipe => "wipe", Some("wiped");
    Dry => "dry", Some("dried");
    Cook => "cook", Some("cooked");
    Fry => "fry", Some("fried");
    Boil => "boil", Some("boiled");
    Bake => "bake", Some("baked");
    Heat => "heat", Some("heated");
    Toast => "toast", Some("toasted");
    Grill => "grill", Some("grilled");
    Roast => "roast", Some("roasted");
    Simmer => "simmer", Some("simmered");
    Steam => "steam", Some("steamed");
    Blend => "blend", Some("blended");
    Season => "season", Some("seasoned");
    Sprinkle => "sprinkle", Some("sprinkled");
    Knead => "knead", Some("kneaded");
    Roll => "roll", Some("rolled");
    Spread => "spread", Some("spread");
    Squeeze => "squeeze", Some("squeezed");
    Crack => "crack", Some("cracked");
    Eat => "eat", Some("eaten");
    Drink => "drink", Some("drunk");
    Taste => "taste", Some("tasted");
    Use => "use", None;
    Measure => "measure", None;
    Weigh => "weigh", None;
    }
}

/// The groups of verbs that follow one rule (see [`Action`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ActionGroup {
    Open,
    Close,
    SwitchOn,
    SwitchOff,
    Cut,
    Peel,
    Grate,
    Mash,
    Stir,
    Pour,
    Fill,
    Wash,
    Wipe,
    Cook,
    Blend,
    Season,
    Knead,
    Roll,
    Spread,
    Squeeze,
    Crack,
    Eat,
    Use,
}

impl Action {
    /// Parses the snake_case name; `None` outside the closed set.
    pub fn parse(name: &str) -> Option<Action> {
        Action::ALL.iter().copied().find(|a| a.as_str() == name)
    }

    /// The rule this verb follows.
    pub fn group(self) -> ActionGroup {
        use Action as A;
        use ActionGroup as G;
        match self {
            A::Open => G::Open,
            A::Close => G::Close,
            A::SwitchOn => G::SwitchOn,
            A::SwitchOff => G::SwitchOff,
            A::Cut | A::Slice | A::Chop | A::Dice | A::Mince => G::Cut,
            A::Peel => G::Peel,
            A::Grate => G::Grate,
            A::Mash | A::Grind | A::Crush => G::Mash,
            A::Stir | A::Mix | A::Whisk | A::Beat => G::Stir,
            A::Pour => G::Pour,
            A::Fill => G::Fill,
            A::Wash | A::Rinse => G::Wash,
            A::Wipe | A::Dry => G::Wipe,
            A::Cook
            | A::Fry
            | A::Boil
            | A::Bake
            | A::Heat
            | A::Toast
            | A::Grill
            | A::Roast
            | A::Simmer
            | A::Steam => G::Cook,
            A::Blend => G::Blend,
            A::Season | A::Sprinkle => G::Season,
            A::Knead => G::Knead,
            A::Roll => G::Roll,
            A::Spread => G::Spread,
            A::Squeeze => G::Squeeze,
            A::Crack => G::Crack,
            A::Eat | A::Drink | A::Taste => G::Eat,
            A::Use | A::Measure | A::Weigh => G::Use,
        }
    }
}

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Something a step makes that did not exist before (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Product {
    /// A new id: not an id of the target scene and not made by an earlier step. (A plain
    /// string in the schema, so that narrowing `$defs/ObjectId` to the ids that exist leaves
    /// new ids possible here.)
    #[schemars(with = "String")]
    pub id: ObjectId,
    /// What it is, in plain words ("dough", "boiled water").
    pub name: String,
    /// The object it is made in (a bowl, a kettle, a pan), when it is made in one. Absent: it
    /// appears on the object the agent stands at.
    #[serde(rename = "in", default, skip_serializing_if = "Option::is_none")]
    pub vessel: Option<ObjectId>,
}

/// One target step with its primitives.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepPlan {
    /// The step's index in S_t (0-based; messages number steps from 1).
    pub step: usize,
    /// The target step's description, as in S_t.
    pub description: String,
    /// Products this step makes; they exist from the start of the step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub makes: Vec<Product>,
    /// The step's primitives, in order.
    pub primitives: Vec<Primitive>,
}

/// A target sequence decomposed into primitives: one [`StepPlan`] per step of S_t, in order.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    pub steps: Vec<StepPlan>,
}

/// A structural problem of a plan, at a JSON pointer into the plan document.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct PlanProblem {
    /// JSON pointer into the plan, e.g. `/steps/2/makes/0/id`.
    pub pointer: String,
    pub problem: String,
}

impl Plan {
    /// Every primitive with its position: (index of the step in `steps`, index of the
    /// primitive in the step, the primitive).
    pub fn primitives(&self) -> impl Iterator<Item = (usize, usize, &Primitive)> {
        self.steps.iter().enumerate().flat_map(|(s, step)| {
            step.primitives
                .iter()
                .enumerate()
                .map(move |(p, primitive)| (s, p, primitive))
        })
    }

    /// Steps out of order and malformed products (see [`product_problem`]). These are the
    /// problems that make a plan unreadable rather than unexecutable; the executor reports
    /// the product ones as findings too, so running a plan never needs this first.
    pub fn problems(&self, scene: &Scene) -> Vec<PlanProblem> {
        let mut problems = Vec::new();
        let mut made: BTreeSet<&str> = BTreeSet::new();
        for (s, step) in self.steps.iter().enumerate() {
            if s > 0 && step.step <= self.steps[s - 1].step {
                problems.push(PlanProblem {
                    pointer: format!("/steps/{s}/step"),
                    problem: format!(
                        "step index {} does not follow {}: steps are listed once each, in the \
                         order of S_t",
                        step.step,
                        self.steps[s - 1].step
                    ),
                });
            }
            for (m, product) in step.makes.iter().enumerate() {
                if let Some(problem) = product_problem(product, scene, &made) {
                    problems.push(PlanProblem {
                        pointer: format!("/steps/{s}/makes/{m}"),
                        problem,
                    });
                } else {
                    made.insert(product.id.as_str());
                }
            }
        }
        problems
    }
}

/// Why `product` cannot be made given the scene and the ids of the products made before it;
/// `None` when it can. Its `in` object is not checked here: whether that exists is a question
/// of execution (it may be a product too).
pub fn product_problem(product: &Product, scene: &Scene, made: &BTreeSet<&str>) -> Option<String> {
    let id = product.id.as_str();
    if id.trim().is_empty() {
        return Some("a product needs a non-empty `id`".into());
    }
    if product.name.trim().is_empty() {
        return Some(format!("product `{id}` has an empty `name`"));
    }
    if let Some(node) = scene.node(id) {
        return Some(format!(
            "product id `{id}` is already the id of the scene's {}; a made object needs its own \
             id (e.g. `{id}_made`), or use the scene's `{id}` instead of making one",
            node.name
        ));
    }
    if made.contains(id) {
        return Some(format!(
            "product `{id}` is made twice; give the second one its own id or use the first"
        ));
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn primitives_are_flat_tagged_objects() {
        let primitives = vec![
            Primitive::move_to("fridge_1"),
            Primitive::take("egg_1"),
            Primitive::drop("egg_1", DropRelation::In, "pan_1"),
            Primitive::interact("stove_1", Action::SwitchOn),
        ];
        let value = serde_json::to_value(&primitives).unwrap();
        assert_eq!(
            value,
            json!([
                {"primitive": "move", "object": "fridge_1"},
                {"primitive": "take", "object": "egg_1"},
                {"primitive": "drop", "object": "egg_1", "relation": "in", "target": "pan_1"},
                {"primitive": "interact", "object": "stove_1", "action": "switch_on"},
            ])
        );
        let back: Vec<Primitive> = serde_json::from_value(value).unwrap();
        assert_eq!(back, primitives);
        let unknown = json!({"primitive": "take", "object": "egg_1", "hand": "left"});
        assert!(serde_json::from_value::<Primitive>(unknown).is_err());
    }

    #[test]
    fn the_notation_round_trips() {
        for text in [
            "move(fridge_1)",
            "take(egg_1)",
            "drop(egg_1, in, pan_1)",
            "drop(pan_1, on, stove_1)",
            "interact(stove_1, switch_on)",
        ] {
            let primitive: Primitive = text.parse().unwrap();
            assert_eq!(primitive.to_string(), text);
        }
        for bad in [
            "take egg",
            "take(egg",
            "drop(egg, under, pan)",
            "interact(egg, juggle)",
            "take(a, b)",
            "fly(x)",
            "take()",
        ] {
            let err = bad.parse::<Primitive>().unwrap_err();
            assert!(err.to_string().contains(bad), "{err}");
        }
    }

    #[test]
    fn every_action_has_a_distinct_name_that_parses_back() {
        let names: BTreeSet<&str> = Action::ALL.iter().map(|a| a.as_str()).collect();
        assert_eq!(names.len(), Action::ALL.len());
        for &action in Action::ALL {
            assert_eq!(Action::parse(action.as_str()), Some(action));
            let json = serde_json::to_value(action).unwrap();
            assert_eq!(json, json!(action.as_str()));
        }
    }

    #[test]
    fn the_schema_has_one_id_definition_and_enums_for_the_rest() {
        let schema = crate::engine::json::schema_of::<Plan>();
        crate::engine::json::check_supported(&schema).unwrap();
        let defs = &schema["$defs"];
        assert_eq!(defs["ObjectId"]["type"], "string", "{schema:#}");
        let actions = defs["Action"]["enum"]
            .as_array()
            .expect("Action is one enum");
        assert_eq!(actions.len(), Action::ALL.len());
        assert_eq!(defs["DropRelation"]["enum"], json!(["on", "in"]));
        // Narrowing ids is one edit.
        let mut schema = schema;
        crate::engine::json::restrict_enum(&mut schema, "/$defs/ObjectId", ["egg_1", "pan_1"])
            .unwrap();
        assert_eq!(
            schema["$defs"]["ObjectId"]["enum"],
            json!(["egg_1", "pan_1"])
        );
        // ... which leaves a product's new id free.
        assert_eq!(
            schema["$defs"]["Product"]["properties"]["id"]["type"],
            "string"
        );
    }

    fn scene() -> Scene {
        serde_json::from_value(json!({
            "nodes": [{"id": "flour", "name": "flour"}, {"id": "bowl", "name": "bowl"}]
        }))
        .unwrap()
    }

    #[test]
    fn products_are_checked_against_the_scene_and_each_other() {
        let plan: Plan = serde_json::from_value(json!({"steps": [
            {"step": 0, "description": "make dough", "primitives": [],
             "makes": [{"id": "dough", "name": "dough", "in": "bowl"}]},
            {"step": 1, "description": "make more", "primitives": [],
             "makes": [{"id": "dough", "name": "dough"}, {"id": "flour", "name": "flour"},
                       {"id": " ", "name": "x"}]},
            {"step": 1, "description": "again", "primitives": []},
        ]}))
        .unwrap();
        assert_eq!(plan.steps[0].makes[0].vessel, Some(ObjectId::from("bowl")));
        let problems = plan.problems(&scene());
        let at: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert_eq!(
            at,
            [
                "/steps/1/makes/0",
                "/steps/1/makes/1",
                "/steps/1/makes/2",
                "/steps/2/step"
            ]
        );
        assert!(problems[0].problem.contains("made twice"));
        assert!(problems[1]
            .problem
            .contains("already the id of the scene's flour"));
        assert!(problems[2].problem.contains("non-empty"));
    }
}
