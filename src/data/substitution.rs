//! Substitution knowledge: functional classes of objects that can stand in for each other in an
//! activity (heat sources, cooking vessels, cutting tools, acids, fats, ...). It is read by the
//! judge and by the feasibility filter of the evaluation pairs, and never shown to the model:
//! giving it to the prompts would leak the answer the transfer chain is meant to find.

use crate::data::lexicon::class_covers;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A set of object kinds that fill the same function.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FunctionalClass {
    /// snake_case id used by task requirements, e.g. `heat_source`.
    pub id: String,
    /// One sentence saying what the members have in common.
    pub description: String,
    /// Class paths or class-path prefixes of the members, e.g. `appliance/heat` or
    /// `tool/cookware/frying_pan`.
    pub members: Vec<String>,
}

impl FunctionalClass {
    /// True when an object with this class path belongs to the class.
    pub fn admits(&self, class_path: &str) -> bool {
        self.members.iter().any(|m| class_covers(m, class_path))
    }
}

/// The substitution knowledge file (`data/knowledge/substitutions.json`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SubstitutionKnowledge {
    pub classes: Vec<FunctionalClass>,
}

impl SubstitutionKnowledge {
    /// The functional class with this id.
    pub fn class(&self, id: &str) -> Option<&FunctionalClass> {
        self.classes.iter().find(|c| c.id == id)
    }
}
