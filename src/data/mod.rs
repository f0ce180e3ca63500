//! The Goalstep-Spatial dataset: real Ego4D GoalStep action sequences paired with scene graphs
//! we annotate ourselves, an object lexicon, substitution knowledge, task requirements and the
//! 600 augmented source–target evaluation pairs of the paper.
//!
//! - [`goalstep`]: goal-step records and the action sequence S.
//! - [`scene`]: scene graphs, per-sub-step graph changes, silver/gold spatial annotations.
//! - [`vocabulary`]: hand-written object concepts, placement and verb rules (silver builder input).
//! - [`lexicon`]: the object names of the spatial data with class paths.
//! - [`substitution`]: functional classes for judging substitutes (never shown to models).
//! - [`requirements`]: per-evaluation-video task roles.
//! - [`split`], [`pairs`]: the fixed split and the evaluation pairs.
//! - [`dataset`]: [`Dataset::load`] over the committed `data/` folder.
//! - [`layout`], [`io`]: where files live and how they are written.
//! - [`ego4d`]: reading the Ego4D GoalStep source.
//! - [`build`]: `retask data build` (records, split, silver graphs, lexicon, pairs, schemas).
//! - [`schema`], [`check`]: JSON Schemas and `retask data check`.
//! - [`stats`]: `retask data stats`.
//!
//! Data flows one way: sources + knowledge → `retask data build` → derived files; gold files
//! and requirements are written by people and only read by the code.

pub mod build;
pub mod check;
pub mod dataset;
pub mod ego4d;
pub mod error;
pub mod goalstep;
pub mod io;
pub mod layout;
pub mod lexicon;
pub mod pairs;
pub mod requirements;
pub mod scene;
pub mod schema;
pub mod split;
pub mod stats;
pub mod substitution;
pub mod vocabulary;

pub use dataset::Dataset;
pub use error::DataError;
pub use goalstep::{Action, GoalStepRecord, Relevance, Step, SubStep};
pub use layout::{resolve_data_dir, DATA_DIR_VAR};
pub use lexicon::{Lexicon, LexiconEntry};
pub use pairs::EvalPair;
pub use requirements::{RequiredRole, TaskRequirements};
pub use scene::{
    Edge, GraphChange, ObjectCategory, ObjectNode, Relation, SceneGraph, SpatialAnnotation,
    StateChange, Tier,
};
pub use split::Split;
pub use substitution::{FunctionalClass, SubstitutionKnowledge};
pub use vocabulary::ObjectVocabulary;
