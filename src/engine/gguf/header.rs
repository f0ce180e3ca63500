//! The GGUF header (magic, version, metadata, tensor descriptors), read with every count,
//! length, dimension and offset checked against the file before anything is allocated or
//! computed from it, the way llama.cpp's `gguf_init_from_file` checks them: a truncated,
//! corrupted or hostile file is an error that says what is wrong where, never a panic, an
//! overflow or an allocation the file cannot back. The result is candle's [`Content`], so the
//! tensors are read with candle's code.

use candle_core::quantized::gguf_file::{Content, TensorInfo, Value, VersionedMagic};
use candle_core::quantized::GgmlDType;
use std::collections::HashMap;
use std::io::Read;

/// Alignment of the tensor data when `general.alignment` is absent.
pub const DEFAULT_ALIGNMENT: u64 = 32;
/// Most dimensions a tensor may have (ggml's `GGML_MAX_DIMS`).
const MAX_DIMS: u32 = 4;
/// Deepest nesting of arrays in a metadata value (llama.cpp allows none; a little slack).
const MAX_DEPTH: usize = 4;

/// Reads the header of a GGUF file of `len` bytes from `reader`, positioned at its start.
/// The error is a sentence saying what is wrong and at which byte.
pub fn read_header<R: Read>(reader: &mut R, len: u64) -> Result<Content, String> {
    let mut r = Reader {
        inner: reader,
        pos: 0,
        len,
        v1: false,
    };
    let magic = r.array::<4>("the magic number")?;
    match &magic {
        b"GGUF" => {}
        b"FUGG" => {
            return Err(
                "this is a big-endian GGUF file; only little-endian files are supported".into(),
            )
        }
        _ => {
            return Err(format!(
                "it starts with {magic:02x?}, not the GGUF magic \"GGUF\""
            ))
        }
    }
    let version = r.u32("the version")?;
    let magic = match version {
        1 => VersionedMagic::GgufV1,
        2 => VersionedMagic::GgufV2,
        3 => VersionedMagic::GgufV3,
        v => {
            return Err(format!(
                "GGUF version {v} is not supported (1, 2 and 3 are)"
            ))
        }
    };
    r.v1 = version == 1;
    let tensor_count = r.length("the tensor count")?;
    let kv_count = r.length("the metadata count")?;
    // Each entry takes at least this many bytes, so counts the file cannot hold are refused
    // before any loop runs.
    let prefix = r.prefix_len();
    let needed = kv_count
        .saturating_mul(prefix + 4 + 1)
        .saturating_add(tensor_count.saturating_mul(prefix + 4 + 4 + 8));
    if needed > r.remaining() {
        return Err(format!(
            "the header declares {tensor_count} tensors and {kv_count} metadata entries, \
             which need at least {needed} bytes, but only {} follow",
            r.remaining()
        ));
    }

    let mut metadata = HashMap::new();
    for _ in 0..kv_count {
        let at = r.pos;
        let key = r.string("a metadata key")?;
        let ty = r.u32("a metadata value type")?;
        let value = r.value(ty, 0, &key)?;
        if metadata.insert(key.clone(), value).is_some() {
            return Err(format!(
                "metadata key `{key}` appears twice (the second time at byte {at})"
            ));
        }
    }
    let alignment = match metadata.get("general.alignment") {
        None => DEFAULT_ALIGNMENT,
        Some(v) => match unsigned(v) {
            Some(a) if a > 0 && a.is_power_of_two() => a,
            _ => {
                return Err(format!(
                    "metadata key `general.alignment` is {v:?}; it must be a power of two"
                ))
            }
        },
    };

    let mut tensor_infos = HashMap::new();
    for _ in 0..tensor_count {
        let name = r.string("a tensor name")?;
        let what = |s: &str| format!("{s} of tensor `{name}`");
        let n_dims = r.u32(&what("the dimension count"))?;
        if n_dims > MAX_DIMS {
            return Err(format!(
                "tensor `{name}` has {n_dims} dimensions (at most {MAX_DIMS} are possible)"
            ));
        }
        let mut dims = Vec::with_capacity(n_dims as usize);
        for _ in 0..n_dims {
            let d = if r.v1 {
                r.u32(&what("a dimension"))? as u64
            } else {
                r.u64(&what("a dimension"))?
            };
            dims.push(d);
        }
        let type_id = r.u32(&what("the type"))?;
        let dtype = ggml_dtype(type_id).ok_or_else(|| {
            format!(
                "tensor `{name}` has ggml type {type_id} ({}), which this engine cannot read; \
                 use a file quantized as F32, F16, BF16, Q4_0, Q4_1, Q5_0, Q5_1, Q8_0 or a K-quant",
                ggml_type_name(type_id)
            )
        })?;
        let offset = r.u64(&what("the data offset"))?;
        // ggml stores the innermost dimension first; a row must be whole blocks. (A tensor
        // of no dimensions is one value.)
        let block = dtype.block_size() as u64;
        let row = dims.first().copied().unwrap_or(1);
        if row % block != 0 {
            return Err(format!(
                "tensor `{name}` has rows of {row} values, not a multiple of its {dtype:?} \
                 block size {block}"
            ));
        }
        let elems = dims
            .iter()
            .try_fold(1u64, |n, &d| n.checked_mul(d))
            .filter(|&n| usize::try_from(n).is_ok())
            .ok_or_else(|| format!("tensor `{name}` has dimensions {dims:?}: too many values"))?;
        (elems / block)
            .checked_mul(dtype.type_size() as u64)
            .ok_or_else(|| format!("tensor `{name}` has dimensions {dims:?}: too many bytes"))?;
        if offset % alignment != 0 {
            return Err(format!(
                "tensor `{name}` starts at data offset {offset}, not a multiple of the \
                 alignment {alignment}"
            ));
        }
        dims.reverse();
        let shape: Vec<usize> = dims.iter().map(|&d| d as usize).collect();
        let info = TensorInfo {
            ggml_dtype: dtype,
            shape: shape.into(),
            offset,
        };
        if tensor_infos.insert(name.clone(), info).is_some() {
            return Err(format!("tensor `{name}` is described twice"));
        }
    }
    let tensor_data_offset = r
        .pos
        .checked_next_multiple_of(alignment)
        .ok_or("the tensor data offset overflows")?;
    Ok(Content {
        magic,
        metadata,
        tensor_infos,
        tensor_data_offset,
    })
}

/// The number of bytes tensor `info` occupies in the file (checked by [`read_header`]).
pub fn tensor_bytes(info: &TensorInfo) -> u64 {
    let block = info.ggml_dtype.block_size() as u64;
    info.shape.elem_count() as u64 / block * info.ggml_dtype.type_size() as u64
}

fn unsigned(v: &Value) -> Option<u64> {
    match *v {
        Value::U8(x) => Some(x as u64),
        Value::U16(x) => Some(x as u64),
        Value::U32(x) => Some(x as u64),
        Value::U64(x) => Some(x),
        Value::I8(x) => u64::try_from(x).ok(),
        Value::I16(x) => u64::try_from(x).ok(),
        Value::I32(x) => u64::try_from(x).ok(),
        Value::I64(x) => u64::try_from(x).ok(),
        _ => None,
    }
}

/// candle's tensor types by ggml type id (ggml.h `enum ggml_type`).
fn ggml_dtype(id: u32) -> Option<GgmlDType> {
    Some(match id {
        0 => GgmlDType::F32,
        1 => GgmlDType::F16,
        2 => GgmlDType::Q4_0,
        3 => GgmlDType::Q4_1,
        6 => GgmlDType::Q5_0,
        7 => GgmlDType::Q5_1,
        8 => GgmlDType::Q8_0,
        9 => GgmlDType::Q8_1,
        10 => GgmlDType::Q2K,
        11 => GgmlDType::Q3K,
        12 => GgmlDType::Q4K,
        13 => GgmlDType::Q5K,
        14 => GgmlDType::Q6K,
        15 => GgmlDType::Q8K,
        30 => GgmlDType::BF16,
        _ => return None,
    })
}

/// ggml's name for a type id candle cannot read, for the error message.
fn ggml_type_name(id: u32) -> &'static str {
    match id {
        16 => "IQ2_XXS",
        17 => "IQ2_XS",
        18 => "IQ3_XXS",
        19 => "IQ1_S",
        20 => "IQ4_NL",
        21 => "IQ3_S",
        22 => "IQ2_S",
        23 => "IQ4_XS",
        24 => "I8",
        25 => "I16",
        26 => "I32",
        27 => "I64",
        28 => "F64",
        29 => "IQ1_M",
        34 => "TQ1_0",
        35 => "TQ2_0",
        39 => "MXFP4",
        _ => "unknown",
    }
}

/// A reader that knows its position and how much of the file is left.
struct Reader<'a, R> {
    inner: &'a mut R,
    pos: u64,
    len: u64,
    /// GGUF v1 stores lengths and dimensions in 32 bits.
    v1: bool,
}

impl<R: Read> Reader<'_, R> {
    fn remaining(&self) -> u64 {
        self.len.saturating_sub(self.pos)
    }

    fn prefix_len(&self) -> u64 {
        if self.v1 {
            4
        } else {
            8
        }
    }

    fn ends_early(&self, n: u64, what: &str) -> String {
        format!(
            "{what} needs {n} bytes at byte {}, but the file ends at byte {}",
            self.pos, self.len
        )
    }

    fn fill(&mut self, buf: &mut [u8], what: &str) -> Result<(), String> {
        let n = buf.len() as u64;
        if n > self.remaining() {
            return Err(self.ends_early(n, what));
        }
        self.inner
            .read_exact(buf)
            .map_err(|e| format!("cannot read {what} at byte {}: {e}", self.pos))?;
        self.pos += n;
        Ok(())
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], String> {
        let mut buf = [0u8; N];
        self.fill(&mut buf, what)?;
        Ok(buf)
    }

    fn u32(&mut self, what: &str) -> Result<u32, String> {
        self.array(what).map(u32::from_le_bytes)
    }

    fn u64(&mut self, what: &str) -> Result<u64, String> {
        self.array(what).map(u64::from_le_bytes)
    }

    /// A length or count: 32 bits in GGUF v1, 64 bits after.
    fn length(&mut self, what: &str) -> Result<u64, String> {
        if self.v1 {
            self.u32(what).map(u64::from)
        } else {
            self.u64(what)
        }
    }

    fn string(&mut self, what: &str) -> Result<String, String> {
        let n = self.length(what)?;
        if n > self.remaining() {
            return Err(self.ends_early(n, what));
        }
        let mut bytes = vec![0u8; n as usize];
        self.fill(&mut bytes, what)?;
        // Some writers NUL-terminate strings; some are not valid UTF-8 (as candle reads them).
        while bytes.last() == Some(&0) {
            bytes.pop();
        }
        Ok(match String::from_utf8(bytes) {
            Ok(s) => s,
            Err(e) => String::from_utf8_lossy(e.as_bytes()).into_owned(),
        })
    }

    fn value(&mut self, ty: u32, depth: usize, key: &str) -> Result<Value, String> {
        let what = format!("the value of `{key}`");
        Ok(match ty {
            0 => Value::U8(u8::from_le_bytes(self.array(&what)?)),
            1 => Value::I8(i8::from_le_bytes(self.array(&what)?)),
            2 => Value::U16(u16::from_le_bytes(self.array(&what)?)),
            3 => Value::I16(i16::from_le_bytes(self.array(&what)?)),
            4 => Value::U32(u32::from_le_bytes(self.array(&what)?)),
            5 => Value::I32(i32::from_le_bytes(self.array(&what)?)),
            6 => Value::F32(f32::from_le_bytes(self.array(&what)?)),
            7 => match self.array::<1>(&what)?[0] {
                0 => Value::Bool(false),
                1 => Value::Bool(true),
                b => return Err(format!("metadata key `{key}` holds the boolean {b}")),
            },
            8 => Value::String(self.string(&what)?),
            9 => {
                if depth >= MAX_DEPTH {
                    return Err(format!("metadata key `{key}` nests arrays too deeply"));
                }
                let item = self.u32(&what)?;
                let n = self.length(&what)?;
                let min = match item {
                    0 | 1 | 7 => 1,
                    2 | 3 => 2,
                    4..=6 => 4,
                    8 => self.prefix_len(),
                    9 => 4 + self.prefix_len(),
                    10..=12 => 8,
                    t => {
                        return Err(format!(
                            "metadata key `{key}` is an array of unknown type {t}"
                        ))
                    }
                };
                if n.saturating_mul(min) > self.remaining() {
                    return Err(format!(
                        "metadata key `{key}` is an array of {n} values, more than the {} \
                         bytes left in the file can hold",
                        self.remaining()
                    ));
                }
                let mut items = Vec::new();
                for _ in 0..n {
                    items.push(self.value(item, depth + 1, key)?);
                }
                Value::Array(items)
            }
            10 => Value::U64(u64::from_le_bytes(self.array(&what)?)),
            11 => Value::I64(i64::from_le_bytes(self.array(&what)?)),
            12 => Value::F64(f64::from_le_bytes(self.array(&what)?)),
            t => return Err(format!("metadata key `{key}` has unknown value type {t}")),
        })
    }
}
