//! JSON that people write (task files, dataset files, hand labels), parsed so that an error
//! names the value at fault as a JSON pointer besides serde's line and column: "at
//! /target_scene/nodes/3/name (line 41, column 17): invalid type: integer `12`, expected a
//! string" says what to fix where "line 41, column 17" alone makes a reader count braces.
//!
//! Text is parsed by serde_json directly; only when that fails is it parsed again with
//! `serde_path_to_error` to learn the failing value's path, so a file that parses pays nothing.

use serde::de::DeserializeOwned;
use std::fmt;

/// Why a JSON text is not a `T`, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonInputError {
    /// JSON pointer (RFC 6901) to the value serde was reading when it failed, e.g.
    /// `/target_scene/nodes/3/name`; empty for the document itself and for syntax errors
    /// before any value was entered.
    pub pointer: String,
    /// 1-based line and column of the failure in the text (0 when serde gives none).
    pub line: usize,
    pub column: usize,
    /// serde's message without its own "at line L column C" (which `line` and `column` hold).
    pub message: String,
}

impl JsonInputError {
    /// The message with the pointer in front ("at /a/0/b: ..."), for errors that report the
    /// line themselves.
    pub fn pointed_message(&self) -> String {
        if self.pointer.is_empty() {
            self.message.clone()
        } else {
            format!("at {}: {}", self.pointer, self.message)
        }
    }
}

impl fmt::Display for JsonInputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut located = false;
        if !self.pointer.is_empty() {
            write!(f, "at {}", self.pointer)?;
            located = true;
        }
        if self.line > 0 {
            let gap = if located { " " } else { "" };
            write!(f, "{gap}(line {}, column {})", self.line, self.column)?;
            located = true;
        }
        if located {
            write!(f, ": ")?;
        }
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for JsonInputError {}

/// Parses `text` as a `T`; on failure, locates the failing value (see the module docs).
pub fn parse<T: DeserializeOwned>(text: &str) -> Result<T, JsonInputError> {
    match serde_json::from_str(text) {
        Ok(value) => Ok(value),
        Err(first) => {
            let mut de = serde_json::Deserializer::from_str(text);
            let pointer = match serde_path_to_error::deserialize::<_, T>(&mut de) {
                Err(e) => pointer_of(e.path()),
                // Cannot happen (the same text and type failed above); the error is still
                // reported, only without a pointer.
                Ok(_) => String::new(),
            };
            Err(JsonInputError {
                pointer,
                line: first.line(),
                column: first.column(),
                message: without_location(&first),
            })
        }
    }
}

/// serde_path_to_error's path as a JSON pointer: map keys and sequence indices, each escaped
/// (`~` as `~0`, `/` as `~1`).
fn pointer_of(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut pointer = String::new();
    for segment in path.iter() {
        let token = match segment {
            Segment::Seq { index } => index.to_string(),
            Segment::Map { key } => key.replace('~', "~0").replace('/', "~1"),
            Segment::Enum { variant } => variant.replace('~', "~0").replace('/', "~1"),
            Segment::Unknown => continue,
        };
        pointer.push('/');
        pointer.push_str(&token);
    }
    pointer
}

/// serde_json's message less the " at line L column C" it appends.
fn without_location(e: &serde_json::Error) -> String {
    let text = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    match text.strip_suffix(&suffix) {
        Some(message) => message.to_string(),
        None => text,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Scene {
        nodes: Vec<Node>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Node {
        id: String,
        #[serde(default)]
        tags: std::collections::BTreeMap<String, u8>,
    }

    fn error(text: &str) -> JsonInputError {
        parse::<Scene>(text).unwrap_err()
    }

    #[test]
    fn a_wrong_type_is_named_by_its_pointer_line_and_column() {
        let e = error("{\"nodes\": [{\"id\": \"a\"},\n {\"id\": 12}]}");
        assert_eq!(e.pointer, "/nodes/1/id");
        assert_eq!((e.line, e.column), (2, 10));
        assert_eq!(e.message, "invalid type: integer `12`, expected a string");
        assert_eq!(
            e.to_string(),
            "at /nodes/1/id (line 2, column 10): invalid type: integer `12`, expected a string"
        );
        assert_eq!(
            e.pointed_message(),
            "at /nodes/1/id: invalid type: integer `12`, expected a string"
        );
    }

    #[test]
    fn an_unknown_or_missing_field_points_into_its_object() {
        let e = error("{\"nodes\": [{\"id\": \"a\", \"colour\": 1}]}");
        assert!(e.pointer.starts_with("/nodes/0"), "{e}");
        assert!(e.message.contains("unknown field `colour`"), "{e}");
        let e = error("{\"nodes\": [{}]}");
        assert_eq!(e.pointer, "/nodes/0");
        assert!(e.message.contains("missing field `id`"), "{e}");
    }

    #[test]
    fn keys_are_escaped_as_json_pointers_require() {
        let e = error("{\"nodes\": [{\"id\": \"a\", \"tags\": {\"a/b~c\": 300}}]}");
        assert_eq!(e.pointer, "/nodes/0/tags/a~1b~0c");
    }

    #[test]
    fn a_syntax_error_has_a_position_and_no_location_twice() {
        let e = error("{\"nodes\": [");
        assert!(e.line > 0 && e.column > 0);
        assert!(!e.message.contains(" at line "), "{e}");
        assert!(!e.to_string().contains(" at line "), "{e}");
    }

    #[test]
    fn an_error_without_a_place_is_its_message_alone() {
        let e = JsonInputError {
            pointer: String::new(),
            line: 0,
            column: 0,
            message: "recursion limit exceeded".into(),
        };
        assert_eq!(e.to_string(), "recursion limit exceeded");
        let e = JsonInputError {
            line: 3,
            column: 1,
            ..e
        };
        assert_eq!(
            e.to_string(),
            "(line 3, column 1): recursion limit exceeded"
        );
    }

    #[test]
    fn text_that_parses_is_returned() {
        let scene: Scene = parse("{\"nodes\": [{\"id\": \"a\"}]}").unwrap();
        assert_eq!(scene.nodes[0].id, "a");
    }
}
