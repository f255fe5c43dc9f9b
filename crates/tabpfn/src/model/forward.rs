//! The forward pass: encoders, then the train rows through all layers once, then the test
//! rows in chunks through all layers, then the decoder on the test rows' target tokens.

use super::layer::{kv_block, lin, sub_rows, Workspace};
use super::{Dims, TabPfnModel};
use crate::error::{Error, Result};
use crate::gemm::Epilogue;
use crate::simd;

impl TabPfnModel {
    /// Floating-point operations (multiply and add counted separately) of the matrix
    /// products and attention of [`forward`](Self::forward) for this problem size, as this
    /// implementation computes them (no K/V for test rows, last layer only for the target
    /// token). For benchmark reports.
    pub fn forward_flops(&self, n_train: usize, n_test: usize, n_features: usize) -> f64 {
        forward_flops(&self.config, n_train, n_test, n_features)
    }

    /// Runs the model on one problem (the official `model(x, y)` with batch 1).
    ///
    /// `x_train`: `n_train x n_features` row-major (NaN/inf allowed), `y_train`: `n_train`,
    /// `x_test`: `n_test x n_features`. Returns the decoder logits, `n_test x num_buckets`
    /// row-major (before any softmax temperature).
    ///
    /// Port of `tabpfn.architectures.base.transformer.PerFeatureTransformer.forward` (tabpfn 2.2.1, inference,
    /// `only_return_standard_out=True`): encoders, `LayerStack.forward` over the `PerFeatureEncoderLayer`s,
    /// then `decoder_dict["standard"]` (Linear, GELU, Linear) on the test rows' target tokens.
    pub fn forward(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<Vec<f32>> {
        let n_train = y_train.len();
        let n_test = check_inputs(x_train, y_train, x_test, n_features)?;
        let nb = self.config.num_buckets;
        if n_test == 0 {
            return Ok(Vec::new());
        }
        let enc = self.encode_inputs(x_train, y_train, x_test, n_features);
        let dims = Dims::new(&self.config, enc.groups);
        // Train rows: full layers, keep head-0 item-attention K/V per layer.
        let kv_layer = dims.t * kv_block(n_train, dims.d);
        let mut kv0 = vec![0f32; self.config.nlayers * kv_layer];
        // (the train rows' item attention needs q/k/v of all train tokens at once)
        let mut ws = Workspace::new(&dims, n_train * dims.t, n_train, MLP_CHUNK);
        {
            let mut h = vec![0f32; n_train * dims.t * dims.e];
            self.embed_rows(&enc, 0, n_train, &mut h);
            for (l, layer) in self.layers.iter().enumerate() {
                let last = l + 1 == self.layers.len();
                let kv = &mut kv0[l * kv_layer..(l + 1) * kv_layer];
                self.train_layer(layer, &dims, n_train, &mut h, kv, &mut ws, last);
            }
        }
        // Test rows, in chunks of at most TOKEN_BUDGET tokens.
        let n_chunks = (n_test * dims.t).div_ceil(TOKEN_BUDGET).max(1);
        let rows_per_chunk = n_test.div_ceil(n_chunks);
        let mut out = vec![0f32; n_test * nb];
        // Test rows only ever hold one attention sub-chunk in the workspace (all tokens of a
        // row, or the target tokens only in the last layer's item attention).
        let sub_tokens = (rows_per_chunk.min(sub_rows(dims.t)) * dims.t).max(rows_per_chunk.min(sub_rows(1)));
        let mut ws = Workspace::new(&dims, sub_tokens, n_train, MLP_CHUNK);
        let mut h = vec![0f32; rows_per_chunk * dims.t * dims.e];
        let mut target = vec![0f32; rows_per_chunk * dims.e];
        let mut dec_hid = vec![0f32; rows_per_chunk * dims.hid];
        let mut r0 = 0;
        while r0 < n_test {
            let r = rows_per_chunk.min(n_test - r0);
            let h = &mut h[..r * dims.t * dims.e];
            self.embed_rows(&enc, n_train + r0, r, h);
            for (l, layer) in self.layers.iter().enumerate() {
                let last = l + 1 == self.layers.len();
                let kv = &kv0[l * kv_layer..(l + 1) * kv_layer];
                self.test_layer(layer, &dims, r, n_train, h, kv, &mut ws, last, &mut target[..r * dims.e]);
            }
            // Decoder on the target tokens.
            let hid = &mut dec_hid[..r * dims.hid];
            for i in 0..r {
                hid[i * dims.hid..(i + 1) * dims.hid].copy_from_slice(&self.dec1_b);
            }
            lin(hid, &target[..r * dims.e], r, &self.dec1_w, Epilogue::Add);
            simd::gelu(hid);
            let o = &mut out[r0 * nb..(r0 + r) * nb];
            for i in 0..r {
                o[i * nb..(i + 1) * nb].copy_from_slice(&self.dec2_b);
            }
            lin(o, hid, r, &self.dec2_w, Epilogue::Add);
            r0 += r;
        }
        Ok(out)
    }
}

/// Tokens per test chunk (bounds the workspace: about 5 E floats per token).
const TOKEN_BUDGET: usize = 8192;
/// Tokens per MLP sub-chunk: the hidden activations (252 x 4E floats, 0.8 MB for E=192)
/// stay in cache between the two GEMMs; a multiple of the GEMM's row strip.
const MLP_CHUNK: usize = 18 * crate::gemm::MR;

/// [`TabPfnModel::forward_flops`] for a config (also used by the libtorch backend's report).
pub(crate) fn forward_flops(c: &super::TabPfnConfig, n_train: usize, n_test: usize, n_features: usize) -> f64 {
    let (e, hid, nb, l) = (c.emsize as f64, (c.emsize * c.nhid_factor) as f64, c.num_buckets as f64, c.nlayers as f64);
    let t = (n_features.div_ceil(c.features_per_group) + 1) as f64;
    let (n, m) = (n_train as f64, n_test as f64);
    // Full layer for `rows` rows of t tokens, item attention over `keys` rows; `kv`
    // whether the rows' item-attention keys/values are computed.
    let full = |rows: f64, keys: f64, kv: bool| {
        let tok = rows * t;
        2.0 * tok * e * 3.0 * e
            + 4.0 * rows * t * t * e
            + 2.0 * tok * e * e
            + 2.0 * tok * e * e * if kv { 3.0 } else { 1.0 }
            + 4.0 * tok * keys * e
            + 2.0 * tok * e * e
            + 4.0 * tok * e * hid
    };
    let train =
        (l - 1.0) * full(n, n, true) + 2.0 * n * t * 3.0 * e * e + 4.0 * n * t * e + 2.0 * n * e * e + 4.0 * n * e * e;
    let test_last = 2.0 * m * t * 3.0 * e * e + 4.0 * m * t * e + 2.0 * m * e * e * 3.0 + 4.0 * m * n * e + 4.0 * m * e * hid;
    let decoder = 2.0 * m * e * hid + 2.0 * m * hid * nb;
    train + (l - 1.0) * full(m, n, false) + test_last + decoder
}

/// The input checks of [`TabPfnModel::forward`], shared with the libtorch forward (same
/// messages); returns the number of test rows.
pub(crate) fn check_inputs(x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<usize> {
    let n_train = y_train.len();
    if n_features == 0 {
        return Err(Error::dim("TabPFN forward: n_features must be at least 1"));
    }
    if n_train == 0 {
        return Err(Error::dim("TabPFN forward: at least one training row is required"));
    }
    if n_train.checked_mul(n_features) != Some(x_train.len()) {
        return Err(Error::dim(format!(
            "TabPFN forward: x_train has {} values, expected n_train {} x n_features {}",
            x_train.len(),
            n_train,
            n_features
        )));
    }
    if !x_test.len().is_multiple_of(n_features) {
        return Err(Error::dim(format!(
            "TabPFN forward: x_test has {} values, not a multiple of n_features {}",
            x_test.len(),
            n_features
        )));
    }
    Ok(x_test.len() / n_features)
}
