//! The paper's action sequence transfer: from a source action sequence S, its scene G and a
//! target scene G_t to a target sequence S_t that uses target objects only.
//!
//! - [`task`]: what goes in (S, G, G_t), from a task file or a dataset pair, validated.
//! - [`scene`]: scenes as the pipeline reads them (lenient about hand-written input).
//! - [`plan`]: target steps decomposed into `move` / `take` / `drop` / `interact` primitives,
//!   and the products a step makes.
//!
//! The pipeline reaches language models only through [`crate::engine::TextGenerator`].
//! Substitution knowledge and task requirements (`crate::data::substitution`,
//! `crate::data::requirements`) are for judging; nothing here renders them into a prompt.

pub mod plan;
pub mod scene;
pub mod task;

pub use plan::{Action, DropRelation, ObjectId, Plan, Primitive, Product, StepPlan};
pub use scene::{Scene, SceneNode, SceneProblem};
pub use task::{TaskError, TaskProblem, TransferTask};
