//! The fingerprint feature: a salted sha256 hash of each row.

use super::Matrix;
use sha2::{Digest, Sha256};

/// tabpfn `_float_hash_arr`: `int(sha256(row.tobytes()).hexdigest(), 16) % 10**12 / 10**12`
/// over the float64 little-endian bytes of `row`.
///
/// Port of `tabpfn.preprocessors.add_fingerprint_features_step._float_hash_arr` (tabpfn 2.2.1).
pub fn fingerprint_hash(row: &[f64]) -> f64 {
    let mut h = Sha256::new();
    for v in row {
        h.update(v.to_le_bytes());
    }
    let digest = h.finalize();
    const M: u128 = 1_000_000_000_000;
    let mut r: u128 = 0;
    for &b in digest.iter() {
        r = (r * 256 + b as u128) % M;
    }
    r as f64 / 1e12
}

/// Fingerprint column of train rows (collision handling by counting up).
///
/// Port of
/// `tabpfn.preprocessors.add_fingerprint_features_step.AddFingerprintFeaturesStep._transform(is_test=False)`
/// (tabpfn 2.2.1).
pub fn fingerprint_train(x: &Matrix, salt: f64) -> Vec<f64> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(x.rows);
    for i in 0..x.rows {
        let salted: Vec<f64> = x.row(i).iter().map(|v| v + salt).collect();
        let mut h = fingerprint_hash(&salted);
        let all_nan = salted.iter().all(|v| v.is_nan());
        let mut add = 0.0;
        while seen.contains(&h.to_bits()) && !all_nan {
            add += 1.0;
            let r: Vec<f64> = salted.iter().map(|v| v + add).collect();
            h = fingerprint_hash(&r);
        }
        seen.insert(h.to_bits());
        out.push(h);
    }
    out
}

/// Fingerprint column of test rows: `hash((row + salt) + salt)` (the salt is added twice
/// in tabpfn 2.2.1's test branch).
///
/// Port of
/// `tabpfn.preprocessors.add_fingerprint_features_step.AddFingerprintFeaturesStep._transform(is_test=True)`
/// (tabpfn 2.2.1).
pub fn fingerprint_test(x: &Matrix, salt: f64) -> Vec<f64> {
    (0..x.rows)
        .map(|i| {
            let r: Vec<f64> = x.row(i).iter().map(|v| (v + salt) + salt).collect();
            fingerprint_hash(&r)
        })
        .collect()
}

/// The `np.concatenate([X, X_h.reshape(-1, 1)], axis=1)` of
/// `tabpfn.preprocessors.add_fingerprint_features_step.AddFingerprintFeaturesStep._transform` (tabpfn
/// 2.2.1).
pub(super) fn append_col(x: &Matrix, c: &[f64]) -> Matrix {
    let cm = Matrix { rows: x.rows, cols: 1, data: c.to_vec() };
    x.hstack(&cm)
}
