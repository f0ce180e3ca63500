//! The committed JSON Schemas of task files and results (`examples/schemas/`) are the ones the
//! Rust types generate, and every example task is valid under its schema and as a task.
//! `RETASK_BLESS=1 cargo test --release transfer_schemas` rewrites the files after a change.

use retask::transfer::{TransferResult, TransferTask};
use std::path::{Path, PathBuf};

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples")
}

fn check_committed(file: &str, generated: serde_json::Value) {
    let path = examples().join("schemas").join(file);
    let text = serde_json::to_string_pretty(&generated).unwrap() + "\n";
    if std::env::var_os("RETASK_BLESS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &text).unwrap();
    }
    let committed = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; run with RETASK_BLESS=1", path.display()));
    assert!(
        committed == text,
        "{} differs from the type's schema; run `RETASK_BLESS=1 cargo test --release \
         transfer_schemas` and commit it",
        path.display()
    );
}

#[test]
fn committed_schemas_are_the_types_schemas() {
    check_committed("transfer-task.schema.json", TransferTask::json_schema());
    check_committed("transfer-result.schema.json", TransferResult::json_schema());
}

#[test]
fn every_example_task_is_valid_under_the_schema_and_as_a_task() {
    let schema = TransferTask::json_schema();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let mut seen = 0;
    for entry in std::fs::read_dir(examples().join("tasks")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "json") {
            continue;
        }
        seen += 1;
        let value: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let errors: Vec<String> = validator
            .iter_errors(&value)
            .map(|e| e.to_string())
            .collect();
        assert!(errors.is_empty(), "{}: {errors:?}", path.display());
        let task = TransferTask::load(&path).unwrap_or_else(|e| panic!("{e}"));
        task.validate()
            .unwrap_or_else(|p| panic!("{}: {p:?}", path.display()));
    }
    assert!(
        seen >= 7,
        "the five paper scenarios and two more: {seen} found"
    );
}
