//! Φp: the core property P, two dictionaries (one for the verb of C, one for its noun) of
//! exactly two key–value pairs each, the more important first.
//!
//! A dictionary is written as an ordered list of entries so that "ordered by importance" has
//! a representation. Each entry says whether its value names an object or a concept: an
//! object value must be one of G's object names (an enum narrowed at run time), a concept
//! value ("roasting") is a short free text. P_cp and P_t (Φcp, Φtp) have the same type.

use crate::engine::json::{restrict_enum, schema_of, set_const, set_item_bounds};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// What a property value is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ValueKind {
    // An object of the scene, by name ("frying pan").
    Object,
    // A way of doing something or a quality ("roasting", "crispy").
    Concept,
}

/// One key–value pair of a core property dictionary.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PropertyEntry {
    /// The property ("cooking vessel").
    pub key: String,
    pub kind: ValueKind,
    /// An object name when `kind` is `object`, else a concept; `empty` in P_cp when the target
    /// cannot keep it.
    pub value: String,
}

/// A core property: the verb's and the noun's dictionaries, two entries each, the more
/// important first.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CoreProperty {
    /// Properties of the verb of C.
    pub verb: Vec<PropertyEntry>,
    /// Properties of the noun of C.
    pub noun: Vec<PropertyEntry>,
}

/// Entries per dictionary (the paper's two).
pub const ENTRIES: usize = 2;
/// Longest key and concept value, in characters.
pub const MAX_KEY_LEN: usize = 24;
pub const MAX_CONCEPT_LEN: usize = 24;

impl CoreProperty {
    /// Every entry with the dictionary it is in (`verb` or `noun`), in order.
    pub fn entries(&self) -> impl Iterator<Item = (&'static str, &PropertyEntry)> {
        self.verb
            .iter()
            .map(|e| ("verb", e))
            .chain(self.noun.iter().map(|e| ("noun", e)))
    }

    /// Both dictionaries, each with its name.
    pub fn dictionaries(&self) -> [(&'static str, &[PropertyEntry]); 2] {
        [("verb", &self.verb), ("noun", &self.noun)]
    }
}

/// The schema of one entry: the derived `PropertyEntry` with `kind` fixed and `value`
/// replaced by `value` (an enum of names, a const, or a short text).
pub(crate) fn entry_schema(base: &Value, kind: ValueKind, value: Value) -> Value {
    let mut entry = super::definition(base, "PropertyEntry");
    let kind = serde_json::to_value(kind).expect("kind serializes");
    entry["properties"]["kind"] = json!({"const": kind});
    entry["properties"]["value"] = value;
    entry
}

/// The schema of an entry's key: a few lower-case words.
pub(crate) fn key_schema() -> Value {
    json!({"type": "string", "pattern": format!("^[a-z][a-z ]{{1,{}}}$", MAX_KEY_LEN - 1)})
}

/// Φp's schema: two entries per dictionary, each either an object of `names` (G's object
/// names) or a short concept.
pub fn schema(names: &[String]) -> Value {
    let mut schema = schema_of::<CoreProperty>();
    let base = schema.clone();
    let object = {
        let mut value = json!({"type": "string"});
        if restrict_enum(&mut value, "", names.iter().cloned()).is_err() {
            // A scene without names: nothing can be object-valued.
            value = json!({"type": "string", "enum": []});
        }
        value
    };
    let concept = super::short_text(2, MAX_CONCEPT_LEN);
    let mut object_entry = entry_schema(&base, ValueKind::Object, object);
    let mut concept_entry = entry_schema(&base, ValueKind::Concept, concept);
    object_entry["properties"]["key"] = key_schema();
    concept_entry["properties"]["key"] = key_schema();
    let branches = if names.is_empty() {
        json!([concept_entry])
    } else {
        json!([object_entry, concept_entry])
    };
    for dictionary in ["verb", "noun"] {
        let pointer = format!("/properties/{dictionary}");
        *super::node(&mut schema, &format!("{pointer}/items")) = json!({"anyOf": branches});
        set_item_bounds(&mut schema, &pointer, Some(ENTRIES), Some(ENTRIES))
            .expect("derived schema has the dictionary");
    }
    schema
}

/// A schema for exactly the entries of `property`, each entry's key and kind fixed and its
/// value given by `value_of(entry)`: how Φcp and Φtp keep the keys of P.
pub(crate) fn fixed_keys_schema(
    property: &CoreProperty,
    mut value_of: impl FnMut(&PropertyEntry) -> Value,
) -> Value {
    let mut schema = schema_of::<CoreProperty>();
    let base = schema.clone();
    for (dictionary, entries) in property.dictionaries() {
        let items: Vec<Value> = entries
            .iter()
            .map(|entry| {
                let mut item = entry_schema(&base, entry.kind, value_of(entry));
                set_const(&mut item, "/properties/key", entry.key.clone())
                    .expect("entry has a key");
                item
            })
            .collect();
        let pointer = format!("/properties/{dictionary}");
        let array = super::node(&mut schema, &pointer);
        array["prefixItems"] = Value::Array(items);
        array["items"] = Value::Bool(false);
        let n = entries.len();
        set_item_bounds(&mut schema, &pointer, Some(n), Some(n)).expect("dictionary exists");
    }
    schema
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::json::check_supported;

    #[test]
    fn object_values_are_g_names_and_dictionaries_have_two_entries() {
        let schema = schema(&["frying pan".into(), "steak".into()]);
        check_supported(&schema).unwrap();
        let verb = &schema["properties"]["verb"];
        assert_eq!(verb["minItems"], 2);
        assert_eq!(verb["maxItems"], 2);
        let branches = verb["items"]["anyOf"].as_array().unwrap();
        assert_eq!(branches[0]["properties"]["kind"]["const"], "object");
        assert_eq!(
            branches[0]["properties"]["value"]["enum"],
            json!(["frying pan", "steak"])
        );
        assert_eq!(branches[1]["properties"]["kind"]["const"], "concept");
        assert_eq!(
            branches[1]["properties"]["value"]["maxLength"],
            MAX_CONCEPT_LEN
        );
    }

    #[test]
    fn fixed_key_schemas_pin_key_and_kind_in_order() {
        let entry = |key: &str, kind, value: &str| PropertyEntry {
            key: key.into(),
            kind,
            value: value.into(),
        };
        let p = CoreProperty {
            verb: vec![
                entry("method", ValueKind::Concept, "roasting"),
                entry("vessel", ValueKind::Object, "pan"),
            ],
            noun: vec![
                entry("seasoning", ValueKind::Object, "pepper"),
                entry("garnish", ValueKind::Object, "onion"),
            ],
        };
        let schema = fixed_keys_schema(&p, |e| json!({"const": e.value}));
        check_supported(&schema).unwrap();
        let items = schema["properties"]["noun"]["prefixItems"]
            .as_array()
            .unwrap();
        assert_eq!(items[1]["properties"]["key"]["const"], "garnish");
        assert_eq!(items[1]["properties"]["kind"]["const"], "object");
        assert_eq!(items[1]["properties"]["value"]["const"], "onion");
    }
}
