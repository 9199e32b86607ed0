//! Deterministic, counter-based randomness: a value depends only on the seed
//! and the item's index (pixel, photon, path), never on the thread count.

/// PCG-style 32-bit hash (Jarzynski & Olano, "Hash functions for GPU rendering").
#[inline]
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Uniform float in [0, 1) for item `index` of stream `seed`.
#[inline]
pub fn uniform(seed: u64, index: u64) -> f32 {
    let h = pcg_hash(
        (index as u32)
            ^ pcg_hash(
                (index >> 32) as u32 ^ pcg_hash(seed as u32 ^ pcg_hash((seed >> 32) as u32)),
            ),
    );
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// A PCG32 stream (O'Neill 2014) for work that draws many numbers per
/// item (a Monte-Carlo path): seeded by `(seed, item)`, so results do not
/// depend on which thread takes the item.
#[derive(Debug, Clone)]
pub struct Stream {
    state: u64,
    inc: u64,
}

impl Stream {
    pub fn new(seed: u64, item: u64) -> Self {
        let mut s = Self {
            state: 0,
            inc: (item << 1) | 1,
        };
        s.next_u32();
        s.state = s.state.wrapping_add(seed ^ 0x853c_49e6_748f_ea9b);
        s.next_u32();
        s
    }

    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        let old = self.state;
        self.state = old
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(self.inc);
        let xorshifted = (((old >> 18) ^ old) >> 27) as u32;
        xorshifted.rotate_right((old >> 59) as u32)
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / 16_777_216.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_is_in_unit_interval_and_roughly_uniform() {
        let n = 100_000;
        let mut bins = [0usize; 10];
        for i in 0..n {
            let u = uniform(7, i);
            assert!((0.0..1.0).contains(&u));
            bins[(u * 10.0) as usize] += 1;
        }
        for b in bins {
            // 10 000 expected per bin, sd 95: 6 sd is a generous bound.
            assert!((b as i64 - 10_000).abs() < 600, "bins {bins:?}");
        }
        assert_ne!(uniform(1, 5), uniform(2, 5));
    }
}
