//! The TabPFN v2 `PerFeatureTransformer` (tabpfn 2.2.1, "base" architecture) on tch tensors:
//! the same computation as the pure-Rust [`crate::TabPfnModel`], on CPU or CUDA, batched,
//! with autograd.
//!
//! * [`load`]: [`TchModel::load`] / [`TchModel::from_bytes`] (the checkpoints the pure-Rust
//!   loader reads, validated by it), [`TchModel::new_random`] (fresh init for training),
//!   [`TchModel::named_tensors`] (the weights back out, in checkpoint order);
//! * [`encoder`]: x / y encoders and the "subspace" feature positional embedding;
//! * [`layer`]: one `PerFeatureEncoderLayer` (feature attention, item attention, MLP);
//! * [`forward`]: [`TchModel::forward_t`] (tensors, batch dimension, autograd),
//!   [`TchModel::forward`] (the slice API of [`crate::TabPfnModel::forward`]) and the
//!   [`crate::Forward`] backend for the regressor (members of equal shape batched).
//!
//! Every weight is a variable of [`TchModel::var_store`] named by its official state-dict
//! key (`transformer_encoder.layers.3.mlp.linear1.weight`, ...), with the official shape
//! (e.g. `_w_qkv` is `3 x nhead x d x emsize`); `criterion.*` tensors (the bucket borders and
//! the training-only `losses_per_bucket`) are kept as plain buffers outside the store.

mod encoder;
mod forward;
mod layer;
mod load;

use crate::TabPfnConfig;
use tch::{nn, Device, Tensor};

/// Handles of one layer's weights (shallow clones of the var-store variables: they share
/// storage, so an optimiser step on the store is seen here).
struct LayerW {
    /// `self_attn_between_features._w_qkv` (3, H, D, E) and `._w_out` (H, D, E).
    fa_qkv: Tensor,
    fa_out: Tensor,
    /// `self_attn_between_items._w_qkv` / `._w_out`.
    ia_qkv: Tensor,
    ia_out: Tensor,
    /// `mlp.linear1.weight` (hid, E), `mlp.linear2.weight` (E, hid).
    mlp1: Tensor,
    mlp2: Tensor,
}

struct Weights {
    /// `encoder.5.layer.weight` (E, 2 fpg).
    enc_w: Tensor,
    /// `y_encoder.1.layer.weight` (E, 2), `.bias` (E).
    y_w: Tensor,
    y_b: Tensor,
    /// `feature_positional_embedding_embeddings.weight` (E, E/4), `.bias` (E).
    pe_w: Tensor,
    pe_b: Tensor,
    layers: Vec<LayerW>,
    /// `decoder_dict.standard.0` (hid, E) / (hid), `.2` (nb, hid) / (nb).
    dec1_w: Tensor,
    dec1_b: Tensor,
    dec2_w: Tensor,
    dec2_b: Tensor,
}

/// The TabPFN v2 regressor transformer on libtorch (see the module docs).
pub struct TchModel {
    config: TabPfnConfig,
    device: Device,
    vs: nn::VarStore,
    w: Weights,
    /// Every state-dict key with its shape, in checkpoint order (model variables and
    /// `criterion.*` buffers interleaved as in the file).
    order: Vec<(String, Vec<usize>)>,
    /// `criterion.*` tensors (name, data), including `criterion.borders`.
    buffers: Vec<(String, Vec<f32>)>,
    /// `criterion.borders` (nb + 1), also in `buffers`.
    borders: Vec<f32>,
}

// SAFETY: `tch::Tensor` is `Send` but not `Sync` only because it is a raw handle; libtorch
// tensors may be read from several threads at once (concurrent forwards, with or without
// autograd, are supported by libtorch). Through `&TchModel` the weights are only read; they
// are modified only through `var_store_mut` (`&mut self`) or by an optimiser that the
// caller synchronises with its own forwards. Needed: `Forward: Send + Sync`, so that an
// `Arc<dyn Forward>` (an agent's regressor) can move between threads. The shared use this
// allows, concurrent forwards on one model from several threads, is exercised by
// tests/tch_parity.rs::shared_by_threads (bit-equal to the same forwards one at a time).
unsafe impl Sync for TchModel {}

impl TchModel {
    /// The architecture hyperparameters (what a checkpoint writer puts in the `config` dict
    /// together with the settings this crate requires; see [`TabPfnConfig`]).
    pub fn config(&self) -> &TabPfnConfig {
        &self.config
    }

    /// The device the weights live on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The weights: one trainable variable per official state-dict key (no `criterion.*`).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    /// The weights, mutably (e.g. `vs.load`, `vs.freeze`, `vs.set_kind`). Keep the variables'
    /// names and shapes: the model holds handles to them (changing the kind away from f32
    /// breaks [`forward`](Self::forward)).
    pub fn var_store_mut(&mut self) -> &mut nn::VarStore {
        &mut self.vs
    }

    /// `criterion.borders`: bucket edges in z-space, `num_buckets + 1` values.
    pub fn borders(&self) -> &[f32] {
        &self.borders
    }

    /// Replace `criterion.borders` (e.g. with borders fitted to a prior's targets before
    /// training). Must be `num_buckets + 1` finite, strictly increasing values.
    pub fn set_borders(&mut self, borders: Vec<f32>) -> crate::Result<()> {
        let nb = self.config.num_buckets;
        if borders.len() != nb + 1 {
            return Err(crate::Error::invalid(format!("set_borders: {} values, expected {}", borders.len(), nb + 1)));
        }
        if borders.iter().any(|b| !b.is_finite()) || borders.windows(2).any(|w| w[1] <= w[0]) {
            return Err(crate::Error::invalid("set_borders: borders must be finite and strictly increasing"));
        }
        for (name, data) in self.buffers.iter_mut() {
            if name == "criterion.borders" {
                data.clone_from(&borders);
            }
        }
        self.borders = borders;
        Ok(())
    }

    /// Number of output buckets.
    pub fn num_buckets(&self) -> usize {
        self.config.num_buckets
    }
}
