//! The memory-bandwidth floor of decoding. One decode step of one sequence streams every weight
//! once, so a token cannot take less time than one read pass over that many bytes. This module
//! times such a pass on the benchmark's thread count over a buffer the size of the model file
//! (so whatever share of it the caches hold, they would hold of the weights too) and turns the
//! fastest pass into the decode ceiling `retask bench` prints beside the measured rate.

use std::time::Instant;

/// How fast decoding could be if it did nothing but read the weights.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodeFloor {
    /// Bytes streamed per token: the model file's size (its metadata is a rounding error).
    pub weight_bytes: u64,
    /// Read bandwidth of the fastest pass, in GB/s (10^9 bytes).
    pub read_gbps: f64,
    /// Tokens/s if a token took exactly one such pass.
    pub ceiling_tps: f64,
    /// Bytes of keys and values a step also reads (decoding at a depth: [`Self::at_depth`]),
    /// included in the ceiling; 0 from an empty context.
    pub kv_bytes: u64,
}

impl DecodeFloor {
    /// The floor of a decode step that also reads `kv_bytes` of keys and values: one read
    /// pass over the weights and the cache together.
    pub fn at_depth(self, kv_bytes: u64) -> DecodeFloor {
        let weights_pass = self.weight_bytes.max(1) as f64 / (self.read_gbps * 1e9);
        let pass = (self.weight_bytes + kv_bytes) as f64 / (self.read_gbps * 1e9);
        DecodeFloor {
            ceiling_tps: self.ceiling_tps * weights_pass / pass,
            kv_bytes,
            ..self
        }
    }
}

/// Passes timed; the fastest counts (a floor is the best the machine can do).
const PASSES: usize = 7;

/// Times read passes over a `weight_bytes` buffer with `threads` threads.
pub fn measure(weight_bytes: u64, threads: usize) -> DecodeFloor {
    let words = ((weight_bytes / 8) as usize).max(1 << 12);
    // Writing every word commits every page before the timing starts.
    let buffer: Vec<u64> = (0..words as u64).collect();
    let chunk = words.div_ceil(threads.max(1));
    let mut fastest = f64::INFINITY;
    for _ in 0..PASSES {
        let started = Instant::now();
        let sum = std::thread::scope(|scope| {
            let parts: Vec<_> = buffer
                .chunks(chunk)
                .map(|part| scope.spawn(move || part.iter().fold(0u64, |a, &w| a.wrapping_add(w))))
                .collect();
            parts
                .into_iter()
                .map(|p| p.join().expect("a summing thread panicked"))
                .fold(0u64, u64::wrapping_add)
        });
        std::hint::black_box(sum);
        fastest = fastest.min(started.elapsed().as_secs_f64());
    }
    let bytes = (words * 8) as f64;
    DecodeFloor {
        weight_bytes,
        read_gbps: bytes / fastest / 1e9,
        ceiling_tps: (bytes / weight_bytes.max(1) as f64) / fastest,
        kv_bytes: 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ceiling_is_one_pass_over_the_weights() {
        let floor = measure(16 << 20, 1);
        assert!(
            floor.read_gbps.is_finite() && floor.read_gbps > 0.0,
            "{floor:?}"
        );
        // One pass of 16 MiB at read_gbps takes 16 MiB / read_gbps seconds.
        let seconds = (16u64 << 20) as f64 / (floor.read_gbps * 1e9);
        assert!(
            (floor.ceiling_tps * seconds - 1.0).abs() < 1e-9,
            "{floor:?}"
        );
        // At a depth the pass also covers the cache: as many bytes again, half the ceiling.
        let deep = floor.at_depth(16 << 20);
        assert!(
            (deep.ceiling_tps * 2.0 - floor.ceiling_tps).abs() < 1e-6 * floor.ceiling_tps,
            "{deep:?}"
        );
        assert_eq!(deep.read_gbps, floor.read_gbps);
    }
}
