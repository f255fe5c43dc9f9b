//! The input encoders: x encoder (remove empty features, NaN handling, train-only
//! normalization, scaling by used features, `Linear(2*fpg -> E)`), y encoder (NaN handling,
//! `Linear(2 -> E)`) and the "subspace" feature positional embedding.

use super::TabPfnModel;
use crate::torch_randn;

/// Encoder outputs that depend on all rows: per row and group the `2*fpg` linear-layer
/// inputs (values then NaN indicators), plus the y inputs.
pub(super) struct Encoded {
    pub(super) groups: usize,
    /// (S x G x 2fpg)
    xin: Vec<f32>,
    /// (n_train x 2): filled y and NaN indicator.
    yin: Vec<f32>,
    /// Filled value for test rows (mean of finite train y).
    y_test_fill: f32,
    /// Positional embedding per group (G x E).
    pe: Vec<f32>,
}

/// The indicator of `tabpfn.architectures.base.encoders.NanHandlingEncoderStep._transform` (NaN -2, +inf 2,
/// -inf 4) (tabpfn 2.2.1).
fn nan_indicator(v: f32) -> f32 {
    if v.is_nan() {
        -2.0
    } else if v == f32::INFINITY {
        2.0
    } else if v == f32::NEG_INFINITY {
        4.0
    } else {
        0.0
    }
}

/// Mean over the finite values (0 if none), as `torch_nanmean(include_inf=True)`.
///
/// Port of `tabpfn.architectures.base.encoders.torch_nanmean(include_inf=True)` as
/// `NanHandlingEncoderStep._fit` calls it (tabpfn 2.2.1).
fn finite_mean(vals: impl Iterator<Item = f32>) -> f32 {
    let (mut s, mut n) = (0f64, 0usize);
    for v in vals.filter(|v| v.is_finite()) {
        s += v as f64;
        n += 1;
    }
    (s / n.max(1) as f64) as f32
}

impl TabPfnModel {
    /// Port of the encoder part of `tabpfn.architectures.base.transformer.PerFeatureTransformer.forward`
    /// (tabpfn 2.2.1): `SequentialEncoder.forward` of the steps `get_encoder` builds
    /// (`RemoveEmptyFeaturesEncoderStep`, `NanHandlingEncoderStep`, `InputNormalizationEncoderStep` with
    /// `normalize_data`, `VariableNumFeaturesEncoderStep`) and of `get_y_encoder` (`NanHandlingEncoderStep`),
    /// up to the final linear layers, plus the "subspace" embedding of `PerFeatureTransformer.add_embeddings`
    /// (`torch.randn` under `isolate_torch_rng(seed)`).
    pub(super) fn encode_inputs(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], f: usize) -> Encoded {
        let fpg = self.config.features_per_group;
        let n_train = y_train.len();
        let s = n_train + x_test.len() / f;
        let g = f.div_ceil(fpg);
        let at = |row: usize, col: usize| -> f32 {
            if col >= f {
                0.0
            } else if row < n_train {
                x_train[row * f + col]
            } else {
                x_test[(row - n_train) * f + col]
            }
        };
        let mut xin = vec![0f32; s * g * 2 * fpg];
        let mut col = vec![0f32; s];
        for gi in 0..g {
            // Step 0: non-constant columns (over all rows, NaN != NaN) to the front.
            let src: Vec<usize> = (gi * fpg..(gi + 1) * fpg)
                .filter(|&c| {
                    let x0 = at(0, c);
                    (1..s).any(|r| at(r, c) != x0)
                })
                .collect();
            let mut used = 0usize;
            for slot in 0..fpg {
                let Some(&c) = src.get(slot) else {
                    continue; // zeroed column: value 0, indicator 0, constant
                };
                for (r, v) in col.iter_mut().enumerate() {
                    *v = at(r, c);
                }
                // Step 1: NaN indicators and fill with the finite train mean.
                let fill = finite_mean(col[..n_train].iter().copied());
                for r in 0..s {
                    xin[(r * g + gi) * 2 * fpg + fpg + slot] = nan_indicator(col[r]);
                    if !col[r].is_finite() {
                        col[r] = fill;
                    }
                }
                // Step 3: normalize with train mean / std (ddof 1), clip to +-100.
                let mean64 = col[..n_train].iter().map(|&v| v as f64).sum::<f64>() / n_train as f64;
                let mean = mean64 as f32;
                let var = col[..n_train].iter().map(|&v| ((v as f64) - mean64).powi(2)).sum::<f64>()
                    / (n_train.saturating_sub(1).max(1)) as f64;
                let mut std = var.sqrt() as f32;
                if std == 0.0 || n_train == 1 {
                    std = 1.0;
                }
                for v in col.iter_mut() {
                    *v = ((*v - mean) / (std + 1e-16)).clamp(-100.0, 100.0);
                }
                // Step 4 input: is the normalized column non-constant over all rows?
                if col[1..].iter().any(|&v| v != col[0]) {
                    used += 1;
                }
                for r in 0..s {
                    xin[(r * g + gi) * 2 * fpg + slot] = col[r];
                }
            }
            let scale = (fpg as f32 / used.max(1) as f32).sqrt();
            for r in 0..s {
                for slot in 0..fpg {
                    xin[(r * g + gi) * 2 * fpg + slot] *= scale;
                }
            }
        }
        // y encoder inputs.
        let y_fill = finite_mean(y_train.iter().copied());
        let mut yin = vec![0f32; n_train * 2];
        for (i, &y) in y_train.iter().enumerate() {
            yin[2 * i] = if y.is_finite() { y } else { y_fill };
            yin[2 * i + 1] = nan_indicator(y);
        }
        // Subspace positional embedding: Linear(randn(G, E/4)).
        let e = self.config.emsize;
        let q = e / 4;
        let r = torch_randn::randn(self.config.seed, g * q);
        let mut pe = vec![0f32; g * e];
        for gi in 0..g {
            for o in 0..e {
                let w = &self.pe_w[o * q..(o + 1) * q];
                let x = &r[gi * q..(gi + 1) * q];
                pe[gi * e + o] = self.pe_b[o] + w.iter().zip(x).map(|(a, b)| a * b).sum::<f32>();
            }
        }
        Encoded { groups: g, xin, yin, y_test_fill: y_fill, pe }
    }

    /// Token embeddings for rows `r0..r0+n` into `h` (n x T x E).
    ///
    /// Port of `tabpfn.architectures.base.encoders.LinearInputEncoderStep._transform` (x and y encoders) and
    /// the `x += embs[None, None]` of `PerFeatureTransformer.add_embeddings` (tabpfn 2.2.1).
    pub(super) fn embed_rows(&self, enc: &Encoded, r0: usize, n: usize, h: &mut [f32]) {
        let e = self.config.emsize;
        let k = 2 * self.config.features_per_group;
        let g = enc.groups;
        let t = g + 1;
        let n_train = enc.yin.len() / 2;
        for i in 0..n {
            let row = r0 + i;
            for gi in 0..g {
                let x = &enc.xin[(row * g + gi) * k..(row * g + gi + 1) * k];
                let dst = &mut h[(i * t + gi) * e..(i * t + gi + 1) * e];
                for (o, d) in dst.iter_mut().enumerate() {
                    let w = &self.enc_w[o * k..(o + 1) * k];
                    *d = w.iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + enc.pe[gi * e + o];
                }
            }
            let (yv, yn) = if row < n_train { (enc.yin[2 * row], enc.yin[2 * row + 1]) } else { (enc.y_test_fill, -2.0) };
            let dst = &mut h[(i * t + g) * e..(i * t + g + 1) * e];
            for (o, d) in dst.iter_mut().enumerate() {
                *d = self.y_b[o] + self.y_w[2 * o] * yv + self.y_w[2 * o + 1] * yn;
            }
        }
    }
}
