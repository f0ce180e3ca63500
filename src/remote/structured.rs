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
    /// The schema as sent: objects closed as the local engine closes them (OpenAI's strict
    /// mode requires it), engine options removed.
    schema: Value,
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
        Ok(StructuredOutput {
            name: schema_name(&schema),
            schema,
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
                "json_schema": {"name": self.name, "schema": self.schema, "strict": true},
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
