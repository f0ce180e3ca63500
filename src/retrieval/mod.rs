//! The paper's two retrieval databases and their retrievers, over [`crate::index`]:
//!
//! - the goal-step database: one document per retrieval record (goal description, goal
//!   category, steps, sub-steps), queried by f_gs(S) with the source action sequence S;
//! - the spatial database: one document per retrieval record (initial scene graph and its
//!   graph changes), queried by f_s(G) with the source initial scene graph G.
//!
//! Both rank by cosine similarity of sentence embeddings and return the top k (default 3)
//! with their scores; the prompt augmentation p_rag = f_gs(S) ⊕ f_s(G) is the transfer
//! chain's business. Only the dataset's retrieval split feeds the databases, so no evaluation
//! record can retrieve itself.
//!
//! [`documents`] says exactly which text each document and query is embedded from;
//! [`databases`] builds, saves, loads and queries. On disk the databases live in one
//! directory per embedder, by default `<model store>/indexes/<embedder id>/`
//! ([`default_dir`]), as `goalstep.usearch` and `spatial.usearch` with their JSON sidecars.

pub mod databases;
pub mod documents;

pub use databases::{
    default_dir, retrieval_documents, BuildProgress, Database, RetrievalDatabases, RetrievalError,
    Retrieved, DEFAULT_K, GOAL_STEP_FILE, SPATIAL_FILE,
};
pub use documents::{
    goal_step_text, parse_action_list, scene_graph_text, scene_text, steps_text, DocumentStep,
    GoalStepDocument, SpatialDocument,
};
