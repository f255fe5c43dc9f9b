//! numpy's `np.random.default_rng(seed)` streams, reproduced bit for bit.
//!
//! The TabPFN pipeline derives every ensemble member's configuration (feature-shift
//! offsets, per-member seeds, fingerprint salts, feature shuffles) from numpy
//! `Generator`s. To get the same members as the official package we need the same
//! integers, so this module implements, from numpy's published algorithms:
//!
//! * [`SeedSequence`] entropy mixing and `generate_state` (numpy `bit_generator.pyx`),
//! * the PCG64 bit generator (128-bit LCG, XSL-RR output, the 32-bit half buffer that
//!   `next_uint32` keeps between calls),
//! * `Generator.integers(low, high)` for int64 (Lemire's bounded multiply-shift with
//!   rejection on 32-bit and 64-bit ranges — numpy's default, `use_masked=False`),
//! * `Generator.choice(n, size, replace=False)` (Floyd's algorithm with a linear-probing
//!   hash set, then a shuffle — numpy's path for populations <= 10000; the tail-shuffle
//!   path for larger populations is implemented too),
//! * `Generator.permutation(n)` / `shuffle` (Fisher–Yates with `random_interval`, i.e. masked
//!   rejection sampling).
//!
//! Only integer seeds are supported (what `random_state: int` gives).

/// numpy `SeedSequence` (no spawn key), pool size 4.
#[derive(Clone, Debug)]
pub struct SeedSequence {
    pool: [u32; 4],
}

const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;

/// Port of numpy's `hashmix` (cdef, numpy/random/bit_generator.pyx) (numpy).
fn hashmix(value: u32, hash_const: &mut u32) -> u32 {
    let mut v = value ^ *hash_const;
    *hash_const = hash_const.wrapping_mul(MULT_A);
    v = v.wrapping_mul(*hash_const);
    v ^ (v >> XSHIFT)
}

/// Port of numpy's `mix` (cdef, numpy/random/bit_generator.pyx) (numpy).
fn mix(x: u32, y: u32) -> u32 {
    let r = MIX_MULT_L.wrapping_mul(x).wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    r ^ (r >> XSHIFT)
}

impl SeedSequence {
    /// `SeedSequence(entropy)` for a non-negative integer entropy (any width; split into
    /// little-endian 32-bit words as numpy does, `0` gives the single word `[0]`).
    ///
    /// Port of `numpy.random.SeedSequence(entropy)` (`_coerce_to_uint32_array`, `mix_entropy`) (numpy).
    pub fn new(entropy: u128) -> Self {
        let mut words = Vec::new();
        let mut n = entropy;
        if n == 0 {
            words.push(0u32);
        }
        while n > 0 {
            words.push((n & 0xFFFF_FFFF) as u32);
            n >>= 32;
        }
        let mut pool = [0u32; 4];
        let mut hc = INIT_A;
        for (i, p) in pool.iter_mut().enumerate() {
            let w = if i < words.len() { words[i] } else { 0 };
            *p = hashmix(w, &mut hc);
        }
        for i_src in 0..4 {
            for i_dst in 0..4 {
                if i_src != i_dst {
                    let h = hashmix(pool[i_src], &mut hc);
                    pool[i_dst] = mix(pool[i_dst], h);
                }
            }
        }
        for &w in words.iter().skip(4) {
            for p in pool.iter_mut() {
                let h = hashmix(w, &mut hc);
                *p = mix(*p, h);
            }
        }
        SeedSequence { pool }
    }

    /// `generate_state(n_words, np.uint64)`.
    ///
    /// Port of `numpy.random.SeedSequence.generate_state(n_words, np.uint64)` (numpy).
    pub fn generate_state_u64(&self, n_words: usize) -> Vec<u64> {
        let mut hc = INIT_B;
        let mut w32 = Vec::with_capacity(2 * n_words);
        for i in 0..2 * n_words {
            let mut v = self.pool[i % 4];
            v ^= hc;
            hc = hc.wrapping_mul(MULT_B);
            v = v.wrapping_mul(hc);
            v ^= v >> XSHIFT;
            w32.push(v);
        }
        (0..n_words).map(|i| (w32[2 * i] as u64) | ((w32[2 * i + 1] as u64) << 32)).collect()
    }
}

const PCG_MULT: u128 = (2549297995355413924u128 << 64) | 4865540595714422341u128;

/// numpy's PCG64 bit generator (not PCG64DXSM), including the buffered upper half used
/// by `next_uint32`.
#[derive(Clone, Debug)]
pub struct Pcg64 {
    state: u128,
    inc: u128,
    has_u32: bool,
    u32_buf: u32,
}

impl Pcg64 {
    /// `PCG64(SeedSequence(seed))`.
    ///
    /// Port of `numpy.random.PCG64(seed)`: `SeedSequence.generate_state(4, np.uint64)` then the C
    /// `pcg64_set_seed` (numpy/random/src/pcg64/pcg64.c) (numpy).
    pub fn from_seed(seed: u64) -> Self {
        let v = SeedSequence::new(seed as u128).generate_state_u64(4);
        let initstate = ((v[0] as u128) << 64) | v[1] as u128;
        let initseq = ((v[2] as u128) << 64) | v[3] as u128;
        let mut g = Pcg64 { state: 0, inc: (initseq << 1) | 1, has_u32: false, u32_buf: 0 };
        g.step();
        g.state = g.state.wrapping_add(initstate);
        g.step();
        g
    }

    /// Port of the C `pcg_setseq_128_step_r` (numpy/random/src/pcg64/pcg64.h) (numpy).
    #[inline]
    fn step(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    /// One 64-bit output (advance, then XSL-RR).
    ///
    /// Port of the C `pcg64_next64` (XSL-RR output, numpy/random/src/pcg64/pcg64.h) (numpy).
    pub fn next_u64(&mut self) -> u64 {
        self.step();
        let hi = (self.state >> 64) as u64;
        let lo = self.state as u64;
        (hi ^ lo).rotate_right((hi >> 58) as u32)
    }

    /// 32-bit output: low half of a fresh 64-bit draw, the high half is kept for the next
    /// call (numpy `pcg64_next32`).
    ///
    /// Port of the C `pcg64_next32` (numpy/random/src/pcg64/pcg64.h) (numpy).
    pub fn next_u32(&mut self) -> u32 {
        if self.has_u32 {
            self.has_u32 = false;
            return self.u32_buf;
        }
        let n = self.next_u64();
        self.has_u32 = true;
        self.u32_buf = (n >> 32) as u32;
        n as u32
    }
}

/// Port of `numpy.random.Generator(PCG64)` with the integer methods TabPFN uses.
#[derive(Clone, Debug)]
pub struct NumpyGenerator {
    bitgen: Pcg64,
}

impl NumpyGenerator {
    /// `np.random.default_rng(seed)`.
    ///
    /// Port of `numpy.random.default_rng(seed)` (a `numpy.random.Generator` over `PCG64`) (numpy).
    pub fn new(seed: u64) -> Self {
        NumpyGenerator { bitgen: Pcg64::from_seed(seed) }
    }

    /// Direct access to the bit generator.
    ///
    /// Counterpart: the `numpy.random.Generator.bit_generator` property (numpy).
    pub fn bit_generator(&mut self) -> &mut Pcg64 {
        &mut self.bitgen
    }

    /// numpy `random_bounded_uint64` with Lemire rejection: uniform in `0..=rng`.
    ///
    /// Port of the C `random_bounded_uint64(..., use_masked=False)` (Lemire paths
    /// `buffered_bounded_lemire_uint32` / `bounded_lemire_uint64`,
    /// numpy/random/src/distributions/distributions.c) (numpy).
    fn bounded_u64(&mut self, rng: u64) -> u64 {
        if rng == 0 {
            0
        } else if rng <= 0xFFFF_FFFF {
            if rng == 0xFFFF_FFFF {
                return self.bitgen.next_u32() as u64;
            }
            let rng = rng as u32;
            let excl = rng.wrapping_add(1);
            let mut m = self.bitgen.next_u32() as u64 * excl as u64;
            let mut left = m as u32;
            if left < excl {
                let threshold = (u32::MAX - rng) % excl;
                while left < threshold {
                    m = self.bitgen.next_u32() as u64 * excl as u64;
                    left = m as u32;
                }
            }
            m >> 32
        } else if rng == u64::MAX {
            self.bitgen.next_u64()
        } else {
            let excl = rng + 1;
            let mut m = self.bitgen.next_u64() as u128 * excl as u128;
            let mut left = m as u64;
            if left < excl {
                let threshold = (u64::MAX - rng) % excl;
                while left < threshold {
                    m = self.bitgen.next_u64() as u128 * excl as u128;
                    left = m as u64;
                }
            }
            (m >> 64) as u64
        }
    }

    /// `Generator.integers(low, high)` (int64, `endpoint=False`); `high > low` required,
    /// `high <= low` returns `low` (numpy raises; callers here never do that).
    ///
    /// Port of `numpy.random.Generator.integers(low, high)` (int64 via `_bounded_integers._rand_int64`)
    /// (numpy).
    pub fn integers(&mut self, low: i64, high: i64) -> i64 {
        if high <= low {
            return low;
        }
        let rng = (high - 1).wrapping_sub(low) as u64;
        low.wrapping_add(self.bounded_u64(rng) as i64)
    }

    /// `Generator.integers(low, high, size=n)`: n draws (same stream as n scalar calls).
    ///
    /// Port of `numpy.random.Generator.integers(low, high, size=n)` (numpy).
    pub fn integers_n(&mut self, low: i64, high: i64, n: usize) -> Vec<i64> {
        (0..n).map(|_| self.integers(low, high)).collect()
    }

    /// numpy `random_interval(max)`: uniform in `0..=max` by masked rejection.
    ///
    /// Port of the C `random_interval` (numpy/random/src/distributions/distributions.c) (numpy).
    fn interval(&mut self, max: u64) -> u64 {
        if max == 0 {
            return 0;
        }
        let mut mask = max;
        for s in [1, 2, 4, 8, 16, 32] {
            mask |= mask >> s;
        }
        if max <= 0xFFFF_FFFF {
            loop {
                let v = self.bitgen.next_u32() as u64 & mask;
                if v <= max {
                    return v;
                }
            }
        } else {
            loop {
                let v = self.bitgen.next_u64() & mask;
                if v <= max {
                    return v;
                }
            }
        }
    }

    /// `Generator.shuffle(x)` for a 1-d array (numpy `_shuffle_raw`: Fisher–Yates from
    /// the end, `j = random_interval(i)`, masked rejection).
    ///
    /// Port of `numpy.random.Generator.shuffle` (1-d, `Generator._shuffle_raw`) (numpy).
    pub fn shuffle<T>(&mut self, data: &mut [T]) {
        let mut i = data.len();
        while i > 1 {
            i -= 1;
            let j = self.interval(i as u64) as usize;
            data.swap(i, j);
        }
    }

    /// numpy `_shuffle_int(n, first, data)` (used inside `choice`): Fisher–Yates from the
    /// end down to `first`, `j` drawn with Lemire's bounded method.
    ///
    /// Port of `_shuffle_int` (cdef, numpy/random/_generator.pyx) (numpy).
    fn shuffle_int(&mut self, data: &mut [usize], first: usize) {
        let mut i = data.len();
        while i > first {
            i -= 1;
            let j = self.bounded_u64(i as u64) as usize;
            data.swap(i, j);
        }
    }

    /// `Generator.permutation(n)`.
    ///
    /// Port of `numpy.random.Generator.permutation(n)` (numpy).
    pub fn permutation(&mut self, n: usize) -> Vec<usize> {
        let mut v: Vec<usize> = (0..n).collect();
        self.shuffle(&mut v);
        v
    }

    /// `Generator.choice(pop_size, size, replace=False)` (shuffle=True): indices into the
    /// population; `choice(a, ...)` for an array `a` is `a[indices]`. Returns `None` if
    /// `size > pop_size`.
    ///
    /// Port of `numpy.random.Generator.choice(a, size, replace=False)` (`shuffle=True`) (numpy).
    pub fn choice_without_replacement(&mut self, pop_size: usize, size: usize) -> Option<Vec<usize>> {
        if size > pop_size {
            return None;
        }
        if pop_size > 10000 && size > pop_size / 50 {
            // Tail shuffle.
            let mut idx: Vec<usize> = (0..pop_size).collect();
            self.shuffle_int(&mut idx, pop_size.saturating_sub(size).max(1));
            return Some(idx[pop_size - size..].to_vec());
        }
        // Floyd's algorithm with an open-addressing hash set.
        let mut out = vec![0usize; size];
        if size == 0 {
            return Some(out);
        }
        let set_size0 = (1.2 * size as f64) as u64;
        let mut mask = set_size0;
        for s in [1, 2, 4, 8, 16, 32] {
            mask |= mask >> s;
        }
        let set_size = (mask + 1) as usize;
        const EMPTY: u64 = u64::MAX;
        let mut set = vec![EMPTY; set_size];
        for j in (pop_size - size)..pop_size {
            let val = self.bounded_u64(j as u64);
            let mut loc = (val & mask) as usize;
            while set[loc] != EMPTY && set[loc] != val {
                loc = (loc + 1) & mask as usize;
            }
            if set[loc] == EMPTY {
                set[loc] = val;
                out[j + size - pop_size] = val as usize;
            } else {
                let mut loc = (j as u64 & mask) as usize;
                while set[loc] != EMPTY {
                    loc = (loc + 1) & mask as usize;
                }
                set[loc] = j as u64;
                out[j + size - pop_size] = j;
            }
        }
        self.shuffle_int(&mut out, 1);
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tabpfn_member_seeds_random_state_0() {
        // Values recorded from numpy 2.x by the spec (section 3.1): random_state=0, n=8.
        let mut rng = NumpyGenerator::new(0);
        let _static_seed = rng.integers(0, (1 << 31) - 1);
        let start = rng.integers(0, 1000) as usize;
        let idx = rng.choice_without_replacement(8, 8).unwrap();
        let shifts: Vec<usize> = idx.iter().map(|i| start + i).collect();
        assert_eq!(shifts, vec![636, 637, 639, 643, 638, 641, 640, 642]);
        let _discard = rng.integers(0, (1 << 31) - 1);
        let seeds = rng.integers_n(0, (1 << 31) - 1, 8);
        assert_eq!(
            seeds,
            vec![1167425778, 1202413557, 2008052738, 595598245, 1752032165, 1440696407, 5880883, 846428919]
        );
    }

    #[test]
    fn permutation_matches_numpy() {
        let mut rng = NumpyGenerator::new(0);
        rng.integers(0, (1 << 31) - 1);
        rng.integers(0, 1000);
        assert_eq!(rng.permutation(8), vec![5, 3, 2, 4, 7, 6, 0, 1]);
    }

    #[test]
    fn permutation_is_a_permutation() {
        let mut rng = NumpyGenerator::new(123);
        let mut p = rng.permutation(37);
        p.sort();
        assert_eq!(p, (0..37).collect::<Vec<_>>());
    }
}
