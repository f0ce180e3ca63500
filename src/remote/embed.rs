//! [`OpenAiEmbedder`]: an [`Embedder`] over `POST {base}/embeddings`.

use super::config::RemoteConfig;
use super::error::RemoteError;
use super::http::{HttpClient, Usage};
use super::{parallel_map, Provenance, MODEL_PREFIX};
use crate::engine::embed::{EmbedError, Embedder, Embeddings};
use serde::Deserialize;
use serde_json::json;

/// Texts per request (OpenAI takes up to 2048; smaller requests spread over `parallel`).
const TEXTS_PER_REQUEST: usize = 128;

/// An embedding model behind an OpenAI-compatible API. Its model id is `openai:NAME`, so an
/// index records which remote model made its vectors. Vectors are normalised to unit length
/// here (OpenAI's already are; other servers' may not be). A server truncates or refuses long
/// texts by its own rules, so no text is reported as truncated.
pub struct OpenAiEmbedder {
    id: String,
    model: String,
    http: HttpClient,
    dim: usize,
}

impl OpenAiEmbedder {
    /// A client for embedding model `model`; one request learns the vector length.
    pub fn new(model: &str, config: RemoteConfig) -> Result<OpenAiEmbedder, RemoteError> {
        if model.trim().is_empty() {
            return Err(RemoteError::Config {
                field: "model",
                problem: "is empty; name the server's embedding model, e.g. \
                          openai:text-embedding-3-small"
                    .into(),
            });
        }
        let mut embedder = OpenAiEmbedder {
            id: format!("{MODEL_PREFIX}{model}"),
            model: model.to_owned(),
            http: HttpClient::new(config)?,
            dim: 0,
        };
        let probe = embedder.request(&["dimension probe"])?;
        embedder.dim = probe[0].len();
        Ok(embedder)
    }

    pub fn usage(&self) -> Usage {
        self.http.usage()
    }

    pub fn provenance(&self) -> Provenance {
        Provenance::new(&self.http.config().base_url, &self.model)
    }

    /// Unit vectors for `texts`, from one request.
    fn request(&self, texts: &[&str]) -> Result<Vec<Vec<f32>>, RemoteError> {
        let body = json!({"model": self.model, "input": texts, "encoding_format": "float"});
        let url = self.http.url("embeddings");
        let bad = |problem: String| RemoteError::BadReply {
            url: url.clone(),
            problem,
        };
        let reply: WireReply = serde_json::from_value(self.http.post_json("embeddings", &body)?)
            .map_err(|e| bad(e.to_string()))?;
        if let Some(usage) = reply.usage {
            self.http.record_tokens(usage.prompt_tokens, 0);
        }
        if reply.data.len() != texts.len() {
            return Err(bad(format!(
                "{} vectors for {} texts",
                reply.data.len(),
                texts.len()
            )));
        }
        let mut vectors = vec![Vec::new(); texts.len()];
        for item in reply.data {
            let slot = vectors
                .get_mut(item.index)
                .ok_or_else(|| bad(format!("vector index {} out of range", item.index)))?;
            let norm = item.embedding.iter().map(|x| x * x).sum::<f32>().sqrt();
            if item.embedding.is_empty() || !(norm.is_finite() && norm > 0.0) {
                return Err(bad(format!(
                    "vector {} is empty, zero or not finite",
                    item.index
                )));
            }
            *slot = item.embedding.iter().map(|x| x / norm).collect();
        }
        let dim = if self.dim > 0 {
            self.dim
        } else {
            vectors[0].len()
        };
        if let Some((i, v)) = vectors.iter().enumerate().find(|(_, v)| v.len() != dim) {
            return Err(bad(format!(
                "vector {i} has {} dimensions, expected {dim}",
                v.len()
            )));
        }
        Ok(vectors)
    }
}

impl Embedder for OpenAiEmbedder {
    fn model_id(&self) -> &str {
        &self.id
    }

    fn dim(&self) -> usize {
        self.dim
    }

    fn embed_batch(&self, texts: &[&str]) -> Result<Embeddings, EmbedError> {
        let chunks: Vec<&[&str]> = texts.chunks(TEXTS_PER_REQUEST).collect();
        let parts = parallel_map(&chunks, self.http.config().parallel, |c| self.request(c));
        let mut vectors = Vec::with_capacity(texts.len());
        for part in parts {
            vectors.extend(part?);
        }
        Ok(Embeddings {
            vectors,
            truncated: Vec::new(),
        })
    }
}

#[derive(Deserialize)]
struct WireReply {
    data: Vec<WireEmbedding>,
    usage: Option<WireUsage>,
}

#[derive(Deserialize)]
struct WireEmbedding {
    index: usize,
    embedding: Vec<f32>,
}

#[derive(Deserialize)]
struct WireUsage {
    #[serde(default)]
    prompt_tokens: u64,
}
