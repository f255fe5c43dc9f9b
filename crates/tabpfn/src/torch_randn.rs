//! Reproduction of `torch.manual_seed(seed); torch.randn(n)` (float32, CPU generator),
//! needed for TabPFN's "subspace" feature positional embedding (spec §5).
//!
//! The CPU generator is MT19937 seeded with `init_genrand(seed)`. For `n >= 16`
//! torch fills `n` uniforms `(u32 & 0xFFFFFF) * 2^-24` and turns each block of 16 into
//! normals with Box-Muller (pairs `(j, j + 8)`); a trailing partial block is redrawn
//! as a fresh block of 16 placed over the last 16 slots. For `n < 16` it draws one
//! double-precision normal per element from two 53-bit uniforms, caching the second
//! Box-Muller value. Our transcendental functions are evaluated in f64 and rounded, so
//! the `n >= 16` path matches torch's vectorized float code to about 1e-6 (not
//! bit-exact); the `n < 16` path is bit-exact.

/// The 32-bit Mersenne Twister (MT19937) with the reference `init_genrand` seeding.
pub struct Mt19937 {
    state: [u32; 624],
    index: usize,
}

impl Mt19937 {
    /// Seeds the generator like `std::mt19937(seed)` / torch's `manual_seed` (the seed
    /// is truncated to 32 bits as torch's CPU generator does).
    ///
    /// Port of `at::mt19937_engine::init_with_uint32` (aten/src/ATen/core/MT19937RNGEngine.h), as
    /// `torch.manual_seed` seeds `at::CPUGeneratorImpl` (torch 2.x, CPU).
    pub fn new(seed: u64) -> Self {
        let mut state = [0u32; 624];
        state[0] = seed as u32;
        for i in 1..624 {
            let prev = state[i - 1];
            state[i] = 1_812_433_253u32.wrapping_mul(prev ^ (prev >> 30)).wrapping_add(i as u32);
        }
        Mt19937 { state, index: 624 }
    }

    /// Port of `at::mt19937_engine::next_state` (torch 2.x, CPU).
    fn twist(&mut self) {
        for i in 0..624 {
            let y = (self.state[i] & 0x8000_0000) | (self.state[(i + 1) % 624] & 0x7fff_ffff);
            let mut v = self.state[(i + 397) % 624] ^ (y >> 1);
            if y & 1 != 0 {
                v ^= 0x9908_b0df;
            }
            self.state[i] = v;
        }
        self.index = 0;
    }

    /// Next tempered 32-bit output.
    ///
    /// Port of `at::mt19937_engine::operator()` / `at::CPUGeneratorImpl::random` (torch 2.x, CPU).
    pub fn next_u32(&mut self) -> u32 {
        if self.index >= 624 {
            self.twist();
        }
        let mut y = self.state[self.index];
        self.index += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^= y >> 18;
        y
    }

    /// torch's `random64()`: two outputs, the first as the high word.
    ///
    /// Port of `at::CPUGeneratorImpl::random64` (torch 2.x, CPU).
    pub fn next_u64(&mut self) -> u64 {
        let hi = self.next_u32() as u64;
        let lo = self.next_u32() as u64;
        (hi << 32) | lo
    }
}

/// Box-Muller on one block of 16 uniforms, in place (torch's `normal_fill_16`).
///
/// Port of `normal_fill_16` (aten/src/ATen/native/cpu/DistributionTemplates.h) (torch 2.x, CPU).
fn normal_fill_16(d: &mut [f32]) {
    for j in 0..8 {
        let u1 = 1.0 - d[j] as f64;
        let u2 = d[j + 8] as f64;
        let r = (-2.0 * u1.ln()).sqrt();
        let theta = 2.0 * std::f64::consts::PI * u2;
        d[j] = (r * theta.cos()) as f32;
        d[j + 8] = (r * theta.sin()) as f32;
    }
}

/// `torch.manual_seed(seed); torch.randn(n, dtype=float32)` on CPU, flattened.
///
/// Reproduces `torch.randn(n)` on CPU under `torch.manual_seed(seed)` (torch 2.x, CPU): `normal_fill` for
/// `n >= 16`, else one `at::normal_distribution<double>` sample per element; as
/// `PerFeatureTransformer.add_embeddings` draws it inside `isolate_torch_rng` (tabpfn 2.2.1).
pub fn randn(seed: u64, n: usize) -> Vec<f32> {
    let mut g = Mt19937::new(seed);
    let mut d = vec![0f32; n];
    if n >= 16 {
        let uniform = |g: &mut Mt19937| (g.next_u32() & 0x00FF_FFFF) as f32 * (1.0 / 16_777_216.0);
        for v in d.iter_mut() {
            *v = uniform(&mut g);
        }
        for i in (0..n - 15).step_by(16) {
            normal_fill_16(&mut d[i..i + 16]);
        }
        if !n.is_multiple_of(16) {
            let tail = &mut d[n - 16..];
            for v in tail.iter_mut() {
                *v = uniform(&mut g);
            }
            normal_fill_16(tail);
        }
    } else {
        let mut cached: Option<f64> = None;
        let scale = 1.0 / (1u64 << 53) as f64;
        for v in d.iter_mut() {
            let x = match cached.take() {
                Some(c) => c,
                None => {
                    let u1 = (g.next_u64() & ((1u64 << 53) - 1)) as f64 * scale;
                    let u2 = (g.next_u64() & ((1u64 << 53) - 1)) as f64 * scale;
                    let r = (-2.0 * (-u2).ln_1p()).sqrt();
                    let theta = 2.0 * std::f64::consts::PI * u1;
                    cached = Some(r * theta.sin());
                    r * theta.cos()
                }
            };
            *v = x as f32;
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mt19937_reference_outputs() {
        // First outputs of the reference mt19937ar.c with init_genrand(5489),
        // and the 10000th output (the C++11 standard's check value 4123659995).
        let mut g = Mt19937::new(5489);
        assert_eq!(g.next_u32(), 3_499_211_612);
        assert_eq!(g.next_u32(), 581_869_302);
        let mut g = Mt19937::new(5489);
        let mut last = 0;
        for _ in 0..10000 {
            last = g.next_u32();
        }
        assert_eq!(last, 4_123_659_995);
    }
}
