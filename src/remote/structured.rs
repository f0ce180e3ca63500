//! JSON-Schema requests to a server that is not trusted to honour them: the schema as it is
//! sent, the instructions for servers without `json_schema` support, and the check of every
//! reply against the same schema.

use super::config::JsonMode;
use super::error::RemoteError;
use super::http::preview;
use crate::engine::json::schema::close_objects;
use serde_json::{json, Value};

/// The engine's own compile options inside a schema; no server knows them.
const ENGINE_OPTIONS_KEY: &str = "x-guidance";

/// One request's schema, ready to send and to check replies with.
pub(crate) struct StructuredOutput {
    /// `json_schema.name`: the schema's `title` (what `schemars` writes), made to fit
    /// OpenAI's `^[a-zA-Z0-9_-]{1,64}$`.
    name: String,
    /// The schema: objects closed as the local engine closes them (OpenAI's strict mode
    /// requires it), engine options removed. Replies are checked against it, and it is what
    /// the instructions show.
    schema: Value,
    /// The same schema as `response_format` sends it: tuples with a tail spelled out (see
    /// [`spell_out_tuple_tails`]).
    sent: Value,
    validator: jsonschema::Validator,
}

impl StructuredOutput {
    pub fn new(schema: &Value) -> Result<StructuredOutput, RemoteError> {
        let mut schema = schema.clone();
        if let Some(map) = schema.as_object_mut() {
            map.remove(ENGINE_OPTIONS_KEY);
        }
        close_objects(&mut schema);
        let validator = jsonschema::validator_for(&schema).map_err(|e| RemoteError::Schema {
            problem: e.to_string(),
        })?;
        let mut sent = schema.clone();
        spell_out_tuple_tails(&mut sent);
        Ok(StructuredOutput {
            name: schema_name(&schema),
            schema,
            sent,
            validator,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The `response_format` member for `mode` (`None`: send none).
    pub fn response_format(&self, mode: JsonMode) -> Option<Value> {
        match mode {
            JsonMode::Auto | JsonMode::Schema => Some(json!({
                "type": "json_schema",
                "json_schema": {"name": self.name, "schema": self.sent, "strict": true},
            })),
            JsonMode::Object => Some(json!({"type": "json_object"})),
            JsonMode::Prompt => None,
        }
    }

    /// What the system message gains where the server does not enforce the schema itself.
    pub fn instructions(&self) -> String {
        format!(
            "Reply with one JSON document and nothing else. It must be valid under this JSON \
             Schema:\n{}",
            self.schema
        )
    }

    /// The document in a reply, as text and parsed, or what is wrong with it. A Markdown code
    /// fence around the document (which chat models add in the looser modes) is removed.
    pub fn check(&self, content: &str) -> Result<(String, Value), String> {
        let text = unfence(content.trim());
        let document: Value = serde_json::from_str(text)
            .map_err(|e| format!("the reply is not JSON ({e}): `{}`", preview(text)))?;
        let problems: Vec<String> = self
            .validator
            .iter_errors(&document)
            .take(3)
            .map(|e| {
                let at = e.instance_path.to_string();
                format!("at `{}`: {e}", if at.is_empty() { "/" } else { &at })
            })
            .collect();
        if problems.is_empty() {
            Ok((text.to_owned(), document))
        } else {
            Err(format!(
                "the document breaks the schema: {}",
                problems.join("; ")
            ))
        }
    }
}

/// Most tuple lengths one array may be spelled out into.
const MAX_SPELLED_LENGTHS: u64 = 8;

/// Makes the schema as sent one that servers' grammar compilers enforce (replies are checked
/// against the original, so what is sent may only be looser, never stricter).
///
/// Rewrites every array schema with `prefixItems` *and* an `items` schema for the elements
/// after them (draft 2020-12's tuple with a tail) into an `anyOf` of plain tuples, one per
/// length `minItems..=maxItems`, where that is a short, finite range.
///
/// The two say the same, but servers' grammar compilers know only the plain tuple: llama.cpp's
/// (`common/json-schema.cpp`) lets `items` win when both are present and so would allow the
/// tail's schema in every position — the pipeline's Φts schema, whose per-step `prefixItems`
/// fix each source step's number and decisions, came back with every decision possible and
/// failed validation. The local engine (llguidance) reads the original.
fn spell_out_tuple_tails(schema: &mut Value) {
    match schema {
        Value::Array(items) => items.iter_mut().for_each(spell_out_tuple_tails),
        Value::Object(map) => {
            map.values_mut().for_each(spell_out_tuple_tails);
            // A `const` beside a `$ref` (how the pipeline narrows an enum to one value): servers
            // follow the reference and drop its siblings, which would allow every value of
            // the enum. The constant alone says the same.
            if map.contains_key("const") {
                map.remove("$ref");
            }
            // Unicode property classes (`\p{L}`): llama.cpp's regex translation does not know
            // them and enforces neither the pattern nor the length bounds beside it. Without
            // the pattern the bounds are enforced; the reply is still checked against it.
            if map
                .get("pattern")
                .and_then(Value::as_str)
                .is_some_and(|p| p.contains("\\p{"))
            {
                map.remove("pattern");
            }
            // A closed tuple (`items: false`): servers want `items` to be a schema; `maxItems`
            // says the same.
            if let (Some(Value::Array(prefix)), Some(Value::Bool(false))) =
                (map.get("prefixItems"), map.get("items"))
            {
                let len = prefix.len() as u64;
                map.remove("items");
                let max = map
                    .get("maxItems")
                    .and_then(Value::as_u64)
                    .map_or(len, |m| m.min(len));
                map.insert("maxItems".into(), json!(max));
            }
            let (Some(Value::Array(prefix)), Some(tail @ Value::Object(_))) =
                (map.get("prefixItems"), map.get("items"))
            else {
                return;
            };
            let Some(max) = map.get("maxItems").and_then(Value::as_u64) else {
                return;
            };
            let min = map.get("minItems").and_then(Value::as_u64).unwrap_or(0);
            if max < min || max - min >= MAX_SPELLED_LENGTHS {
                return;
            }
            let tuples: Vec<Value> = (min..=max)
                .map(|len| {
                    let items: Vec<Value> = (0..len as usize)
                        .map(|i| prefix.get(i).unwrap_or(tail).clone())
                        .collect();
                    json!({"type": "array", "prefixItems": items, "minItems": len, "maxItems": len})
                })
                .collect();
            for key in ["prefixItems", "items", "minItems", "maxItems"] {
                map.remove(key);
            }
            if map.get("type").and_then(Value::as_str) == Some("array") {
                map.remove("type");
            }
            map.insert("anyOf".into(), Value::Array(tuples));
        }
        _ => {}
    }
}

fn schema_name(schema: &Value) -> String {
    let title = schema.get("title").and_then(Value::as_str).unwrap_or("");
    let name: String = title
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    if name.is_empty() {
        "response".into()
    } else {
        name
    }
}

fn unfence(text: &str) -> &str {
    let Some(rest) = text.strip_prefix("```") else {
        return text;
    };
    // Drop the info string (`json`) up to the end of the first line.
    let body = rest.split_once('\n').map_or("", |(_, b)| b);
    body.trim_end().strip_suffix("```").unwrap_or(body).trim()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tuple_with_a_tail_is_sent_as_tuples_of_each_length_and_means_the_same() {
        let schema = json!({
            "type": "object",
            "properties": {"steps": {
                "type": "array",
                "prefixItems": [{"const": "first"}, {"const": "second"}],
                "items": {"type": "string", "pattern": "^added"},
                "minItems": 2,
                "maxItems": 4
            }},
            "required": ["steps"]
        });
        let out = StructuredOutput::new(&schema).unwrap();
        let sent = out.response_format(JsonMode::Schema).unwrap()["json_schema"]["schema"].clone();
        let steps = &sent["properties"]["steps"];
        assert!(steps.get("prefixItems").is_none() && steps.get("items").is_none());
        let tuples = steps["anyOf"].as_array().unwrap();
        assert_eq!(tuples.len(), 3, "{steps}");
        assert_eq!(tuples[2]["prefixItems"].as_array().unwrap().len(), 4);
        assert_eq!(
            tuples[2]["prefixItems"][3],
            json!({"type": "string", "pattern": "^added"})
        );
        // The sent schema accepts exactly what the original does.
        let sent_validator = jsonschema::validator_for(&sent).unwrap();
        for (doc, valid) in [
            (json!({"steps": ["first", "second"]}), true),
            (json!({"steps": ["first", "second", "added one"]}), true),
            (
                json!({"steps": ["first", "second", "added", "added 2"]}),
                true,
            ),
            (json!({"steps": ["first", "second", "a", "b", "c"]}), false),
            (json!({"steps": ["first"]}), false),
            (json!({"steps": ["second", "first"]}), false),
            (json!({"steps": ["first", "second", "other"]}), false),
        ] {
            assert_eq!(sent_validator.is_valid(&doc), valid, "{doc}");
            assert_eq!(out.check(&doc.to_string()).is_ok(), valid, "{doc}");
        }
        // What the instructions show is the original, shorter form.
        assert!(out.instructions().contains("prefixItems"));
    }

    #[test]
    fn a_constant_beside_a_reference_and_unicode_class_patterns_are_sent_in_forms_servers_know() {
        let schema = json!({
            "type": "object",
            "$defs": {"Decision": {"enum": ["keep", "drop"]}},
            "properties": {
                "decision": {"$ref": "#/$defs/Decision", "const": "keep"},
                "text": {"type": "string", "maxLength": 9, "pattern": "^[\\p{L}][^{}]*$"},
                "plain": {"type": "string", "pattern": "^[a-z]+$"}
            },
            "required": ["decision", "text", "plain"]
        });
        let out = StructuredOutput::new(&schema).unwrap();
        let sent = &out.response_format(JsonMode::Schema).unwrap()["json_schema"]["schema"];
        assert_eq!(sent["properties"]["decision"], json!({"const": "keep"}));
        assert_eq!(
            sent["properties"]["text"],
            json!({"type": "string", "maxLength": 9})
        );
        assert_eq!(sent["properties"]["plain"]["pattern"], "^[a-z]+$");
        let closed =
            json!({"type": "array", "prefixItems": [{"const": 1}, {"const": 2}], "items": false});
        let out_closed = StructuredOutput::new(&closed).unwrap();
        let sent_closed =
            &out_closed.response_format(JsonMode::Schema).unwrap()["json_schema"]["schema"];
        assert_eq!(
            sent_closed,
            &json!({"type": "array", "prefixItems": [{"const": 1}, {"const": 2}], "maxItems": 2})
        );
        // Replies are still held to the original.
        assert!(out
            .check(r#"{"decision":"keep","text":"{x","plain":"a"}"#)
            .is_err());
        assert!(out
            .check(r#"{"decision":"keep","text":"Wash it","plain":"a"}"#)
            .is_ok());
    }

    #[test]
    fn long_or_unbounded_tails_are_sent_as_they_are() {
        for steps in [
            json!({"type": "array", "prefixItems": [{"const": 1}], "items": {"type": "integer"}}),
            json!({"type": "array", "prefixItems": [{"const": 1}], "items": {"type": "integer"}, "maxItems": 40}),
            json!({"type": "array", "items": {"type": "integer"}, "maxItems": 3}),
        ] {
            let schema = json!({"type": "object", "properties": {"steps": steps.clone()}});
            let out = StructuredOutput::new(&schema).unwrap();
            let sent = &out.response_format(JsonMode::Schema).unwrap()["json_schema"]["schema"];
            assert_eq!(sent["properties"]["steps"], steps);
        }
    }

    fn steps_schema() -> Value {
        json!({
            "title": "Step list",
            "type": "object",
            "properties": {"steps": {"type": "array", "items": {"type": "string"}, "maxItems": 2}},
            "required": ["steps"],
            "x-guidance": {"whitespace_flexible": false}
        })
    }

    #[test]
    fn the_sent_schema_is_closed_and_free_of_engine_options() {
        let out = StructuredOutput::new(&steps_schema()).unwrap();
        assert_eq!(out.name(), "Step_list");
        let format = out.response_format(JsonMode::Schema).unwrap();
        assert_eq!(format["type"], "json_schema");
        assert_eq!(format["json_schema"]["strict"], true);
        let sent = &format["json_schema"]["schema"];
        assert!(sent.get("x-guidance").is_none());
        assert_eq!(sent["additionalProperties"], false);
        assert_eq!(
            out.response_format(JsonMode::Object).unwrap(),
            json!({"type": "json_object"})
        );
        assert!(out.response_format(JsonMode::Prompt).is_none());
    }

    #[test]
    fn replies_are_checked_against_the_schema() {
        let out = StructuredOutput::new(&steps_schema()).unwrap();
        let (text, doc) = out.check("```json\n{\"steps\": [\"a\"]}\n```").unwrap();
        assert_eq!(text, "{\"steps\": [\"a\"]}");
        assert_eq!(doc, json!({"steps": ["a"]}));
        let too_many = out.check(r#"{"steps": ["a", "b", "c"]}"#).unwrap_err();
        assert!(too_many.contains("/steps"), "{too_many}");
        let extra = out.check(r#"{"steps": [], "more": 1}"#).unwrap_err();
        assert!(extra.contains("breaks the schema"), "{extra}");
        let prose = out.check("Sure! Here are the steps.").unwrap_err();
        assert!(prose.contains("not JSON"), "{prose}");
    }
}
