//! The pipeline's error type.

use super::prompt::TemplateError;
use super::stages::Stage;
use super::task::TaskError;
use super::variant::Variant;
use crate::engine::json::JsonGenerationError;
use crate::engine::EngineError;
use crate::retrieval::RetrievalError;

/// Why a transfer did not produce a result.
#[derive(Debug, thiserror::Error)]
pub enum TransferError {
    #[error(transparent)]
    Task(#[from] TaskError),
    #[error(
        "{task}: the {stage} prompt needs {needed} tokens ({prompt} of prompt + {answer} for the \
         answer) but model `{model}` has a context of {context} tokens; use a model with a \
         longer context (e.g. --model gemma3-270m, 32768) or shorten S and the scenes"
    )]
    ContextTooSmall {
        task: String,
        stage: Stage,
        needed: usize,
        prompt: usize,
        answer: usize,
        context: usize,
        model: String,
    },
    #[error(
        "variant `{variant}` retrieves documents but no retrieval databases were given; run \
         `retask index build`, or choose a variant without retrieval"
    )]
    NeedsRetrieval { variant: Variant },
    #[error("a retrieval variant ran without its retrieved context (a pipeline bug)")]
    RetrievalMissing,
    #[error(
        "{task}: the source scene has no object names and S no words for the core activity's noun"
    )]
    NoNoun { task: String },
    #[error("{task}: retrieval failed: {source}")]
    Retrieval {
        task: String,
        #[source]
        source: RetrievalError,
    },
    #[error("{task}: the model failed at {stage}: {source}")]
    Engine {
        task: String,
        stage: Stage,
        #[source]
        source: EngineError,
    },
    #[error("{task}: {stage} gave no usable answer: {source}")]
    Answer {
        task: String,
        stage: Stage,
        #[source]
        source: JsonGenerationError,
    },
    #[error("{task}: {stage} answered outside its schema: {message}")]
    Mismatch {
        task: String,
        stage: Stage,
        message: String,
    },
    #[error(transparent)]
    Template(#[from] TemplateError),
}
