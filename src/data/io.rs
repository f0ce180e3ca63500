//! Reading and writing dataset files: JSON documents, JSONL (one document per line), and the
//! compact-pretty layout used for committed files: the top two levels of objects and the top
//! three levels of arrays of composites are spread over lines, everything deeper stays on one
//! line, so a scene graph shows one node, edge or change per line and diffs stay readable.

use crate::data::DataError;
use crate::json_input;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;
use std::path::Path;

/// Reads a whole file as text.
pub fn read_text(path: &Path) -> Result<String, DataError> {
    std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))
}

/// Parses one JSON document into a `Value`, with the file named in errors.
pub fn parse_value(path: &Path, text: &str, line: Option<usize>) -> Result<Value, DataError> {
    serde_json::from_str(text).map_err(|e| DataError::Parse {
        path: path.to_path_buf(),
        line: Some(line.unwrap_or(e.line())),
        message: e.to_string(),
    })
}

/// Reads a JSON file into `T`; an error names the failing value's JSON pointer and line.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, DataError> {
    let text = read_text(path)?;
    json_input::parse(&text).map_err(|e| DataError::Parse {
        path: path.to_path_buf(),
        line: Some(e.line),
        message: e.pointed_message(),
    })
}

/// The non-empty lines of a JSONL file as (1-based line number, text).
pub fn jsonl_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i + 1, l))
}

/// Reads a JSONL file into a list of `T`, one per non-empty line.
pub fn read_jsonl<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>, DataError> {
    let text = read_text(path)?;
    jsonl_lines(&text)
        .map(|(line, l)| {
            json_input::parse(l).map_err(|e| DataError::Parse {
                path: path.to_path_buf(),
                line: Some(line),
                message: e.pointed_message(),
            })
        })
        .collect()
}

/// Serialises `value` in the committed layout (see the module docs), ending in a newline.
pub fn to_compact_pretty<T: Serialize>(value: &T) -> String {
    let value = serde_json::to_value(value).expect("dataset types serialise to JSON");
    let mut out = String::new();
    write_value(&mut out, &value, 0);
    out.push('\n');
    out
}

/// Objects at a smaller depth than this are spread over several lines.
const SPREAD_OBJECTS_BELOW: usize = 2;
/// Arrays of objects or arrays at a smaller depth than this are spread over several lines.
const SPREAD_ARRAYS_BELOW: usize = 3;

fn write_value(out: &mut String, value: &Value, depth: usize) {
    let indent = |out: &mut String, d: usize| out.push_str(&"  ".repeat(d));
    match value {
        Value::Object(map) if depth < SPREAD_OBJECTS_BELOW && !map.is_empty() => {
            out.push_str("{\n");
            for (i, (key, v)) in map.iter().enumerate() {
                indent(out, depth + 1);
                out.push_str(&serde_json::to_string(key).expect("string keys"));
                out.push_str(": ");
                write_value(out, v, depth + 1);
                out.push_str(if i + 1 < map.len() { ",\n" } else { "\n" });
            }
            indent(out, depth);
            out.push('}');
        }
        Value::Array(items) if depth < SPREAD_ARRAYS_BELOW && items.iter().any(is_composite) => {
            out.push_str("[\n");
            for (i, v) in items.iter().enumerate() {
                indent(out, depth + 1);
                write_value(out, v, depth + 1);
                out.push_str(if i + 1 < items.len() { ",\n" } else { "\n" });
            }
            indent(out, depth);
            out.push(']');
        }
        other => out.push_str(&serde_json::to_string(other).expect("JSON values serialise")),
    }
}

fn is_composite(v: &Value) -> bool {
    matches!(v, Value::Object(_) | Value::Array(_))
}

/// Serialises a list as JSONL: one compact document per line.
pub fn to_jsonl<T: Serialize>(items: &[T]) -> String {
    let mut out = String::new();
    for item in items {
        out.push_str(&serde_json::to_string(item).expect("dataset types serialise to JSON"));
        out.push('\n');
    }
    out
}

/// Writes `text` to `path`, creating parent directories, only when the content differs (so a
/// rebuild that changes nothing leaves modification times alone).
pub fn write_if_changed(path: &Path, text: &str) -> Result<bool, DataError> {
    if std::fs::read_to_string(path).is_ok_and(|old| old == text) {
        return Ok(false);
    }
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(|e| DataError::io(parent, e))?;
    }
    std::fs::write(path, text).map_err(|e| DataError::io(path, e))?;
    Ok(true)
}
