//! TabPFN v2 `PerFeatureTransformer` inference (tabpfn 2.2.1, "base" architecture), in f32.
//!
//! Port of `tabpfn.architectures.base.transformer.PerFeatureTransformer` (tabpfn 2.2.1; importable
//! under its deprecated alias `tabpfn.model.transformer`) at inference:
//! a config read from the checkpoint's `config` dict ([`config`]), weights looked up by
//! their official state-dict names ([`load`]), and a forward pass ([`forward`]) whose steps
//! are named like the official modules:
//!
//! 1. x encoder (remove empty features, NaN handling, train-only normalization, scaling by
//!    used features, `Linear(2*fpg -> E)`), y encoder (NaN handling, `Linear(2 -> E)`),
//!    "subspace" feature positional embedding from `torch.randn` (see [`crate::torch_randn`]) — [`encoder`];
//! 2. `nlayers` post-norm layers: feature attention, item attention (test rows attend to
//!    train rows through head 0's K/V), MLP — [`layer`], on the attention / layer-norm loops of [`kernels`];
//! 3. decoder on the target token of the test rows.
//!
//! Work layout: the train rows go through all layers once per call and leave, per layer and
//! token column, head 0's item-attention keys/values; test rows then run in chunks that only
//! compute what they need (no K/V for test rows, last layer only for the target token).
//! Token-wise linear maps run on [`crate::gemm`] (weights packed at load, one thread); attention,
//! layer norm and GELU are vectorizable loops compiled for AVX-512 or AVX2/FMA when the
//! CPU has them (run-time dispatch, same math). Memory: the train rows need about
//! `n_train * T * 5E` floats (T = feature groups + 1), test rows are processed in chunks
//! of at most 8192 tokens.

mod config;
mod encoder;
pub(crate) mod forward;
mod kernels;
mod layer;
pub(crate) mod load;

pub use config::TabPfnConfig;

use crate::error::Error;
use crate::gemm::PackedB;

/// Weights of one `PerFeatureEncoderLayer`, packed for [`gemm`] at load time.
struct Layer {
    /// `self_attn_between_features._w_qkv` (a (3E x E) out x in matrix): x -> [q|k|v].
    fa_qkv: PackedB,
    /// `self_attn_between_features._w_out` ((head*dim) x E, in x out).
    fa_out: PackedB,
    /// `self_attn_between_items._w_qkv`, split into the query rows (E x E) and the
    /// key/value rows (2E x E): test rows need only queries.
    ia_q: PackedB,
    ia_kv: PackedB,
    ia_out: PackedB,
    /// `mlp.linear1.weight` (hid x E), `mlp.linear2.weight` (E x hid).
    mlp1: PackedB,
    mlp2: PackedB,
}

/// A loaded TabPFN v2 regressor model.
pub struct TabPfnModel {
    /// The architecture read from the checkpoint's `config`.
    pub config: TabPfnConfig,
    /// `encoder.5.layer.weight` (E x 2*fpg).
    enc_w: Vec<f32>,
    /// `y_encoder.1.layer.weight` (E x 2) and bias (E).
    y_w: Vec<f32>,
    y_b: Vec<f32>,
    /// `feature_positional_embedding_embeddings` weight (E x E/4) and bias (E).
    pe_w: Vec<f32>,
    pe_b: Vec<f32>,
    layers: Vec<Layer>,
    /// `decoder_dict.standard.0` (hid x E, hid) and `.2` (nb x hid, nb).
    dec1_w: PackedB,
    dec1_b: Vec<f32>,
    dec2_w: PackedB,
    dec2_b: Vec<f32>,
    /// `criterion.borders` (nb + 1).
    borders: Vec<f32>,
}

fn corrupt(msg: impl Into<String>) -> Error {
    Error::corrupt(msg)
}

#[derive(Clone, Copy)]
struct Dims {
    e: usize,
    h: usize,
    d: usize,
    hid: usize,
    /// Tokens per row: feature groups + target.
    t: usize,
}

impl Dims {
    fn new(c: &TabPfnConfig, groups: usize) -> Dims {
        Dims { e: c.emsize, h: c.nhead, d: c.emsize / c.nhead, hid: c.emsize * c.nhid_factor, t: groups + 1 }
    }
}

impl TabPfnModel {
    /// `criterion.borders`: bucket edges in z-space, `num_buckets + 1` values.
    ///
    /// Counterpart: the `borders` buffer of the `FullSupportBarDistribution` criterion that
    /// `tabpfn.model_loading.load_model` loads from the `criterion.*` state-dict keys (tabpfn 2.2.1).
    pub fn borders(&self) -> &[f32] {
        &self.borders
    }

    /// Number of output buckets.
    ///
    /// Counterpart: `tabpfn.architectures.base.bar_distribution.BarDistribution.num_bars` (tabpfn 2.2.1).
    pub fn num_buckets(&self) -> usize {
        self.config.num_buckets
    }
}
