//! Choosing the next token from logits: greedy, temperature, top-k, top-p, and a repetition
//! penalty, with a seeded generator so a given seed reproduces a run bit for bit.
//!
//! Vocabularies reach 262k entries (Gemma), so nothing here sorts the whole vocabulary: top-k
//! uses a selection, and top-p widens a selected candidate set until it holds the requested
//! mass.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// How to pick tokens. `temperature == 0` means greedy (argmax).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SamplingOptions {
    pub temperature: f32,
    /// Keep only the `top_k` most likely tokens (0 = no limit).
    pub top_k: usize,
    /// Keep the smallest set of tokens whose probability reaches `top_p` (1.0 = no limit).
    pub top_p: f32,
    /// Divide positive logits (multiply negative ones) of recently seen tokens by this.
    pub repetition_penalty: f32,
    /// How many recent tokens the repetition penalty looks at.
    pub repeat_last_n: usize,
    pub seed: u64,
}

impl Default for SamplingOptions {
    fn default() -> Self {
        SamplingOptions {
            temperature: 0.8,
            top_k: 40,
            top_p: 0.95,
            repetition_penalty: 1.1,
            repeat_last_n: 64,
            seed: 42,
        }
    }
}

impl SamplingOptions {
    /// Deterministic argmax decoding with no penalty.
    pub fn greedy() -> SamplingOptions {
        SamplingOptions {
            temperature: 0.0,
            top_k: 0,
            top_p: 1.0,
            repetition_penalty: 1.0,
            ..SamplingOptions::default()
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.temperature >= 0.0 && self.temperature.is_finite()) {
            return Err(format!(
                "temperature must be >= 0, got {}",
                self.temperature
            ));
        }
        if !(self.top_p > 0.0 && self.top_p <= 1.0) {
            return Err(format!("top_p must be in (0, 1], got {}", self.top_p));
        }
        if !(self.repetition_penalty > 0.0 && self.repetition_penalty.is_finite()) {
            return Err(format!(
                "repetition_penalty must be > 0, got {}",
                self.repetition_penalty
            ));
        }
        Ok(())
    }
}

/// A token sampler with its own random state.
pub struct Sampler {
    options: SamplingOptions,
    rng: StdRng,
    candidates: Vec<(u32, f32)>,
}

impl Sampler {
    pub fn new(options: SamplingOptions) -> Sampler {
        let rng = StdRng::seed_from_u64(options.seed);
        Sampler {
            options,
            rng,
            candidates: Vec::new(),
        }
    }

    pub fn options(&self) -> &SamplingOptions {
        &self.options
    }

    /// Applies the repetition penalty in place, for the tokens in `history`'s recent window.
    pub fn penalize(&self, logits: &mut [f32], history: &[u32]) {
        let penalty = self.options.repetition_penalty;
        if penalty == 1.0 || self.options.repeat_last_n == 0 {
            return;
        }
        let start = history.len().saturating_sub(self.options.repeat_last_n);
        let mut seen = history[start..].to_vec();
        seen.sort_unstable();
        seen.dedup();
        for t in seen {
            if let Some(l) = logits.get_mut(t as usize) {
                *l = if *l >= 0.0 {
                    *l / penalty
                } else {
                    *l * penalty
                };
            }
        }
    }

    /// Picks a token from `logits` (already penalized/masked; `-inf` entries are never picked).
    pub fn sample(&mut self, logits: &[f32]) -> u32 {
        if self.options.temperature == 0.0 {
            return argmax(logits);
        }
        let inv_t = 1.0 / self.options.temperature;
        let vocab = logits.len();
        let k = match self.options.top_k {
            0 => vocab,
            k => k.min(vocab),
        };
        let top_p = self.options.top_p;
        // Candidate set: the k best, or (top-p only) a set grown until it holds top_p mass of
        // the whole distribution (its normaliser computed once).
        let mut width = if k < vocab {
            k
        } else if top_p < 1.0 {
            256.min(vocab)
        } else {
            vocab
        };
        let max = logits.iter().fold(f32::NEG_INFINITY, |m, &l| m.max(l));
        if max == f32::NEG_INFINITY {
            return argmax(logits);
        }
        let z_all: f64 = if k == vocab && top_p < 1.0 {
            logits
                .iter()
                .map(|&l| (((l - max) * inv_t) as f64).exp())
                .sum()
        } else {
            0.0
        };
        loop {
            self.select_top(logits, width);
            if k < vocab || width == vocab || top_p >= 1.0 {
                break;
            }
            let z_sel: f64 = self
                .candidates
                .iter()
                .map(|&(_, l)| (((l - max) * inv_t) as f64).exp())
                .sum();
            if z_sel / z_all >= top_p as f64 {
                break;
            }
            width = (width * 8).min(vocab);
        }
        // Softmax over the candidates (sorted by descending logit), then the top-p cut.
        let max = self.candidates[0].1;
        let mut probs: Vec<f64> = self
            .candidates
            .iter()
            .map(|&(_, l)| (((l - max) * inv_t) as f64).exp())
            .collect();
        let total: f64 = probs.iter().sum();
        let mut keep = probs.len();
        if top_p < 1.0 {
            let mut acc = 0.0;
            for (i, p) in probs.iter().enumerate() {
                acc += p / total;
                if acc >= top_p as f64 {
                    keep = i + 1;
                    break;
                }
            }
        }
        probs.truncate(keep);
        let total: f64 = probs.iter().sum();
        let mut r = self.rng.random::<f64>() * total;
        for (i, p) in probs.iter().enumerate() {
            r -= p;
            if r <= 0.0 {
                return self.candidates[i].0;
            }
        }
        self.candidates[keep - 1].0
    }

    /// Consumes the random draw a sample would have used, without sampling. The decode loop
    /// calls it for tokens a grammar forces, so a constrained run stays in step with an
    /// unconstrained one on the same seed while the model's own choices are valid.
    pub fn skip_draw(&mut self) {
        if self.options.temperature > 0.0 {
            let _: f64 = self.rng.random();
        }
    }

    /// Fills `candidates` with the `width` highest logits, sorted descending (ties by id).
    fn select_top(&mut self, logits: &[f32], width: usize) {
        self.candidates.clear();
        self.candidates
            .extend(logits.iter().enumerate().map(|(i, &l)| (i as u32, l)));
        let order = |a: &(u32, f32), b: &(u32, f32)| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0));
        if width < self.candidates.len() {
            self.candidates.select_nth_unstable_by(width - 1, order);
            self.candidates.truncate(width);
        }
        self.candidates.sort_unstable_by(order);
    }
}

/// Index of the largest logit (the lowest index among ties; NaN never counts; 0 when no
/// logit is above `-inf`).
///
/// Two passes: the largest value, kept in 16 lanes so the compiler makes it a vector max,
/// then the first index holding it. The same answer as one `>` scan ([`argmax_scan`]),
/// several times faster over a large vocabulary (Gemma 3 decodes greedily over 262,144
/// logits a token: `cargo bench --bench engine`, "Sampler").
pub fn argmax(logits: &[f32]) -> u32 {
    const LANES: usize = 16;
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let chunks = logits.chunks_exact(LANES);
    let tail = chunks.remainder();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            // `v > lane` is false for NaN, as in the scan.
            *lane = if v > *lane { v } else { *lane };
        }
    }
    let max = lanes
        .iter()
        .chain(tail)
        .fold(f32::NEG_INFINITY, |m, &v| if v > m { v } else { m });
    if max == f32::NEG_INFINITY {
        return 0;
    }
    // The first chunk holding it, tested 16 at a time without an early exit (so it too is a
    // vector loop), then the index within. `==` also finds a zero of the other sign, as the
    // scan does (neither zero is `>` the other).
    let at = logits
        .chunks(LANES)
        .position(|chunk| chunk.iter().fold(false, |hit, &v| hit | (v == max)))
        .unwrap_or(0);
    let chunk = &logits[at * LANES..(at * LANES + LANES).min(logits.len())];
    (at * LANES + chunk.iter().position(|&l| l == max).unwrap_or(0)) as u32
}

/// [`argmax`] as one scan: the reference it is tested against.
#[cfg(test)]
fn argmax_scan(logits: &[f32]) -> u32 {
    let mut best = 0;
    let mut best_val = f32::NEG_INFINITY;
    for (i, &l) in logits.iter().enumerate() {
        if l > best_val {
            best_val = l;
            best = i;
        }
    }
    best as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn logits() -> Vec<f32> {
        (0..1000)
            .map(|i| ((i * 7919) % 1000) as f32 / 100.0)
            .collect()
    }

    #[test]
    fn greedy_is_argmax() {
        let mut s = Sampler::new(SamplingOptions::greedy());
        let l = logits();
        assert_eq!(
            s.sample(&l) as usize,
            l.iter().position(|&x| x == 9.99).unwrap()
        );
    }

    /// The two-pass argmax gives the scan's index on any logits: ties (first wins), NaN,
    /// infinities, zeros of both signs, every length around the 16 lanes.
    #[test]
    fn argmax_is_the_scans_index() {
        let specials = [
            f32::NAN,
            f32::NEG_INFINITY,
            f32::INFINITY,
            0.0,
            -0.0,
            1.0,
            -1.0,
            f32::MAX,
            f32::MIN,
        ];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for len in (0..70).chain([1000, 49_152, 262_144]) {
            for round in 0..20 {
                let logits: Vec<f32> = (0..len)
                    .map(|_| {
                        let r = next();
                        match (r >> 60, round % 4) {
                            // Few distinct values: many ties.
                            (_, 0) => (r % 4) as f32,
                            (0..=2, _) => specials[(r % specials.len() as u64) as usize],
                            _ => (r % 2001) as f32 / 100.0 - 10.0,
                        }
                    })
                    .collect();
                assert_eq!(
                    argmax(&logits),
                    argmax_scan(&logits),
                    "length {len}, round {round}: {:?}",
                    &logits[..len.min(40)]
                );
            }
            let all_nan = vec![f32::NAN; len];
            assert_eq!(argmax(&all_nan), 0);
            let all_masked = vec![f32::NEG_INFINITY; len];
            assert_eq!(argmax(&all_masked), 0);
        }
    }

    #[test]
    fn same_seed_same_tokens() {
        let l = logits();
        let run = |seed| {
            let mut s = Sampler::new(SamplingOptions {
                seed,
                temperature: 1.5,
                ..SamplingOptions::default()
            });
            (0..50).map(|_| s.sample(&l)).collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    #[test]
    fn top_k_limits_candidates() {
        let l = logits();
        let mut s = Sampler::new(SamplingOptions {
            temperature: 100.0,
            top_k: 3,
            top_p: 1.0,
            ..SamplingOptions::default()
        });
        let mut best: Vec<u32> = (0..1000u32).collect();
        best.sort_by(|&a, &b| l[b as usize].total_cmp(&l[a as usize]));
        for _ in 0..200 {
            assert!(best[..3].contains(&s.sample(&l)));
        }
    }

    #[test]
    fn top_p_keeps_the_mass() {
        // One token holds almost all mass: top-p 0.9 must always pick it.
        let mut l = vec![0.0f32; 5000];
        l[123] = 20.0;
        let mut s = Sampler::new(SamplingOptions {
            temperature: 1.0,
            top_k: 0,
            top_p: 0.9,
            ..SamplingOptions::default()
        });
        for _ in 0..100 {
            assert_eq!(s.sample(&l), 123);
        }
    }

    #[test]
    fn masked_tokens_are_never_sampled() {
        let mut l = logits();
        for (i, x) in l.iter_mut().enumerate() {
            if i % 2 == 0 {
                *x = f32::NEG_INFINITY;
            }
        }
        let mut s = Sampler::new(SamplingOptions {
            temperature: 5.0,
            top_k: 0,
            top_p: 1.0,
            ..SamplingOptions::default()
        });
        for _ in 0..500 {
            assert_eq!(s.sample(&l) % 2, 1);
        }
    }
}
