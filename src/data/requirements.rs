//! Task requirements: for each evaluation video, the few roles its activity cannot do without,
//! the source objects that fill them, and the functional classes whose members are acceptable
//! substitutes. A target scene can host the activity when every role has an acceptable object;
//! a transferred sequence succeeds only if it fills every role with one. This is what lets the
//! benchmark be judged without human raters. Hand-written, one file per evaluation video under
//! `data/requirements/`; the builder never writes them.

use crate::data::lexicon::Lexicon;
use crate::data::scene::SceneGraph;
use crate::data::substitution::SubstitutionKnowledge;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One role of an activity, e.g. `heat_source`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RequiredRole {
    /// snake_case role name, e.g. `protein`, `heat_source`, `cooking_vessel`.
    pub role: String,
    /// Canonical names of the source-graph objects that fill the role in the video.
    pub source_objects: Vec<String>,
    /// Ids of functional classes (`data/knowledge/substitutions.json`) whose members may fill it.
    pub acceptable: Vec<String>,
}

/// The requirement annotation of one evaluation video.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TaskRequirements {
    /// Ego4D video uid.
    pub video_id: String,
    /// The core activity in a few words, verb first, e.g. "cook steak".
    pub activity: String,
    /// The core roles, most important first.
    pub roles: Vec<RequiredRole>,
}

impl RequiredRole {
    /// Names of the objects of `scene` that can fill this role, in node order.
    pub fn candidates<'a>(
        &self,
        scene: &'a SceneGraph,
        lexicon: &Lexicon,
        knowledge: &SubstitutionKnowledge,
    ) -> Vec<&'a str> {
        scene
            .nodes
            .iter()
            .filter(|node| self.admits(&node.name, lexicon, knowledge))
            .map(|node| node.name.as_str())
            .collect()
    }

    /// Whether an object of this name can fill the role: its lexicon class is one of the
    /// acceptable functional classes.
    pub fn admits(&self, name: &str, lexicon: &Lexicon, knowledge: &SubstitutionKnowledge) -> bool {
        lexicon.class_path(name).is_some_and(|path| {
            self.acceptable
                .iter()
                .filter_map(|id| knowledge.class(id))
                .any(|c| c.admits(path))
        })
    }
}

impl TaskRequirements {
    /// Roles that no object of `scene` can fill; empty means the activity is feasible there.
    pub fn unmet_roles(
        &self,
        scene: &SceneGraph,
        lexicon: &Lexicon,
        knowledge: &SubstitutionKnowledge,
    ) -> Vec<&str> {
        self.roles
            .iter()
            .filter(|role| role.candidates(scene, lexicon, knowledge).is_empty())
            .map(|role| role.role.as_str())
            .collect()
    }
}
