//! The one forward pass all supported architectures share: a pre-norm decoder-only
//! transformer with grouped-query attention and a gated MLP, on our kernels
//! ([`crate::engine::quant`]) and the process-wide thread team
//! ([`crate::engine::threads`]).
//!
//! Data flows top to bottom. Per layer, as team operations (each ends at a barrier):
//!
//! 1. per row: (the previous layer's post-MLP norm and residual,) attention norm, activations
//!    quantized once for Q, K and V;
//! 2. Q, K and V products as one operation over the groups of all three matrices;
//! 3. per (row, head): Q/K norms, RoPE, keys and values into the caches;
//! 4. per (sequence, head, block of query rows): attention against the cache;
//! 5. per row: the attention output quantized for the output projection;
//! 6. output projection, added to the residual stream in its epilogue (or kept for Gemma's
//!    post-attention norm);
//! 7. per row: (post-attention norm and residual,) MLP norm, activations quantized once for
//!    gate and up;
//! 8. gate and up over the same output columns at once, the activation function applied and
//!    the result quantized for the down projection in the same chunk (chunks are whole
//!    quantization blocks);
//! 9. down projection, added to the residual stream (or kept for the post-MLP norm).
//!
//! Then the final norm and the output head, only for the rows whose logits are wanted, and
//! for a row that wants only a few tokens (those its grammar allows), only the head's groups
//! holding them (`HeadPlan`).
//!
//! Rows of every sequence in a batch go through the products together (the weights are read
//! once per pass); attention runs per sequence against that sequence's own cache. Every row
//! is computed by the same operations in the same order whichever batch it is in and however
//! its prompt was chunked, so batched, chunked and single decoding agree bit for bit.
//!
//! Numerics follow ggml: RMS norm sums squares in f64; activations are quantized per matrix
//! input as ggml quantizes them; keys and values are stored in f16 (f32 in reference mode).

use super::head_ops;
use super::rope::Rope;
use super::{CausalLm, Logits, ModelInfo, SeqInput};
use crate::engine::error::{EngineError, Result};
use crate::engine::kv_cache::{KvCache, KvPrecision, KvRow, LayerShape, KEY_TILE};
use crate::engine::quant::{ActKind, Activations, Matrix, GROUP};
use crate::engine::threads::{self, Buf, Member};
use std::ops::Range;
use std::sync::Mutex;

/// The MLP's gate activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Silu,
    /// GELU, tanh approximation (Gemma's `gelu_pytorch_tanh`).
    GeluTanh,
}

/// Q, K and V projections: three matrices, or one fused matrix (Phi-3) split by rows.
#[allow(clippy::large_enum_variant)] // one per layer
pub enum Qkv {
    Split { q: Matrix, k: Matrix, v: Matrix },
    Fused(Matrix),
}

/// The gate and up projections: two matrices, or one fused matrix (Phi-3), gate rows first.
pub enum GateUp {
    Split { gate: Matrix, up: Matrix },
    Fused(Matrix),
}

/// One transformer block's weights and switches.
pub struct Layer {
    pub attn_norm: Vec<f32>,
    pub qkv: Qkv,
    /// Per-head RMS norms on queries and keys (Qwen 3, Gemma 3).
    pub q_norm: Option<Vec<f32>>,
    pub k_norm: Option<Vec<f32>>,
    pub attn_output: Matrix,
    /// Norm on the attention output before the residual add (Gemma's sandwich norm).
    pub post_attn_norm: Option<Vec<f32>>,
    pub ffn_norm: Vec<f32>,
    pub gate_up: GateUp,
    pub ffn_down: Matrix,
    pub post_ffn_norm: Option<Vec<f32>>,
    /// Width of the MLP.
    pub ffn: usize,
    /// Attend only to the last `n` positions (Gemma's local layers).
    pub sliding_window: Option<usize>,
    /// Index of this layer's RoPE in the model's list.
    pub rope: usize,
}

impl Layer {
    fn matrices(&self) -> Vec<&Matrix> {
        let mut out = match &self.qkv {
            Qkv::Split { q, k, v } => vec![q, k, v],
            Qkv::Fused(m) => vec![m],
        };
        match &self.gate_up {
            GateUp::Split { gate, up } => out.extend([gate, up]),
            GateUp::Fused(m) => out.push(m),
        }
        out.extend([&self.attn_output, &self.ffn_down]);
        out
    }
}

/// Hyper-parameters the forward pass needs beyond the per-layer weights.
pub struct Hyper {
    pub info: ModelInfo,
    pub activation: Activation,
    /// Multiply embeddings by this (Gemma: sqrt(hidden)).
    pub embedding_scale: Option<f32>,
    pub attention_scale: f32,
    pub rms_eps: f32,
    /// `cap · tanh(logit / cap)` on the output logits.
    pub final_logit_softcap: Option<f32>,
}

/// Which activation forms each kind of matrix input needs, over all layers.
#[derive(Default, Clone)]
struct InputKinds {
    hidden: Vec<ActKind>,
    attn: Vec<ActKind>,
    ffn: Vec<ActKind>,
    head: Vec<ActKind>,
}

fn add_kind(kinds: &mut Vec<ActKind>, m: &Matrix) {
    if !kinds.contains(&m.act_kind()) {
        kinds.push(m.act_kind());
    }
}

/// A loaded decoder-only transformer.
pub struct Transformer {
    hyper: Hyper,
    /// Token embeddings; also the output head when the file has no `output.weight`.
    embedding: Matrix,
    output: Option<Matrix>,
    layers: Vec<Layer>,
    output_norm: Vec<f32>,
    ropes: Vec<Rope>,
    kinds: InputKinds,
    kv_precision: KvPrecision,
    /// Buffers of finished passes, reused by the next (one per concurrent pass).
    scratch: Mutex<Vec<Scratch>>,
}

/// Where one row of a pass comes from.
#[derive(Clone, Copy, Default)]
struct RowInfo {
    seq: usize,
    pos: usize,
}

/// One sequence of a pass.
#[derive(Clone, Copy, Default)]
struct SeqPlan {
    row0: usize,
    n: usize,
    start: usize,
    /// Index among the logits rows, if wanted.
    logits: Option<usize>,
}

/// The buffers of one forward pass, sized on demand and kept for the next.
#[derive(Default)]
struct Scratch {
    rows: Vec<RowInfo>,
    seqs: Vec<SeqPlan>,
    /// Residual stream, rows × hidden.
    x: Buf<f32>,
    /// Sub-block output before a post-norm, rows × hidden.
    o: Buf<f32>,
    hidden_act: Activations,
    /// Q | K | V per row.
    qkv: Buf<f32>,
    attn: Buf<f32>,
    attn_act: Activations,
    gate: Buf<f32>,
    up: Buf<f32>,
    ffn_act: Activations,
    head_act: Activations,
    /// Which logits the output head computes.
    head: HeadPlan,
    /// cos and sin per (rope, row, pair).
    cos: Buf<f32>,
    sin: Buf<f32>,
    /// Per team member: a row of `hidden`, attention scores, key/value rows.
    member: Vec<Buf<f32>>,
}

/// The output head's work in a pass: full rows of logits, and rows of which a grammar allows
/// so few tokens that only the groups holding them are computed. Constrained decoding of a
/// large vocabulary (Gemma's 262,144 tokens, a head bigger than all its layers) spends most of
/// a decode step there, while a JSON structure position (a key, an enum of object ids) allows
/// a few dozen tokens.
#[derive(Default)]
struct HeadPlan {
    /// Logits rows computed in full, as runs of consecutive rows.
    dense_runs: Vec<Range<usize>>,
    /// Logits rows computed only in their groups `sparse_groups[sparse_bounds[k]..
    /// sparse_bounds[k + 1]]` (ascending), the rest set to `-inf`.
    sparse_rows: Vec<usize>,
    sparse_groups: Vec<usize>,
    sparse_bounds: Vec<usize>,
}

/// A row is computed sparsely when it needs at most this share of the head's groups (a
/// sparse row costs per group what a full one does, plus filling the rest with `-inf`).
const SPARSE_HEAD_SHARE: usize = 4;

impl HeadPlan {
    /// Plans logits row `i`, which needs only the tokens `wanted` (ascending) if given, of a
    /// head of `groups` groups.
    fn push(&mut self, i: usize, wanted: Option<&[u32]>, groups: usize) {
        if let Some(ids) = wanted {
            let start = self.sparse_groups.len();
            for &t in ids {
                let g = t as usize / GROUP;
                if g < groups && self.sparse_groups[start..].last() != Some(&g) {
                    self.sparse_groups.push(g);
                }
            }
            // Ids come ascending from the grammar; sort anyway, so any order is right.
            self.sparse_groups[start..].sort_unstable();
            let mut kept = start;
            for j in start..self.sparse_groups.len() {
                if kept == start || self.sparse_groups[kept - 1] != self.sparse_groups[j] {
                    self.sparse_groups[kept] = self.sparse_groups[j];
                    kept += 1;
                }
            }
            self.sparse_groups.truncate(kept);
            if (kept - start) * SPARSE_HEAD_SHARE <= groups {
                if self.sparse_bounds.is_empty() {
                    self.sparse_bounds.push(start);
                }
                self.sparse_rows.push(i);
                self.sparse_bounds.push(kept);
                return;
            }
            self.sparse_groups.truncate(start);
        }
        match self.dense_runs.last_mut() {
            Some(run) if run.end == i => run.end += 1,
            _ => self.dense_runs.push(i..i + 1),
        }
    }

    fn clear(&mut self) {
        self.dense_runs.clear();
        self.sparse_rows.clear();
        self.sparse_groups.clear();
        self.sparse_bounds.clear();
    }

    /// The groups of the `k`-th sparse row that lie in `range`.
    fn groups_in(&self, k: usize, range: &Range<usize>) -> &[usize] {
        let all = &self.sparse_groups[self.sparse_bounds[k]..self.sparse_bounds[k + 1]];
        let from = all.partition_point(|&g| g < range.start);
        let to = all.partition_point(|&g| g < range.end);
        &all[from..to]
    }
}

/// Query rows of one sequence and head handled by one attention task.
const QUERY_BLOCK: usize = 16;

impl Transformer {
    pub fn new(
        hyper: Hyper,
        embedding: Matrix,
        output: Option<Matrix>,
        layers: Vec<Layer>,
        ropes: Vec<Rope>,
        output_norm: Vec<f32>,
        kv_precision: KvPrecision,
    ) -> Result<Transformer> {
        let mut hyper = hyper;
        if let Some(out) = output.as_ref().filter(|o| o.rows() != embedding.rows()) {
            return Err(EngineError::Options(format!(
                "the output head has {} rows but the token embedding {}: both must cover the \
                 same vocabulary",
                out.rows(),
                embedding.rows()
            )));
        }
        let head = output.as_ref().unwrap_or(&embedding);
        hyper.info.vocab_size = head.rows();
        let mut kinds = InputKinds::default();
        let mut bytes = head.bytes();
        for layer in &layers {
            match &layer.qkv {
                Qkv::Split { q, k, v } => [q, k, v]
                    .iter()
                    .for_each(|m| add_kind(&mut kinds.hidden, m)),
                Qkv::Fused(m) => add_kind(&mut kinds.hidden, m),
            }
            match &layer.gate_up {
                GateUp::Split { gate, up } => [gate, up]
                    .iter()
                    .for_each(|m| add_kind(&mut kinds.hidden, m)),
                GateUp::Fused(m) => add_kind(&mut kinds.hidden, m),
            }
            add_kind(&mut kinds.attn, &layer.attn_output);
            add_kind(&mut kinds.ffn, &layer.ffn_down);
            bytes += layer.matrices().iter().map(|m| m.bytes()).sum::<usize>();
        }
        add_kind(&mut kinds.head, head);
        if let Some(first) = layers.first() {
            if let Some((i, l)) = layers.iter().enumerate().find(|(_, l)| l.ffn != first.ffn) {
                return Err(EngineError::Options(format!(
                    "layer {i} has an MLP of width {} but layer 0 of {}: varying widths are not supported",
                    l.ffn, first.ffn
                )));
            }
        }
        hyper.info.weight_bytes = bytes;
        for (i, layer) in layers.iter().enumerate() {
            let align = block_align(&kinds.ffn);
            if layer.ffn % align != 0 {
                return Err(EngineError::Options(format!(
                    "layer {i}: MLP width {} is not a multiple of {align}",
                    layer.ffn
                )));
            }
            if layer.rope >= ropes.len() {
                return Err(EngineError::Options(format!(
                    "layer {i} uses RoPE {} of {}",
                    layer.rope,
                    ropes.len()
                )));
            }
        }
        Ok(Transformer {
            hyper,
            embedding,
            output,
            layers,
            output_norm,
            ropes,
            kinds,
            kv_precision,
            scratch: Mutex::new(Vec::new()),
        })
    }

    fn head(&self) -> &Matrix {
        self.output.as_ref().unwrap_or(&self.embedding)
    }

    fn layer_shapes(&self) -> Vec<LayerShape> {
        self.layers
            .iter()
            .map(|l| LayerShape {
                kv_heads: self.hyper.info.kv_heads,
                head_dim: self.hyper.info.head_dim,
                window: l.sliding_window,
            })
            .collect()
    }

    fn validate(&self, batch: &[SeqInput<'_>]) -> Result<()> {
        let info = &self.hyper.info;
        for seq in batch {
            if seq.tokens.is_empty() {
                return Err(EngineError::Options(
                    "a sequence in the batch has no new tokens".into(),
                ));
            }
            let needed = seq.cache.len() + seq.tokens.len();
            if needed > info.context_length {
                return Err(EngineError::ContextOverflow {
                    prompt_tokens: needed,
                    context_length: info.context_length,
                });
            }
            if let Some(&bad) = seq.tokens.iter().find(|&&t| t as usize >= info.vocab_size) {
                return Err(EngineError::Options(format!(
                    "token id {bad} is outside the vocabulary ({} tokens)",
                    info.vocab_size
                )));
            }
            let shapes_match = seq.cache.layers() == self.layers.len()
                && (0..self.layers.len()).all(|i| {
                    let s = seq.cache.shape(i);
                    s.kv_heads == info.kv_heads
                        && s.head_dim == info.head_dim
                        && s.window == self.layers[i].sliding_window
                });
            if !shapes_match || seq.cache.precision() != self.kv_precision {
                return Err(EngineError::Options(
                    "a KV cache of another model was passed to this model".into(),
                ));
            }
        }
        Ok(())
    }
}

/// Alignment (in values) of chunks whose outputs are quantized for `kinds`.
fn block_align(kinds: &[ActKind]) -> usize {
    kinds
        .iter()
        .map(|k| match k {
            ActKind::F32 => GROUP,
            ActKind::Q8 => 32,
            ActKind::Q8K => 256,
        })
        .max()
        .unwrap_or(GROUP)
        .max(GROUP)
}

impl Scratch {
    fn prepare(
        &mut self,
        model: &Transformer,
        m: usize,
        n_logits: usize,
        threads: usize,
        max_kv: usize,
    ) {
        let info = &model.hyper.info;
        let (hidden, hd) = (info.hidden, info.head_dim);
        let q_w = info.heads * hd;
        let qkv_w = q_w + 2 * info.kv_heads * hd;
        let ffn = model.layers.iter().map(|l| l.ffn).max().unwrap_or(0);
        self.x.resize(m * hidden);
        self.o.resize(m * hidden);
        self.qkv.resize(m * qkv_w);
        self.attn.resize(m * q_w);
        self.gate.resize(m * ffn);
        self.up.resize(m * ffn);
        self.hidden_act.resize(m, hidden, &model.kinds.hidden);
        self.attn_act.resize(m, q_w, &model.kinds.attn);
        self.ffn_act.resize(m, ffn, &model.kinds.ffn);
        self.head_act.resize(n_logits, hidden, &model.kinds.head);
        let pairs: usize = model.ropes.iter().map(|r| r.pairs()).max().unwrap_or(0);
        self.cos.resize(model.ropes.len() * m * pairs);
        self.sin.resize(model.ropes.len() * m * pairs);
        while self.member.len() < threads {
            self.member.push(Buf::default());
        }
        let per_member = member_scratch_len(hidden, hd, info.heads / info.kv_heads.max(1), max_kv);
        for b in &mut self.member[..threads] {
            b.resize(per_member);
        }
    }
}

/// Per-member scratch: a hidden row; then for attention a tile of keys and one of values as
/// f32 and the scores over the keys of every query of a task (`group` heads × a block of
/// rows).
fn member_scratch_len(hidden: usize, hd: usize, group: usize, max_kv: usize) -> usize {
    hidden + 2 * KEY_TILE * hd + group * QUERY_BLOCK * max_kv
}

/// `out = x / rms(x) · w`, as ggml (`rms_norm` then `mul`): squares summed in f64.
fn rms_norm(x: &[f32], w: &[f32], eps: f32, out: &mut [f32]) {
    let sum: f64 = x.iter().map(|&v| (v * v) as f64).sum();
    let mean = (sum / x.len() as f64) as f32;
    let scale = 1.0 / (mean + eps).sqrt();
    for ((o, &v), &w) in out.iter_mut().zip(x).zip(w) {
        *o = (v * scale) * w;
    }
}

/// The same in place.
fn rms_norm_in_place(x: &mut [f32], w: &[f32], eps: f32) {
    let sum: f64 = x.iter().map(|&v| (v * v) as f64).sum();
    let mean = (sum / x.len() as f64) as f32;
    let scale = 1.0 / (mean + eps).sqrt();
    for (v, &w) in x.iter_mut().zip(w) {
        *v = (*v * scale) * w;
    }
}

/// GELU in its tanh form, `0.5·x·(1 + tanh(u))` with `u = √(2/π)·(x + 0.044715·x³)`,
/// computed as `x / (1 + e^(−2u))` (the same function) with our exponential: libm's `tanhf`
/// took 7.5 % of a Gemma 3 decode on the AMD EPYC and does not vectorize, and ours gives the
/// same bits on every machine and C library. Past `e^80` the quotient is `x·e^(−80)`, zero
/// for any activation, so the exponent is clamped there (our `exp` is only defined to 88).
#[inline(always)]
fn gelu_tanh(x: f32) -> f32 {
    const SQRT_2_OVER_PI: f32 = 0.797_884_6;
    let u = SQRT_2_OVER_PI * x * (1.0 + 0.044715 * x * x);
    let t = -2.0 * u;
    // A comparison rather than `min`, so that NaN stays NaN.
    let t = if t > 80.0 { 80.0 } else { t };
    x / (1.0 + head_ops::exp(t))
}

fn silu(x: f32) -> f32 {
    x / (1.0 + (-x).exp())
}

impl CausalLm for Transformer {
    fn info(&self) -> &ModelInfo {
        &self.hyper.info
    }

    fn new_cache(&self) -> KvCache {
        KvCache::with_shapes(
            &self.layer_shapes(),
            self.hyper.info.context_length,
            self.kv_precision,
        )
    }

    fn forward(&self, batch: &mut [SeqInput<'_>], logits: &mut Logits) -> Result<()> {
        self.validate(batch)?;
        let m: usize = batch.iter().map(|s| s.tokens.len()).sum();
        let n_logits = batch.iter().filter(|s| s.logits).count();
        let max_kv = batch
            .iter()
            .map(|s| s.cache.len() + s.tokens.len())
            .max()
            .unwrap_or(0);
        let team = threads::team();
        let mut scratch = self
            .scratch
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop()
            .unwrap_or_default();
        scratch.prepare(self, m, n_logits, team.threads(), max_kv);
        scratch.rows.clear();
        scratch.seqs.clear();
        scratch.head.clear();
        let head_groups = self.head().groups();
        let mut logit_row = 0;
        for (s, seq) in batch.iter_mut().enumerate() {
            if seq.logits {
                scratch.head.push(logit_row, seq.wanted, head_groups);
            }
            seq.cache.reserve(seq.tokens.len());
            let start = seq.cache.len();
            scratch.seqs.push(SeqPlan {
                row0: scratch.rows.len(),
                n: seq.tokens.len(),
                start,
                logits: seq.logits.then(|| {
                    logit_row += 1;
                    logit_row - 1
                }),
            });
            scratch.rows.extend((0..seq.tokens.len()).map(|i| RowInfo {
                seq: s,
                pos: start + i,
            }));
        }
        logits.resize(n_logits, self.hyper.info.vocab_size);
        {
            let tokens: Vec<&[u32]> = batch.iter().map(|s| s.tokens).collect();
            let caches: Vec<&KvCache> = batch.iter().map(|s| &*s.cache).collect();
            let pass = Pass {
                model: self,
                s: &scratch,
                tokens: &tokens,
                caches: &caches,
                logits: LogitsPtr(logits.as_mut_ptr()),
                m,
            };
            team.run(&|member| pass.run(member));
        }
        for seq in batch.iter_mut() {
            seq.cache.advance(seq.tokens.len());
        }
        self.scratch
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(scratch);
        Ok(())
    }
}

struct LogitsPtr(*mut f32);
// SAFETY: members write disjoint logits elements (by output-head group).
unsafe impl Sync for LogitsPtr {}

/// One forward pass, run by every member of the team.
struct Pass<'a> {
    model: &'a Transformer,
    s: &'a Scratch,
    tokens: &'a [&'a [u32]],
    caches: &'a [&'a KvCache],
    logits: LogitsPtr,
    m: usize,
}

impl Pass<'_> {
    // SAFETY (throughout): every buffer range written between two barriers is written by the
    // one member that took the chunk containing it, and read only after the next barrier.
    fn run(&self, me: &Member<'_>) {
        let model = self.model;
        let info = &model.hyper.info;
        let (m, hidden) = (self.m, info.hidden);
        let s = self.s;
        let eps = model.hyper.rms_eps;
        let mine = &s.member[me.id()];
        // Embeddings and the RoPE angles of every row.
        me.for_each_split(m, 1, 4, |rows| unsafe {
            for r in rows {
                let info_r = s.rows[r];
                let token = self.tokens[info_r.seq][info_r.pos - s.seqs[info_r.seq].start] as usize;
                let x = s.x.slice_mut(r * hidden..(r + 1) * hidden);
                // Token ids were checked against the vocabulary (the embedding's rows) in
                // `validate`.
                let looked_up = model.embedding.dequantize_row(token, x);
                debug_assert!(looked_up.is_ok(), "{looked_up:?}");
                if let Some(scale) = model.hyper.embedding_scale {
                    x.iter_mut().for_each(|v| *v *= scale);
                }
                for (ri, rope) in model.ropes.iter().enumerate() {
                    let pairs = rope.pairs();
                    let stride = s.cos.len() / model.ropes.len().max(1);
                    let at = ri * stride + r * pairs;
                    rope.angles(
                        info_r.pos,
                        s.cos.slice_mut(at..at + pairs),
                        s.sin.slice_mut(at..at + pairs),
                    );
                }
            }
        });
        for (li, layer) in model.layers.iter().enumerate() {
            let prev_post = li
                .checked_sub(1)
                .and_then(|p| model.layers[p].post_ffn_norm.as_ref());
            // 1. attention norm (after the previous layer's post-MLP norm).
            me.for_each_split(m, 1, 4, |rows| unsafe {
                let h = mine.slice_mut(0..hidden);
                for r in rows {
                    let x = s.x.slice_mut(r * hidden..(r + 1) * hidden);
                    if let Some(w) = prev_post {
                        let o = s.o.slice_mut(r * hidden..(r + 1) * hidden);
                        rms_norm_in_place(o, w, eps);
                        x.iter_mut().zip(o.iter()).for_each(|(x, o)| *x += o);
                    }
                    rms_norm(x, &layer.attn_norm, eps, h);
                    s.hidden_act.set_row(r, h);
                }
            });
            self.qkv(me, layer);
            self.rope_and_cache(me, li, layer);
            self.attention(me, li, layer);
            // 5. quantize the attention output.
            let q_w = info.heads * info.head_dim;
            me.for_each_split(m, 1, 4, |rows| unsafe {
                for r in rows {
                    s.attn_act.set_row(r, s.attn.slice(r * q_w..(r + 1) * q_w));
                }
            });
            // 6. output projection into the residual stream (or `o` for a post-norm).
            let post_attn = layer.post_attn_norm.as_ref();
            let (out, accumulate) = match post_attn {
                Some(_) => (unsafe { s.o.ptr() }, false),
                None => (unsafe { s.x.ptr() }, true),
            };
            let w = &layer.attn_output;
            me.for_each_split(w.groups(), 1, 4, |g| unsafe {
                w.matmul_groups(&s.attn_act, g, out, hidden, 0, accumulate)
            });
            // 7. post-attention norm, MLP norm.
            me.for_each_split(m, 1, 4, |rows| unsafe {
                let h = mine.slice_mut(0..hidden);
                for r in rows {
                    let x = s.x.slice_mut(r * hidden..(r + 1) * hidden);
                    if let Some(w) = post_attn {
                        let o = s.o.slice_mut(r * hidden..(r + 1) * hidden);
                        rms_norm_in_place(o, w, eps);
                        x.iter_mut().zip(o.iter()).for_each(|(x, o)| *x += o);
                    }
                    rms_norm(x, &layer.ffn_norm, eps, h);
                    s.hidden_act.set_row(r, h);
                }
            });
            self.mlp(me, layer);
        }
        // Final norm and output head for the rows whose logits are wanted.
        let last_post = model.layers.last().and_then(|l| l.post_ffn_norm.as_ref());
        me.for_each_split(s.seqs.len(), 1, 4, |seqs| unsafe {
            let h = mine.slice_mut(0..hidden);
            for plan in &s.seqs[seqs] {
                let Some(i) = plan.logits else { continue };
                let r = plan.row0 + plan.n - 1;
                let x = s.x.slice_mut(r * hidden..(r + 1) * hidden);
                if let Some(w) = last_post {
                    let o = s.o.slice_mut(r * hidden..(r + 1) * hidden);
                    rms_norm_in_place(o, w, eps);
                    x.iter_mut().zip(o.iter()).for_each(|(x, o)| *x += o);
                }
                rms_norm(x, &model.output_norm, eps, h);
                s.head_act.set_row(i, h);
            }
        });
        if s.head_act.rows() == 0 {
            return;
        }
        let head = model.head();
        let vocab = head.rows();
        let softcap = model.hyper.final_logit_softcap;
        let plan = &s.head;
        let out = self.logits.0;
        // SAFETY: a member touches only the columns of its own groups.
        let cols_of = |i: usize, cols: Range<usize>| unsafe {
            std::slice::from_raw_parts_mut(out.add(i * vocab + cols.start), cols.len())
        };
        let cap_all = |l: &mut [f32]| {
            if let Some(cap) = softcap {
                l.iter_mut().for_each(|l| *l = cap * (*l / cap).tanh());
            }
        };
        me.for_each_split(head.groups(), 1, 4, |g| unsafe {
            let cols = g.start * GROUP..(g.end * GROUP).min(vocab);
            if plan.sparse_rows.is_empty() {
                head.matmul_groups(&s.head_act, g, out, vocab, 0, false);
                (0..s.head_act.rows()).for_each(|i| cap_all(cols_of(i, cols.clone())));
                return;
            }
            head.matmul_groups_of_rows(
                &s.head_act,
                g.clone(),
                &plan.dense_runs,
                out,
                vocab,
                0,
                false,
            );
            for run in &plan.dense_runs {
                run.clone().for_each(|i| cap_all(cols_of(i, cols.clone())));
            }
            for (k, &i) in plan.sparse_rows.iter().enumerate() {
                cols_of(i, cols.clone()).fill(f32::NEG_INFINITY);
                let row = i..i + 1;
                for &gi in plan.groups_in(k, &g) {
                    head.matmul_groups_of_rows(
                        &s.head_act,
                        gi..gi + 1,
                        std::slice::from_ref(&row),
                        out,
                        vocab,
                        0,
                        false,
                    );
                    cap_all(cols_of(i, gi * GROUP..((gi + 1) * GROUP).min(vocab)));
                }
            }
        });
    }

    /// Q, K and V for every row, as one operation over the groups of all their matrices.
    fn qkv(&self, me: &Member<'_>, layer: &Layer) {
        let info = &self.model.hyper.info;
        let s = self.s;
        let hd = info.head_dim;
        let (q_w, kv_w) = (info.heads * hd, info.kv_heads * hd);
        let stride = q_w + 2 * kv_w;
        let parts: [(&Matrix, usize); 3];
        let list: &[(&Matrix, usize)] = match &layer.qkv {
            Qkv::Fused(w) => &[(w, 0)][..],
            Qkv::Split { q, k, v } => {
                parts = [(q, 0), (k, q_w), (v, q_w + kv_w)];
                &parts[..]
            }
        };
        let total: usize = list.iter().map(|(w, _)| w.groups()).sum();
        me.for_each_split(total, 1, 4, |chunk| unsafe {
            let mut base = 0;
            for &(w, col) in list {
                let (lo, hi) = (chunk.start.max(base), chunk.end.min(base + w.groups()));
                if lo < hi {
                    w.matmul_groups(
                        &s.hidden_act,
                        lo - base..hi - base,
                        s.qkv.ptr().add(col),
                        stride,
                        0,
                        false,
                    );
                }
                base += w.groups();
            }
        });
    }

    /// Q/K norms and RoPE per (row, head); keys and values into the caches.
    fn rope_and_cache(&self, me: &Member<'_>, li: usize, layer: &Layer) {
        let model = self.model;
        let info = &model.hyper.info;
        let s = self.s;
        let hd = info.head_dim;
        let (heads, kv_heads) = (info.heads, info.kv_heads);
        let stride = (heads + 2 * kv_heads) * hd;
        let rope = &model.ropes[layer.rope];
        let pairs = rope.pairs();
        let rope_stride = s.cos.len() / model.ropes.len().max(1);
        let eps = model.hyper.rms_eps;
        let per_row = heads + kv_heads;
        me.for_each_split(self.m * per_row, 1, 4, |items| unsafe {
            for item in items {
                let (r, h) = (item / per_row, item % per_row);
                let at = layer.rope * rope_stride + r * pairs;
                let (cos, sin) = (s.cos.slice(at..at + pairs), s.sin.slice(at..at + pairs));
                let row = r * stride;
                if h < heads {
                    let q = s.qkv.slice_mut(row + h * hd..row + (h + 1) * hd);
                    if let Some(w) = &layer.q_norm {
                        rms_norm_in_place(q, w, eps);
                    }
                    rope.apply(q, cos, sin);
                } else {
                    let kh = h - heads;
                    let k = s
                        .qkv
                        .slice_mut(row + (heads + kh) * hd..row + (heads + kh + 1) * hd);
                    if let Some(w) = &layer.k_norm {
                        rms_norm_in_place(k, w, eps);
                    }
                    rope.apply(k, cos, sin);
                    let v = s.qkv.slice(
                        row + (heads + kv_heads + kh) * hd..row + (heads + kv_heads + kh + 1) * hd,
                    );
                    let RowInfo { seq, pos } = s.rows[r];
                    self.caches[seq].write(li, kh, pos, k, v);
                }
            }
        });
    }

    /// Softmax attention of each query row against its sequence's cache.
    ///
    /// A task is one block of a sequence's query rows against one KV head, for all the query
    /// heads that share it, so that each tile of keys is converted once for all of them and
    /// scored four queries at a time ([`head_ops::tile_scores`]). When that leaves fewer tasks
    /// than members (one sequence decoding on a model with one KV head), a task takes one
    /// query head instead. Either way each score and each output is computed by the same operations in
    /// the same order, so the split does not change any result.
    fn attention(&self, me: &Member<'_>, li: usize, layer: &Layer) {
        let model = self.model;
        let info = &model.hyper.info;
        let s = self.s;
        let hd = info.head_dim;
        let (heads, kv_heads) = (info.heads, info.kv_heads);
        let group = heads / kv_heads;
        let stride = (heads + 2 * kv_heads) * hd;
        let q_w = heads * hd;
        let scale = model.hyper.attention_scale;
        let window = layer.sliding_window;
        let blocks_of = |plan: &SeqPlan| plan.n.div_ceil(QUERY_BLOCK);
        let blocks: usize = s.seqs.iter().map(blocks_of).sum();
        // A KV head's tiles read once for all its query heads beat finer tasks as soon as every
        // member has one (measured: decode at a 1k context, 1 thread, 1.18x; 2 threads, even).
        let per_task = if blocks * kv_heads >= me.threads() {
            group
        } else {
            1
        };
        let units = heads / per_task;
        let mine = &s.member[me.id()];
        me.for_each_split(blocks * units, 1, 4, |tasks| unsafe {
            for task in tasks {
                // Find the task's sequence.
                let mut t = task;
                let mut si = 0;
                while t >= blocks_of(&s.seqs[si]) * units {
                    t -= blocks_of(&s.seqs[si]) * units;
                    si += 1;
                }
                let plan = s.seqs[si];
                let (unit, b) = (t % units, t / units);
                let h0 = unit * per_task;
                let kvh = h0 / group;
                let q0 = b * QUERY_BLOCK;
                let nq = QUERY_BLOCK.min(plan.n - q0);
                let cache = self.caches[si];
                // Key range over the block: the earliest any query sees to the latest.
                let first_pos = plan.start + q0;
                let last_pos = first_pos + nq - 1;
                let lo_of = |pos: usize| window.map_or(0, |w| (pos + 1).saturating_sub(w));
                let (lo, hi) = (lo_of(first_pos), last_pos);
                let span = hi + 1 - lo;
                // Scratch after the hidden row: a key tile, a value tile, the scores.
                let base = info.hidden;
                let tile_buf = mine.slice_mut(base..base + KEY_TILE * hd);
                let value_buf = mine.slice_mut(base + KEY_TILE * hd..base + 2 * KEY_TILE * hd);
                let at = base + 2 * KEY_TILE * hd;
                // The task's queries: (head h0 + i / nq, row i % nq) for i in 0..n_queries.
                let n_queries = per_task * nq;
                let scores = mine.slice_mut(at..at + n_queries * span);
                let row_of = |i: usize| plan.row0 + q0 + i % nq;
                let query = |i: usize| {
                    let (h, r) = (h0 + i / nq, row_of(i));
                    s.qkv.slice(r * stride + h * hd..r * stride + (h + 1) * hd)
                };
                // Scores, a tile of keys at a time (f16 tiles converted once here unless the
                // kernels read them as they are).
                let direct = head_ops::reads_f16();
                let mut first = lo / KEY_TILE * KEY_TILE;
                while first <= hi {
                    let tile = match cache.key_tile(li, kvh, first) {
                        KvRow::F16(t) if !direct => {
                            head_ops::f16_to_f32(t, tile_buf);
                            KvRow::F32(tile_buf)
                        }
                        tile => tile,
                    };
                    let keys = first.max(lo)..(first + KEY_TILE).min(hi + 1);
                    let mut i = 0;
                    while i < n_queries {
                        let mut out = [[0f32; KEY_TILE]; 4];
                        let n = (n_queries - i).min(4);
                        match n {
                            4 => {
                                let qs = [query(i), query(i + 1), query(i + 2), query(i + 3)];
                                head_ops::tile_scores_of(&qs, tile, &mut out);
                            }
                            3 => {
                                let qs = [query(i), query(i + 1), query(i + 2)];
                                let mut three = [[0f32; KEY_TILE]; 3];
                                head_ops::tile_scores_of(&qs, tile, &mut three);
                                out[..3].copy_from_slice(&three);
                            }
                            2 => {
                                let mut two = [[0f32; KEY_TILE]; 2];
                                let qs = [query(i), query(i + 1)];
                                head_ops::tile_scores_of(&qs, tile, &mut two);
                                out[..2].copy_from_slice(&two);
                            }
                            _ => {
                                let mut one = [[0f32; KEY_TILE]; 1];
                                head_ops::tile_scores_of(&[query(i)], tile, &mut one);
                                out[0] = one[0];
                            }
                        }
                        let (from, to) = (keys.start - first, keys.end - first);
                        for (j, row) in out[..n].iter().enumerate() {
                            let dst = &mut scores[(i + j) * span + (keys.start - lo)
                                ..(i + j) * span + (keys.end - lo)];
                            for (d, &v) in dst.iter_mut().zip(&row[from..to]) {
                                *d = v * scale;
                            }
                        }
                        i += n;
                    }
                    first += KEY_TILE;
                }
                // Softmax per query over its own keys.
                for i in 0..n_queries {
                    let pos = first_pos + i % nq;
                    let (a, z) = (lo_of(pos) - lo, pos - lo);
                    head_ops::softmax_in_place(&mut scores[i * span + a..i * span + z + 1]);
                    let (h, r) = (h0 + i / nq, row_of(i));
                    s.attn
                        .slice_mut(r * q_w + h * hd..r * q_w + (h + 1) * hd)
                        .fill(0.0);
                }
                // Weighted values, a tile of positions at a time (a tile never wraps around
                // a ring), each query's output held in registers across the tile. A tile
                // read by several queries is converted to f32 once, and up to four queries
                // that weigh the same rows (the heads of a row; the rows of a block off the
                // diagonal) take each row from one load.
                let range_of = |first: usize, i: usize| {
                    let pos = first_pos + i % nq;
                    (first.max(lo_of(pos)), (first + KEY_TILE).min(pos + 1))
                };
                let out_of = |i: usize| {
                    let (h, r) = (h0 + i / nq, row_of(i));
                    s.attn.slice_mut(r * q_w + h * hd..r * q_w + (h + 1) * hd)
                };
                let probs_of = |i: usize, (a, b): (usize, usize)| {
                    &scores[i * span + (a - lo)..i * span + (b - lo)]
                };
                let mut first = lo / KEY_TILE * KEY_TILE;
                while first <= hi {
                    let (tile_lo, tile_hi) = (first.max(lo), (first + KEY_TILE).min(hi + 1));
                    // f16 rows several queries read are converted once unless the kernels
                    // read them as they are.
                    let tile = match cache.value_rows(li, kvh, tile_lo, tile_hi - tile_lo) {
                        KvRow::F16(v) if !direct && n_queries > 1 => {
                            let buf = &mut value_buf[..v.len()];
                            head_ops::f16_to_f32(v, buf);
                            KvRow::F32(buf)
                        }
                        tile => tile,
                    };
                    let rows = |(a, b): (usize, usize)| {
                        let (from, to) = ((a - tile_lo) * hd, (b - tile_lo) * hd);
                        match tile {
                            KvRow::F16(v) => KvRow::F16(&v[from..to]),
                            KvRow::F32(v) => KvRow::F32(&v[from..to]),
                        }
                    };
                    let mut i = 0;
                    while i < n_queries {
                        let range = range_of(first, i);
                        if range.0 >= range.1 {
                            i += 1;
                            continue;
                        }
                        let mut n = 1;
                        while n < 4 && i + n < n_queries && range_of(first, i + n) == range {
                            n += 1;
                        }
                        let (v, p) = (rows(range), |j: usize| probs_of(i + j, range));
                        match n {
                            4 => head_ops::weighted_rows_of(
                                &mut [out_of(i), out_of(i + 1), out_of(i + 2), out_of(i + 3)],
                                &[p(0), p(1), p(2), p(3)],
                                v,
                            ),
                            3 => head_ops::weighted_rows_of(
                                &mut [out_of(i), out_of(i + 1), out_of(i + 2)],
                                &[p(0), p(1), p(2)],
                                v,
                            ),
                            2 => head_ops::weighted_rows_of(
                                &mut [out_of(i), out_of(i + 1)],
                                &[p(0), p(1)],
                                v,
                            ),
                            _ => head_ops::weighted_rows_of(&mut [out_of(i)], &[p(0)], v),
                        }
                        i += n;
                    }
                    first += KEY_TILE;
                }
            }
        });
    }

    /// Gate and up over the same output columns, the activation, and the quantized result for
    /// the down projection; then the down projection.
    fn mlp(&self, me: &Member<'_>, layer: &Layer) {
        let model = self.model;
        let s = self.s;
        let m = self.m;
        let hidden = model.hyper.info.hidden;
        let ffn = layer.ffn;
        let align = block_align(&model.kinds.ffn) / GROUP;
        let groups = ffn / GROUP;
        let activation = model.hyper.activation;
        let (gate, up, up_offset): (&Matrix, &Matrix, usize) = match &layer.gate_up {
            GateUp::Split { gate, up } => (gate, up, 0),
            GateUp::Fused(w) => (w, w, groups),
        };
        me.for_each_split(groups, align, 4, |g| unsafe {
            gate.matmul_groups(&s.hidden_act, g.clone(), s.gate.ptr(), ffn, 0, false);
            // The fused matrix's up rows start at row `ffn`: written from column 0 of `up`.
            let shifted = g.start + up_offset..g.end + up_offset;
            up.matmul_groups(
                &s.hidden_act,
                shifted,
                s.up.ptr(),
                ffn,
                up_offset * GROUP,
                false,
            );
            let cols = g.start * GROUP..g.end * GROUP;
            for r in 0..m {
                let gv = s.gate.slice_mut(r * ffn + cols.start..r * ffn + cols.end);
                let uv = s.up.slice(r * ffn + cols.start..r * ffn + cols.end);
                // One loop per activation, so that GELU's vectorizes.
                match activation {
                    Activation::Silu => {
                        gv.iter_mut().zip(uv).for_each(|(g, &u)| *g = silu(*g) * u);
                    }
                    Activation::GeluTanh => {
                        gv.iter_mut()
                            .zip(uv)
                            .for_each(|(g, &u)| *g = gelu_tanh(*g) * u);
                    }
                }
                s.ffn_act.set_cols(r, cols.clone(), gv);
            }
        });
        let w = &layer.ffn_down;
        let (out, accumulate) = match layer.post_ffn_norm {
            Some(_) => (unsafe { s.o.ptr() }, false),
            None => (unsafe { s.x.ptr() }, true),
        };
        me.for_each_split(w.groups(), 1, 4, |g| unsafe {
            w.matmul_groups(&s.ffn_act, g, out, hidden, 0, accumulate)
        });
    }
}

#[cfg(test)]
mod tests {
    use super::gelu_tanh;

    /// `x / (1 + e^(−2u))` is GELU's tanh form, computed in f64 here: within 2·10⁻⁵ of it
    /// relatively (e^t magnifies `u`'s rounding by up to `|t|` ≤ 80) or 10⁻⁷ absolutely;
    /// x far to the right, about 0 far to the left, NaN kept.
    #[test]
    fn gelu_is_the_tanh_form() {
        let reference = |x: f64| {
            let c = (2.0 / std::f64::consts::PI).sqrt();
            0.5 * x * (1.0 + (c * (x + 0.044715 * x * x * x)).tanh())
        };
        let mut x = -30.0f32;
        while x < 30.0 {
            let (got, want) = (gelu_tanh(x) as f64, reference(x as f64));
            let err = (got - want).abs();
            assert!(
                err <= 2e-5 * want.abs() || err <= 1e-7,
                "x {x}: {got} against {want}"
            );
            x += 0.00731;
        }
        assert_eq!(gelu_tanh(0.0), 0.0);
        assert_eq!(gelu_tanh(1e4), 1e4);
        assert!(gelu_tanh(-1e4).abs() < 1e-30);
        assert!(gelu_tanh(f32::NAN).is_nan());
    }
}
