//! JSON Schemas for constrained decoding: which keywords the grammar engine supports, how the
//! document is laid out, and helpers that narrow a schema at run time (the allowed strings of a
//! field, the length of a list) before it is compiled.
//!
//! Narrowing works on JSON pointers into the schema document itself, e.g.
//! `/properties/steps/items/properties/object` or, for a type that `schemars` moved into
//! `$defs`, `/$defs/Step/properties/object`.

use serde_json::{Map, Value};

/// Keywords the grammar engine (llguidance) enforces.
const SUPPORTED: &[&str] = &[
    "anyOf",
    "oneOf",
    "allOf",
    "$ref",
    "const",
    "enum",
    "type",
    "items",
    "additionalItems",
    "prefixItems",
    "minItems",
    "maxItems",
    "properties",
    "additionalProperties",
    "patternProperties",
    "required",
    "minProperties",
    "maxProperties",
    "minLength",
    "maxLength",
    "pattern",
    "format",
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "exclusiveMaximum",
    "multipleOf",
];

/// JSON Schema keywords (drafts 4 to 2020-12) that restrict documents in ways the grammar
/// cannot express. Other keys (annotations such as `title` and `description`, `$defs`,
/// `x-...` extensions) do not restrict documents and are ignored, as validators do.
const UNSUPPORTED: &[&str] = &[
    "not",
    "if",
    "then",
    "else",
    "uniqueItems",
    "contains",
    "minContains",
    "maxContains",
    "propertyNames",
    "dependentRequired",
    "dependentSchemas",
    "dependencies",
    "unevaluatedProperties",
    "unevaluatedItems",
    "$dynamicRef",
    "$dynamicAnchor",
    "$recursiveRef",
    "$recursiveAnchor",
    "contentSchema",
    "$vocabulary",
];

/// A schema the grammar engine cannot compile.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JsonSchemaError {
    #[error(
        "the JSON Schema keyword `{keyword}` (at `{at}`) is not supported by constrained \
         decoding; remove it, or express the rule with enum, const, minItems/maxItems, \
         minLength/maxLength, pattern or anyOf (supported keywords: {})",
        SUPPORTED.join(", ")
    )]
    UnsupportedKeyword { keyword: String, at: String },
    #[error("the JSON Schema cannot be compiled into a grammar: {0}")]
    Compile(String),
    #[error("constrained decoding cannot use this model's vocabulary: {0}")]
    Vocabulary(String),
}

/// Finds the first keyword in `schema` (or any subschema) that constrained decoding cannot
/// enforce, so the error names it and where it is instead of failing deep in the compiler.
pub fn check_supported(schema: &Value) -> Result<(), JsonSchemaError> {
    check_node(schema, &mut String::new())
}

fn check_node(node: &Value, at: &mut String) -> Result<(), JsonSchemaError> {
    let Value::Object(map) = node else {
        return Ok(()); // `true` / `false` schemas, or a non-schema value under a known key
    };
    if let Some(keyword) = map.keys().find(|k| UNSUPPORTED.contains(&k.as_str())) {
        return Err(JsonSchemaError::UnsupportedKeyword {
            keyword: keyword.clone(),
            at: if at.is_empty() {
                "/".into()
            } else {
                at.clone()
            },
        });
    }
    for (key, value) in map {
        let mark = at.len();
        at.push('/');
        at.push_str(&escape_pointer(key));
        let result = match key.as_str() {
            // A map from names to subschemas.
            "properties" | "patternProperties" | "$defs" | "definitions" => {
                for_each_child(value, at, check_node)
            }
            // A list of subschemas.
            "anyOf" | "oneOf" | "allOf" | "prefixItems" => for_each_child(value, at, check_node),
            // One subschema, or (`items` in drafts before 2020-12) a list of them.
            "items" if value.is_array() => for_each_child(value, at, check_node),
            "items" | "additionalItems" | "additionalProperties" => check_node(value, at),
            _ => Ok(()),
        };
        at.truncate(mark);
        result?;
    }
    Ok(())
}

/// Calls `f` on each subschema of a map (`properties`, `$defs`) or list (`anyOf`), with `at`
/// extended by the entry's name or index.
fn for_each_child(
    value: &Value,
    at: &mut String,
    mut f: impl FnMut(&Value, &mut String) -> Result<(), JsonSchemaError>,
) -> Result<(), JsonSchemaError> {
    let children: Vec<(String, &Value)> = match value {
        Value::Object(map) => map.iter().map(|(k, v)| (escape_pointer(k), v)).collect(),
        Value::Array(items) => items
            .iter()
            .enumerate()
            .map(|(i, v)| (i.to_string(), v))
            .collect(),
        _ => Vec::new(),
    };
    for (name, sub) in children {
        let mark = at.len();
        at.push('/');
        at.push_str(&name);
        let r = f(sub, at);
        at.truncate(mark);
        r?;
    }
    Ok(())
}

fn escape_pointer(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}

/// Closes every object schema that lists `properties` but says nothing about other keys
/// (`additionalProperties` / `patternProperties`), so the grammar allows only the listed keys.
///
/// JSON Schema leaves such objects open, and `schemars` writes Rust structs that way; a small
/// model then invents keys until it runs out of tokens. A closed object is a subset of the
/// open one, so every document still validates against the schema as written. Write
/// `"additionalProperties": true` to keep an object open. Objects that are branches of an
/// `allOf` (directly or through a `$ref` to a definition) stay open, since closing each part
/// of an intersection would forbid the keys the other parts add.
pub fn close_objects(schema: &mut Value) {
    let mut composed = Vec::new();
    collect_all_of_refs(schema, &mut composed);
    close_node(schema, false, &composed);
}

fn collect_all_of_refs(node: &Value, refs: &mut Vec<String>) {
    match node {
        Value::Object(map) => {
            if let Some(Value::Array(branches)) = map.get("allOf") {
                refs.extend(
                    branches
                        .iter()
                        .filter_map(|b| b.get("$ref").and_then(Value::as_str).map(str::to_owned)),
                );
            }
            map.values().for_each(|v| collect_all_of_refs(v, refs));
        }
        Value::Array(items) => items.iter().for_each(|v| collect_all_of_refs(v, refs)),
        _ => {}
    }
}

fn close_node(node: &mut Value, in_all_of: bool, composed: &[String]) {
    let Value::Object(map) = node else { return };
    if !in_all_of
        && map.contains_key("properties")
        && !map.contains_key("additionalProperties")
        && !map.contains_key("patternProperties")
    {
        map.insert("additionalProperties".into(), Value::Bool(false));
    }
    for (key, value) in map.iter_mut() {
        match key.as_str() {
            "allOf" => {
                if let Value::Array(branches) = value {
                    branches
                        .iter_mut()
                        .for_each(|b| close_node(b, true, composed));
                }
            }
            "properties" | "patternProperties" => {
                if let Value::Object(entries) = value {
                    entries
                        .values_mut()
                        .for_each(|v| close_node(v, false, composed));
                }
            }
            "$defs" | "definitions" => {
                if let Value::Object(entries) = value {
                    for (name, def) in entries.iter_mut() {
                        let pointer = format!("#/{key}/{}", escape_pointer(name));
                        close_node(def, composed.contains(&pointer), composed);
                    }
                }
            }
            "anyOf" | "oneOf" | "prefixItems" | "items" => match value {
                Value::Array(branches) => branches
                    .iter_mut()
                    .for_each(|b| close_node(b, false, composed)),
                other => close_node(other, false, composed),
            },
            "additionalProperties" | "additionalItems" => close_node(value, false, composed),
            _ => {}
        }
    }
}

/// The key llguidance reads its JSON compile options from, inside the schema.
pub(crate) const OPTIONS_KEY: &str = "x-guidance";

/// How the generated document is laid out. Whitespace is fixed rather than free so a small
/// model cannot wander into runaway newlines, and so the grammar forces every separator (which
/// the engine then appends without sampling).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum JsonLayout {
    /// `{"a": 1, "b": [2, 3]}`: one line, a space after `:` and `,` (Python's `json.dumps`).
    #[default]
    Spaced,
    /// `{"a":1,"b":[2,3]}`: no whitespace at all; the fewest tokens.
    Compact,
}

impl JsonLayout {
    /// Writes this layout into `schema` (as llguidance's `x-guidance` options), so it travels
    /// with the schema in [`crate::engine::GenerateOptions::json_schema`].
    pub fn apply_to(self, schema: &mut Value) {
        if let Some(map) = schema.as_object_mut() {
            map.insert(OPTIONS_KEY.into(), self.compile_options());
        }
    }

    /// The llguidance compile options (`x-guidance`) for this layout.
    pub(crate) fn compile_options(self) -> Value {
        let (item, key) = match self {
            JsonLayout::Spaced => (", ", ": "),
            JsonLayout::Compact => (",", ":"),
        };
        serde_json::json!({
            "item_separator": item,
            "key_separator": key,
            "whitespace_flexible": false,
            // schemars writes `oneOf` for enums with data; its branches are disjoint (each has
            // its own required tag), so decoding them as `anyOf` yields the same documents.
            "coerce_one_of": true,
        })
    }
}

/// A schema node that a narrowing helper could not find or use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SchemaEditError {
    #[error("the schema has no node at `{pointer}` (a JSON pointer into the schema document)")]
    NoSuchNode { pointer: String },
    #[error("the schema node at `{pointer}` is not an object schema")]
    NotASchema { pointer: String },
    #[error("no allowed values were given for `{pointer}`; an empty enum matches nothing")]
    EmptyEnum { pointer: String },
    #[error("minItems {min} is above maxItems {max} at `{pointer}`")]
    BadBounds {
        pointer: String,
        min: usize,
        max: usize,
    },
}

fn node_mut<'a>(
    schema: &'a mut Value,
    pointer: &str,
) -> Result<&'a mut Map<String, Value>, SchemaEditError> {
    let node = if pointer.is_empty() || pointer == "/" {
        schema
    } else {
        schema
            .pointer_mut(pointer)
            .ok_or_else(|| SchemaEditError::NoSuchNode {
                pointer: pointer.into(),
            })?
    };
    node.as_object_mut()
        .ok_or_else(|| SchemaEditError::NotASchema {
            pointer: pointer.into(),
        })
}

/// Restricts the node at `pointer` to the given values (e.g. the ids a caller allows).
pub fn restrict_enum<I, V>(
    schema: &mut Value,
    pointer: &str,
    values: I,
) -> Result<(), SchemaEditError>
where
    I: IntoIterator<Item = V>,
    V: Into<Value>,
{
    let values: Vec<Value> = values.into_iter().map(Into::into).collect();
    if values.is_empty() {
        return Err(SchemaEditError::EmptyEnum {
            pointer: pointer.into(),
        });
    }
    node_mut(schema, pointer)?.insert("enum".into(), Value::Array(values));
    Ok(())
}

/// Fixes the node at `pointer` to one value.
pub fn set_const(
    schema: &mut Value,
    pointer: &str,
    value: impl Into<Value>,
) -> Result<(), SchemaEditError> {
    node_mut(schema, pointer)?.insert("const".into(), value.into());
    Ok(())
}

/// Bounds the length of the array at `pointer`; `None` leaves a bound as it is.
pub fn set_item_bounds(
    schema: &mut Value,
    pointer: &str,
    min_items: Option<usize>,
    max_items: Option<usize>,
) -> Result<(), SchemaEditError> {
    if let (Some(min), Some(max)) = (min_items, max_items) {
        if min > max {
            return Err(SchemaEditError::BadBounds {
                pointer: pointer.into(),
                min,
                max,
            });
        }
    }
    let node = node_mut(schema, pointer)?;
    if let Some(min) = min_items {
        node.insert("minItems".into(), min.into());
    }
    if let Some(max) = max_items {
        node.insert("maxItems".into(), max.into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn unsupported_keyword_is_named_with_its_place() {
        let schema = json!({
            "type": "object",
            "properties": {"steps": {"type": "array", "items": {"type": "string"}, "uniqueItems": true}}
        });
        let err = check_supported(&schema).unwrap_err();
        assert_eq!(
            err,
            JsonSchemaError::UnsupportedKeyword {
                keyword: "uniqueItems".into(),
                at: "/properties/steps".into()
            }
        );
        assert!(err.to_string().contains("`uniqueItems`"));
    }

    #[test]
    fn keywords_in_defs_and_branches_are_checked() {
        let schema = json!({"$defs": {"A": {"anyOf": [{"type": "string"}, {"not": {}}]}}});
        let err = check_supported(&schema).unwrap_err();
        assert_eq!(
            err,
            JsonSchemaError::UnsupportedKeyword {
                keyword: "not".into(),
                at: "/$defs/A/anyOf/1".into()
            }
        );
    }

    #[test]
    fn property_names_that_look_like_keywords_are_fine() {
        // A property called `not` is a name, not the keyword.
        let schema = json!({"type": "object", "properties": {"not": {"type": "string"}, "if": {}}});
        assert_eq!(check_supported(&schema), Ok(()));
    }

    #[test]
    fn objects_with_properties_are_closed_unless_composed() {
        let mut schema = json!({
            "type": "object",
            "properties": {
                "a": {"type": "object", "properties": {"x": {}}},
                "open": {"type": "object", "properties": {"y": {}}, "additionalProperties": true},
                "map": {"type": "object"},
                "both": {"allOf": [{"$ref": "#/$defs/Part"}, {"properties": {"z": {}}}]}
            },
            "$defs": {
                "Part": {"properties": {"w": {}}},
                "Alone": {"properties": {"v": {}}}
            }
        });
        close_objects(&mut schema);
        assert_eq!(schema["additionalProperties"], false);
        assert_eq!(schema["properties"]["a"]["additionalProperties"], false);
        assert_eq!(schema["properties"]["open"]["additionalProperties"], true);
        assert!(schema["properties"]["map"]
            .get("additionalProperties")
            .is_none());
        assert!(schema["properties"]["both"]["allOf"][1]
            .get("additionalProperties")
            .is_none());
        assert!(schema["$defs"]["Part"]
            .get("additionalProperties")
            .is_none());
        assert_eq!(schema["$defs"]["Alone"]["additionalProperties"], false);
    }

    #[test]
    fn narrowing_helpers_edit_the_pointed_node() {
        let mut schema = json!({"type": "object", "properties": {
            "ids": {"type": "array", "items": {"type": "string"}}
        }});
        restrict_enum(&mut schema, "/properties/ids/items", ["a", "b"]).unwrap();
        set_item_bounds(&mut schema, "/properties/ids", Some(1), Some(3)).unwrap();
        assert_eq!(
            schema["properties"]["ids"],
            json!({"type": "array", "items": {"type": "string", "enum": ["a", "b"]}, "minItems": 1, "maxItems": 3})
        );
        assert_eq!(
            restrict_enum(&mut schema, "/properties/nope", ["a"]),
            Err(SchemaEditError::NoSuchNode {
                pointer: "/properties/nope".into()
            })
        );
        assert!(matches!(
            restrict_enum(&mut schema, "/properties/ids", Vec::<String>::new()),
            Err(SchemaEditError::EmptyEnum { .. })
        ));
        assert!(matches!(
            set_item_bounds(&mut schema, "/properties/ids", Some(4), Some(2)),
            Err(SchemaEditError::BadBounds { .. })
        ));
    }
}
