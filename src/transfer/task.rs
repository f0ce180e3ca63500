//! A transfer task: the source action sequence S, the source scene G and the target scene G_t.
//!
//! Tasks come from one of the dataset's evaluation pairs ([`TransferTask::from_pair`]) or from
//! a JSON file a person wrote ([`TransferTask::load`]; its JSON Schema is generated from this
//! type, `retask transfer --task-schema`). Both go through [`TransferTask::validate`] before
//! any stage runs, so every stage may assume a sound task: a non-empty S, sound scenes, a
//! non-empty target, and a target that describes a space before the activity (no final
//! states).

use crate::data::{Dataset, EvalPair};
use crate::json_input::{self, JsonInputError};
use crate::transfer::scene::Scene;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One task for the transfer pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TransferTask {
    /// A name for the task in results and traces (the pair id for dataset pairs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<String>,
    /// The source action sequence S: one short description per action, in order.
    pub source_sequence: Vec<String>,
    /// The initial scene graph G of the source space (final states allowed: it records the
    /// demonstration).
    pub source_scene: Scene,
    /// The initial scene graph G_t of the target space.
    pub target_scene: Scene,
}

/// A task that cannot be run, located by file (when it came from one) and JSON pointer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TaskError {
    #[error("{}: cannot read the task file: {cause}", path.display())]
    Read { path: PathBuf, cause: String },
    #[error("{}: not a transfer task: {error}; see `retask transfer --task-schema` for the format", path.display())]
    Parse {
        path: PathBuf,
        error: JsonInputError,
    },
    #[error("{}: {} problem(s):\n{}", source_name(path), problems.len(), problems.iter().map(|p| format!("  at {}: {}", p.pointer, p.problem)).collect::<Vec<_>>().join("\n"))]
    Invalid {
        /// The task file, or `None` for a task built in memory.
        path: Option<PathBuf>,
        problems: Vec<TaskProblem>,
    },
    #[error("no evaluation pair `{pair_id}` in the dataset at {}; pair ids look like `<video uid>@040` (see `data/pairs.jsonl`)", dir.display())]
    UnknownPair { pair_id: String, dir: PathBuf },
    #[error("the dataset at {} has no {what} for pair `{pair_id}`; run `retask data check`", dir.display())]
    IncompletePair {
        pair_id: String,
        what: &'static str,
        dir: PathBuf,
    },
}

fn source_name(path: &Option<PathBuf>) -> String {
    match path {
        Some(p) => p.display().to_string(),
        None => "transfer task".into(),
    }
}

/// One problem of a task, at a JSON pointer into the task document.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskProblem {
    /// JSON pointer into the task, e.g. `/target_scene/edges/2/to`.
    pub pointer: String,
    pub problem: String,
}

impl TransferTask {
    /// Reads and validates a task file.
    pub fn load(path: &Path) -> Result<TransferTask, TaskError> {
        let text = std::fs::read_to_string(path).map_err(|e| TaskError::Read {
            path: path.to_path_buf(),
            cause: e.to_string(),
        })?;
        let task: TransferTask = json_input::parse(&text).map_err(|error| TaskError::Parse {
            path: path.to_path_buf(),
            error,
        })?;
        task.validate().map_err(|problems| TaskError::Invalid {
            path: Some(path.to_path_buf()),
            problems,
        })?;
        Ok(task)
    }

    /// The task of evaluation pair `pair_id`: S of the source record, its gold initial graph
    /// (silver when there is no gold one) and the pair's target scene.
    pub fn from_pair(dataset: &Dataset, pair_id: &str) -> Result<TransferTask, TaskError> {
        let pair = dataset
            .pair(pair_id)
            .ok_or_else(|| TaskError::UnknownPair {
                pair_id: pair_id.into(),
                dir: dataset.layout.root.clone(),
            })?;
        TransferTask::from_eval_pair(dataset, pair)
    }

    /// The task of an evaluation pair (see [`TransferTask::from_pair`]).
    pub fn from_eval_pair(dataset: &Dataset, pair: &EvalPair) -> Result<TransferTask, TaskError> {
        let missing = |what| TaskError::IncompletePair {
            pair_id: pair.pair_id.clone(),
            what,
            dir: dataset.layout.root.clone(),
        };
        let record = dataset
            .record(&pair.source_video)
            .ok_or_else(|| missing("source record"))?;
        let annotation = dataset
            .spatial(&pair.source_video)
            .ok_or_else(|| missing("source scene graph"))?;
        let task = TransferTask {
            id: Some(pair.pair_id.clone()),
            source_sequence: record.action_sequence(),
            source_scene: Scene::from(&annotation.initial),
            target_scene: Scene::from(&pair.target_scene).initial_only(),
        };
        task.validate().map_err(|problems| TaskError::Invalid {
            path: Some(dataset.layout.pairs()),
            problems,
        })?;
        Ok(task)
    }

    /// Every problem that keeps the task from running; `Ok` when there is none.
    pub fn validate(&self) -> Result<(), Vec<TaskProblem>> {
        let mut problems = Vec::new();
        if self.source_sequence.is_empty() {
            problems.push(TaskProblem {
                pointer: "/source_sequence".into(),
                problem: "the source action sequence is empty: give at least one action".into(),
            });
        }
        for (i, action) in self.source_sequence.iter().enumerate() {
            if action.trim().is_empty() {
                problems.push(TaskProblem {
                    pointer: format!("/source_sequence/{i}"),
                    problem: "an empty action: describe it or remove it".into(),
                });
            }
        }
        if self.target_scene.nodes.is_empty() {
            problems.push(TaskProblem {
                pointer: "/target_scene/nodes".into(),
                problem: "the target scene is empty: a transfer needs objects to use".into(),
            });
        }
        for (field, scene) in [
            ("source_scene", &self.source_scene),
            ("target_scene", &self.target_scene),
        ] {
            problems.extend(scene.problems().into_iter().map(|p| TaskProblem {
                pointer: format!("/{field}{}", p.pointer),
                problem: p.problem,
            }));
        }
        for (i, node) in self.target_scene.nodes.iter().enumerate() {
            if node.final_state.is_some() {
                problems.push(TaskProblem {
                    pointer: format!("/target_scene/nodes/{i}/final_state"),
                    problem: format!(
                        "the target scene is the space before the activity, so `{}` cannot \
                         have a final state; remove `final_state`",
                        node.id
                    ),
                });
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(problems)
        }
    }

    /// The JSON Schema of task files.
    pub fn json_schema() -> serde_json::Value {
        schemars::schema_for!(TransferTask).to_value()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transfer::scene::SceneNode;

    fn node(id: &str) -> SceneNode {
        SceneNode::from_id(id)
    }

    fn task() -> TransferTask {
        TransferTask {
            id: None,
            source_sequence: vec!["fry the egg in the pan".into()],
            source_scene: Scene {
                nodes: vec![node("egg"), node("pan")],
                edges: vec![],
            },
            target_scene: Scene {
                nodes: vec![node("egg"), node("pot")],
                edges: vec![],
            },
        }
    }

    #[test]
    fn a_sound_task_validates() {
        assert_eq!(task().validate(), Ok(()));
    }

    #[test]
    fn empty_sequence_empty_target_and_final_states_are_named() {
        let mut t = task();
        t.source_sequence.clear();
        t.target_scene.nodes.clear();
        let problems = t.validate().unwrap_err();
        let at: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert_eq!(at, ["/source_sequence", "/target_scene/nodes"]);

        let mut t = task();
        t.target_scene.nodes[1].final_state = Some("dirty".into());
        let problems = t.validate().unwrap_err();
        assert_eq!(problems[0].pointer, "/target_scene/nodes/1/final_state");
    }

    #[test]
    fn scene_problems_are_prefixed_with_their_scene() {
        let mut t = task();
        t.source_scene.nodes.push(node("egg"));
        let problems = t.validate().unwrap_err();
        assert_eq!(problems[0].pointer, "/source_scene/nodes/2/id");
    }

    #[test]
    fn a_file_error_names_the_file_and_the_pointer() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("task.json");
        let mut t = task();
        t.target_scene.edges.push(crate::data::scene::Edge {
            from: "egg".into(),
            relation: crate::data::scene::Relation::In,
            to: "fridge".into(),
        });
        std::fs::write(&path, serde_json::to_string(&t).unwrap()).unwrap();
        let message = TransferTask::load(&path).unwrap_err().to_string();
        assert!(message.contains("task.json"), "{message}");
        assert!(message.contains("/target_scene/edges/0/to"), "{message}");

        std::fs::write(&path, "{\"source_sequence\": [").unwrap();
        let message = TransferTask::load(&path).unwrap_err().to_string();
        assert!(
            message.contains("task.json") && message.contains("line 1"),
            "{message}"
        );
    }

    #[test]
    fn every_dataset_pair_is_a_valid_task() {
        let dataset = Dataset::load_default().unwrap();
        for pair in &dataset.pairs {
            let task = TransferTask::from_eval_pair(&dataset, pair)
                .unwrap_or_else(|e| panic!("{}: {e}", pair.pair_id));
            assert!(!task.source_sequence.is_empty());
        }
        let err = TransferTask::from_pair(&dataset, "nope@040").unwrap_err();
        assert!(err.to_string().contains("no evaluation pair `nope@040`"));
    }
}
