//! The one seeded generator (splitmix64) of the project, for every random choice of a run and
//! of the tests: deterministic, so a seed replays a run, and dependency-free. [`mix64`] and
//! [`finalise`] are its step and its output function on their own, for the places that need a
//! stable hash of a number (a module's scan phase, a placement shuffle, a canonical code's hash).

/// splitmix64's increment (the golden ratio in 64 bits).
pub const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// splitmix64's output function: a strong, fast 64-bit mixer (no increment).
pub fn finalise(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One splitmix64 step from state `z`: the increment, then [`finalise`].
pub fn mix64(z: u64) -> u64 {
    finalise(z.wrapping_add(GOLDEN))
}

#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(GOLDEN);
        finalise(self.0)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: u64) -> u64 {
        self.next_u64() % n.max(1)
    }

    /// Uniform in `0..n` (n > 0) by multiply-shift (no modulo bias).
    pub fn below_wide(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }

    /// `k` distinct elements of `from`, sorted.
    pub fn pick<T: Copy + Ord>(&mut self, from: &[T], k: usize) -> Vec<T> {
        let mut pool = from.to_vec();
        let mut out = Vec::new();
        while out.len() < k && !pool.is_empty() {
            let i = self.below(pool.len() as u64) as usize;
            out.push(pool.swap_remove(i));
        }
        out.sort_unstable();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_and_roughly_uniform() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        assert_eq!(a.next_u64(), b.next_u64());
        let hits = (0..10_000).filter(|_| a.chance(0.25)).count();
        assert!((2300..2700).contains(&hits), "{hits}");
        assert_eq!(a.pick(&[1, 2, 3, 4, 5], 3).len(), 3);
    }

    #[test]
    fn the_step_functions_are_the_generator_s_own() {
        let mut r = Rng::new(41);
        assert_eq!(r.next_u64(), mix64(41));
        assert_eq!(mix64(41), finalise(41u64.wrapping_add(GOLDEN)));
        // The published splitmix64 sequence for seed 0 (Vigna's reference implementation).
        assert_eq!(Rng::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    }
}
