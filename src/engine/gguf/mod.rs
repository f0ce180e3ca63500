//! Opening GGUF files: the header (read and checked by [`header`]), typed metadata look-ups
//! that name the missing key, and an up-front check that every tensor lies inside the file,
//! so that a truncated download fails at open time with a clear message instead of halfway
//! through a load.

mod header;

pub use header::read_header;

use super::error::{EngineError, Result};
use candle_core::quantized::gguf_file::{Content, Value};
use candle_core::quantized::QTensor;
use candle_core::Device;
use std::fs::File;
use std::io::{BufReader, Cursor, Read, Seek};
use std::path::{Path, PathBuf};

/// Where tensor data is read from: the file, or bytes in memory.
trait Source: Read + Seek {}
impl<T: Read + Seek> Source for T {}

/// An open GGUF file: parsed header plus a reader for tensor data.
pub struct GgufFile {
    path: PathBuf,
    content: Content,
    reader: Box<dyn Source>,
}

impl GgufFile {
    pub fn open(path: &Path) -> Result<GgufFile> {
        let io = |source| EngineError::Io {
            path: path.to_owned(),
            source,
        };
        let file = File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        GgufFile::from_reader(path, Box::new(BufReader::new(file)), len)
    }

    /// A GGUF file held in memory; `path` names it in error messages.
    pub fn from_bytes(path: &Path, bytes: Vec<u8>) -> Result<GgufFile> {
        let len = bytes.len() as u64;
        GgufFile::from_reader(path, Box::new(Cursor::new(bytes)), len)
    }

    fn from_reader(path: &Path, mut reader: Box<dyn Source>, file_len: u64) -> Result<GgufFile> {
        let content = read_header(&mut reader, file_len).map_err(|e| EngineError::BadGguf {
            path: path.to_owned(),
            reason: format!("{e} (is the file truncated or not a GGUF model?)"),
        })?;
        for (name, info) in &content.tensor_infos {
            let end = content
                .tensor_data_offset
                .checked_add(info.offset)
                .and_then(|start| start.checked_add(header::tensor_bytes(info)));
            if end.is_none_or(|end| end > file_len) {
                let end = end.map_or("past 2^64".to_owned(), |e| e.to_string());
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

    /// A string that may be missing (`None`), but is an error if present with another type.
    pub fn string_opt(&self, key: &str) -> Result<Option<String>> {
        match self.get(key) {
            None => Ok(None),
            Some(_) => self.string(key).map(Some),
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
