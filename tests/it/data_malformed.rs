//! Malformed inputs are rejected with a message that names the file, the JSON path and the
//! problem: a node without an id, a dangling edge, a duplicate id, an unknown category. Each
//! case corrupts one gold file of a scratch copy of the dataset and runs the real checks
//! (`retask data check` and the library it calls).

use retask::data::check::check_dataset;
use serde_json::Value;
use std::ffi::OsStr;
use std::path::Path;
use std::process::Command;

/// Applies `corrupt` to the first gold file of a scratch copy and returns every reported
/// problem (as text) together with the corrupted file's name.
fn problems_after(corrupt: impl FnOnce(&mut Value)) -> (Vec<String>, String) {
    let (_guard, data) = crate::support::data::scratch_copy();
    let file = crate::support::data::first_gold(&data);
    let mut value: Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    corrupt(&mut value);
    std::fs::write(&file, serde_json::to_string_pretty(&value).unwrap()).unwrap();
    let report = check_dataset(&data);
    let name = file.file_name().unwrap().to_string_lossy().into_owned();
    (report.errors.iter().map(|e| e.to_string()).collect(), name)
}

fn assert_reported(problems: &[String], file: &str, pointer: &str, words: &[&str]) {
    let hit = problems.iter().any(|p| {
        p.contains(file)
            && p.contains(&format!("at {pointer}:"))
            && words.iter().all(|w| p.contains(w))
    });
    assert!(
        hit,
        "expected {file} at {pointer} with {words:?}, got:\n{}",
        problems.join("\n")
    );
}

fn node(value: &mut Value, i: usize) -> &mut serde_json::Map<String, Value> {
    value["initial"]["nodes"][i].as_object_mut().unwrap()
}

#[test]
fn a_node_without_an_id_is_rejected() {
    let (problems, file) = problems_after(|v| {
        node(v, 0).remove("id");
    });
    assert_reported(
        &problems,
        &file,
        "/initial/nodes/0",
        &["\"id\"", "required"],
    );
}

#[test]
fn an_empty_id_is_rejected_by_the_semantic_rules() {
    // Schema-valid (a string), so the semantic pass must catch it.
    let (problems, file) = problems_after(|v| {
        node(v, 0).insert("id".into(), Value::from(""));
    });
    assert_reported(&problems, &file, "/initial/nodes/0/id", &["missing id"]);
}

#[test]
fn a_dangling_edge_is_rejected() {
    let (problems, file) = problems_after(|v| {
        v["initial"]["edges"][0]["to"] = Value::from("no_such_node");
    });
    assert_reported(
        &problems,
        &file,
        "/initial/edges/0/to",
        &["dangling edge", "no_such_node"],
    );
}

#[test]
fn a_duplicate_id_is_rejected() {
    let (problems, file) = problems_after(|v| {
        let first_id = v["initial"]["nodes"][0]["id"].clone();
        node(v, 1).insert("id".into(), first_id.clone());
    });
    assert_reported(
        &problems,
        &file,
        "/initial/nodes/1/id",
        &["duplicate id", "/nodes/0"],
    );
}

#[test]
fn an_unknown_category_is_rejected() {
    let (problems, file) = problems_after(|v| {
        node(v, 0).insert("category".into(), Value::from("vegetable"));
    });
    assert_reported(
        &problems,
        &file,
        "/initial/nodes/0/category",
        &["\"vegetable\"", "\"ingredient\"", "\"other\""],
    );
}

#[test]
fn an_action_object_missing_from_the_graph_is_rejected() {
    let (problems, file) = problems_after(|v| {
        v["action_objects"][0] = serde_json::json!(["phantom_object"]);
    });
    assert_reported(
        &problems,
        &file,
        "/action_objects/0/0",
        &["phantom_object", "every object of S must be in G"],
    );
}

#[test]
fn the_cli_exits_non_zero_and_names_the_problem() {
    let (_guard, data) = crate::support::data::scratch_copy();
    let file = crate::support::data::first_gold(&data);
    let text = std::fs::read_to_string(&file).unwrap();
    let mut value: Value = serde_json::from_str(&text).unwrap();
    value["initial"]["edges"][0]["from"] = Value::from("ghost");
    std::fs::write(&file, value.to_string()).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_retask"))
        .args(["data", "check", "--data"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    let name = file.file_name().unwrap().to_string_lossy();
    assert!(
        stderr.contains(&*name) && stderr.contains("/initial/edges/0/from"),
        "{stderr}"
    );
    crate::support::cli::retask_ok([
        OsStr::new("data"),
        OsStr::new("check"),
        OsStr::new("--data"),
        Path::new(&crate::support::data::committed()).as_os_str(),
    ]);
}
