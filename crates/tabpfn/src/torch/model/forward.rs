//! The forward pass on tensors ([`TchModel::forward_t`]), the slice API of
//! [`crate::TabPfnModel::forward`] ([`TchModel::forward`]) and the regressor backend.

use super::TchModel;
use crate::error::Result;
use crate::regressor::{Forward, ForwardInput};
use tch::{Device, Kind, Tensor};

fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view(-1);
    Vec::<f32>::try_from(&t).expect("f32 tensor")
}

impl TchModel {
    /// The forward on tensors, with autograd (call it inside `tch::no_grad` for inference):
    /// `x_train [B, N, F]`, `y_train [B, N]`, `x_test [B, M, F]` (f32; NaN / inf allowed
    /// in x and y like [`forward`](Self::forward); N >= 1, M >= 1, F >= 1; moved to the
    /// model's device if needed) -> decoder logits `[B, M, num_buckets]` (before any softmax
    /// temperature). The B problems are independent (batch = several datasets of the same
    /// shape); each gives what [`forward`](Self::forward) gives for it alone.
    ///
    /// Port of `PerFeatureTransformer.forward` (tabpfn 2.2.1, `only_return_standard_out=True`,
    /// `single_eval_pos = N`).
    pub fn forward_t(&self, x_train: &Tensor, y_train: &Tensor, x_test: &Tensor) -> Tensor {
        let dev = self.device;
        let (x_train, y_train, x_test) = (
            x_train.to_device(dev).to_kind(Kind::Float),
            y_train.to_device(dev).to_kind(Kind::Float),
            x_test.to_device(dev).to_kind(Kind::Float),
        );
        let n = y_train.size()[1];
        let m = x_test.size()[1];
        let mut h = self.encode(&x_train, &y_train, &x_test);
        for w in &self.w.layers {
            h = self.layer(w, &h, n);
        }
        let t = h.size()[2];
        let target = h.narrow(1, n, m).select(2, t - 1); // [B, M, E]
        target.linear(&self.w.dec1_w, Some(&self.w.dec1_b)).gelu("none").linear(&self.w.dec2_w, Some(&self.w.dec2_b))
    }

    /// Runs the model on one problem, exactly the input/output layout and semantics of
    /// [`crate::TabPfnModel::forward`]: `x_train` `n_train x n_features` row-major (NaN/inf
    /// allowed), `y_train` `n_train`, `x_test` `n_test x n_features`; returns the logits
    /// `n_test x num_buckets` row-major. No autograd.
    pub fn forward(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<Vec<f32>> {
        let n_test = crate::model::forward::check_inputs(x_train, y_train, x_test, n_features)?;
        if n_test == 0 {
            return Ok(Vec::new());
        }
        let out = self.forward_many(&[ForwardInput { x_train, y_train, x_test, n_features }])?;
        Ok(out.into_iter().next().unwrap_or_default())
    }

    /// Several problems; those of equal `(n_train, n_test, n_features)` run as one batch of
    /// [`forward_t`](Self::forward_t). One result per input, in order.
    pub fn forward_many(&self, inputs: &[ForwardInput<'_>]) -> Result<Vec<Vec<f32>>> {
        let mut out: Vec<Option<Vec<f32>>> = vec![None; inputs.len()];
        let mut shapes = Vec::with_capacity(inputs.len());
        for p in inputs {
            let m = crate::model::forward::check_inputs(p.x_train, p.y_train, p.x_test, p.n_features)?;
            shapes.push((p.y_train.len(), m, p.n_features));
        }
        for i in 0..inputs.len() {
            if out[i].is_some() {
                continue;
            }
            let (n, m, f) = shapes[i];
            if m == 0 {
                out[i] = Some(Vec::new());
                continue;
            }
            let group: Vec<usize> = (i..inputs.len()).filter(|&j| out[j].is_none() && shapes[j] == shapes[i]).collect();
            let b = group.len() as i64;
            // 0: x_train, 1: y_train, 2: x_test of every problem of the group, stacked.
            let cat = |which: u8| -> Tensor {
                let get = |p: &ForwardInput<'_>| -> usize {
                    match which {
                        0 => p.x_train.len(),
                        1 => p.y_train.len(),
                        _ => p.x_test.len(),
                    }
                };
                let mut v = Vec::with_capacity(group.len() * get(&inputs[i]));
                for &j in &group {
                    let p = &inputs[j];
                    v.extend_from_slice(match which {
                        0 => p.x_train,
                        1 => p.y_train,
                        _ => p.x_test,
                    });
                }
                Tensor::from_slice(&v)
            };
            let xtr = cat(0).view([b, n as i64, f as i64]);
            let ytr = cat(1).view([b, n as i64]);
            let xte = cat(2).view([b, m as i64, f as i64]);
            let logits = tch::no_grad(|| self.forward_t(&xtr, &ytr, &xte));
            let all = to_vec(&logits);
            let per = m * self.config.num_buckets;
            for (k, &j) in group.iter().enumerate() {
                out[j] = Some(all[k * per..(k + 1) * per].to_vec());
            }
        }
        Ok(out.into_iter().map(|o| o.unwrap_or_default()).collect())
    }

    /// Floating-point operations of the pure-Rust forward for this problem size (see
    /// [`crate::TabPfnModel::forward_flops`]; this backend computes somewhat more: K/V and
    /// all tokens for every row and layer).
    pub fn forward_flops(&self, n_train: usize, n_test: usize, n_features: usize) -> f64 {
        crate::model::forward::forward_flops(&self.config, n_train, n_test, n_features)
    }
}

impl Forward for TchModel {
    fn forward(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<Vec<f32>> {
        TchModel::forward(self, x_train, y_train, x_test, n_features)
    }
    fn borders(&self) -> &[f32] {
        TchModel::borders(self)
    }
    fn num_buckets(&self) -> usize {
        TchModel::num_buckets(self)
    }
    fn forward_flops(&self, n_train: usize, n_test: usize, n_features: usize) -> f64 {
        TchModel::forward_flops(self, n_train, n_test, n_features)
    }
    fn forward_many(&self, inputs: &[ForwardInput<'_>]) -> Result<Vec<Vec<f32>>> {
        TchModel::forward_many(self, inputs)
    }
    fn prefers_batches(&self) -> bool {
        true
    }
}
