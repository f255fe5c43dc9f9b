//! Reader of the golden text files (`KEY ROWS COLS` line, then the values on one line),
//! shared by this crate's regressor tests and tfms3's CLI / surrogate tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::Path;

/// One recorded array, row-major.
pub struct Rec {
    pub rows: usize,
    pub cols: usize,
    pub v: Vec<f64>,
}

/// All arrays of the golden file `dir/name`, by key.
pub fn load_from(dir: &Path, name: &str) -> HashMap<String, Rec> {
    let text = std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut lines = text.lines();
    let mut out = HashMap::new();
    while let Some(h) = lines.next() {
        let mut it = h.split_whitespace();
        let key = it.next().unwrap().to_string();
        let rows: usize = it.next().unwrap().parse().unwrap();
        let cols: usize = it.next().unwrap().parse().unwrap();
        let v: Vec<f64> = lines.next().unwrap().split_whitespace().map(|t| t.parse::<f64>().unwrap()).collect();
        assert_eq!(v.len(), rows * cols, "{name}:{key}");
        out.insert(key, Rec { rows, cols, v });
    }
    out
}

/// Relative error of `a` vs `b` scaled by the spread of `b` (outputs can be near 0).
pub fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let scale = b.iter().map(|v| v.abs()).fold(0.0, f64::max).max(1e-12);
    a.iter().zip(b).map(|(x, y)| (x - y).abs() / scale).fold(0.0, f64::max)
}

/// Spearman rank correlation (ties broken by position; the data here has none).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].partial_cmp(&v[j]).unwrap());
        let mut r = vec![0.0; v.len()];
        for (k, &i) in idx.iter().enumerate() {
            r[i] = k as f64;
        }
        r
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let ma = ra.iter().sum::<f64>() / n;
    let mb = rb.iter().sum::<f64>() / n;
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}
