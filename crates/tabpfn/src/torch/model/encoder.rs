//! The input encoders on tensors, batched: x encoder (remove empty features, NaN handling,
//! train-only normalisation, scaling by used features, `Linear(2*fpg -> E)`), y encoder (NaN
//! handling, `Linear(2 -> E)`), and the "subspace" feature positional embedding. Same steps
//! and the same f32/f64 choices as the pure-Rust `model::encoder` (see there for the
//! official functions each step reproduces).

use super::TchModel;
use crate::torch_randn;
use tch::{Kind, Tensor};

/// `NanHandlingEncoderStep`'s indicator: NaN -2, +inf 2, -inf 4, else 0.
fn nan_indicator(x: &Tensor) -> Tensor {
    x.isnan().to_kind(Kind::Float) * -2.0 + x.isposinf().to_kind(Kind::Float) * 2.0 + x.isneginf().to_kind(Kind::Float) * 4.0
}

/// Mean over the finite values along `dim` (0 if none), accumulated in f64, as f32;
/// the dimension is kept.
fn finite_mean(x: &Tensor, dim: i64) -> Tensor {
    let fin = x.isfinite();
    let n = fin.sum_dim_intlist(dim, true, Kind::Double).clamp_min(1.0);
    let s = x.masked_fill(&fin.logical_not(), 0.0).sum_dim_intlist(dim, true, Kind::Double);
    (s / n).to_kind(Kind::Float)
}

impl TchModel {
    /// Token embeddings `[B, S, T, E]` (S = N train + M test rows, T = groups + 1, the
    /// target token last) of `x_train [B, N, F]`, `y_train [B, N]`, `x_test [B, M, F]`.
    pub(super) fn encode(&self, x_train: &Tensor, y_train: &Tensor, x_test: &Tensor) -> Tensor {
        let c = &self.config;
        let fpg = c.features_per_group as i64;
        let (b, n, f) = x_train.size3().expect("x_train [B, N, F]");
        let m = x_test.size()[1];
        let s = n + m;
        let g = (f + fpg - 1) / fpg;
        let dev = x_train.device();
        let mut x = Tensor::cat(&[x_train, x_test], 1);
        if g * fpg > f {
            x = Tensor::cat(&[x, Tensor::zeros([b, s, g * fpg - f], (Kind::Float, dev))], 2);
        }
        let x = x.view([b, s, g, fpg]);
        // Step 0: per group, the columns that are not constant over all rows (NaN != NaN)
        // to the front (stable), the others zeroed.
        let nonconst = x.ne_tensor(&x.narrow(1, 0, 1)).any_dim(1, false); // [B, G, fpg]
        let order = nonconst.logical_not().to_kind(Kind::Int64).argsort_stable(true, -1, false);
        let keep = nonconst.gather(2, &order, false);
        let x = x.gather(3, &order.unsqueeze(1).expand([b, s, g, fpg], false), false);
        let x = x.masked_fill(&keep.logical_not().unsqueeze(1), 0.0);
        // Step 1: NaN indicators, non-finite values filled with the finite train mean.
        let ind = nan_indicator(&x);
        let fill = finite_mean(&x.narrow(1, 0, n), 1); // [B, 1, G, fpg]
        let x = x.where_self(&x.isfinite(), &fill);
        // Step 3: normalise with the train mean / std (ddof 1), clip to +-100.
        let xt = x.narrow(1, 0, n).to_kind(Kind::Double);
        let mean = xt.mean_dim(1, true, Kind::Double);
        let var = (&xt - &mean).square().sum_dim_intlist(1, true, Kind::Double) / ((n - 1).max(1) as f64);
        let std = var.sqrt().to_kind(Kind::Float);
        let std = if n == 1 { std.ones_like() } else { std.masked_fill(&std.eq(0.0), 1.0) };
        let x = ((x - mean.to_kind(Kind::Float)) / (std + 1e-16)).clamp(-100.0, 100.0);
        // Step 4: scale by sqrt(fpg / used), used = normalised columns not constant over all rows.
        let used = x.ne_tensor(&x.narrow(1, 0, 1)).any_dim(1, false).sum_dim_intlist(-1, false, Kind::Float);
        let scale = (used.clamp_min(1.0).reciprocal() * fpg as f64).sqrt(); // [B, G]
        let x = x * scale.view([b, 1, g, 1]);
        let xin = Tensor::cat(&[x, ind], 3); // [B, S, G, 2 fpg]
        let ex = xin.matmul(&self.w.enc_w.tr()) + self.positional_embedding(g as usize);
        // y encoder: non-finite train targets filled with their finite mean; test rows get
        // that mean with the NaN indicator.
        let yfill = finite_mean(y_train, 1); // [B, 1]
        let ytr = y_train.where_self(&y_train.isfinite(), &yfill);
        let yv = Tensor::cat(&[ytr, yfill.expand([b, m], false)], 1);
        let yi = Tensor::cat(&[nan_indicator(y_train), Tensor::full([b, m], -2.0, (Kind::Float, dev))], 1);
        let yin = Tensor::stack(&[yv, yi], 2); // [B, S, 2]
        let ey = yin.linear(&self.w.y_w, Some(&self.w.y_b)).unsqueeze(2);
        Tensor::cat(&[ex, ey], 2)
    }

    /// `Linear(randn(G, E/4))` with `torch.randn` under `manual_seed(config.seed)` (this
    /// crate's port of torch's CPU generator, so it is the same on every device): `[G, E]`.
    fn positional_embedding(&self, g: usize) -> Tensor {
        let q = self.config.emsize / 4;
        let r = torch_randn::randn(self.config.seed, g * q);
        let r = Tensor::from_slice(&r).view([g as i64, q as i64]).to_device(self.device);
        r.linear(&self.w.pe_w, Some(&self.w.pe_b))
    }
}
