//! The two databases and their retrievers f_gs and f_s.

use super::documents::{scene_graph_text, steps_text, GoalStepDocument, SpatialDocument};
use crate::data::{Dataset, SceneGraph};
use crate::engine::embed::{EmbedError, Embedder};
use crate::index::{IndexError, IndexOptions, IndexSpec, VectorIndex};
use serde::{de::DeserializeOwned, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// How many documents each retriever returns unless asked otherwise (the paper's top 3).
pub const DEFAULT_K: usize = 3;

/// File names inside a databases directory (each with a `.json` sidecar).
pub const GOAL_STEP_FILE: &str = "goalstep.usearch";
pub const SPATIAL_FILE: &str = "spatial.usearch";

/// Documents embedded per progress report while building.
const BUILD_CHUNK: usize = 16;

#[derive(Debug, thiserror::Error)]
pub enum RetrievalError {
    #[error(transparent)]
    Index(#[from] IndexError),
    #[error(transparent)]
    Embed(#[from] EmbedError),
    #[error("retrieval record {video_id} has no spatial annotation; run `retask data check`")]
    MissingSpatial { video_id: String },
    #[error("embedder `{embedder}` returned {got} vectors for {expected} texts")]
    EmbedderOutput {
        embedder: String,
        expected: usize,
        got: usize,
    },
}

/// One retrieved document and its cosine similarity to the query.
#[derive(Clone, Debug)]
pub struct Retrieved<D> {
    pub score: f32,
    pub document: D,
}

/// How far a build has come, reported after each chunk of documents.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BuildProgress {
    pub database: Database,
    /// Documents embedded so far, of `total`.
    pub done: usize,
    pub total: usize,
    /// Documents so far whose text exceeded the embedder's token limit, so that only its
    /// leading part (see `documents::goal_step_text` for the order) was embedded.
    pub truncated: usize,
}

/// Which database a progress report is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Database {
    GoalStep,
    Spatial,
}

impl Database {
    pub fn as_str(self) -> &'static str {
        match self {
            Database::GoalStep => "goalstep",
            Database::Spatial => "spatial",
        }
    }
}

/// The goal-step and spatial databases with the embedder that built them.
pub struct RetrievalDatabases {
    embedder: Arc<dyn Embedder>,
    goal_step: VectorIndex<GoalStepDocument>,
    spatial: VectorIndex<SpatialDocument>,
}

/// The documents of the dataset's retrieval records (never its evaluation records), in split
/// order: one goal-step and one spatial document per record.
pub fn retrieval_documents(
    dataset: &Dataset,
) -> Result<(Vec<GoalStepDocument>, Vec<SpatialDocument>), RetrievalError> {
    let mut goal_step = Vec::new();
    let mut spatial = Vec::new();
    for record in dataset.retrieval_records() {
        let annotation =
            dataset
                .spatial(&record.video_id)
                .ok_or_else(|| RetrievalError::MissingSpatial {
                    video_id: record.video_id.clone(),
                })?;
        goal_step.push(GoalStepDocument::from_record(record));
        spatial.push(SpatialDocument::from_annotation(annotation));
    }
    Ok((goal_step, spatial))
}

/// Where `retask index build` puts the databases by default: `<store root>/indexes/<embedder id>/`,
/// next to the models, one directory per embedder so indexes of different embedders coexist.
pub fn default_dir(store_root: &Path, embedder_id: &str) -> PathBuf {
    store_root.join("indexes").join(embedder_id)
}

impl RetrievalDatabases {
    /// Embeds the documents of the dataset's retrieval records. `progress` is called with the
    /// database, documents done and total, after each chunk.
    pub fn build(
        dataset: &Dataset,
        embedder: Arc<dyn Embedder>,
        progress: &mut dyn FnMut(BuildProgress),
    ) -> Result<Self, RetrievalError> {
        let (goal_step, spatial) = retrieval_documents(dataset)?;
        Self::from_documents(goal_step, spatial, embedder, progress)
    }

    /// Embeds the given documents into fresh databases.
    pub fn from_documents(
        goal_step: Vec<GoalStepDocument>,
        spatial: Vec<SpatialDocument>,
        embedder: Arc<dyn Embedder>,
        progress: &mut dyn FnMut(BuildProgress),
    ) -> Result<Self, RetrievalError> {
        let goal_step = embed_documents(
            Database::GoalStep,
            goal_step,
            GoalStepDocument::text,
            embedder.as_ref(),
            progress,
        )?;
        let spatial = embed_documents(
            Database::Spatial,
            spatial,
            SpatialDocument::text,
            embedder.as_ref(),
            progress,
        )?;
        Ok(Self {
            embedder,
            goal_step,
            spatial,
        })
    }

    /// Saves both databases into `dir` ([`GOAL_STEP_FILE`], [`SPATIAL_FILE`] and sidecars).
    pub fn save(&self, dir: &Path) -> Result<(), RetrievalError> {
        self.goal_step.save(&dir.join(GOAL_STEP_FILE))?;
        self.spatial.save(&dir.join(SPATIAL_FILE))?;
        Ok(())
    }

    /// Loads databases saved by [`Self::save`]; they must have been built with `embedder`.
    pub fn load(dir: &Path, embedder: Arc<dyn Embedder>) -> Result<Self, RetrievalError> {
        let spec = spec_of(embedder.as_ref());
        Ok(Self {
            goal_step: VectorIndex::load(&dir.join(GOAL_STEP_FILE), &spec)?,
            spatial: VectorIndex::load(&dir.join(SPATIAL_FILE), &spec)?,
            embedder,
        })
    }

    /// Loads the databases in `dir` if they hold exactly the dataset's current retrieval
    /// documents; otherwise (missing, other embedder, stale after a dataset change) builds and
    /// saves them. Returns whether it built.
    pub fn open_or_build(
        dir: &Path,
        dataset: &Dataset,
        embedder: Arc<dyn Embedder>,
        progress: &mut dyn FnMut(BuildProgress),
    ) -> Result<(Self, bool), RetrievalError> {
        let (goal_step, spatial) = retrieval_documents(dataset)?;
        match Self::load(dir, embedder.clone()) {
            Ok(loaded)
                if loaded.goal_step.documents() == goal_step
                    && loaded.spatial.documents() == spatial =>
            {
                return Ok((loaded, false));
            }
            Ok(_)
            | Err(RetrievalError::Index(
                IndexError::Missing { .. }
                | IndexError::EmbedderMismatch { .. }
                | IndexError::Corrupt { .. },
            )) => {}
            Err(other) => return Err(other),
        }
        let built = Self::from_documents(goal_step, spatial, embedder, progress)?;
        built.save(dir)?;
        Ok((built, true))
    }

    /// Embeds the dataset's retrieval documents afresh and saves them into `dir`, replacing
    /// whatever was there (`retask index build --force`).
    pub fn build_and_save(
        dir: &Path,
        dataset: &Dataset,
        embedder: Arc<dyn Embedder>,
        progress: &mut dyn FnMut(BuildProgress),
    ) -> Result<Self, RetrievalError> {
        let built = Self::build(dataset, embedder, progress)?;
        built.save(dir)?;
        Ok(built)
    }

    /// f_gs(S): the `k` goal-step documents whose text is closest to the action sequence S.
    pub fn f_gs(
        &self,
        actions: &[String],
        k: usize,
    ) -> Result<Vec<Retrieved<GoalStepDocument>>, RetrievalError> {
        self.query_goal_step(&steps_text(actions), k)
    }

    /// f_s(G): the `k` spatial documents whose initial scene graph is closest to G.
    pub fn f_s(
        &self,
        graph: &SceneGraph,
        k: usize,
    ) -> Result<Vec<Retrieved<SpatialDocument>>, RetrievalError> {
        self.query_spatial(&scene_graph_text(graph), k)
    }

    /// The goal-step database queried with free text.
    pub fn query_goal_step(
        &self,
        text: &str,
        k: usize,
    ) -> Result<Vec<Retrieved<GoalStepDocument>>, RetrievalError> {
        query(&self.goal_step, self.embedder.as_ref(), text, k)
    }

    /// The spatial database queried with free text.
    pub fn query_spatial(
        &self,
        text: &str,
        k: usize,
    ) -> Result<Vec<Retrieved<SpatialDocument>>, RetrievalError> {
        query(&self.spatial, self.embedder.as_ref(), text, k)
    }

    pub fn goal_step(&self) -> &VectorIndex<GoalStepDocument> {
        &self.goal_step
    }

    pub fn spatial(&self) -> &VectorIndex<SpatialDocument> {
        &self.spatial
    }

    pub fn embedder(&self) -> &dyn Embedder {
        self.embedder.as_ref()
    }
}

fn spec_of(embedder: &dyn Embedder) -> IndexSpec {
    IndexSpec {
        embedder_id: embedder.model_id().to_owned(),
        dim: embedder.dim(),
    }
}

fn embed_documents<D: Send + Sync>(
    database: Database,
    documents: Vec<D>,
    text_of: fn(&D) -> String,
    embedder: &dyn Embedder,
    progress: &mut dyn FnMut(BuildProgress),
) -> Result<VectorIndex<D>, RetrievalError> {
    let total = documents.len();
    let mut index = VectorIndex::new(spec_of(embedder), IndexOptions::default())?;
    index.reserve(total)?;
    let mut report = BuildProgress {
        database,
        done: 0,
        total,
        truncated: 0,
    };
    progress(report);
    let mut pending = documents.into_iter().peekable();
    while pending.peek().is_some() {
        let chunk: Vec<D> = pending.by_ref().take(BUILD_CHUNK).collect();
        let texts: Vec<String> = chunk.iter().map(text_of).collect();
        let text_refs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let embeddings = embedder.embed_batch(&text_refs)?;
        if embeddings.vectors.len() != chunk.len() {
            return Err(RetrievalError::EmbedderOutput {
                embedder: embedder.model_id().to_owned(),
                expected: chunk.len(),
                got: embeddings.vectors.len(),
            });
        }
        report.done += chunk.len();
        report.truncated += embeddings.truncated.len();
        index.extend(chunk.into_iter().zip(embeddings.vectors).collect())?;
        progress(report);
    }
    Ok(index)
}

fn query<D: Clone + Serialize + DeserializeOwned>(
    index: &VectorIndex<D>,
    embedder: &dyn Embedder,
    text: &str,
    k: usize,
) -> Result<Vec<Retrieved<D>>, RetrievalError> {
    let vector = embedder.embed_one(text)?;
    Ok(index
        .search(&vector, k)?
        .into_iter()
        .map(|hit| Retrieved {
            score: hit.score,
            document: hit.document.clone(),
        })
        .collect())
}
