//! Rotary position embeddings, computed as ggml computes them: per position the angle of pair
//! `i` is `p · base^(-2i/dims)` (accumulated by repeated multiplication in f32, as
//! `ggml_rope_cache_init` does), divided by the pair's frequency factor (Llama 3.1's
//! `rope_freqs.weight`) and multiplied by the linear scaling factor `1 / factor`.

/// How RoPE pairs up the dimensions of a head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RopeLayout {
    /// Adjacent pairs `(2i, 2i+1)`: llama.cpp's "normal" RoPE. Llama-family GGUF files have
    /// their Q/K rows permuted at conversion so that this layout is correct for them.
    Interleaved,
    /// First half against second half (GPT-NeoX): Qwen, Gemma, Phi-3.
    Halves,
}

/// RoPE for one base frequency and scaling.
#[derive(Debug, Clone)]
pub struct Rope {
    /// Rotated dimensions of a head (the rest pass through unchanged).
    dims: usize,
    layout: RopeLayout,
    theta_scale: f32,
    /// Per pair: 1 / frequency factor × linear scale.
    pair_scale: Vec<f32>,
}

impl Rope {
    pub fn new(dims: usize, base: f32, layout: RopeLayout) -> Rope {
        let dims = dims & !1;
        Rope {
            dims,
            layout,
            theta_scale: base.powf(-2.0 / dims.max(1) as f32),
            pair_scale: vec![1.0; dims / 2],
        }
    }

    /// Divides pair `i`'s frequency by `factors[i]` (Llama 3.1 long-context scaling).
    pub fn with_freq_factors(mut self, factors: &[f32]) -> Rope {
        for (s, f) in self.pair_scale.iter_mut().zip(factors) {
            *s /= f;
        }
        self
    }

    /// Linear position interpolation: positions are divided by `factor`.
    pub fn with_linear_scaling(mut self, factor: f32) -> Rope {
        let scale = 1.0 / factor;
        for s in &mut self.pair_scale {
            *s *= scale;
        }
        self
    }

    pub fn dims(&self) -> usize {
        self.dims
    }

    pub fn pairs(&self) -> usize {
        self.dims / 2
    }

    /// cos and sin of every pair's angle at position `pos`.
    pub fn angles(&self, pos: usize, cos: &mut [f32], sin: &mut [f32]) {
        let mut theta = pos as f32;
        for i in 0..self.pairs() {
            let t = theta * self.pair_scale[i];
            cos[i] = t.cos();
            sin[i] = t.sin();
            theta *= self.theta_scale;
        }
    }

    /// Rotates one head in place with the angles of its position.
    pub fn apply(&self, head: &mut [f32], cos: &[f32], sin: &[f32]) {
        let half = self.pairs();
        for i in 0..half {
            let (a, b) = match self.layout {
                RopeLayout::Interleaved => (2 * i, 2 * i + 1),
                RopeLayout::Halves => (i, i + half),
            };
            let (x0, x1) = (head[a], head[b]);
            head[a] = x0 * cos[i] - x1 * sin[i];
            head[b] = x0 * sin[i] + x1 * cos[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn position_zero_is_the_identity_and_rotation_keeps_the_norm() {
        let rope = Rope::new(8, 10_000.0, RopeLayout::Halves);
        let (mut cos, mut sin) = (vec![0.0; 4], vec![0.0; 4]);
        rope.angles(0, &mut cos, &mut sin);
        let mut x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
        let orig = x;
        rope.apply(&mut x, &cos, &sin);
        assert_eq!(x, orig);
        rope.angles(37, &mut cos, &mut sin);
        rope.apply(&mut x, &cos, &sin);
        let norm = |v: &[f32]| v.iter().map(|a| a * a).sum::<f32>();
        assert!((norm(&x[..8]) - norm(&orig[..8])).abs() < 1e-3);
        assert_eq!(x[8], 9.0, "dimensions past the rotated ones are unchanged");
    }

    #[test]
    fn frequency_factors_and_linear_scaling_slow_the_rotation() {
        let plain = Rope::new(4, 10_000.0, RopeLayout::Interleaved);
        let scaled = plain.clone().with_linear_scaling(4.0);
        let factors = plain.clone().with_freq_factors(&[1.0, 4.0]);
        let angles = |r: &Rope, p| {
            let (mut c, mut s) = (vec![0.0; 2], vec![0.0; 2]);
            r.angles(p, &mut c, &mut s);
            (c, s)
        };
        assert_eq!(angles(&scaled, 40), angles(&plain, 10));
        let (c, _) = angles(&factors, 8);
        let (c_plain, _) = angles(&plain, 8);
        assert_eq!(c[0], c_plain[0]);
        assert_ne!(c[1], c_plain[1]);
    }
}
