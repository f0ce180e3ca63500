//! The key/value cache of one sequence, owned by the caller rather than the model.
//!
//! Keeping it outside the model is what lets the engine reuse work between calls: a cache can
//! be truncated back to a shared prompt prefix, extended with a new suffix, and copied so that
//! several continuations start from the same prefix.
//!
//! Each layer stores values as `[kv_head][slot][head_dim]` and keys in tiles of
//! [`KEY_TILE`] slots, dimension-major within a tile (`[kv_head][tile][head_dim][KEY_TILE]`),
//! so that attention scores a query against a whole tile with one multiply-add per dimension
//! across the tile's keys (see `head_ops::tile_scores`). Both are f16 as llama.cpp stores
//! them by default (half the memory traffic of f32 in attention; f32 on request for reference
//! runs). Slots are allocated in whole tiles. A layer that attends to the whole context has
//! one slot per position and doubles its capacity when full. A sliding-window layer (Gemma's local layers) keeps only its
//! window: a ring of `window + n` slots, position `p` in slot `p % slots`, where `n` is the
//! most new positions one forward pass has written (every new query must still see the
//! `window - 1` keys before it while the pass's own keys are being written).
//!
//! A layer without a window may start with a *base*: whole tiles of positions frozen in
//! segments that several caches share (the prefix cache stores an entry frozen, and every
//! sequence that starts from it reads that part from the one copy; freezing that sequence
//! in turn adds a segment for what it added, so a conversation's calls all share the first
//! one's prompt). The sequences
//! of a batch that share a prompt prefix then share its memory traffic in attention, one
//! sequence's pass leaving the prefix's tiles in the CPU's caches for the next, instead of
//! each streaming its own copy from memory; and starting from a prefix copies at most a tile.
//! A cache only ever writes positions past its base.

use std::sync::Arc;

use half::f16;

use super::threads::Buf;

/// How keys and values are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KvPrecision {
    /// Half precision (the default, as llama.cpp).
    #[default]
    F16,
    /// Full precision: for comparisons with other implementations at 1e-4.
    F32,
}

impl KvPrecision {
    /// Bytes of one stored element.
    pub fn bytes(self) -> usize {
        match self {
            KvPrecision::F16 => 2,
            KvPrecision::F32 => 4,
        }
    }
}

/// The shape of one layer's cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerShape {
    pub kv_heads: usize,
    pub head_dim: usize,
    /// Attend only to the last `window` positions (and keep only those).
    pub window: Option<usize>,
}

/// Keys per tile of the key store.
pub(crate) const KEY_TILE: usize = 16;

/// One head's value at one position, or its keys of one tile, in the cache's precision.
#[derive(Clone, Copy)]
pub(crate) enum KvRow<'a> {
    F16(&'a [f16]),
    F32(&'a [f32]),
}

enum Store {
    F16(Buf<f16>),
    F32(Buf<f32>),
}

impl Store {
    fn new(p: KvPrecision) -> Store {
        match p {
            KvPrecision::F16 => Store::F16(Buf::default()),
            KvPrecision::F32 => Store::F32(Buf::default()),
        }
    }

    fn resize(&mut self, n: usize) {
        match self {
            Store::F16(b) => b.resize(n),
            Store::F32(b) => b.resize(n),
        }
    }

    fn len(&self) -> usize {
        match self {
            Store::F16(b) => b.len(),
            Store::F32(b) => b.len(),
        }
    }

    fn clone_prefix(&self, n: usize, p: KvPrecision) -> Store {
        let mut out = Store::new(p);
        out.resize(n);
        match (self, &mut out) {
            // SAFETY: `&self` and no pass is running on this cache (it is borrowed).
            (Store::F16(a), Store::F16(b)) => {
                b.as_mut_slice()[..n].copy_from_slice(unsafe { a.slice(0..n) })
            }
            (Store::F32(a), Store::F32(b)) => {
                b.as_mut_slice()[..n].copy_from_slice(unsafe { a.slice(0..n) })
            }
            _ => unreachable!("same precision"),
        }
        out
    }
}

/// Whole tiles of positions of a layer without a window, never written again: a part of a
/// layer that several caches share.
struct Frozen {
    /// Slots per head: the frozen positions, a whole number of tiles.
    slots: usize,
    k: Store,
    v: Store,
}

/// Positions `start..end` of a layer, held by `frozen` (position `p` in slot `p - start`).
#[derive(Clone)]
struct Segment {
    frozen: Arc<Frozen>,
    start: usize,
    end: usize,
}

/// A layer's base grows by one segment each time it is frozen; past this many, freezing
/// copies the whole base into one segment, so looking a position up stays short.
const MAX_SEGMENTS: usize = 8;

struct LayerKv {
    shape: LayerShape,
    /// Positions `0..base_len` (a multiple of [`KEY_TILE`]) are read from these consecutive
    /// segments, which other caches may share; the own stores hold the positions from
    /// `base_len` on, position `p` in slot `p - base_len`. Empty (and `base_len` 0) for a
    /// sliding-window layer.
    base: Vec<Segment>,
    base_len: usize,
    /// Own slots allocated per head.
    slots: usize,
    k: Store,
    v: Store,
}

/// Where one position of a layer is stored: the stores, their slots per head, the slot.
struct Place<'a> {
    k: &'a Store,
    v: &'a Store,
    slots: usize,
    slot: usize,
}

impl Place<'_> {
    /// Where the value of `head` starts.
    fn value_at(&self, head: usize, head_dim: usize) -> usize {
        (head * self.slots + self.slot) * head_dim
    }

    /// Where dimension 0 of the key of `head` is; dimension `d` is `d * KEY_TILE` further.
    fn key_at(&self, head: usize, head_dim: usize) -> usize {
        key_index(self.slots, head_dim, head, self.slot)
    }
}

impl LayerKv {
    fn new(shape: LayerShape, precision: KvPrecision) -> LayerKv {
        LayerKv {
            shape,
            base: Vec::new(),
            base_len: 0,
            slots: 0,
            k: Store::new(precision),
            v: Store::new(precision),
        }
    }

    /// Where position `pos` is (in a base segment below `base_len`, else in the own stores).
    fn place(&self, pos: usize) -> Place<'_> {
        if pos < self.base_len {
            let s = self
                .base
                .iter()
                .find(|s| pos < s.end)
                .expect("the segments cover the base");
            return Place {
                k: &s.frozen.k,
                v: &s.frozen.v,
                slots: s.frozen.slots,
                slot: pos - s.start,
            };
        }
        Place {
            k: &self.k,
            v: &self.v,
            slots: self.slots,
            slot: slot_of(self.shape.window, self.slots, pos - self.base_len),
        }
    }

    /// A layer holding positions `0..len` of this one: it shares the base segments below
    /// `len` (one that `len` cuts, up to its last whole tile below `len`) and copies the
    /// rest. Sliding-window layers are copied whole.
    fn share_prefix(&self, len: usize, precision: KvPrecision) -> LayerKv {
        if self.shape.window.is_some() {
            let n = self.shape.kv_heads * self.slots * self.shape.head_dim;
            return LayerKv {
                shape: self.shape,
                base: Vec::new(),
                base_len: 0,
                slots: self.slots,
                k: self.k.clone_prefix(n, precision),
                v: self.v.clone_prefix(n, precision),
            };
        }
        let cut = self.base_len.min(len / KEY_TILE * KEY_TILE);
        let base: Vec<Segment> = self
            .base
            .iter()
            .filter(|s| s.start < cut)
            .map(|s| Segment {
                end: s.end.min(cut),
                ..s.clone()
            })
            .collect();
        let mut out = LayerKv {
            base,
            base_len: cut,
            slots: (len - cut).div_ceil(KEY_TILE) * KEY_TILE,
            ..LayerKv::new(self.shape, precision)
        };
        out.resize_own();
        copy_tiles(self, &mut out, cut..len);
        out
    }

    /// Allocates the own stores for `self.slots` slots per head.
    fn resize_own(&mut self) {
        let n = self.shape.kv_heads * self.slots * self.shape.head_dim;
        self.k.resize(n);
        self.v.resize(n);
    }

    /// Freezes the own whole tiles of positions `0..len` into a new base segment and keeps
    /// the last, partly filled tile in the own stores, so that every cache started from this
    /// one shares all its whole tiles, and those it shared already with its own origin.
    fn freeze(&mut self, len: usize, precision: KvPrecision) {
        if self.shape.window.is_some() || len == 0 {
            return;
        }
        let whole = len / KEY_TILE * KEY_TILE;
        // Past MAX_SEGMENTS, the whole base is copied into one segment.
        let from = if self.base.len() >= MAX_SEGMENTS {
            0
        } else {
            self.base_len
        };
        let mut base = if from == 0 {
            Vec::new()
        } else {
            self.base.clone()
        };
        if whole > from {
            let mut frozen = LayerKv {
                base_len: from,
                slots: whole - from,
                ..LayerKv::new(self.shape, precision)
            };
            frozen.resize_own();
            copy_tiles(self, &mut frozen, from..whole);
            base.push(Segment {
                frozen: Arc::new(Frozen {
                    slots: whole - from,
                    k: frozen.k,
                    v: frozen.v,
                }),
                start: from,
                end: whole,
            });
        }
        // The own stores keep the positions past the base, tightened to their tile.
        let mut own = LayerKv {
            base_len: whole,
            slots: (len - whole).div_ceil(KEY_TILE) * KEY_TILE,
            ..LayerKv::new(self.shape, precision)
        };
        own.resize_own();
        copy_tiles(self, &mut own, whole..len);
        own.base = base;
        *self = own;
    }
}

/// Copies the tiles of positions `range` (the whole tiles that hold them) from `from` to the
/// own stores of `to`, a layer without a window whose base ends at or before `range.start`
/// (a multiple of [`KEY_TILE`]).
fn copy_tiles(from: &LayerKv, to: &mut LayerKv, range: std::ops::Range<usize>) {
    debug_assert!(to.shape.window.is_none() && range.start.is_multiple_of(KEY_TILE));
    debug_assert!(to.base_len <= range.start);
    let (h, d) = (from.shape.kv_heads, from.shape.head_dim);
    let mut first = range.start;
    while first < range.end {
        let n = KEY_TILE.min(range.end - first);
        let src = from.place(first);
        let dst_slot = first - to.base_len;
        for head in 0..h {
            let (k_from, k_to) = (src.key_at(head, d), key_index(to.slots, d, head, dst_slot));
            copy_row(src.k, &mut to.k, k_from, k_to, KEY_TILE * d);
            let (v_from, v_to) = (src.value_at(head, d), (head * to.slots + dst_slot) * d);
            copy_row(src.v, &mut to.v, v_from, v_to, n * d);
        }
        first += KEY_TILE;
    }
}

fn slot_of(window: Option<usize>, slots: usize, pos: usize) -> usize {
    match window {
        Some(_) => pos % slots,
        None => pos,
    }
}

fn key_index(slots: usize, head_dim: usize, head: usize, slot: usize) -> usize {
    let tile = slot / KEY_TILE;
    (head * slots + tile * KEY_TILE) * head_dim + slot % KEY_TILE
}

/// The cache of one sequence: one entry per layer and the number of positions filled.
pub struct KvCache {
    layers: Vec<LayerKv>,
    len: usize,
    max_len: usize,
    precision: KvPrecision,
}

impl std::fmt::Debug for KvCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KvCache")
            .field("len", &self.len)
            .field("layers", &self.layers.len())
            .field("max_len", &self.max_len)
            .finish()
    }
}

impl KvCache {
    /// An empty cache with `layers` full-context layers; `max_len` is the context window.
    pub fn new(layers: usize, kv_heads: usize, head_dim: usize, max_len: usize) -> KvCache {
        let shape = LayerShape {
            kv_heads,
            head_dim,
            window: None,
        };
        KvCache::with_shapes(&vec![shape; layers], max_len, KvPrecision::F16)
    }

    /// An empty cache with one entry per layer shape.
    pub fn with_shapes(shapes: &[LayerShape], max_len: usize, precision: KvPrecision) -> KvCache {
        KvCache {
            layers: shapes
                .iter()
                .map(|&shape| LayerKv::new(shape, precision))
                .collect(),
            len: 0,
            max_len,
            precision,
        }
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

    pub fn precision(&self) -> KvPrecision {
        self.precision
    }

    /// Bytes of keys and values held, a shared base counted in full by every cache holding it.
    pub fn bytes(&self) -> usize {
        let elem = self.precision.bytes();
        self.layers
            .iter()
            .map(|l| {
                let base: usize = l
                    .base
                    .iter()
                    .map(|s| s.frozen.k.len() + s.frozen.v.len())
                    .sum();
                (l.k.len() + l.v.len() + base) * elem
            })
            .sum()
    }

    /// Bytes of keys and values an attention pass over `len` positions reads: every layer's
    /// keys and values at each position it attends to (a sliding-window layer only its
    /// window). What a decode step at that depth reads besides the weights.
    pub fn bytes_read_at(&self, len: usize) -> usize {
        let elem = self.precision.bytes();
        self.layers
            .iter()
            .map(|l| {
                let positions = l.shape.window.map_or(len, |w| len.min(w));
                2 * positions * l.shape.kv_heads * l.shape.head_dim * elem
            })
            .sum()
    }

    /// Positions of `layer` read from a shared base (tests).
    pub fn shared_len(&self, layer: usize) -> usize {
        self.layers.get(layer).map_or(0, |l| l.base_len)
    }

    /// Forgets every position from `len` on and returns how many positions are kept. That is
    /// `len` (or the current length, if shorter), except when a sliding-window layer no longer
    /// holds the window before `len`: then the whole cache is cleared and 0 is returned.
    pub fn truncate(&mut self, len: usize) -> usize {
        let len = len.min(self.len);
        if !self.can_keep(len) {
            self.len = 0;
            for layer in &mut self.layers {
                if !layer.base.is_empty() {
                    *layer = LayerKv::new(layer.shape, self.precision);
                }
            }
            return 0;
        }
        // A layer whose base reaches past `len` keeps the base's whole tiles below it.
        for layer in &mut self.layers {
            if layer.base_len > len {
                *layer = layer.share_prefix(len, self.precision);
            }
        }
        self.len = len;
        len
    }

    /// Whether [`Self::truncate`] to `len` would keep `len` positions (or the current
    /// length, if shorter): false when a sliding-window layer no longer holds the window
    /// before `len`.
    pub fn can_keep(&self, len: usize) -> bool {
        let len = len.min(self.len);
        self.layers.iter().all(|layer| match layer.shape.window {
            // Positions [self.len - slots, self.len) are held; `len` needs [len - w + 1, len).
            Some(w) => {
                let oldest_held = self.len.saturating_sub(layer.slots);
                len == 0 || (len + 1).saturating_sub(w) >= oldest_held
            }
            None => true,
        })
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.truncate(0);
    }

    /// A copy of the filled part, so the copy and the original can diverge (they share the
    /// base, which neither writes).
    pub fn try_clone(&self) -> Result<KvCache, std::convert::Infallible> {
        Ok(self.clone_prefix(self.len).0)
    }

    /// A copy holding the first `len` positions (fewer if a sliding-window layer no longer
    /// holds the window `len` needs), and how many it holds: the original stays as it is, so
    /// several sequences can start from one cached prefix. The copy shares the whole tiles of
    /// the original's base below `len` and copies the rest (at most a tile past the base of a
    /// [`Self::freeze`]d cache).
    pub(crate) fn clone_prefix(&self, len: usize) -> (KvCache, usize) {
        let len = len.min(self.len);
        if !self.can_keep(len) {
            let shapes: Vec<LayerShape> = self.layers.iter().map(|l| l.shape).collect();
            return (
                KvCache::with_shapes(&shapes, self.max_len, self.precision),
                0,
            );
        }
        let layers = self
            .layers
            .iter()
            .map(|l| l.share_prefix(len, self.precision))
            .collect();
        // Rings are copied whole, with the original's length; truncating forgets their
        // positions past `len` (the other layers hold `len` already).
        let mut copy = KvCache {
            layers,
            len: self.len,
            max_len: self.max_len,
            precision: self.precision,
        };
        let kept = copy.truncate(len);
        (copy, kept)
    }

    /// Makes room for `extra` more positions in every layer (a ring grows to `window + extra`
    /// slots, re-laying the positions it holds).
    pub(crate) fn reserve(&mut self, extra: usize) {
        let len = self.len;
        for layer in &mut self.layers {
            // The own stores hold the positions past the base.
            let own = len - layer.base_len;
            let needed = own + extra;
            let want = match layer.shape.window {
                Some(w) => (w + extra).min(needed.max(1)),
                None => needed,
            };
            if want <= layer.slots {
                continue;
            }
            let new_slots = match layer.shape.window {
                Some(_) => want.div_ceil(64) * 64,
                None => {
                    want.max(layer.slots * 2)
                        .max(256)
                        .min(self.max_len.max(want))
                        .div_ceil(KEY_TILE)
                        * KEY_TILE
                }
            };
            relay(layer, own, new_slots, self.precision);
        }
    }

    /// Readies a cache to be kept for reuse: every layer without a window moves its whole
    /// tiles into a frozen base that the caches started from it share
    /// ([`Self::clone_prefix`]), keeping only the last, partly filled tile as its own, so it
    /// holds what it has, not the doubled room its growth left. Ring layers keep their size.
    /// Every position reads the same before and after.
    pub(crate) fn freeze(&mut self) {
        let (len, precision) = (self.len, self.precision);
        for layer in &mut self.layers {
            layer.freeze(len, precision);
        }
    }

    /// Number of layers.
    pub fn layers(&self) -> usize {
        self.layers.len()
    }

    /// The shape of layer `layer`.
    pub(crate) fn shape(&self, layer: usize) -> LayerShape {
        self.layers[layer].shape
    }

    /// Writes the key and value of one head at position `pos` of layer `layer`.
    ///
    /// # Safety
    /// `pos < len + reserved`, and no other thread accesses this (layer, head, pos) during the
    /// call (the forward pass gives each (row, head) to one member).
    pub(crate) unsafe fn write(&self, layer: usize, head: usize, pos: usize, k: &[f32], v: &[f32]) {
        let l = &self.layers[layer];
        let d = l.shape.head_dim;
        assert!(pos >= l.base_len, "position {pos} is in the frozen base");
        let place = l.place(pos);
        let at = place.value_at(head, d);
        match place.v {
            Store::F16(b) => {
                use half::slice::HalfFloatSliceExt;
                b.slice_mut(at..at + d).convert_from_f32_slice(v);
            }
            Store::F32(b) => b.slice_mut(at..at + d).copy_from_slice(v),
        }
        // A key goes down one column of its tile.
        let at = place.key_at(head, d);
        match place.k {
            Store::F16(b) => {
                use half::slice::HalfFloatSliceExt;
                let mut half = [f16::ZERO; 64];
                for (c, part) in k.chunks(64).enumerate() {
                    half[..part.len()].convert_from_f32_slice(part);
                    for (i, &x) in half[..part.len()].iter().enumerate() {
                        let dim = 64 * c + i;
                        b.slice_mut(at + dim * KEY_TILE..at + dim * KEY_TILE + 1)[0] = x;
                    }
                }
            }
            Store::F32(b) => {
                for (dim, &x) in k.iter().enumerate() {
                    b.slice_mut(at + dim * KEY_TILE..at + dim * KEY_TILE + 1)[0] = x;
                }
            }
        }
    }

    /// The values of one head at the `n` positions `first..first + n`, consecutive rows of
    /// `head_dim`, as stored. The positions must not cross a multiple of [`KEY_TILE`] (a tile
    /// of slots never wraps around a ring, nor straddles the end of a base).
    ///
    /// # Safety
    /// No thread writes those positions while the rows are borrowed.
    #[inline]
    pub(crate) unsafe fn value_rows(
        &self,
        layer: usize,
        head: usize,
        first: usize,
        n: usize,
    ) -> KvRow<'_> {
        let l = &self.layers[layer];
        let d = l.shape.head_dim;
        let place = l.place(first);
        assert!(
            place.slot + n <= place.slots && (first >= l.base_len || first + n <= l.base_len),
            "value rows {first}+{n} wrap around the ring or straddle the base"
        );
        let at = place.value_at(head, d);
        match place.v {
            Store::F16(b) => KvRow::F16(b.slice(at..at + n * d)),
            Store::F32(b) => KvRow::F32(b.slice(at..at + n * d)),
        }
    }

    /// The keys of one head at the [`KEY_TILE`] positions `first..first + KEY_TILE`
    /// (`first` a multiple of `KEY_TILE`), dimension-major: element `d * KEY_TILE + j` is
    /// dimension `d` of the key at `first + j`. Positions of the tile that are not held hold
    /// stale or zero keys.
    ///
    /// # Safety
    /// No thread writes a key of the tile while it is borrowed.
    #[inline]
    pub(crate) unsafe fn key_tile(&self, layer: usize, head: usize, first: usize) -> KvRow<'_> {
        debug_assert_eq!(first % KEY_TILE, 0);
        let l = &self.layers[layer];
        let n = l.shape.head_dim * KEY_TILE;
        // An aligned tile of positions is an aligned tile of slots (slots come in whole
        // tiles), also in a ring.
        let place = l.place(first);
        let at = place.key_at(head, l.shape.head_dim);
        match place.k {
            Store::F16(b) => KvRow::F16(b.slice(at..at + n)),
            Store::F32(b) => KvRow::F32(b.slice(at..at + n)),
        }
    }

    /// Reads the key (or value) of one head at position `pos` into `out` as f32 (tests).
    ///
    /// # Safety
    /// No thread writes that position during the call.
    #[cfg(test)]
    pub(crate) unsafe fn read(
        &self,
        layer: usize,
        head: usize,
        pos: usize,
        value: bool,
        out: &mut [f32],
    ) {
        let l = &self.layers[layer];
        let d = l.shape.head_dim;
        let place = l.place(pos);
        let (store, at, step) = if value {
            (place.v, place.value_at(head, d), 1)
        } else {
            (place.k, place.key_at(head, d), KEY_TILE)
        };
        for (dim, o) in out[..d].iter_mut().enumerate() {
            *o = match store {
                Store::F16(b) => b.slice(at + dim * step..at + dim * step + 1)[0].to_f32(),
                Store::F32(b) => b.slice(at + dim * step..at + dim * step + 1)[0],
            };
        }
    }

    /// Marks `n` more positions as filled (after every layer has been written).
    pub(crate) fn advance(&mut self, n: usize) {
        self.len += n;
    }

    /// Slots allocated per head in `layer` (tests; 0 for a layer the cache does not have).
    pub fn slots(&self, layer: usize) -> usize {
        self.layers.get(layer).map_or(0, |l| l.slots)
    }
}

fn copy_row(from: &Store, to: &mut Store, src: usize, dst: usize, n: usize) {
    match (from, to) {
        // SAFETY: `from` is not being written (the cache is exclusively borrowed).
        (Store::F16(a), Store::F16(b)) => {
            b.as_mut_slice()[dst..dst + n].copy_from_slice(unsafe { a.slice(src..src + n) })
        }
        (Store::F32(a), Store::F32(b)) => {
            b.as_mut_slice()[dst..dst + n].copy_from_slice(unsafe { a.slice(src..src + n) })
        }
        _ => unreachable!("same precision"),
    }
}

/// Re-lays `layer`, which holds positions up to `len`, on `new_slots` slots per head (more,
/// or for a layer without a window, fewer but at least `len`): heads are laid out by slot
/// within a head, so positions move.
fn relay(layer: &mut LayerKv, len: usize, new_slots: usize, precision: KvPrecision) {
    let (h, d) = (layer.shape.kv_heads, layer.shape.head_dim);
    let old_slots = layer.slots;
    let old_window = layer.shape.window;
    let mut relaid = [Store::new(precision), Store::new(precision)];
    for store in &mut relaid {
        store.resize(h * new_slots * d);
    }
    if len > 0 && old_slots > 0 && old_window.is_none() {
        // Positions keep their slots: copy each head's filled tiles and rows whole.
        let tiles = len.div_ceil(KEY_TILE) * KEY_TILE;
        for head in 0..h {
            let (from, to) = (head * old_slots * d, head * new_slots * d);
            copy_row(&layer.k, &mut relaid[0], from, to, tiles * d);
            copy_row(&layer.v, &mut relaid[1], from, to, len * d);
        }
    } else if len > 0 && old_slots > 0 {
        let held = len.min(old_slots);
        for head in 0..h {
            for pos in len - held..len {
                let from = slot_of(old_window, old_slots, pos);
                let to = slot_of(old_window, new_slots, pos);
                let (k_from, k_to) = (
                    key_index(old_slots, d, head, from),
                    key_index(new_slots, d, head, to),
                );
                for dim in 0..d {
                    copy_row(
                        &layer.k,
                        &mut relaid[0],
                        k_from + dim * KEY_TILE,
                        k_to + dim * KEY_TILE,
                        1,
                    );
                }
                copy_row(
                    &layer.v,
                    &mut relaid[1],
                    (head * old_slots + from) * d,
                    (head * new_slots + to) * d,
                    d,
                );
            }
        }
    }
    let [k, v] = relaid;
    layer.k = k;
    layer.v = v;
    layer.slots = new_slots;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(window: usize) -> KvCache {
        let shape = LayerShape {
            kv_heads: 2,
            head_dim: 4,
            window: Some(window),
        };
        KvCache::with_shapes(&[shape], 10_000, KvPrecision::F32)
    }

    fn fill(cache: &mut KvCache, n: usize) {
        cache.reserve(n);
        let start = cache.len();
        for p in start..start + n {
            for h in 0..2 {
                let k = [p as f32, h as f32, 0.0, 1.0];
                unsafe { cache.write(0, h, p, &k, &k) };
            }
        }
        cache.advance(n);
    }

    fn key(cache: &KvCache, h: usize, p: usize) -> [f32; 4] {
        let mut out = [0f32; 4];
        unsafe { cache.read(0, h, p, false, &mut out) };
        out
    }

    #[test]
    fn an_attention_pass_reads_each_layers_positions_up_to_its_window() {
        let c = two_layers(KvPrecision::F16, 0);
        // Keys and values, 2 heads × 4 dims, 2 bytes each: 32 bytes a position and layer.
        assert_eq!(c.bytes_read_at(5), 2 * 5 * 32);
        assert_eq!(c.bytes_read_at(20), 20 * 32 + 8 * 32);
        assert_eq!(ring(8).bytes_read_at(20), 8 * 2 * 2 * 4 * 4);
    }

    #[test]
    fn a_window_layer_keeps_only_its_window_and_survives_growth() {
        let mut c = ring(8);
        for _ in 0..20 {
            fill(&mut c, 3);
        }
        assert_eq!(c.len(), 60);
        assert!(c.slots(0) <= 64, "{} slots for a window of 8", c.slots(0));
        for p in 60 - 8..60 {
            assert_eq!(key(&c, 1, p), [p as f32, 1.0, 0.0, 1.0]);
        }
        // A bigger pass grows the ring; the window survives the re-layout.
        fill(&mut c, 100);
        for p in 160 - 8..160 {
            assert_eq!(key(&c, 0, p), [p as f32, 0.0, 0.0, 1.0]);
        }
    }

    #[test]
    fn a_full_context_layer_keeps_every_key_and_value_when_it_grows() {
        let shape = LayerShape {
            kv_heads: 2,
            head_dim: 4,
            window: None,
        };
        let mut c = KvCache::with_shapes(&[shape], 10_000, KvPrecision::F32);
        for _ in 0..25 {
            fill(&mut c, 13);
        }
        assert!(c.slots(0) >= 325 && c.slots(0).is_multiple_of(KEY_TILE));
        for p in 0..325 {
            for h in 0..2 {
                let want = [p as f32, h as f32, 0.0, 1.0];
                assert_eq!(key(&c, h, p), want, "key {p} of head {h}");
                let mut v = [0f32; 4];
                unsafe { c.read(0, h, p, true, &mut v) };
                assert_eq!(v, want, "value {p} of head {h}");
            }
        }
    }

    #[test]
    fn freezing_keeps_every_position_and_gives_back_the_empty_slots() {
        for precision in [KvPrecision::F32, KvPrecision::F16] {
            let mut c = two_layers(precision, 0);
            for _ in 0..25 {
                extend(&mut c, 13, 1.0);
            }
            let (before, ring_slots) = (c.bytes(), c.slots(1));
            assert!(
                c.slots(0) > 325 + KEY_TILE,
                "growth left room: {}",
                c.slots(0)
            );
            c.freeze();
            // 325 = 20 whole tiles in the base + 5 positions in one own tile.
            assert_eq!(c.shared_len(0), 320);
            assert_eq!(c.slots(0), KEY_TILE);
            assert_eq!(c.shared_len(1), 0, "a ring has no base");
            assert_eq!(c.slots(1), ring_slots, "a ring keeps its size");
            assert!(c.bytes() < before);
            let read = |c: &KvCache, layer: usize, h: usize, p: usize, value: bool| {
                let mut out = [0f32; 4];
                unsafe { c.read(layer, h, p, value, &mut out) };
                out
            };
            for h in 0..2 {
                for p in 0..325 {
                    assert_eq!(read(&c, 0, h, p, false), [p as f32, h as f32, 0.0, 1.0]);
                    assert_eq!(read(&c, 0, h, p, true), [-(p as f32), h as f32, 0.0, 1.0]);
                }
                for p in 325 - 8..325 {
                    assert_eq!(read(&c, 1, h, p, false), [p as f32, h as f32, 1.0, 1.0]);
                }
            }
            // It grows again from there, keeping what it had.
            c.reserve(1);
            for h in 0..2 {
                unsafe { c.write(0, h, 325, &[9.0; 4], &[9.0; 4]) };
                unsafe { c.write(1, h, 325, &[9.0; 4], &[9.0; 4]) };
            }
            c.advance(1);
            assert_eq!(read(&c, 0, 1, 324, false), [324.0, 1.0, 0.0, 1.0]);
            assert_eq!(read(&c, 0, 1, 325, true), [9.0; 4]);
        }
    }

    #[test]
    fn truncating_past_the_held_window_clears_the_cache() {
        let mut c = ring(8);
        for _ in 0..100 {
            fill(&mut c, 3);
        }
        let slots = c.slots(0);
        assert_eq!(c.len(), 300);
        // The ring holds [300 - slots, 300); a prefix whose window is inside it is kept.
        let keep = 300 - slots + 8;
        assert!(c.can_keep(keep) && !c.can_keep(keep - 2));
        assert_eq!(c.truncate(keep), keep);
        assert_eq!(key(&c, 0, keep - 1), [(keep - 1) as f32, 0.0, 0.0, 1.0]);
        for _ in 0..30 {
            fill(&mut c, 3);
        }
        // Now the window before `keep` has been overwritten: the cache must start over.
        assert!(!c.can_keep(keep));
        assert_eq!(c.truncate(keep), 0);
        assert!(c.is_empty());
    }

    /// A cache with one full-context and one sliding-window layer (window 8), `n` positions
    /// whose key and value tell position, head and layer (and `tag` the writer).
    fn two_layers(precision: KvPrecision, n: usize) -> KvCache {
        let full = LayerShape {
            kv_heads: 2,
            head_dim: 4,
            window: None,
        };
        let windowed = LayerShape {
            window: Some(8),
            ..full
        };
        let mut c = KvCache::with_shapes(&[full, windowed], 10_000, precision);
        extend(&mut c, n, 0.0);
        c
    }

    fn extend(c: &mut KvCache, n: usize, tag: f32) {
        c.reserve(n);
        let start = c.len();
        for p in start..start + n {
            for layer in 0..2 {
                for h in 0..2 {
                    let k = [p as f32, h as f32, layer as f32, tag];
                    let v = [-(p as f32), h as f32, layer as f32, tag];
                    unsafe { c.write(layer, h, p, &k, &v) };
                }
            }
        }
        c.advance(n);
    }

    fn entry(c: &KvCache, layer: usize, h: usize, p: usize) -> ([f32; 4], [f32; 4]) {
        let (mut k, mut v) = ([0f32; 4], [0f32; 4]);
        unsafe {
            c.read(layer, h, p, false, &mut k);
            c.read(layer, h, p, true, &mut v);
        }
        (k, v)
    }

    #[test]
    fn caches_started_from_a_frozen_one_share_its_tiles_and_diverge_past_them() {
        for precision in [KvPrecision::F32, KvPrecision::F16] {
            let mut stored = two_layers(precision, 100);
            stored.freeze();
            assert_eq!(stored.shared_len(0), 96);
            // Two continuations from 70 positions: they share the base's 4 whole tiles
            // below 70 (64 positions) and each writes its own positions from 70 on.
            let (mut a, kept) = stored.clone_prefix(70);
            assert_eq!((kept, a.len(), a.shared_len(0)), (70, 70, 64));
            let (mut b, _) = stored.clone_prefix(70);
            let same_base = |x: &KvCache, y: &KvCache| match (
                x.layers[0].base.first(),
                y.layers[0].base.first(),
            ) {
                (Some(p), Some(q)) => Arc::ptr_eq(&p.frozen, &q.frozen),
                _ => false,
            };
            assert!(same_base(&a, &stored) && same_base(&b, &stored));
            extend(&mut a, 40, 1.0);
            extend(&mut b, 5, 2.0);
            for h in 0..2 {
                for p in 0..70 {
                    let want = entry(&stored, 0, h, p);
                    assert_eq!(entry(&a, 0, h, p), want, "a: position {p}");
                    assert_eq!(entry(&b, 0, h, p), want, "b: position {p}");
                }
                for p in 70..110 {
                    assert_eq!(entry(&a, 0, h, p).0, [p as f32, h as f32, 0.0, 1.0]);
                }
                for p in 70..75 {
                    assert_eq!(entry(&b, 0, h, p).1, [-(p as f32), h as f32, 0.0, 2.0]);
                }
                // The stored cache is untouched by either.
                for p in 70..100 {
                    assert_eq!(entry(&stored, 0, h, p).0, [p as f32, h as f32, 0.0, 0.0]);
                }
                // The ring was copied and diverged too.
                for p in 110 - 8..110 {
                    assert_eq!(entry(&a, 1, h, p).0, [p as f32, h as f32, 1.0, 1.0]);
                }
            }
            // A continuation frozen in turn keeps sharing the first 64 positions and adds a
            // segment for its own whole tiles, readable as before.
            a.freeze();
            assert_eq!(a.shared_len(0), 96, "110 positions: 6 whole tiles");
            assert!(same_base(&a, &stored));
            assert_eq!(a.layers[0].base.len(), 2);
            for p in 0..110 {
                let tag = if p < 70 { 0.0 } else { 1.0 };
                assert_eq!(
                    entry(&a, 0, 1, p).0,
                    [p as f32, 1.0, 0.0, tag],
                    "position {p}"
                );
            }
            // Truncating into the base keeps the tiles below the cut and copies the rest.
            assert_eq!(a.truncate(40), 40);
            assert_eq!(a.shared_len(0), 32);
            for p in 0..40 {
                assert_eq!(entry(&a, 0, 0, p), entry(&stored, 0, 0, p));
            }
            extend(&mut a, 3, 3.0);
            assert_eq!(entry(&a, 0, 0, 41).0, [41.0, 0.0, 0.0, 3.0]);
            assert_eq!(entry(&stored, 0, 0, 41).0, [41.0, 0.0, 0.0, 0.0]);
            a.clear();
            assert_eq!((a.len(), a.shared_len(0)), (0, 0));
        }
    }

    #[test]
    fn a_long_chain_of_continuations_stays_readable_and_its_segments_few() {
        let mut c = two_layers(KvPrecision::F16, 20);
        for round in 1..=20 {
            c.freeze();
            assert!(c.layers[0].base.len() <= MAX_SEGMENTS, "round {round}");
            let (mut next, kept) = c.clone_prefix(c.len() - 3);
            assert_eq!(kept, c.len() - 3);
            extend(&mut next, 20, round as f32);
            c = next;
        }
        // Position p was last written by the round whose extension covered it.
        let mut writer = vec![0.0f32; c.len()];
        let mut len = 20;
        for round in 1..=20 {
            len -= 3;
            for w in &mut writer[len..len + 20] {
                *w = round as f32;
            }
            len += 20;
        }
        for (p, &tag) in writer.iter().enumerate() {
            assert_eq!(
                entry(&c, 0, 1, p).0,
                [p as f32, 1.0, 0.0, tag],
                "position {p}"
            );
        }
    }

    #[test]
    fn f16_storage_rounds_as_f16() {
        let shape = LayerShape {
            kv_heads: 1,
            head_dim: 4,
            window: None,
        };
        let mut c = KvCache::with_shapes(&[shape], 100, KvPrecision::F16);
        c.reserve(1);
        unsafe { c.write(0, 0, 0, &[0.1, 1.0, -2.5, 1e-3], &[0.0; 4]) };
        c.advance(1);
        let mut out = [0f32; 4];
        unsafe { c.read(0, 0, 0, false, &mut out) };
        assert_eq!(
            out,
            [
                f16::from_f32(0.1).to_f32(),
                1.0,
                -2.5,
                f16::from_f32(1e-3).to_f32()
            ]
        );
        let copy = c.try_clone().unwrap();
        let mut again = [0f32; 4];
        unsafe { copy.read(0, 0, 0, false, &mut again) };
        assert_eq!(out, again);
    }
}
