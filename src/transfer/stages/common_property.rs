//! Φcp: the common property P_cp — each value of P kept when the target scene G_t supports
//! it, else [`EMPTY`]. Keys and kinds are fixed to P's (the grammar forces them); each value
//! is an enum of exactly {its value in P, `empty`}, so the model makes one choice per entry
//! and cannot invent anything.

use super::core_property::{fixed_keys_schema, CoreProperty};
use serde_json::{json, Value};

/// The value Φcp writes for a property the target cannot keep.
pub const EMPTY: &str = "empty";

/// Φcp's schema for the core property `p`.
pub fn schema(p: &CoreProperty) -> Value {
    fixed_keys_schema(p, |entry| {
        if entry.value == EMPTY {
            json!({"const": EMPTY})
        } else {
            json!({"enum": [entry.value, EMPTY]})
        }
    })
}

/// True when `p_cp` has P's keys and kinds in P's order and every value is P's or `empty`
/// (what the schema guarantees; checked again on parsed output).
pub fn follows(p: &CoreProperty, p_cp: &CoreProperty) -> bool {
    let a: Vec<_> = p.entries().collect();
    let b: Vec<_> = p_cp.entries().collect();
    a.len() == b.len()
        && a.iter().zip(&b).all(|((da, ea), (db, eb))| {
            da == db
                && ea.key == eb.key
                && ea.kind == eb.kind
                && (eb.value == ea.value || eb.value == EMPTY)
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::stages::core_property::{PropertyEntry, ValueKind};

    #[test]
    fn each_value_is_kept_or_emptied() {
        let entry = |key: &str, value: &str| PropertyEntry {
            key: key.into(),
            kind: ValueKind::Object,
            value: value.into(),
        };
        let p = CoreProperty {
            verb: vec![entry("vessel", "pan"), entry("heat", "stove")],
            noun: vec![entry("seasoning", "pepper"), entry("side", "onion")],
        };
        let schema = schema(&p);
        crate::engine::json::check_supported(&schema).unwrap();
        assert_eq!(
            schema["properties"]["verb"]["prefixItems"][0]["properties"]["value"]["enum"],
            json!(["pan", "empty"])
        );
        let mut p_cp = p.clone();
        p_cp.verb[0].value = EMPTY.into();
        assert!(follows(&p, &p_cp));
        p_cp.verb[1].value = "pot".into();
        assert!(!follows(&p, &p_cp));
    }
}
