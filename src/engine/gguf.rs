//! Opening GGUF files: the header (through candle's reader), typed metadata look-ups that name
//! the missing key, and an up-front check that every tensor lies inside the file, so that a
//! truncated download fails at open time with a clear message instead of halfway through a
//! load.

use super::error::{EngineError, Result};
use candle_core::quantized::gguf_file::{Content, Value};
use candle_core::quantized::QTensor;
use candle_core::Device;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

/// An open GGUF file: parsed header plus a reader for tensor data.
pub struct GgufFile {
    path: PathBuf,
    content: Content,
    reader: BufReader<File>,
}

impl GgufFile {
    pub fn open(path: &Path) -> Result<GgufFile> {
        let file = File::open(path).map_err(|source| EngineError::Io {
            path: path.to_owned(),
            source,
        })?;
        let file_len = file
            .metadata()
            .map_err(|source| EngineError::Io {
                path: path.to_owned(),
                source,
            })?
            .len();
        let mut reader = BufReader::new(file);
        let content = Content::read(&mut reader).map_err(|e| EngineError::BadGguf {
            path: path.to_owned(),
            reason: format!("{e} (is the file truncated or not a GGUF model?)"),
        })?;
        for (name, info) in &content.tensor_infos {
            let elems = info.shape.elem_count();
            let block = info.ggml_dtype.block_size();
            let bytes = (elems / block * info.ggml_dtype.type_size()) as u64;
            let end = content.tensor_data_offset + info.offset + bytes;
            if elems % block != 0 || end > file_len {
                return Err(EngineError::BadGguf {
                    path: path.to_owned(),
                    reason: format!(
                        "tensor `{name}` ends at byte {end} but the file has {file_len} bytes; \
                         the file is truncated: download it again (`retask models pull`)"
                    ),
                });
            }
        }
        Ok(GgufFile {
            path: path.to_owned(),
            content,
            reader,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn content(&self) -> &Content {
        &self.content
    }

    /// `general.architecture`, e.g. `llama`, `gemma3`.
    pub fn architecture(&self) -> Result<String> {
        self.string("general.architecture")
    }

    pub fn get(&self, key: &str) -> Option<&Value> {
        self.content.metadata.get(key)
    }

    fn require(&self, key: &str) -> Result<&Value> {
        self.get(key).ok_or_else(|| EngineError::Metadata {
            path: self.path.clone(),
            key: key.to_owned(),
            problem: "is missing".into(),
        })
    }

    fn wrong_type(&self, key: &str, want: &str) -> EngineError {
        EngineError::Metadata {
            path: self.path.clone(),
            key: key.to_owned(),
            problem: format!("is not {want}"),
        }
    }

    pub fn string(&self, key: &str) -> Result<String> {
        match self.require(key)? {
            Value::String(s) => Ok(s.clone()),
            _ => Err(self.wrong_type(key, "a string")),
        }
    }

    pub fn usize(&self, key: &str) -> Result<usize> {
        let v = self.require(key)?;
        value_as_u64(v)
            .map(|v| v as usize)
            .ok_or_else(|| self.wrong_type(key, "an integer"))
    }

    pub fn usize_or(&self, key: &str, default: usize) -> Result<usize> {
        match self.get(key) {
            None => Ok(default),
            Some(_) => self.usize(key),
        }
    }

    pub fn f32(&self, key: &str) -> Result<f32> {
        match self.require(key)? {
            Value::F32(v) => Ok(*v),
            Value::F64(v) => Ok(*v as f32),
            v => value_as_u64(v)
                .map(|v| v as f32)
                .ok_or_else(|| self.wrong_type(key, "a number")),
        }
    }

    pub fn f32_or(&self, key: &str, default: f32) -> Result<f32> {
        match self.get(key) {
            None => Ok(default),
            Some(_) => self.f32(key),
        }
    }

    pub fn bool_or(&self, key: &str, default: bool) -> Result<bool> {
        match self.get(key) {
            None => Ok(default),
            Some(Value::Bool(b)) => Ok(*b),
            Some(_) => Err(self.wrong_type(key, "a boolean")),
        }
    }

    pub fn strings(&self, key: &str) -> Result<Vec<String>> {
        match self.require(key)? {
            Value::Array(items) => items
                .iter()
                .map(|v| match v {
                    Value::String(s) => Ok(s.clone()),
                    _ => Err(self.wrong_type(key, "an array of strings")),
                })
                .collect(),
            _ => Err(self.wrong_type(key, "an array")),
        }
    }

    pub fn f32s(&self, key: &str) -> Result<Vec<f32>> {
        match self.require(key)? {
            Value::Array(items) => items
                .iter()
                .map(|v| match v {
                    Value::F32(x) => Ok(*x),
                    _ => Err(self.wrong_type(key, "an array of floats")),
                })
                .collect(),
            _ => Err(self.wrong_type(key, "an array")),
        }
    }

    pub fn ints(&self, key: &str) -> Result<Vec<i64>> {
        match self.require(key)? {
            Value::Array(items) => items
                .iter()
                .map(|v| {
                    value_as_i64(v).ok_or_else(|| self.wrong_type(key, "an array of integers"))
                })
                .collect(),
            _ => Err(self.wrong_type(key, "an array")),
        }
    }

    pub fn has_tensor(&self, name: &str) -> bool {
        self.content.tensor_infos.contains_key(name)
    }

    /// Reads one tensor (quantized or not) into memory.
    pub fn tensor(&mut self, name: &str) -> Result<QTensor> {
        if !self.has_tensor(name) {
            return Err(EngineError::Tensor {
                path: self.path.clone(),
                name: name.to_owned(),
                problem: "is missing".into(),
            });
        }
        self.content
            .tensor(&mut self.reader, name, &Device::Cpu)
            .map_err(|e| EngineError::Tensor {
                path: self.path.clone(),
                name: name.to_owned(),
                problem: format!("cannot be read: {e}"),
            })
    }

    /// The tensor's shape, for error messages and checks before reading.
    pub fn tensor_dims(&self, name: &str) -> Option<Vec<usize>> {
        self.content
            .tensor_infos
            .get(name)
            .map(|i| i.shape.dims().to_vec())
    }
}

fn value_as_u64(v: &Value) -> Option<u64> {
    match *v {
        Value::U8(x) => Some(x as u64),
        Value::U16(x) => Some(x as u64),
        Value::U32(x) => Some(x as u64),
        Value::U64(x) => Some(x),
        Value::I8(x) if x >= 0 => Some(x as u64),
        Value::I16(x) if x >= 0 => Some(x as u64),
        Value::I32(x) if x >= 0 => Some(x as u64),
        Value::I64(x) if x >= 0 => Some(x as u64),
        _ => None,
    }
}

fn value_as_i64(v: &Value) -> Option<i64> {
    match *v {
        Value::I8(x) => Some(x as i64),
        Value::I16(x) => Some(x as i64),
        Value::I32(x) => Some(x as i64),
        Value::I64(x) => Some(x),
        _ => value_as_u64(v).map(|x| x as i64),
    }
}
