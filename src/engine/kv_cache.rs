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

struct LayerKv {
    shape: LayerShape,
    /// Slots allocated per head.
    slots: usize,
    k: Store,
    v: Store,
}

impl LayerKv {
    fn slot(&self, pos: usize) -> usize {
        slot_of(self.shape.window, self.slots, pos)
    }

    /// Where the value of `head` at `slot` starts.
    fn value_at(&self, head: usize, slot: usize) -> usize {
        (head * self.slots + slot) * self.shape.head_dim
    }

    /// Where dimension 0 of the key of `head` at `slot` is; dimension `d` is `d * KEY_TILE`
    /// further.
    fn key_at(&self, head: usize, slot: usize) -> usize {
        key_index(self.slots, self.shape.head_dim, head, slot)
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
                .map(|&shape| LayerKv {
                    shape,
                    slots: 0,
                    k: Store::new(precision),
                    v: Store::new(precision),
                })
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

    /// Bytes of keys and values held.
    pub fn bytes(&self) -> usize {
        let elem = match self.precision {
            KvPrecision::F16 => 2,
            KvPrecision::F32 => 4,
        };
        self.layers
            .iter()
            .map(|l| (l.k.len() + l.v.len()) * elem)
            .sum()
    }

    /// Forgets every position from `len` on and returns how many positions are kept. That is
    /// `len` (or the current length, if shorter), except when a sliding-window layer no longer
    /// holds the window before `len`: then the whole cache is cleared and 0 is returned.
    pub fn truncate(&mut self, len: usize) -> usize {
        let len = len.min(self.len);
        if !self.can_keep(len) {
            self.len = 0;
            return 0;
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
        self.len = 0;
    }

    /// A deep copy of the filled part, so the copy and the original can diverge.
    pub fn try_clone(&self) -> Result<KvCache, std::convert::Infallible> {
        Ok(self.clone_filled())
    }

    /// A deep copy holding the first `len` positions (fewer if a sliding-window layer no
    /// longer holds the window `len` needs), and how many it holds: the original stays as it
    /// is, so several sequences can start from one cached prefix.
    pub(crate) fn clone_prefix(&self, len: usize) -> (KvCache, usize) {
        let mut copy = self.clone_filled();
        let kept = copy.truncate(len);
        (copy, kept)
    }

    fn clone_filled(&self) -> KvCache {
        let layers = self
            .layers
            .iter()
            .map(|l| {
                let per_head = l.slots;
                let n = l.shape.kv_heads * per_head * l.shape.head_dim;
                LayerKv {
                    shape: l.shape,
                    slots: l.slots,
                    k: l.k.clone_prefix(n, self.precision),
                    v: l.v.clone_prefix(n, self.precision),
                }
            })
            .collect();
        KvCache {
            layers,
            len: self.len,
            max_len: self.max_len,
            precision: self.precision,
        }
    }

    /// Makes room for `extra` more positions in every layer (a ring grows to `window + extra`
    /// slots, re-laying the positions it holds).
    pub(crate) fn reserve(&mut self, extra: usize) {
        let len = self.len;
        let needed = len + extra;
        for layer in &mut self.layers {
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
            relay(layer, len, new_slots, self.precision);
        }
    }

    /// Gives back the slots past the filled positions (rounded up to a key tile) of every
    /// layer without a window, so a cache kept for later reuse holds what it has, not the
    /// doubled room its growth left (up to half of it empty). Ring layers keep their size.
    /// Every position reads the same before and after.
    pub(crate) fn compact(&mut self) {
        let len = self.len;
        let precision = self.precision;
        for layer in &mut self.layers {
            let tight = len.div_ceil(KEY_TILE) * KEY_TILE;
            if layer.shape.window.is_none() && tight < layer.slots {
                relay(layer, len, tight, precision);
            }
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
        let slot = l.slot(pos);
        let at = l.value_at(head, slot);
        match &l.v {
            Store::F16(b) => {
                use half::slice::HalfFloatSliceExt;
                b.slice_mut(at..at + d).convert_from_f32_slice(v);
            }
            Store::F32(b) => b.slice_mut(at..at + d).copy_from_slice(v),
        }
        // A key goes down one column of its tile.
        let at = l.key_at(head, slot);
        match &l.k {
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
    /// `head_dim`, as stored. The positions must not cross a multiple of [`KEY_TILE`] unless
    /// the layer holds every position (a tile of slots never wraps around a ring).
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
        let slot = l.slot(first);
        assert!(
            slot + n <= l.slots,
            "value rows {first}+{n} wrap around the ring"
        );
        let at = l.value_at(head, slot);
        match &l.v {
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
        let at = l.key_at(head, l.slot(first));
        match &l.k {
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
        let slot = l.slot(pos);
        let (store, at, step) = if value {
            (&l.v, l.value_at(head, slot), 1)
        } else {
            (&l.k, l.key_at(head, slot), KEY_TILE)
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
    fn compacting_keeps_every_position_and_gives_back_the_empty_slots() {
        let full = LayerShape {
            kv_heads: 2,
            head_dim: 4,
            window: None,
        };
        let windowed = LayerShape {
            window: Some(8),
            ..full
        };
        for precision in [KvPrecision::F32, KvPrecision::F16] {
            let mut c = KvCache::with_shapes(&[full, windowed], 10_000, precision);
            for _ in 0..25 {
                c.reserve(13);
                let start = c.len();
                for p in start..start + 13 {
                    for layer in 0..2 {
                        for h in 0..2 {
                            let k = [p as f32, h as f32, layer as f32, 1.0];
                            let v = [-(p as f32), h as f32, layer as f32, 2.0];
                            unsafe { c.write(layer, h, p, &k, &v) };
                        }
                    }
                }
                c.advance(13);
            }
            let (before, ring_slots) = (c.bytes(), c.slots(1));
            assert!(
                c.slots(0) > 325 + KEY_TILE,
                "growth left room: {}",
                c.slots(0)
            );
            c.compact();
            assert_eq!(c.slots(0), 325usize.div_ceil(KEY_TILE) * KEY_TILE);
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
                    assert_eq!(read(&c, 0, h, p, true), [-(p as f32), h as f32, 0.0, 2.0]);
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
