//! The executor's world: where every object is, which are open or on, what the agent holds and
//! where it stands, and the [`Change`]s primitives make to it.
//!
//! Every change goes through [`WorldState::apply`], which the executor uses itself and a
//! report uses to replay a trace from its initial state, so the two cannot disagree.

use crate::data::scene::Relation;
use crate::transfer::executor::affordance::Affordances;
use crate::transfer::plan::{DropRelation, ObjectId};
use crate::transfer::scene::Scene;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One of the agent's two hands.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    Right,
    Left,
}

impl Hand {
    pub const BOTH: [Hand; 2] = [Hand::Right, Hand::Left];
}

/// What the agent holds.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Hands {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right: Option<ObjectId>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left: Option<ObjectId>,
}

impl Hands {
    pub fn get(&self, hand: Hand) -> Option<&ObjectId> {
        match hand {
            Hand::Right => self.right.as_ref(),
            Hand::Left => self.left.as_ref(),
        }
    }

    fn slot(&mut self, hand: Hand) -> &mut Option<ObjectId> {
        match hand {
            Hand::Right => &mut self.right,
            Hand::Left => &mut self.left,
        }
    }

    /// The first empty hand, right before left.
    pub fn free(&self) -> Option<Hand> {
        Hand::BOTH.into_iter().find(|&h| self.get(h).is_none())
    }

    /// The held objects, right hand first.
    pub fn held(&self) -> impl Iterator<Item = &ObjectId> {
        self.right.iter().chain(self.left.iter())
    }
}

/// The agent: where it last moved to and what it holds.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AgentState {
    /// The object of the last `move`; `None` before the first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at: Option<ObjectId>,
    /// The place the agent is near: the outermost carrier of `at` when it moved there (the
    /// counter the cutting board lies on, the fridge the egg is in). Everything whose
    /// outermost carrier is this object is within reach.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near: Option<ObjectId>,
    pub hands: Hands,
}

/// Where an object comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    // A node of the target scene.
    Scene,
    // Made by the plan step with this index in S_t.
    Made { step: usize },
}

/// Where an object is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Place {
    /// Stands on its own (the scene places it nowhere): the agent reaches it by moving to it.
    Free,
    /// In one of the agent's hands.
    Held(Hand),
    /// Inside another object (`x in y`, and `y holds x` in the scene).
    In(ObjectId),
    /// On another object.
    On(ObjectId),
}

impl Place {
    /// The object this one is in or on.
    pub fn carrier(&self) -> Option<&ObjectId> {
        match self {
            Place::In(c) | Place::On(c) => Some(c),
            Place::Free | Place::Held(_) => None,
        }
    }
}

/// One object's state.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct ObjectState {
    pub name: String,
    pub origin: Origin,
    pub place: Place,
    /// `Some(true)` open, `Some(false)` closed, `None` does not open.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub open: Option<bool>,
    /// `Some(true)` on, `Some(false)` off, `None` has no switch.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on: Option<bool>,
    /// The scene's initial state, then what actions made of it ("chopped", "fried"), in order,
    /// each once.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub states: Vec<String>,
}

/// A change one primitive (or the start of a step that makes a product) makes to the world.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "change", rename_all = "snake_case")]
pub enum Change {
    /// The agent went to `to` and is now near `near` (see [`AgentState::near`]).
    Moved {
        to: ObjectId,
        near: ObjectId,
    },
    /// The agent picked `object` up into `hand`.
    Took {
        object: ObjectId,
        hand: Hand,
    },
    /// `object` was put on or into `target` (from a hand or out of a held vessel).
    Put {
        object: ObjectId,
        relation: DropRelation,
        target: ObjectId,
    },
    Opened {
        object: ObjectId,
    },
    Closed {
        object: ObjectId,
    },
    SwitchedOn {
        object: ObjectId,
    },
    SwitchedOff {
        object: ObjectId,
    },
    /// A product came into being at `place`, made by the step with index `step` in S_t.
    Made {
        object: ObjectId,
        name: String,
        step: usize,
        place: Place,
    },
    /// An action left `object` in `state` ("chopped").
    Became {
        object: ObjectId,
        state: String,
    },
}

/// Where an object's chain of carriers ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Root {
    /// In a hand, or in or on something in a hand.
    Agent,
    /// The outermost carrier (or the object itself when it stands free).
    Object(ObjectId),
}

/// Every object and the agent.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct WorldState {
    pub objects: BTreeMap<ObjectId, ObjectState>,
    pub agent: AgentState,
}

impl WorldState {
    /// The target scene before the activity. Tolerates an unsound scene without panicking
    /// (the task validation rejects those first): the first node of a duplicated id wins, and
    /// edges to unknown ids, to the object itself, placing an object a second time, or closing
    /// a placement cycle are ignored.
    pub fn from_scene(scene: &Scene, affordances: &BTreeMap<ObjectId, Affordances>) -> WorldState {
        let mut world = WorldState::default();
        for node in &scene.nodes {
            let id = ObjectId::from(node.id.as_str());
            if world.objects.contains_key(&id) {
                continue;
            }
            let afford = affordances.get(&id);
            world.objects.insert(
                id,
                ObjectState {
                    name: node.name.clone(),
                    origin: Origin::Scene,
                    place: Place::Free,
                    open: afford.and_then(|a| a.opens),
                    on: afford.and_then(|a| a.switches),
                    states: node.initial_state.iter().cloned().collect(),
                },
            );
        }
        for edge in &scene.edges {
            let placed = ObjectId::from(edge.placed());
            let carrier = ObjectId::from(edge.carrier());
            let sound = placed != carrier
                && world.objects.contains_key(&carrier)
                && world.objects.get(&placed).map(|o| &o.place) == Some(&Place::Free)
                && !world.carries(&placed, &carrier);
            if !sound {
                continue;
            }
            let place = match edge.relation {
                Relation::In | Relation::Holds => Place::In(carrier),
                Relation::On => Place::On(carrier),
            };
            if let Some(object) = world.objects.get_mut(&placed) {
                object.place = place;
            }
        }
        world
    }

    pub fn object(&self, id: &str) -> Option<&ObjectState> {
        self.objects.get(id)
    }

    /// Applies one change. Changes the executor did not make (a hand-edited trace) never
    /// panic: a change to an unknown object does nothing.
    pub fn apply(&mut self, change: &Change) {
        match change {
            Change::Moved { to, near } => {
                self.agent.at = Some(to.clone());
                self.agent.near = Some(near.clone());
            }
            Change::Took { object, hand } => {
                if !self.objects.contains_key(object) {
                    return;
                }
                self.release(object);
                if let Some(previous) = self.agent.hands.slot(*hand).replace(object.clone()) {
                    // Never made by the executor (it takes into a free hand only); keep the
                    // one-place invariant for a replayed trace anyway.
                    if let Some(o) = self.objects.get_mut(&previous) {
                        o.place = Place::Free;
                    }
                }
                if let Some(o) = self.objects.get_mut(object) {
                    o.place = Place::Held(*hand);
                }
            }
            Change::Put {
                object,
                relation,
                target,
            } => {
                if !self.objects.contains_key(object)
                    || !self.objects.contains_key(target)
                    || object == target
                    || self.carries(object, target)
                {
                    return;
                }
                self.release(object);
                if let Some(o) = self.objects.get_mut(object) {
                    o.place = match relation {
                        DropRelation::In => Place::In(target.clone()),
                        DropRelation::On => Place::On(target.clone()),
                    };
                }
            }
            Change::Opened { object } | Change::Closed { object } => {
                if let Some(o) = self.objects.get_mut(object) {
                    o.open = Some(matches!(change, Change::Opened { .. }));
                }
            }
            Change::SwitchedOn { object } | Change::SwitchedOff { object } => {
                if let Some(o) = self.objects.get_mut(object) {
                    o.on = Some(matches!(change, Change::SwitchedOn { .. }));
                }
            }
            Change::Made {
                object,
                name,
                step,
                place,
            } => {
                if self.objects.contains_key(object) {
                    return;
                }
                let place = match place {
                    Place::In(c) | Place::On(c) if !self.objects.contains_key(c) => Place::Free,
                    Place::Held(_) => Place::Free,
                    other => other.clone(),
                };
                self.objects.insert(
                    object.clone(),
                    ObjectState {
                        name: name.clone(),
                        origin: Origin::Made { step: *step },
                        place,
                        open: None,
                        on: None,
                        states: Vec::new(),
                    },
                );
            }
            Change::Became { object, state } => {
                if let Some(o) = self.objects.get_mut(object) {
                    if !o.states.contains(state) {
                        o.states.push(state.clone());
                    }
                }
            }
        }
    }

    /// Empties the hand that holds `object`, if one does.
    fn release(&mut self, object: &ObjectId) {
        for hand in Hand::BOTH {
            let slot = self.agent.hands.slot(hand);
            if slot.as_ref() == Some(object) {
                *slot = None;
            }
        }
    }

    /// The carriers of `id`, innermost first, each with the place that links the previous
    /// object to it. Bounded by the number of objects, so a cycle cannot hang it.
    pub fn carriers(&self, id: &str) -> Vec<(&ObjectId, &Place)> {
        let mut chain = Vec::new();
        let mut current = id;
        while let Some(object) = self.objects.get(current) {
            let Some(carrier) = object.place.carrier() else {
                break;
            };
            if chain.len() > self.objects.len() {
                break;
            }
            chain.push((carrier, &object.place));
            current = carrier;
        }
        chain
    }

    /// True when `outer` carries `inner`, directly or through other objects.
    pub fn carries(&self, outer: &str, inner: &str) -> bool {
        self.carriers(inner)
            .iter()
            .any(|(c, _)| c.as_str() == outer)
    }

    /// Where the chain of carriers of `id` ends.
    pub fn root(&self, id: &str) -> Root {
        let chain = self.carriers(id);
        let top = chain.last().map(|(c, _)| c.as_str()).unwrap_or(id);
        match self.objects.get(top).map(|o| &o.place) {
            Some(Place::Held(_)) => Root::Agent,
            _ => Root::Object(ObjectId::from(top)),
        }
    }

    /// True when `id` is in a hand or in or on something in a hand.
    pub fn with_agent(&self, id: &str) -> bool {
        self.root(id) == Root::Agent
    }

    /// True when `id` is held directly.
    pub fn held(&self, id: &str) -> bool {
        matches!(self.objects.get(id).map(|o| &o.place), Some(Place::Held(_)))
    }

    /// True when the agent can reach `id` without moving: it is with the agent, or its
    /// outermost carrier is the place the agent is near.
    pub fn near(&self, id: &str) -> bool {
        match self.root(id) {
            Root::Agent => true,
            Root::Object(root) => self.agent.near.as_ref() == Some(&root),
        }
    }

    /// The outermost closed object `id` is inside (through `in` links), if any: what has to
    /// be opened first to reach it.
    pub fn closed_around(&self, id: &str) -> Option<&ObjectId> {
        self.carriers(id)
            .into_iter()
            .filter(|(carrier, place)| {
                matches!(place, Place::In(_))
                    && self.objects.get(carrier.as_str()).and_then(|o| o.open) == Some(false)
            })
            .map(|(carrier, _)| carrier)
            .next_back()
    }

    pub fn is_open(&self, id: &str) -> Option<bool> {
        self.objects.get(id).and_then(|o| o.open)
    }

    pub fn is_on(&self, id: &str) -> Option<bool> {
        self.objects.get(id).and_then(|o| o.on)
    }
}
