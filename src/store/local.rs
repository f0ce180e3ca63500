//! Models given by path instead of id: a `.gguf` file a user copied onto an offline machine,
//! or a directory holding an embedder. Nothing here downloads.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use crate::engine::gguf::read_header;

use super::error::StoreError;
use super::manifest::{ModelKind, EMBEDDER_FILES};
use super::ResolvedModel;

/// Reads `general.architecture` from a GGUF file's header (the tensors are not read).
pub fn gguf_architecture(path: &Path) -> Result<String, StoreError> {
    let not_gguf = |reason: String| StoreError::NotGguf {
        path: path.to_path_buf(),
        reason,
    };
    let file = File::open(path).map_err(StoreError::io("cannot open", path))?;
    let len = file
        .metadata()
        .map_err(StoreError::io("cannot inspect", path))?
        .len();
    let content = read_header(&mut BufReader::new(file), len).map_err(not_gguf)?;
    match content.metadata.get("general.architecture") {
        Some(value) => value
            .to_string()
            .cloned()
            .map_err(|_| not_gguf("general.architecture is not a string".into())),
        None => Err(not_gguf("the header has no general.architecture".into())),
    }
}

/// Resolves a path to a local model: a GGUF file (an LLM) or an embedder directory.
pub fn resolve_path(path: &Path) -> Result<ResolvedModel, StoreError> {
    let meta = match std::fs::metadata(path) {
        Ok(meta) => meta,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => {
            return Err(StoreError::PathNotFound {
                path: path.to_path_buf(),
            })
        }
        Err(err) => return Err(StoreError::io("cannot inspect", path)(err)),
    };
    let path = std::path::absolute(path).map_err(StoreError::io("cannot make absolute", path))?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    if meta.is_dir() {
        let missing: Vec<_> = EMBEDDER_FILES
            .iter()
            .filter(|f| !path.join(f).is_file())
            .copied()
            .collect();
        if !missing.is_empty() {
            return Err(StoreError::NotEmbedderDirectory {
                path,
                missing: missing.join(", "),
            });
        }
        let architecture = embedder_architecture(&path.join("config.json"))?;
        let files = EMBEDDER_FILES.iter().map(|f| path.join(f)).collect();
        return Ok(ResolvedModel {
            id: name,
            kind: ModelKind::Embedder,
            architecture,
            path,
            files,
        });
    }
    let architecture = gguf_architecture(&path)?;
    Ok(ResolvedModel {
        id: name,
        kind: ModelKind::Llm,
        architecture: Some(architecture),
        files: vec![path.clone()],
        path,
    })
}

/// `model_type` of a Hugging Face config.json, if it has one.
fn embedder_architecture(config: &Path) -> Result<Option<String>, StoreError> {
    let text = std::fs::read_to_string(config).map_err(StoreError::io("cannot read", config))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|err| StoreError::NotEmbedderDirectory {
            path: config.parent().unwrap_or(config).to_path_buf(),
            missing: format!("a valid config.json ({err})"),
        })?;
    Ok(json
        .get("model_type")
        .and_then(|v| v.as_str())
        .map(str::to_string))
}
