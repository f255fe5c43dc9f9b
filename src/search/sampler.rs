//! GaussianSample(z_s, P) of the paper (Eq. 4): P points z~ ~ N(z_s, sigma^2 I), each
//! projected onto the l2 ball B(z_s, r_local) (a point outside is moved radially onto the
//! sphere; a point inside is kept). Defaults sigma = 0.005, r_local = 0.01.
//!
//! Draw order (fixed, for reproducibility): point by point, coordinate by coordinate, one
//! `Rng::normal()` per coordinate.
//!
//! Note: with the paper's values in r = 15 dimensions, ||z~ - z_s|| ~ sigma * sqrt(15) =
//! 3.9 sigma > r_local = 2 sigma for all but 0.24 % of draws, so GaussianSample is in effect
//! uniform on the sphere of radius r_local around z_s (directions are uniform, the radius
//! is r_local). This is the paper's procedure as written; we only point it out.
//!
//! The initial context of a round ([`initial_context`]): point 0 is exactly z = 0 (the base
//! policy; its rollout is the round's "base return"), points 1..K are GaussianSample(0, K-1).

use crate::error::{Error, Result};
use crate::rng::Rng;

/// Paper default sigma.
pub const DEFAULT_SIGMA: f64 = 0.005;
/// Paper default r_local.
pub const DEFAULT_RADIUS: f64 = 0.01;

/// Parameters of GaussianSample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaussianSampler {
    /// Standard deviation of the isotropic perturbation (>= 0; 0 puts every point at z_s).
    pub sigma: f64,
    /// Radius of the l2 trust region around the center (> 0).
    pub radius: f64,
}

impl Default for GaussianSampler {
    fn default() -> Self {
        GaussianSampler { sigma: DEFAULT_SIGMA, radius: DEFAULT_RADIUS }
    }
}

impl GaussianSampler {
    /// A sampler; `sigma` must be finite and >= 0, `radius` finite and > 0.
    pub fn new(sigma: f64, radius: f64) -> Result<Self> {
        if !(sigma.is_finite() && sigma >= 0.0) {
            return Err(Error::invalid(format!("sample_sigma: {sigma} must be finite and >= 0")));
        }
        if !(radius.is_finite() && radius > 0.0) {
            return Err(Error::invalid(format!("trust_radius: {radius} must be finite and > 0")));
        }
        Ok(GaussianSampler { sigma, radius })
    }

    /// Append P = `count` points around `center` to `out` (row-major, `center.len()` values
    /// per point). The center must be finite.
    pub fn sample_into(&self, center: &[f64], count: usize, rng: &mut Rng, out: &mut Vec<f64>) -> Result<()> {
        crate::error::check_finite(center, "sampler center")?;
        let dim = center.len();
        let total = count
            .checked_mul(dim)
            .ok_or_else(|| Error::invalid("sampler: count * dim overflows"))?;
        out.reserve(total);
        let mut delta = vec![0.0; dim];
        for _ in 0..count {
            let mut n2 = 0.0;
            for d in delta.iter_mut() {
                *d = self.sigma * rng.normal();
                n2 += *d * *d;
            }
            let norm = n2.sqrt();
            let scale = if norm > self.radius { self.radius / norm } else { 1.0 };
            out.extend(center.iter().zip(&delta).map(|(c, d)| c + d * scale));
        }
        Ok(())
    }

    /// GaussianSample(center, count) as a new row-major `count x center.len()` array.
    pub fn sample(&self, center: &[f64], count: usize, rng: &mut Rng) -> Result<Vec<f64>> {
        let mut out = Vec::new();
        self.sample_into(center, count, rng, &mut out)?;
        Ok(out)
    }
}

/// The initial context points of a round: `k` points of dimension `dim`, row-major. Point 0
/// is z = 0; points 1..k are GaussianSample(0, k-1). `k == 0` gives no points.
pub fn initial_context(sampler: &GaussianSampler, dim: usize, k: usize, rng: &mut Rng) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    if k == 0 {
        return Ok(out);
    }
    out.resize(dim, 0.0);
    let zero = vec![0.0; dim];
    sampler.sample_into(&zero, k - 1, rng, &mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn norm(v: &[f64]) -> f64 {
        v.iter().map(|x| x * x).sum::<f64>().sqrt()
    }

    #[test]
    fn points_stay_in_the_ball_and_are_projected_onto_its_sphere() {
        let s = GaussianSampler::default();
        let mut rng = Rng::new(1);
        let c: Vec<f64> = (0..15).map(|i| 0.003 * i as f64).collect();
        let pts = s.sample(&c, 2000, &mut rng).unwrap();
        assert_eq!(pts.len(), 2000 * 15);
        let mut on_sphere = 0;
        for p in pts.chunks(15) {
            let d: Vec<f64> = p.iter().zip(&c).map(|(a, b)| a - b).collect();
            let n = norm(&d);
            assert!(n <= s.radius * (1.0 + 1e-12), "{n}");
            if (n - s.radius).abs() < 1e-12 {
                on_sphere += 1;
            }
        }
        // In 15 dims ||N(0, sigma^2 I)|| ~ sigma * sqrt(15) = 3.9 sigma, so with the paper's
        // radius = 2 sigma nearly every draw is projected: P(chi2_15 < 4) = 0.0024.
        let frac = on_sphere as f64 / 2000.0;
        assert!(frac > 0.98, "{frac}");
        // In 1 dim radius = 2 sigma is exceeded with P(|N| > 2) = 0.0455.
        let pts1 = s.sample(&[0.0], 20_000, &mut rng).unwrap();
        let f1 = pts1.iter().filter(|x| (x.abs() - s.radius).abs() < 1e-15).count() as f64 / 20_000.0;
        assert!((0.035..0.056).contains(&f1), "{f1}");
    }

    #[test]
    fn unprojected_draws_have_the_right_distribution() {
        // A huge radius: no projection, so the points are N(c, sigma^2 I).
        let s = GaussianSampler::new(0.2, 1e9).unwrap();
        let mut rng = Rng::new(2);
        let c = [1.0, -2.0, 0.5];
        let n = 20_000;
        let pts = s.sample(&c, n, &mut rng).unwrap();
        for j in 0..3 {
            let xs: Vec<f64> = pts.chunks(3).map(|p| p[j]).collect();
            let m = xs.iter().sum::<f64>() / n as f64;
            let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n as f64;
            assert!((m - c[j]).abs() < 0.01, "{m}");
            assert!((v.sqrt() - 0.2).abs() < 0.01, "{}", v.sqrt());
        }
        // Isotropic: cross-covariance ~ 0.
        let cov: f64 = pts.chunks(3).map(|p| (p[0] - c[0]) * (p[1] - c[1])).sum::<f64>() / n as f64;
        assert!(cov.abs() < 0.002, "{cov}");
    }

    #[test]
    fn deterministic_and_degenerate_cases() {
        let s = GaussianSampler::default();
        let a = s.sample(&[0.0; 4], 5, &mut Rng::new(3)).unwrap();
        let b = s.sample(&[0.0; 4], 5, &mut Rng::new(3)).unwrap();
        assert_eq!(a, b);
        let zero_sigma = GaussianSampler::new(0.0, 0.01).unwrap();
        let p = zero_sigma.sample(&[0.1, 0.2], 3, &mut Rng::new(1)).unwrap();
        assert_eq!(p, vec![0.1, 0.2, 0.1, 0.2, 0.1, 0.2]);
        assert!(s.sample(&[0.0; 3], 0, &mut Rng::new(1)).unwrap().is_empty());
        assert!(s.sample(&[f64::NAN], 1, &mut Rng::new(1)).is_err());
        assert!(GaussianSampler::new(-1.0, 0.01).is_err());
        assert!(GaussianSampler::new(0.1, 0.0).is_err());
        assert!(GaussianSampler::new(f64::NAN, 0.01).is_err());
        assert!(GaussianSampler::new(0.1, f64::INFINITY).is_err());
    }

    #[test]
    fn initial_context_starts_at_zero() {
        let s = GaussianSampler::default();
        let mut rng = Rng::new(4);
        let ctx = initial_context(&s, 15, 16, &mut rng).unwrap();
        assert_eq!(ctx.len(), 16 * 15);
        assert!(ctx[..15].iter().all(|&v| v == 0.0));
        for p in ctx.chunks(15).skip(1) {
            let n = norm(p);
            assert!(n > 0.0 && n <= 0.01 + 1e-12);
        }
        // Same draws as GaussianSample(0, 15) from the same RNG state.
        let rest = s.sample(&[0.0; 15], 15, &mut Rng::new(4)).unwrap();
        assert_eq!(&ctx[15..], &rest[..]);
        assert_eq!(initial_context(&s, 15, 1, &mut rng).unwrap(), vec![0.0; 15]);
        assert!(initial_context(&s, 15, 0, &mut rng).unwrap().is_empty());
    }
}
