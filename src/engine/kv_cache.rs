//! The key/value cache of one sequence, owned by the caller rather than the model.
//!
//! Keeping it outside the model is what lets the engine reuse work between calls: a cache can
//! be truncated back to a shared prompt prefix, extended with a new suffix, and copied so that
//! several continuations start from the same prefix. Each layer stores keys and values as
//! `(kv_heads, capacity, head_dim)` tensors written in place; capacity doubles when full.

use candle_core::{DType, Device, Tensor};

/// Keys and values of one layer.
#[derive(Debug)]
pub struct LayerKv {
    pub(crate) k: Tensor,
    pub(crate) v: Tensor,
}

/// The cache of one sequence: one [`LayerKv`] per layer and the number of positions filled.
#[derive(Debug)]
pub struct KvCache {
    layers: Vec<LayerKv>,
    len: usize,
    capacity: usize,
    kv_heads: usize,
    head_dim: usize,
    max_len: usize,
}

impl KvCache {
    /// An empty cache; `max_len` is the model's context window.
    pub fn new(layers: usize, kv_heads: usize, head_dim: usize, max_len: usize) -> KvCache {
        KvCache {
            layers: Vec::with_capacity(layers),
            len: 0,
            capacity: 0,
            kv_heads,
            head_dim,
            max_len,
        }
        .with_layers(layers)
    }

    fn with_layers(mut self, layers: usize) -> KvCache {
        self.layers = (0..layers)
            .map(|_| LayerKv {
                k: Tensor::zeros((self.kv_heads, 0, self.head_dim), DType::F32, &Device::Cpu)
                    .expect("empty tensor"),
                v: Tensor::zeros((self.kv_heads, 0, self.head_dim), DType::F32, &Device::Cpu)
                    .expect("empty tensor"),
            })
            .collect();
        self
    }

    /// Number of cached positions.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The model's context window.
    pub fn max_len(&self) -> usize {
        self.max_len
    }

    /// Forgets every position from `len` on (a no-op if the cache is shorter).
    pub fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// A deep copy of the filled part, so the copy and the original can diverge.
    pub fn try_clone(&self) -> candle_core::Result<KvCache> {
        self.try_clone_prefix(self.len)
    }

    /// A deep copy of the first `len` positions (all of them if fewer are filled).
    pub fn try_clone_prefix(&self, len: usize) -> candle_core::Result<KvCache> {
        let len = len.min(self.len);
        let layers = self
            .layers
            .iter()
            .map(|l| {
                let take = |t: &Tensor| -> candle_core::Result<Tensor> {
                    let cap = len.max(1).min(t.dim(1)?);
                    let out = Tensor::zeros(
                        (self.kv_heads, cap, self.head_dim),
                        DType::F32,
                        &Device::Cpu,
                    )?;
                    if len > 0 {
                        out.slice_set(&t.narrow(1, 0, len)?.contiguous()?, 1, 0)?;
                    }
                    Ok(out)
                };
                Ok(LayerKv {
                    k: take(&l.k)?,
                    v: take(&l.v)?,
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        let capacity = layers.first().map(|l| l.k.dims()[1]).unwrap_or(0);
        Ok(KvCache {
            layers,
            len,
            capacity,
            kv_heads: self.kv_heads,
            head_dim: self.head_dim,
            max_len: self.max_len,
        })
    }

    /// Makes room for `extra` more positions, growing every layer's buffers if needed.
    pub(crate) fn reserve(&mut self, extra: usize) -> candle_core::Result<()> {
        let needed = self.len + extra;
        if needed <= self.capacity {
            return Ok(());
        }
        let new_cap = needed
            .max(self.capacity * 2)
            .max(256)
            .min(self.max_len.max(needed));
        for layer in &mut self.layers {
            for t in [&mut layer.k, &mut layer.v] {
                let grown = Tensor::zeros(
                    (self.kv_heads, new_cap, self.head_dim),
                    DType::F32,
                    &Device::Cpu,
                )?;
                if self.len > 0 {
                    grown.slice_set(&t.narrow(1, 0, self.len)?.contiguous()?, 1, 0)?;
                }
                *t = grown;
            }
        }
        self.capacity = new_cap;
        Ok(())
    }

    /// Writes `k`, `v` of shape `(kv_heads, n, head_dim)` at positions `at..at + n` of `layer`
    /// and returns views of all keys and values `0..at + n`. `at` must be `self.len()`; the
    /// length is advanced by [`Self::advance`] once every layer has been written.
    pub(crate) fn append(
        &mut self,
        layer: usize,
        k: &Tensor,
        v: &Tensor,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let n = k.dim(1)?;
        let entry = &mut self.layers[layer];
        entry.k.slice_set(&k.contiguous()?, 1, self.len)?;
        entry.v.slice_set(&v.contiguous()?, 1, self.len)?;
        let total = self.len + n;
        Ok((entry.k.narrow(1, 0, total)?, entry.v.narrow(1, 0, total)?))
    }

    pub(crate) fn advance(&mut self, n: usize) {
        self.len += n;
    }
}
