//! The paper's action sequence transfer: from a source action sequence S, its scene G and a
//! target scene G_t to a target sequence S_t that uses target objects only.
//!
//! Read in this order:
//!
//! - [`task`]: what goes in (S, G, G_t), from a task file or a dataset pair, validated.
//! - [`scene`]: scenes as the pipeline reads them (lenient about hand-written input).
//! - [`render`]: how S and scenes are written into prompts (compact, identical every call).
//! - [`prompt`]: the templates of `prompts/` and the block order of every prompt (what a
//!   pair's calls share comes first, for the engine's prefix cache).
//! - [`stages`]: one module per stage (Φc, Φp, Φcp, Φtp, Φts): its output type, the run-time
//!   narrowing of its schema, the checks on its answer.
//! - [`rag`]: p_rag = f_gs(S) ⊕ f_s(G), rendered under a token budget.
//! - [`context`]: one task's shared renderings and each stage's request.
//! - [`variant`]: the five architectures as stage selections.
//! - [`pipeline`]: many tasks and variants advanced stage by stage in batched calls, with
//!   identical calls computed once per task.
//! - [`result`], [`trace`], [`display`]: what comes out (`--json`, `--trace`, the readable
//!   rendering).
//! - [`executor`]: runs a plan over the target scene: which step and primitive fail, and why.
//! - [`plan`]: target steps decomposed into `move` / `take` / `drop` / `interact` primitives,
//!   and the products a step makes.
//!
//! The pipeline reaches language models only through [`crate::engine::TextGenerator`].
//! Substitution knowledge and task requirements (`crate::data::substitution`,
//! `crate::data::requirements`) are for judging; nothing here renders them into a prompt.

pub mod context;
pub mod display;
pub mod error;
pub mod executor;
pub mod pipeline;
pub mod plan;
pub mod prompt;
pub mod rag;
pub mod render;
pub mod result;
pub mod scene;
pub mod stages;
pub mod task;
pub mod trace;
pub mod variant;

pub use error::TransferError;
pub use executor::{execute, Execution, Finding, FindingKind, Simulation};
pub use pipeline::{
    decompose, transfer, transfer_many, transfer_many_observed, BatchOutcome, Decomposition,
    Progress, TaskResults, TransferOptions,
};
pub use plan::{Action, DropRelation, ObjectId, Plan, Primitive, Product, StepPlan};
pub use result::{StageUse, TransferResult};
pub use scene::{Scene, SceneNode, SceneProblem};
pub use task::{TaskError, TaskProblem, TransferTask};
pub use trace::CallRecord;
pub use variant::Variant;
