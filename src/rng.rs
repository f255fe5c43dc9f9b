//! The library's one random number generator: xoshiro256++ (Blackman & Vigna, 2019),
//! seeded through splitmix64, with a fully serializable state.
//!
//! Why our own and not the `rand` crate: the agent must save and restore its exact random
//! state in a checkpoint and reproduce runs bit for bit across versions, so the algorithm,
//! the seeding, and the derived distributions (uniform, normal) are fixed here and tested
//! against the published reference outputs.
//!
//! * `Rng::new(seed)` fills the 256-bit state with four consecutive splitmix64 outputs of
//!   `seed` (the seeding recommended by the xoshiro authors); every `u64` seed gives a valid
//!   (non-zero) state.
//! * `uniform()` is in `[0, 1)` with 53 random bits: `(next_u64() >> 11) * 2^-53`.
//! * `normal()` is a standard normal by the Box-Muller transform: each pair of uniforms gives
//!   two independent normals; the second is cached and returned by the next call. The cache
//!   is part of the state (`RngState::cached_normal`), so save/load is exact.
//! * `jump()` advances by 2^128 steps (for independent streams from one seed).

use crate::error::{Error, Result};

/// One step of splitmix64 (Steele, Lea & Flood); advances `x` and returns the output.
pub fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The complete state of an [`Rng`]: the four xoshiro words and the cached second normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RngState {
    /// The four xoshiro256++ state words.
    pub s: [u64; 4],
    /// The second normal of the last Box-Muller pair, if not yet returned.
    pub cached_normal: Option<f64>,
}

/// Number of bytes `Rng::write_to` writes.
pub const RNG_STATE_BYTES: usize = 4 * 8 + 1 + 8;

/// xoshiro256++ with splitmix64 seeding and cached Box-Muller normals. See the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct Rng {
    s: [u64; 4],
    cached_normal: Option<f64>,
}

impl Rng {
    /// A generator seeded from `seed` by splitmix64.
    pub fn new(seed: u64) -> Self {
        let mut x = seed;
        let s = [splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x)];
        // splitmix64 is a bijection of its counter, and four consecutive outputs cannot all be
        // zero, so the state is always valid.
        Rng { s, cached_normal: None }
    }

    /// Next 64 random bits (xoshiro256++).
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Next 32 random bits (the upper half of `next_u64`, the better bits).
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Uniform in `[0, 1)` with 53 bits of randomness.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[lo, hi)` (returns `lo` when `lo == hi`). `lo <= hi` must hold and both be
    /// finite; this is not checked in release builds (callers validate their bounds).
    #[inline]
    pub fn uniform_range(&mut self, lo: f64, hi: f64) -> f64 {
        debug_assert!(lo <= hi);
        let x = lo + (hi - lo) * self.uniform();
        // Rounding can give exactly `hi` for wide ranges; keep the interval half-open.
        if x >= hi && hi > lo {
            lo.max(prev_down(hi))
        } else {
            x
        }
    }

    /// Unbiased integer uniform in `[0, n)` (Lemire's multiply-and-reject). `n == 0` gives 0.
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            return 0;
        }
        let mut m = (self.next_u64() as u128) * (n as u128);
        let mut low = m as u64;
        if low < n {
            let threshold = n.wrapping_neg() % n;
            while low < threshold {
                m = (self.next_u64() as u128) * (n as u128);
                low = m as u64;
            }
        }
        (m >> 64) as u64
    }

    /// Standard normal N(0, 1) by Box-Muller (two normals per two uniforms, one cached).
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.cached_normal.take() {
            return z;
        }
        // u1 in (0, 1] so that ln(u1) is finite; u2 in [0, 1).
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.cached_normal = Some(r * s);
        r * c
    }

    /// N(mean, std^2).
    #[inline]
    pub fn normal_with(&mut self, mean: f64, std: f64) -> f64 {
        mean + std * self.normal()
    }

    /// Fill `out` with independent standard normals.
    pub fn fill_normal(&mut self, out: &mut [f64]) {
        for v in out {
            *v = self.normal();
        }
    }

    /// Advance the generator by 2^128 calls of `next_u64` (the reference jump polynomial).
    /// The cached normal is discarded.
    pub fn jump(&mut self) {
        const JUMP: [u64; 4] = [0x180e_c6d3_3cfd_0aba, 0xd5a6_1266_f0c9_392c, 0xa958_2618_e03f_c9aa, 0x39ab_dc45_29b1_661c];
        let mut acc = [0u64; 4];
        for j in JUMP {
            for b in 0..64 {
                if (j >> b) & 1 == 1 {
                    for (a, s) in acc.iter_mut().zip(self.s.iter()) {
                        *a ^= *s;
                    }
                }
                self.next_u64();
            }
        }
        self.s = acc;
        self.cached_normal = None;
    }

    /// An independent stream for `(seed, id)`: the agent's RNGs (initialisation,
    /// exploration, training, search) are `stream(seed, 1..=4)`.
    pub fn stream(seed: u64, id: u64) -> Self {
        let mut x = seed ^ id.wrapping_mul(0xD1B5_4A32_D192_ED03);
        Rng::new(splitmix64(&mut x))
    }

    /// The complete state (for checkpoints).
    pub fn state(&self) -> RngState {
        RngState { s: self.s, cached_normal: self.cached_normal }
    }

    /// Restore a state from [`Rng::state`]. The all-zero xoshiro state (a fixed point) and a
    /// non-finite cached normal are rejected.
    pub fn from_state(state: RngState) -> Result<Self> {
        if state.s == [0; 4] {
            return Err(Error::corrupt("rng state: the all-zero xoshiro256++ state is invalid"));
        }
        if let Some(z) = state.cached_normal {
            if !z.is_finite() {
                return Err(Error::corrupt("rng state: cached normal is not finite"));
            }
        }
        Ok(Rng { s: state.s, cached_normal: state.cached_normal })
    }

    /// Append the state as [`RNG_STATE_BYTES`] little-endian bytes: the four words, a flag
    /// byte (1 = a cached normal follows in use), and the cached normal's bits (0 if none).
    pub fn write_to(&self, w: &mut Vec<u8>) {
        for s in self.s {
            w.extend_from_slice(&s.to_le_bytes());
        }
        w.push(self.cached_normal.is_some() as u8);
        w.extend_from_slice(&self.cached_normal.unwrap_or(0.0).to_bits().to_le_bytes());
    }

    /// Read a state written by [`Rng::write_to`], advancing `r` past it.
    pub fn read_from(r: &mut &[u8]) -> Result<Self> {
        if r.len() < RNG_STATE_BYTES {
            return Err(Error::corrupt(format!("rng state: need {RNG_STATE_BYTES} bytes, {} left", r.len())));
        }
        let word = |i: usize| u64::from_le_bytes(r[i * 8..i * 8 + 8].try_into().unwrap());
        let s = [word(0), word(1), word(2), word(3)];
        let flag = r[32];
        let z = f64::from_bits(u64::from_le_bytes(r[33..41].try_into().unwrap()));
        let cached_normal = match flag {
            0 => None,
            1 => Some(z),
            f => return Err(Error::corrupt(format!("rng state: bad cached-normal flag {f}"))),
        };
        let rng = Rng::from_state(RngState { s, cached_normal })?;
        *r = &r[RNG_STATE_BYTES..];
        Ok(rng)
    }
}

/// The largest f64 below `x` (x finite, > -inf).
fn prev_down(x: f64) -> f64 {
    if x == 0.0 {
        -f64::from_bits(1)
    } else if x > 0.0 {
        f64::from_bits(x.to_bits() - 1)
    } else {
        f64::from_bits(x.to_bits() + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_reference_outputs() {
        // Reference: splitmix64.c by Vigna, seed 0 (widely published first outputs).
        let mut x = 0u64;
        assert_eq!(splitmix64(&mut x), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(&mut x), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(splitmix64(&mut x), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn xoshiro256pp_reference_outputs() {
        // Reference outputs of xoshiro256plusplus.c for the state s = {1, 2, 3, 4}
        // (the test vector used by the rand_xoshiro crate).
        let mut rng = Rng::from_state(RngState { s: [1, 2, 3, 4], cached_normal: None }).unwrap();
        let expected: [u64; 10] = [
            41943041,
            58720359,
            3588806011781223,
            3591011842654386,
            9228616714210784205,
            9973669472204895162,
            14011001112246962877,
            12406186145184390807,
            15849039046786891736,
            10450023813501588000,
        ];
        for e in expected {
            assert_eq!(rng.next_u64(), e);
        }
    }

    #[test]
    fn seeding_is_deterministic_and_seed_dependent() {
        let a: Vec<u64> = (0..8).map({
            let mut r = Rng::new(42);
            move |_| r.next_u64()
        }).collect();
        let b: Vec<u64> = (0..8).map({
            let mut r = Rng::new(42);
            move |_| r.next_u64()
        }).collect();
        let mut r3 = Rng::new(43);
        let c: Vec<u64> = (0..8).map(|_| r3.next_u64()).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        // The seeded state is the splitmix64 stream of the seed.
        let mut x = 42u64;
        let s = [splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x)];
        assert_eq!(Rng::new(42).state().s, s);
    }

    #[test]
    fn uniform_moments_and_range() {
        let mut r = Rng::new(7);
        let n = 200_000;
        let (mut s1, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
            s1 += u;
            s2 += u * u;
        }
        let mean = s1 / n as f64;
        let var = s2 / n as f64 - mean * mean;
        // Standard error of the mean is 0.29/sqrt(n) = 6.5e-4.
        assert!((mean - 0.5).abs() < 4e-3, "{mean}");
        assert!((var - 1.0 / 12.0).abs() < 2e-3, "{var}");
        for _ in 0..10_000 {
            let x = r.uniform_range(-3.0, 5.0);
            assert!((-3.0..5.0).contains(&x));
        }
        assert_eq!(r.uniform_range(2.0, 2.0), 2.0);
    }

    #[test]
    fn normal_moments() {
        let mut r = Rng::new(11);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let m4 = xs.iter().map(|x| (x - mean).powi(4)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.02, "{var}");
        assert!((m4 / (var * var) - 3.0).abs() < 0.1, "kurtosis {}", m4 / (var * var));
        let frac_1sd = xs.iter().filter(|x| x.abs() < 1.0).count() as f64 / n as f64;
        assert!((frac_1sd - 0.682_689).abs() < 0.005, "{frac_1sd}");
        // Consecutive values (the Box-Muller pair) are uncorrelated.
        let c: f64 = xs.chunks(2).map(|p| p[0] * p[1]).sum::<f64>() / (n / 2) as f64;
        assert!(c.abs() < 0.015, "{c}");
    }

    #[test]
    fn below_is_unbiased_and_in_range() {
        let mut r = Rng::new(3);
        let mut counts = [0u32; 7];
        for _ in 0..70_000 {
            let k = r.below(7) as usize;
            counts[k] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
        assert_eq!(r.below(0), 0);
        assert_eq!(r.below(1), 0);
        let big = u64::MAX - 5;
        for _ in 0..100 {
            assert!(r.below(big) < big);
        }
    }

    #[test]
    fn state_round_trip_includes_the_cached_normal() {
        let mut r = Rng::new(5);
        r.normal(); // leaves a cached normal
        assert!(r.state().cached_normal.is_some());
        let mut bytes = Vec::new();
        r.write_to(&mut bytes);
        bytes.extend_from_slice(b"tail");
        assert_eq!(bytes.len(), RNG_STATE_BYTES + 4);
        let mut rd: &[u8] = &bytes;
        let mut r2 = Rng::read_from(&mut rd).unwrap();
        assert_eq!(rd, b"tail");
        let mut r3 = Rng::from_state(r.state()).unwrap();
        for _ in 0..5 {
            let a = r.normal();
            assert_eq!(a.to_bits(), r2.normal().to_bits());
            assert_eq!(a.to_bits(), r3.normal().to_bits());
            assert_eq!(r.next_u64(), r2.next_u64());
            r3.next_u64();
        }
    }

    #[test]
    fn bad_states_are_rejected() {
        assert!(Rng::from_state(RngState { s: [0; 4], cached_normal: None }).is_err());
        assert!(Rng::from_state(RngState { s: [1, 0, 0, 0], cached_normal: Some(f64::NAN) }).is_err());
        let mut bytes = Vec::new();
        Rng::new(1).write_to(&mut bytes);
        let mut short: &[u8] = &bytes[..RNG_STATE_BYTES - 1];
        assert!(Rng::read_from(&mut short).is_err());
        let mut bad = bytes.clone();
        bad[32] = 7;
        assert!(Rng::read_from(&mut &bad[..]).is_err());
        let mut zero = [0u8; RNG_STATE_BYTES];
        assert!(Rng::read_from(&mut &zero[..]).is_err());
        zero[0] = 1;
        assert!(Rng::read_from(&mut &zero[..]).is_ok());
    }

    #[test]
    fn jump_gives_a_different_stream_deterministically() {
        let mut a = Rng::new(9);
        let mut b = Rng::new(9);
        a.jump();
        b.jump();
        assert_eq!(a, b);
        let mut c = Rng::new(9);
        let xa: Vec<u64> = (0..4).map(|_| a.next_u64()).collect();
        let xc: Vec<u64> = (0..4).map(|_| c.next_u64()).collect();
        assert_ne!(xa, xc);
    }
}
