//! The one seeded PRNG of the simulations: xoshiro256++ from the maintained `rand_xoshiro`
//! crate, seeded through SplitMix64 (`seed_from_u64`), so that a scenario replays
//! bit-identically from its seed on every machine and every run. The helpers draw the few
//! shapes the worlds need (uniform in a range, an integer range, a coin, a symmetric unit).

use rand_xoshiro::rand_core::{Rng as _, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

#[derive(Debug, Clone)]
pub struct Rng(Xoshiro256PlusPlus);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(Xoshiro256PlusPlus::seed_from_u64(seed))
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1), from the top 53 bits.
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [r0, r1).
    pub fn range(&mut self, r: [f64; 2]) -> f64 {
        r[0] + (r[1] - r[0]) * self.unit()
    }

    /// Uniform integer in [r0, r1] (both ends included).
    pub fn int(&mut self, r: [u32; 2]) -> u32 {
        r[0] + (self.next_u64() % (r[1] - r[0] + 1) as u64) as u32
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }

    /// Uniform in [-1, 1].
    pub fn signed(&mut self) -> f64 {
        2.0 * self.unit() - 1.0
    }

    /// Standard normal (Box–Muller; one of the pair, so that each draw costs two uniforms and
    /// a replay needs no hidden state).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.unit().max(f64::MIN_POSITIVE);
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_stream_and_the_helpers_stay_in_range() {
        let a: Vec<u64> = (0..5).scan(Rng::new(7), |r, _| Some(r.next_u64())).collect();
        let b: Vec<u64> = (0..5).scan(Rng::new(7), |r, _| Some(r.next_u64())).collect();
        assert_eq!(a, b);
        assert_ne!(a, (0..5).scan(Rng::new(8), |r, _| Some(r.next_u64())).collect::<Vec<_>>());
        let mut r = Rng::new(1);
        for _ in 0..10_000 {
            let u = r.unit();
            assert!((0.0..1.0).contains(&u));
            assert!((3..=5).contains(&r.int([3, 5])));
            assert!((-1.0..=1.0).contains(&r.signed()));
        }
    }

    #[test]
    fn it_is_xoshiro256plusplus_seeded_by_splitmix64() {
        // Independent reference: the xoshiro256++ and SplitMix64 definitions of Blackman and
        // Vigna (prng.di.unimi.it), written out here.
        let mut sm = 42u64;
        let mut splitmix = || {
            sm = sm.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = sm;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        let mut s = [splitmix(), splitmix(), splitmix(), splitmix()];
        let mut next = || {
            let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
            let t = s[1] << 17;
            s[2] ^= s[0];
            s[3] ^= s[1];
            s[1] ^= s[2];
            s[0] ^= s[3];
            s[2] ^= t;
            s[3] = s[3].rotate_left(45);
            out
        };
        let reference: Vec<u64> = (0..4).map(|_| next()).collect();
        let mut r = Rng::new(42);
        assert_eq!((0..4).map(|_| r.next_u64()).collect::<Vec<_>>(), reference);
    }
}
