//! Φtp: the target property P_t — every `empty` value of P_cp filled with the closest
//! alternative available in the target scene G_t. Values P_cp kept are fixed (const, forced
//! by the grammar); an emptied object value is an enum of G_t's object names; an emptied
//! concept is a short free text. Keys and kinds stay P's.

use super::common_property::EMPTY;
use super::core_property::{fixed_keys_schema, CoreProperty, ValueKind, MAX_CONCEPT_LEN};
use serde_json::{json, Value};

/// Φtp's schema for the common property `p_cp` and G_t's object names.
pub fn schema(p_cp: &CoreProperty, target_names: &[String]) -> Value {
    fixed_keys_schema(p_cp, |entry| {
        if entry.value != EMPTY {
            return json!({"const": entry.value});
        }
        match entry.kind {
            ValueKind::Object if !target_names.is_empty() => {
                json!({"type": "string", "enum": target_names})
            }
            _ => super::short_text(2, MAX_CONCEPT_LEN),
        }
    })
}

/// True when `p_t` keeps every non-empty value of `p_cp` and every object value it filled is
/// one of `target_names`.
pub fn follows(p_cp: &CoreProperty, p_t: &CoreProperty, target_names: &[String]) -> bool {
    let a: Vec<_> = p_cp.entries().collect();
    let b: Vec<_> = p_t.entries().collect();
    a.len() == b.len()
        && a.iter().zip(&b).all(|((_, cp), (_, t))| {
            cp.key == t.key
                && cp.kind == t.kind
                && if cp.value != EMPTY {
                    t.value == cp.value
                } else {
                    t.kind == ValueKind::Concept || target_names.contains(&t.value)
                }
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::stages::core_property::PropertyEntry;

    #[test]
    fn only_empty_values_are_chosen_and_objects_come_from_g_t() {
        let entry = |key: &str, kind, value: &str| PropertyEntry {
            key: key.into(),
            kind,
            value: value.into(),
        };
        let p_cp = CoreProperty {
            verb: vec![
                entry("method", ValueKind::Concept, "roasting"),
                entry("vessel", ValueKind::Object, EMPTY),
            ],
            noun: vec![
                entry("seasoning", ValueKind::Object, EMPTY),
                entry("texture", ValueKind::Concept, EMPTY),
            ],
        };
        let names = vec!["pot".to_owned(), "salt".to_owned()];
        let schema = schema(&p_cp, &names);
        crate::engine::json::check_supported(&schema).unwrap();
        let verb = &schema["properties"]["verb"]["prefixItems"];
        assert_eq!(verb[0]["properties"]["value"]["const"], "roasting");
        assert_eq!(
            verb[1]["properties"]["value"]["enum"],
            json!(["pot", "salt"])
        );
        let noun = &schema["properties"]["noun"]["prefixItems"];
        assert_eq!(noun[1]["properties"]["value"]["maxLength"], MAX_CONCEPT_LEN);
        let mut p_t = p_cp.clone();
        p_t.verb[1].value = "pot".into();
        p_t.noun[0].value = "salt".into();
        p_t.noun[1].value = "tender".into();
        assert!(follows(&p_cp, &p_t, &names));
        p_t.noun[0].value = "pepper".into();
        assert!(!follows(&p_cp, &p_t, &names));
    }
}
