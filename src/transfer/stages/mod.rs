//! The chain's stages, one module each: its output type (serde + schemars), the run-time
//! narrowing of that type's schema to the pair at hand, and the check of what came back.
//!
//! | stage | symbol | output | narrowed to |
//! |---|---|---|---|
//! | [`core_activity`] | Φc | C = verb + noun | noun ∈ words of G's object names |
//! | [`core_property`] | Φp | P = 2 verb + 2 noun key–values | object values ∈ G's names |
//! | [`common_property`] | Φcp | P_cp | each value ∈ {its value in P, `empty`}, keys fixed |
//! | [`target_property`] | Φtp | P_t | kept values fixed; emptied object values ∈ G_t's names |
//! | [`target_sequence`] | Φts | S_t | one entry per source step; object ids ∈ G_t ∪ products |
//! | [`decompose`] | – | primitives per step | primitive names, G_t's ids ∪ products, actions |
//!
//! Prompts are assembled by [`crate::transfer::prompt`]; the stages only say what a valid
//! answer is.

pub mod common_property;
pub mod core_activity;
pub mod core_property;
pub mod decompose;
pub mod target_property;
pub mod target_sequence;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

pub use common_property::EMPTY;
pub use core_activity::CoreActivity;
pub use core_property::{CoreProperty, PropertyEntry, ValueKind};
pub use target_sequence::{Decision, TargetSequence, TargetStep};

/// One model call of the chain.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    // Φc: the core activity C.
    CoreActivity,
    // Φp: the core property P.
    CoreProperty,
    // Φcp: the common property P_cp.
    CommonProperty,
    // Φtp: the target property P_t.
    TargetProperty,
    // Φts: the target sequence S_t (and its rewrites after executor findings).
    TargetSequence,
    // The decomposition of S_t into primitives.
    Decompose,
}

impl Stage {
    pub const ALL: [Stage; 6] = [
        Stage::CoreActivity,
        Stage::CoreProperty,
        Stage::CommonProperty,
        Stage::TargetProperty,
        Stage::TargetSequence,
        Stage::Decompose,
    ];

    /// The snake_case name used in traces and JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::CoreActivity => "core_activity",
            Stage::CoreProperty => "core_property",
            Stage::CommonProperty => "common_property",
            Stage::TargetProperty => "target_property",
            Stage::TargetSequence => "target_sequence",
            Stage::Decompose => "decompose",
        }
    }

    /// The paper's symbol.
    pub fn symbol(self) -> &'static str {
        match self {
            Stage::CoreActivity => "Φc",
            Stage::CoreProperty => "Φp",
            Stage::CommonProperty => "Φcp",
            Stage::TargetProperty => "Φtp",
            Stage::TargetSequence => "Φts",
            Stage::Decompose => "decompose",
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A schema node that the stage code expected in a derived schema and did not find: a bug
/// in this crate (a renamed field), never bad input.
pub(crate) fn node<'a>(schema: &'a mut Value, pointer: &str) -> &'a mut Value {
    schema
        .pointer_mut(pointer)
        .unwrap_or_else(|| panic!("derived schema has no node at {pointer}"))
}

/// The definition `name` of a derived schema, detached (`$defs` entries are referenced by
/// the schema's own `$ref`s; a stage builds its narrowed copies from it).
pub(crate) fn definition(schema: &Value, name: &str) -> Value {
    schema
        .pointer(&format!("/$defs/{name}"))
        .cloned()
        .unwrap_or_else(|| panic!("derived schema has no definition {name}"))
}

/// What a free text of a stage's answer may hold: a letter or digit first, then no JSON or
/// markup characters (braces, brackets, quotes, backslash, `<`, `>`, `|`) and no control
/// characters. Without it a small model tends to run a step's text on into the document's
/// syntax (`"... (salt, pot)}}]} {"`) or copy the `[ids]` of the prompts' step listings.
pub const FREE_TEXT_PATTERN: &str = r#"^[\p{L}\p{N}][^{}\[\]<>|"\\\p{Cc}]*$"#;

/// A string schema for a short free text ([`FREE_TEXT_PATTERN`], `min..=max` characters).
pub(crate) fn short_text(min: usize, max: usize) -> Value {
    serde_json::json!({
        "type": "string",
        "minLength": min,
        "maxLength": max,
        "pattern": FREE_TEXT_PATTERN,
    })
}

/// Whether `text` may be a free text of an answer ([`FREE_TEXT_PATTERN`]): the check the
/// grammar makes, for texts that did not come through it.
pub fn is_free_text(text: &str) -> bool {
    let mut chars = text.chars();
    chars
        .next()
        .is_some_and(|c| c.is_alphabetic() || c.is_numeric())
        && chars.all(|c| !c.is_control() && !"{}[]<>|\"\\".contains(c))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_texts_refuse_json_and_markup_characters_as_the_schema_does() {
        let schema = short_text(3, 96);
        let validator = jsonschema::validator_for(&schema).unwrap();
        for (text, ok) in [
            ("Fry the steak in the pot", true),
            ("Heat oil (a little) in the pot, then add salt.", true),
            ("Crème fraîche on the plate", true),
            ("2 eggs into the bowl", true),
            ("Cook the steak (salt, pot)}}]} {", false),
            ("Cook the steak in the pot [stove, pot]", false),
            ("Say \"done\"", false),
            (" leading space", false),
            ("a <b> tag", false),
            ("line\nbreak", false),
        ] {
            assert_eq!(is_free_text(text), ok, "{text:?}");
            assert_eq!(validator.is_valid(&Value::from(text)), ok, "{text:?}");
        }
    }
}
