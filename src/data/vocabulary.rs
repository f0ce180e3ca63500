//! The object vocabulary: hand-written knowledge that the silver scene-graph builder uses to
//! turn step texts into objects. It is a source file (`data/knowledge/vocabulary.json`), not
//! derived data. It holds
//! - object concepts: a canonical name, its class path, the surface forms that mention it in
//!   Ego4D step texts, an optional BEHAVIOR-1K synset and an optional usual place;
//! - placement rules: where objects of a class are usually kept when the concept names no place
//!   (perishables in the fridge, dry goods in a cabinet, cutlery in a drawer, ...);
//! - state defaults: the usual initial state of a class (raw vegetables, appliances off);
//! - verb rules: what a verb does to the objects it acts on (the state it leaves them in) and
//!   which tools it implies when the text names none (frying implies a pan and a stove).

use crate::data::scene::{ObjectCategory, Relation};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Where an object is kept: `relation carrier`, e.g. `in fridge`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Place {
    /// `in` or `on` (`holds` is not a place).
    pub relation: Relation,
    /// Canonical name of a furniture or appliance concept.
    pub carrier: String,
}

/// One kind of object and the words that mention it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ObjectConcept {
    /// Canonical name, e.g. "frying pan".
    pub name: String,
    /// `category/class/.../slug(name)`; see [`crate::data::lexicon`].
    pub class_path: String,
    /// Lower-case surface forms, singular and plural and common misspellings, e.g.
    /// `["frying pan", "frypan", "skillet"]`. The canonical name always matches too.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub aliases: Vec<String>,
    /// BEHAVIOR-1K synset, e.g. `frying_pan.n.01`; its properties go into the lexicon.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub synset: Option<String>,
    /// Usual place, overriding the placement rules.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place: Option<Place>,
    /// State before any action; defaults by category (see the builder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_state: Option<String>,
    /// A collective or unspecific name ("vegetables", "utensils", "seasoning", "meat") that a
    /// step text may use for several objects at once. Such a name stays in a source graph
    /// (S mentions it) but is no kind of object a kitchen holds: target scenes never get one
    /// from their base kitchen or from sampling (see [`crate::data::kitchen`]).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub generic: bool,
}

impl ObjectConcept {
    /// The category named by the first class-path segment.
    pub fn category(&self) -> Option<ObjectCategory> {
        ObjectCategory::parse(self.class_path.split('/').next().unwrap_or(""))
    }
}

/// Where objects of a class are usually kept. The rule with the longest matching class wins.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PlacementRule {
    /// Class-path prefix, e.g. `ingredient/vegetable`.
    pub class: String,
    pub place: Place,
}

/// What a verb does to the objects it acts on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct VerbRule {
    /// Lower-case verb forms, e.g. `["fry", "fries", "frying", "fried"]`.
    pub forms: Vec<String>,
    /// State of the acted-on ingredients or products afterwards, e.g. "fried".
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result_state: Option<String>,
    /// State of a mentioned appliance afterwards (e.g. "on" for "turn on", "preheat").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub appliance_state: Option<String>,
    /// Concepts the action needs when the text names none of their category, e.g.
    /// `["frying pan", "stove"]` for frying.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub implies: Vec<String>,
    /// When the verb creates its object (make, prepare, knead, mix), a product it names is
    /// absent before the video (`to_be_made`) unless the product is mentioned earlier.
    #[serde(default)]
    pub creates: bool,
    /// When the verb moves its objects (add, put, pour, serve, throw away): a destination named
    /// after `in`/`into`/`to`/`on`/`onto`, or else an implied destination (the plate for
    /// serving, the trash bin for throwing away), becomes a new placement.
    #[serde(default)]
    pub moves: bool,
}

/// The state an object is in before the video when its concept names none.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StateDefault {
    /// Class-path prefix; the longest matching one wins.
    pub class: String,
    /// e.g. "raw" for vegetables, "off" for appliances, "clean" for tools.
    pub state: String,
}

/// The whole vocabulary file.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ObjectVocabulary {
    pub objects: Vec<ObjectConcept>,
    pub placement: Vec<PlacementRule>,
    pub state_defaults: Vec<StateDefault>,
    pub verbs: Vec<VerbRule>,
}

impl ObjectVocabulary {
    /// The concept with this canonical name.
    pub fn concept(&self, name: &str) -> Option<&ObjectConcept> {
        self.objects.iter().find(|c| c.name == name)
    }

    /// The usual place of a concept: its own `place`, else the most specific placement rule.
    pub fn place_of<'a>(&'a self, concept: &'a ObjectConcept) -> Option<&'a Place> {
        concept.place.as_ref().or_else(|| {
            self.placement
                .iter()
                .filter(|r| crate::data::lexicon::class_covers(&r.class, &concept.class_path))
                .max_by_key(|r| r.class.len())
                .map(|r| &r.place)
        })
    }

    /// The initial state of a concept: its own, else the most specific default, else "present".
    pub fn initial_state_of<'a>(&'a self, concept: &'a ObjectConcept) -> &'a str {
        concept.initial_state.as_deref().unwrap_or_else(|| {
            self.state_defaults
                .iter()
                .filter(|d| crate::data::lexicon::class_covers(&d.class, &concept.class_path))
                .max_by_key(|d| d.class.len())
                .map_or("present", |d| d.state.as_str())
        })
    }
}
