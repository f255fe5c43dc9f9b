//! TabPFN v2 `PerFeatureTransformer` inference (tabpfn 2.2.1, "base" architecture), in f32.
//!
//! Layout follows the spec (`shared/docs/tabpfn-v2-spec.md` §1-2): a config read from the
//! checkpoint's `config` dict, weights looked up by their official state-dict names, and a
//! forward pass whose steps are named like the official modules:
//!
//! 1. x encoder (remove empty features, NaN handling, train-only normalization, scaling by
//!    used features, `Linear(2*fpg -> E)`), y encoder (NaN handling, `Linear(2 -> E)`),
//!    "subspace" feature positional embedding from `torch.randn` (see [`super::torch_randn`]);
//! 2. `nlayers` post-norm layers: feature attention, item attention (test rows attend to
//!    train rows through head 0's K/V), MLP;
//! 3. decoder on the target token of the test rows.
//!
//! Work layout: the train rows go through all layers once per call and leave, per layer and
//! token column, head 0's item-attention keys/values; test rows then run in chunks that only
//! compute what they need (no K/V for test rows, last layer only for the target token).
//! Token-wise linear maps run on [`super::gemm`] (weights packed at load, one thread); attention,
//! layer norm and GELU are vectorizable loops compiled for AVX-512 or AVX2/FMA when the
//! CPU has them (run-time dispatch, same math). Memory: the train rows need about
//! `n_train * T * 5E` floats (T = feature groups + 1), test rows are processed in chunks
//! of at most 8192 tokens.

use super::checkpoint::Checkpoint;
use super::gemm::{gemm, Epilogue, PackedB};
use super::pickle::{Id, Node};
use super::torch_randn;
use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::Path;

/// The architecture hyperparameters used at inference, read from the checkpoint's
/// `config` dict (missing keys take the `ModelConfig` defaults of tabpfn 2.2.1).
#[derive(Clone, Debug, PartialEq)]
pub struct TabPfnConfig {
    /// Embedding size E (192 for the released v2 models).
    pub emsize: usize,
    /// Attention heads (head size E / nhead).
    pub nhead: usize,
    /// Number of transformer layers.
    pub nlayers: usize,
    /// MLP / decoder hidden size = nhid_factor * E.
    pub nhid_factor: usize,
    /// Features per token (2).
    pub features_per_group: usize,
    /// Number of bar-distribution buckets (= decoder outputs).
    pub num_buckets: usize,
    /// Seed of the feature positional embedding RNG (`torch.manual_seed(seed)`).
    pub seed: u64,
}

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

/// Reads the config dict. Unknown keys are ignored (as the official `parse_config` does);
/// settings this implementation does not support are refused.
fn parse_config(ck: &Checkpoint, cfg: Id) -> Result<TabPfnConfig> {
    let p = &ck.pickle;
    let pairs = p.dict(cfg).ok_or_else(|| corrupt("checkpoint 'config' is not a dict"))?;
    let mut map: HashMap<&str, &Node> = HashMap::new();
    for &(k, v) in pairs {
        if let Some(k) = p.str(k) {
            map.insert(k, p.node(v));
        }
    }
    let int = |key: &str, default: Option<i64>| -> Result<i64> {
        match map.get(key) {
            Some(Node::Int(i)) => Ok(*i),
            Some(Node::Bool(b)) => Ok(*b as i64),
            Some(other) => Err(corrupt(format!("config '{key}' is a {}, expected an int", super::pickle::kind(other)))),
            None => default.ok_or_else(|| corrupt(format!("config has no '{key}'"))),
        }
    };
    let pos = |key: &str, default: Option<i64>, max: i64| -> Result<usize> {
        let v = int(key, default)?;
        if v < 1 || v > max {
            return Err(corrupt(format!("config '{key}' = {v} is out of range 1..={max}")));
        }
        Ok(v as usize)
    };
    let flag = |key: &str, default: bool| -> Result<bool> {
        match map.get(key) {
            None | Some(Node::None) => Ok(default),
            Some(Node::Bool(b)) => Ok(*b),
            Some(Node::Int(i)) => Ok(*i != 0),
            Some(other) => Err(corrupt(format!("config '{key}' is a {}, expected a bool", super::pickle::kind(other)))),
        }
    };
    let string = |key: &str, default: &str| -> Result<String> {
        match map.get(key) {
            None => Ok(default.to_owned()),
            Some(Node::Str(s)) => Ok(s.clone()),
            Some(other) => Err(corrupt(format!("config '{key}' is a {}, expected a str", super::pickle::kind(other)))),
        }
    };
    let require = |key: &str, default: bool, want: bool| -> Result<()> {
        if flag(key, default)? != want {
            return Err(corrupt(format!("unsupported checkpoint: config '{key}' must be {want}")));
        }
        Ok(())
    };
    let max_classes = int("max_num_classes", None)?;
    if max_classes != 0 {
        return Err(corrupt(format!(
            "checkpoint is a classifier (max_num_classes = {max_classes}); a regressor (0) is required"
        )));
    }
    let emsize = pos("emsize", Some(192), 8192)?;
    let nhead = pos("nhead", Some(6), 1024)?;
    let features_per_group = pos("features_per_group", Some(2), 64)?;
    if emsize % nhead != 0 || emsize % 4 != 0 {
        return Err(corrupt(format!("config emsize {emsize} must be divisible by nhead {nhead} and by 4")));
    }
    let fpe = string("feature_positional_embedding", "subspace")?;
    if fpe != "subspace" {
        return Err(corrupt(format!("unsupported feature_positional_embedding '{fpe}' (only 'subspace')")));
    }
    require("multiquery_item_attention", false, false)?;
    require("multiquery_item_attention_for_test_set", true, true)?;
    require("nan_handling_enabled", true, true)?;
    require("nan_handling_y_encoder", true, true)?;
    require("normalize_by_used_features", true, true)?;
    require("normalize_on_train_only", true, true)?;
    require("normalize_x", true, true)?;
    require("normalize_to_ranking", false, false)?;
    require("remove_outliers", false, false)?;
    require("remove_empty_features", true, true)?;
    require("use_separate_decoder", false, false)?;
    require("encoder_use_bias", false, false)?;
    require("remove_duplicate_features", false, false)?;
    for bad_key in ["canonical_y_encoder", "bias", "two_sets_of_queries"] {
        require(bad_key, false, false)?;
    }
    for (key, want) in [("item_attention_type", "full"), ("feature_attention_type", "full")] {
        let v = string(key, want)?;
        if v != want {
            return Err(corrupt(format!("unsupported config {key} = '{v}'")));
        }
    }
    if let Some(n) = map.get("dag_pos_enc_dim") {
        if !matches!(n, Node::None | Node::Int(0)) {
            return Err(corrupt("unsupported config: dag_pos_enc_dim is set"));
        }
    }
    let seed = int("seed", Some(0))?;
    Ok(TabPfnConfig {
        emsize,
        nhead,
        nlayers: pos("nlayers", Some(12), 1024)?,
        nhid_factor: pos("nhid_factor", Some(4), 64)?,
        features_per_group,
        num_buckets: pos("num_buckets", None, 1 << 24)?,
        seed: seed as u64,
    })
}

impl TabPfnModel {
    /// Loads a checkpoint file. Errors: `TFMS3_NOT_FOUND` if the file does not exist,
    /// `TFMS3_IO_ERROR` if it cannot be read, `TFMS3_CORRUPT_FILE` if it is not a valid
    /// TabPFN v2 regressor checkpoint.
    pub fn load(path: &Path) -> Result<TabPfnModel> {
        let bytes = std::fs::read(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                Error::not_found(format!("TabPFN checkpoint '{}' not found", path.display()))
            } else {
                Error::io(format!("cannot read TabPFN checkpoint '{}': {e}", path.display()))
            }
        })?;
        Self::from_bytes(&bytes).map_err(|e| Error::new(e.status, format!("{}: {}", path.display(), e.message)))
    }

    /// Parses a checkpoint held in memory (see [`TabPfnModel::load`]).
    pub fn from_bytes(bytes: &[u8]) -> Result<TabPfnModel> {
        let ck = Checkpoint::parse(bytes)?;
        let p = &ck.pickle;
        if p.dict(p.root).is_none() {
            return Err(corrupt("checkpoint root object is not a dict"));
        }
        if let Some(a) = p.get(p.root, "architecture_name") {
            if p.str(a) != Some("base") {
                return Err(corrupt("unsupported architecture_name (only 'base')"));
            }
        }
        let cfg_id = p.get(p.root, "config").ok_or_else(|| corrupt("checkpoint has no 'config'"))?;
        let sd_id = p.get(p.root, "state_dict").ok_or_else(|| corrupt("checkpoint has no 'state_dict'"))?;
        let config = parse_config(&ck, cfg_id)?;
        let sd = p.dict(sd_id).ok_or_else(|| corrupt("checkpoint 'state_dict' is not a dict"))?;
        let mut tensors: HashMap<String, Id> = HashMap::new();
        for &(k, v) in sd {
            let name = p.str(k).ok_or_else(|| corrupt("state_dict key is not a string"))?;
            tensors.insert(name.to_owned(), v);
        }
        let mut used = 0usize;
        let mut take = |name: &str, shape: &[usize]| -> Result<Vec<f32>> {
            let id = *tensors.get(name).ok_or_else(|| corrupt(format!("state_dict has no '{name}'")))?;
            let t = ck.tensor_ref(id, name)?;
            let got: Vec<u64> = t.size.clone();
            if got.len() != shape.len() || got.iter().zip(shape).any(|(&a, &b)| a != b as u64) {
                return Err(corrupt(format!("state_dict '{name}' has shape {got:?}, expected {shape:?}")));
            }
            used += 1;
            ck.tensor_f32(t, name)
        };
        let e = config.emsize;
        let hid = e * config.nhid_factor;
        let (h, d) = (config.nhead, e / config.nhead);
        let nb = config.num_buckets;
        let fpg = config.features_per_group;
        let enc_w = take("encoder.5.layer.weight", &[e, 2 * fpg])?;
        let y_w = take("y_encoder.1.layer.weight", &[e, 2])?;
        let y_b = take("y_encoder.1.layer.bias", &[e])?;
        let pe_w = take("feature_positional_embedding_embeddings.weight", &[e, e / 4])?;
        let pe_b = take("feature_positional_embedding_embeddings.bias", &[e])?;
        let mut layers = Vec::with_capacity(config.nlayers);
        for l in 0..config.nlayers {
            let pre = format!("transformer_encoder.layers.{l}.");
            let ia_qkv = take(&format!("{pre}self_attn_between_items._w_qkv"), &[3, h, d, e])?;
            layers.push(Layer {
                fa_qkv: PackedB::linear(&take(&format!("{pre}self_attn_between_features._w_qkv"), &[3, h, d, e])?, 3 * e, e),
                fa_out: PackedB::in_out(&take(&format!("{pre}self_attn_between_features._w_out"), &[h, d, e])?, e, e),
                ia_q: PackedB::linear(&ia_qkv[..e * e], e, e),
                ia_kv: PackedB::linear(&ia_qkv[e * e..], 2 * e, e),
                ia_out: PackedB::in_out(&take(&format!("{pre}self_attn_between_items._w_out"), &[h, d, e])?, e, e),
                mlp1: PackedB::linear(&take(&format!("{pre}mlp.linear1.weight"), &[hid, e])?, hid, e),
                mlp2: PackedB::linear(&take(&format!("{pre}mlp.linear2.weight"), &[e, hid])?, e, hid),
            });
        }
        let dec1_w = PackedB::linear(&take("decoder_dict.standard.0.weight", &[hid, e])?, hid, e);
        let dec1_b = take("decoder_dict.standard.0.bias", &[hid])?;
        let dec2_w = PackedB::linear(&take("decoder_dict.standard.2.weight", &[nb, hid])?, nb, hid);
        let dec2_b = take("decoder_dict.standard.2.bias", &[nb])?;
        let borders = take("criterion.borders", &[nb + 1])?;
        // Strict like `load_state_dict`: every model key must be consumed (criterion.* keys
        // other than borders, e.g. losses_per_bucket, are training-only).
        let extra: Vec<&String> = tensors.keys().filter(|k| !k.starts_with("criterion.")).collect();
        let n_model = tensors.len() - tensors.keys().filter(|k| k.starts_with("criterion.")).count();
        if n_model + 1 != used {
            let mut unexpected: Vec<&&String> = extra
                .iter()
                .filter(|k| {
                    !(k.starts_with("encoder.5.")
                        || k.starts_with("y_encoder.1.")
                        || k.starts_with("feature_positional_embedding_embeddings.")
                        || k.starts_with("decoder_dict.standard.")
                        || k.starts_with("transformer_encoder.layers."))
                })
                .collect();
            unexpected.sort();
            return Err(corrupt(format!(
                "state_dict has {n_model} model tensors but the config needs {} (unexpected keys: {:?}; \
                 is nlayers right?)",
                used - 1,
                unexpected.iter().take(5).collect::<Vec<_>>()
            )));
        }
        if borders.iter().any(|b| !b.is_finite()) || borders.windows(2).any(|w| w[1] <= w[0]) {
            return Err(corrupt("criterion.borders must be finite and strictly increasing"));
        }
        Ok(TabPfnModel { config, enc_w, y_w, y_b, pe_w, pe_b, layers, dec1_w, dec1_b, dec2_w, dec2_b, borders })
    }

    /// `criterion.borders`: bucket edges in z-space, `num_buckets + 1` values.
    pub fn borders(&self) -> &[f32] {
        &self.borders
    }

    /// Number of output buckets.
    pub fn num_buckets(&self) -> usize {
        self.config.num_buckets
    }

    /// Floating-point operations (multiply and add counted separately) of the matrix
    /// products and attention of [`forward`](Self::forward) for this problem size, as this
    /// implementation computes them (no K/V for test rows, last layer only for the target
    /// token). For benchmark reports.
    pub fn forward_flops(&self, n_train: usize, n_test: usize, n_features: usize) -> f64 {
        let c = &self.config;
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

    /// Runs the model on one problem (the official `model(x, y)` with batch 1).
    ///
    /// `x_train`: `n_train x n_features` row-major (NaN/inf allowed), `y_train`: `n_train`,
    /// `x_test`: `n_test x n_features`. Returns the decoder logits, `n_test x num_buckets`
    /// row-major (before any softmax temperature).
    pub fn forward(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], n_features: usize) -> Result<Vec<f32>> {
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
        if x_test.len() % n_features != 0 {
            return Err(Error::dim(format!(
                "TabPFN forward: x_test has {} values, not a multiple of n_features {}",
                x_test.len(),
                n_features
            )));
        }
        let n_test = x_test.len() / n_features;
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
            kernels::gelu(hid);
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
const MLP_CHUNK: usize = 18 * super::gemm::MR;
/// Tokens per attention sub-chunk (its q/k/v and outputs stay in the L2 cache).
const SUB_TOKENS: usize = 384;

/// Rows per attention sub-chunk for rows of `t` tokens: about [`SUB_TOKENS`] tokens, and a
/// whole number of the GEMM's row strips when that is possible.
fn sub_rows(t: usize) -> usize {
    let mr = super::gemm::MR;
    let (mut a, mut b) = (t, mr);
    while b != 0 {
        (a, b) = (b, a % b);
    }
    let base = mr / a; // rows per whole number of strips
    let r = (SUB_TOKENS / t).max(1);
    if r >= base {
        r / base * base
    } else {
        r
    }
}

#[derive(Clone, Copy)]
pub(crate) struct Dims {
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

/// Scratch buffers reused by every layer.
struct Workspace {
    qkv: Vec<f32>,
    att: Vec<f32>,
    hid: Vec<f32>,
    scores: Vec<f32>,
}

/// Floats per token column of the stored head-0 item-attention K/V of `n` train rows:
/// the keys transposed (D x n), then the values (n x D).
fn kv_block(n: usize, d: usize) -> usize {
    2 * n * d
}

/// Stores head 0's keys/values of `n` train tokens (token `u` at `src[u*stride..]`, key at
/// `k_off`, value at `v_off`) in the [`kv_block`] layout.
fn store_kv0(dst: &mut [f32], src: &[f32], n: usize, stride: usize, k_off: usize, v_off: usize, d: usize) {
    let (kt, v) = dst[..2 * n * d].split_at_mut(n * d);
    for u in 0..n {
        let row = &src[u * stride..];
        for dd in 0..d {
            kt[dd * n + u] = row[k_off + dd];
        }
        v[u * d..(u + 1) * d].copy_from_slice(&row[v_off..v_off + d]);
    }
}

impl Workspace {
    /// Buffers for products over `tokens` tokens at a time, attention over `keys` keys and
    /// MLP sub-chunks of `budget` tokens.
    fn new(d: &Dims, tokens: usize, keys: usize, budget: usize) -> Workspace {
        Workspace {
            qkv: vec![0f32; tokens * 3 * d.e],
            att: vec![0f32; tokens * d.e],
            hid: vec![0f32; budget.max(d.t).min(tokens.max(1)) * d.hid],
            scores: vec![0f32; keys.max(d.t) + 16],
        }
    }
}

/// Encoder outputs that depend on all rows: per row and group the `2*fpg` linear-layer
/// inputs (values then NaN indicators), plus the y inputs.
struct Encoded {
    groups: usize,
    /// (S x G x 2fpg)
    xin: Vec<f32>,
    /// (n_train x 2): filled y and NaN indicator.
    yin: Vec<f32>,
    /// Filled value for test rows (mean of finite train y).
    y_test_fill: f32,
    /// Positional embedding per group (G x E).
    pe: Vec<f32>,
}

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
fn finite_mean(vals: impl Iterator<Item = f32>) -> f32 {
    let (mut s, mut n) = (0f64, 0usize);
    for v in vals.filter(|v| v.is_finite()) {
        s += v as f64;
        n += 1;
    }
    (s / n.max(1) as f64) as f32
}

impl TabPfnModel {
    fn encode_inputs(&self, x_train: &[f32], y_train: &[f32], x_test: &[f32], f: usize) -> Encoded {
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
    fn embed_rows(&self, enc: &Encoded, r0: usize, n: usize, h: &mut [f32]) {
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
                for o in 0..e {
                    let w = &self.enc_w[o * k..(o + 1) * k];
                    dst[o] = w.iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + enc.pe[gi * e + o];
                }
            }
            let (yv, yn) = if row < n_train { (enc.yin[2 * row], enc.yin[2 * row + 1]) } else { (enc.y_test_fill, -2.0) };
            let dst = &mut h[(i * t + g) * e..(i * t + g + 1) * e];
            for o in 0..e {
                dst[o] = self.y_b[o] + self.y_w[2 * o] * yv + self.y_w[2 * o + 1] * yn;
            }
        }
    }

    /// One layer for the train rows. Stores head 0's item-attention K/V of every token
    /// column into `kv` (T x n x [k(D), v(D)]). In the last layer only that is computed.
    #[allow(clippy::too_many_arguments)]
    fn train_layer(&self, w: &Layer, dm: &Dims, n: usize, h: &mut [f32], kv: &mut [f32], ws: &mut Workspace, last: bool) {
        let Dims { e, d, t, .. } = *dm;
        let tok = n * t;
        if last {
            // Test rows only read the target column's K/V of the last layer.
            feature_attention(w, dm, n, h, ws, true);
            let kvt = &mut ws.qkv[..n * 2 * e];
            lin(kvt, &h[..n * e], n, &w.ia_kv, Epilogue::Store);
            let kb = kv_block(n, d);
            store_kv0(&mut kv[(t - 1) * kb..t * kb], kvt, n, 2 * e, 0, e, d);
            return;
        }
        feature_attention(w, dm, n, h, ws, false);
        // Item attention: Q, K, V for all train tokens.
        let qkv = &mut ws.qkv[..tok * 3 * e];
        gemm(qkv, 3 * e, h, e, tok, &w.ia_q, Epilogue::Store);
        gemm(&mut qkv[e..], 3 * e, h, e, tok, &w.ia_kv, Epilogue::Store);
        let kb = kv_block(n, d);
        for col in 0..t {
            store_kv0(&mut kv[col * kb..(col + 1) * kb], &qkv[col * 3 * e..], n, t * 3 * e, e, 2 * e, d);
        }
        let att = &mut ws.att[..tok * e];
        kernels::item_attention_train(qkv, att, dm, n, &mut ws.scores);
        lin(h, att, tok, &w.ia_out, Epilogue::Add);
        kernels::layer_norm(h, e);
        mlp(w, dm, tok, h, &mut ws.hid);
    }

    /// One layer for a chunk of `r` test rows, attending to the train K/V in `kv`.
    /// In the last layer only the target token is computed and written to `target`.
    #[allow(clippy::too_many_arguments)]
    fn test_layer(
        &self,
        w: &Layer,
        dm: &Dims,
        r: usize,
        n_train: usize,
        h: &mut [f32],
        kv: &[f32],
        ws: &mut Workspace,
        last: bool,
        target: &mut [f32],
    ) {
        let Dims { e, t, .. } = *dm;
        let tok = r * t;
        feature_attention(w, dm, r, h, ws, last);
        if last {
            // h now holds the target tokens only: r x E, contiguous.
            let hh = &mut h[..r * e];
            item_attention_test_block(w, dm, r, 1, t - 1, n_train, hh, kv, ws);
            mlp(w, dm, r, hh, &mut ws.hid);
            target.copy_from_slice(hh);
            return;
        }
        item_attention_test_block(w, dm, r, t, 0, n_train, h, kv, ws);
        mlp(w, dm, tok, h, &mut ws.hid);
    }
}

/// `h = LN(h + FeatAttn(h))` for `rows` rows of T tokens. With `target_only`, only the
/// target token of each row is updated and the result is compacted to the front of `h`
/// (rows x E).
fn feature_attention(w: &Layer, dm: &Dims, rows: usize, h: &mut [f32], ws: &mut Workspace, target_only: bool) {
    let Dims { e, t, .. } = *dm;
    // Sub-chunks of rows keep q/k/v, the attention output and the weights in cache.
    let sub = sub_rows(t);
    let mut r0 = 0;
    while r0 < rows {
        let nr = sub.min(rows - r0);
        let tok = nr * t;
        let qkv = &mut ws.qkv[..tok * 3 * e];
        lin(qkv, &h[r0 * t * e..(r0 + nr) * t * e], tok, &w.fa_qkv, Epilogue::Store);
        if !target_only {
            let hs = &mut h[r0 * t * e..(r0 + nr) * t * e];
            let att = &mut ws.att[..tok * e];
            kernels::feature_attention(qkv, att, dm, nr, 0, t, &mut ws.scores);
            lin(hs, att, tok, &w.fa_out, Epilogue::Add);
            kernels::layer_norm(hs, e);
        } else {
            let att = &mut ws.att[..nr * e];
            kernels::feature_attention(qkv, att, dm, nr, t - 1, 1, &mut ws.scores);
            // Compact the target tokens to rows r0.. of the front: the destination lies
            // before this sub-chunk's tokens (or is row i's own first token when r0 = 0)
            // and after the rows compacted so far.
            for i in r0..r0 + nr {
                h.copy_within((i * t + t - 1) * e..(i * t + t) * e, i * e);
            }
            let hh = &mut h[r0 * e..(r0 + nr) * e];
            lin(hh, att, nr, &w.fa_out, Epilogue::Add);
            kernels::layer_norm(hh, e);
        }
        r0 += nr;
    }
}

/// `h = LN(h + ItemAttn(h))` for `r` test rows whose `tq` tokens per row are the token
/// columns `col0..col0+tq`, attending to the train rows' K/V, in sub-chunks of rows.
#[allow(clippy::too_many_arguments)]
fn item_attention_test_block(
    w: &Layer,
    dm: &Dims,
    r: usize,
    tq: usize,
    col0: usize,
    n_train: usize,
    h: &mut [f32],
    kv: &[f32],
    ws: &mut Workspace,
) {
    let e = dm.e;
    let sub = sub_rows(tq);
    let mut r0 = 0;
    while r0 < r {
        let nr = sub.min(r - r0);
        let tok = nr * tq;
        let hs = &mut h[r0 * tq * e..(r0 + nr) * tq * e];
        let q = &mut ws.qkv[..tok * e];
        lin(q, hs, tok, &w.ia_q, Epilogue::Store);
        let att = &mut ws.att[..tok * e];
        item_attention_test(q, att, dm, nr, tq, col0, n_train, kv, &mut ws.scores);
        lin(hs, att, tok, &w.ia_out, Epilogue::Add);
        kernels::layer_norm(hs, e);
        r0 += nr;
    }
}

/// Item attention of test tokens over the train rows' head-0 K/V (every head's query
/// attends to head 0's keys and values): `att_h = softmax(q_h K0^T / sqrt(D)) V0`.
/// `q`: r rows x tq tokens x E (token `i` of a row is column `col0 + i`); `kv`: the
/// [`kv_block`] layout; `att` like `q`.
#[allow(clippy::too_many_arguments)]
fn item_attention_test(
    q: &[f32],
    att: &mut [f32],
    dm: &Dims,
    r: usize,
    tq: usize,
    col0: usize,
    n_train: usize,
    kv: &[f32],
    scores: &mut [f32],
) {
    let kb = kv_block(n_train, dm.d);
    for i in 0..tq {
        let kvcol = &kv[(col0 + i) * kb..(col0 + i + 1) * kb];
        kernels::item_attention_column(q, att, r, tq * dm.e, i * dm.e, dm.h, dm.d, kvcol, n_train, scores);
    }
}

/// `h = LN(h + MLP(h))`, in sub-chunks of the hidden buffer.
fn mlp(w: &Layer, dm: &Dims, tok: usize, h: &mut [f32], hid_buf: &mut [f32]) {
    let Dims { e, hid, .. } = *dm;
    let chunk = (hid_buf.len() / hid).max(1);
    let mut t0 = 0;
    while t0 < tok {
        let n = chunk.min(tok - t0);
        let hh = &mut h[t0 * e..(t0 + n) * e];
        let buf = &mut hid_buf[..n * hid];
        lin(buf, hh, n, &w.mlp1, Epilogue::Gelu);
        lin(hh, buf, n, &w.mlp2, Epilogue::Add);
        kernels::layer_norm(hh, e);
        t0 += n;
    }
}

/// `c (op)= a · B` for `m` contiguous rows of `a` and `c`.
fn lin(c: &mut [f32], a: &[f32], m: usize, b: &PackedB, ep: Epilogue) {
    gemm(c, b.n(), a, b.k(), m, b, ep);
}

/// Elementwise and attention kernels. Each public function dispatches once to a copy
/// compiled for AVX-512 or AVX2+FMA when the CPU supports it (same math, wider vectors;
/// products are accumulated with fused multiply-adds, `mul_add`, on every path).
pub(crate) mod kernels {
    use super::Dims;

    macro_rules! dispatch {
        ($name:ident, $imp:ident, ($($a:ident : $t:ty),*)) => {
            pub(crate) fn $name($($a: $t),*) {
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f,avx2,fma")]
                    unsafe fn avx512($($a: $t),*) { $imp($($a),*) }
                    #[target_feature(enable = "avx2,fma")]
                    unsafe fn avx2($($a: $t),*) { $imp($($a),*) }
                    if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma") {
                        // SAFETY: the required CPU features were detected at run time.
                        return unsafe { avx512($($a),*) };
                    }
                    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                        // SAFETY: the required CPU features were detected at run time.
                        return unsafe { avx2($($a),*) };
                    }
                }
                $imp($($a),*)
            }
        };
    }

    dispatch!(gelu, gelu_inline, (x: &mut [f32]));
    dispatch!(layer_norm, layer_norm_imp, (x: &mut [f32], e: usize));
    dispatch!(feature_attention, feature_attention_imp,
        (qkv: &[f32], att: &mut [f32], dm: &Dims, rows: usize, q0: usize, nq: usize, scores: &mut [f32]));
    dispatch!(item_attention_train, item_attention_train_imp,
        (qkv: &[f32], att: &mut [f32], dm: &Dims, n: usize, scores: &mut [f32]));
    dispatch!(softmax_rows, softmax_rows_imp, (p: &mut [f32], n: usize));
    dispatch!(item_attention_column, item_attention_column_imp,
        (q: &[f32], att: &mut [f32], rows: usize, rs: usize, off0: usize, h: usize, d: usize, kvcol: &[f32], n: usize, scores: &mut [f32]));

    /// Test-row item attention for one token column: for each of `rows` rows (stride `rs`,
    /// the column's E values at `off0`) and head, `softmax(q_h K0^T / sqrt(d)) V0` over the
    /// `n` train rows' head-0 keys (stored transposed, d x n) and values (n x d) in `kvcol`.
    /// Scores for all keys are accumulated at once (vectors over the keys), so no
    /// horizontal sums are needed.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn item_attention_column_imp(
        q: &[f32],
        att: &mut [f32],
        rows: usize,
        rs: usize,
        off0: usize,
        h: usize,
        d: usize,
        kvcol: &[f32],
        n: usize,
        scores: &mut [f32],
    ) {
        let scale = 1.0 / (d as f32).sqrt();
        let (kt, v) = kvcol[..2 * n * d].split_at(n * d);
        let blocked = match (d, n.div_ceil(16) * 16) {
            (32, 16) => item_col_blocked::<32, 16>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (32, 32) => item_col_blocked::<32, 32>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (32, 48) => item_col_blocked::<32, 48>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (32, 64) => item_col_blocked::<32, 64>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (16, 16) => item_col_blocked::<16, 16>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (16, 32) => item_col_blocked::<16, 32>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (16, 48) => item_col_blocked::<16, 48>(q, att, rows, rs, off0, h, kt, v, n, scale),
            (16, 64) => item_col_blocked::<16, 64>(q, att, rows, rs, off0, h, kt, v, n, scale),
            _ => false,
        };
        if blocked {
            return;
        }
        let s = &mut scores[..n];
        for r in 0..rows {
            for hh in 0..h {
                let off = r * rs + off0 + hh * d;
                let qh = &q[off..off + d];
                s.fill(0.0);
                for (dd, &qd) in qh.iter().enumerate() {
                    for (su, &k) in s.iter_mut().zip(&kt[dd * n..(dd + 1) * n]) {
                        *su = qd.mul_add(k, *su);
                    }
                }
                for su in s.iter_mut() {
                    *su *= scale;
                }
                let inv = softmax_unnormalized(s);
                let o = &mut att[off..off + d];
                o.fill(0.0);
                for (u, &p) in s.iter().enumerate() {
                    for (oj, &vj) in o.iter_mut().zip(&v[u * d..(u + 1) * d]) {
                        *oj = p.mul_add(vj, *oj);
                    }
                }
                for oj in o.iter_mut() {
                    *oj *= inv;
                }
            }
        }
    }

    /// [`item_attention_column_imp`] for head size `D` and `n <= NP` keys (NP a multiple of
    /// 16): the keys in a zero-padded `D x NP` tile, 4 queries (rows x heads) at a time so
    /// that the score and output accumulators form independent FMA chains. Returns true.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn item_col_blocked<const D: usize, const NP: usize>(
        q: &[f32],
        att: &mut [f32],
        rows: usize,
        rs: usize,
        off0: usize,
        h: usize,
        kt: &[f32],
        v: &[f32],
        n: usize,
        scale: f32,
    ) -> bool {
        let mut ktile = [[0f32; NP]; D];
        for (dd, row) in ktile.iter_mut().enumerate() {
            row[..n].copy_from_slice(&kt[dd * n..(dd + 1) * n]);
        }
        let total = rows * h;
        let at = |qi: usize| (qi / h) * rs + off0 + (qi % h) * D;
        let mut qi = 0;
        while qi < total {
            let nb = (total - qi).min(4);
            let mut qs = [[0f32; D]; 4];
            for (j, qj) in qs.iter_mut().enumerate() {
                let off = at(qi + j.min(nb - 1));
                for (x, &y) in qj.iter_mut().zip(&q[off..off + D]) {
                    *x = y * scale;
                }
            }
            let mut acc = [[0f32; NP]; 4];
            for (dd, k) in ktile.iter().enumerate() {
                for j in 0..4 {
                    let qv = qs[j][dd];
                    for i in 0..NP {
                        acc[j][i] = qv.mul_add(k[i], acc[j][i]);
                    }
                }
            }
            let mut inv = [0f32; 4];
            for j in 0..4 {
                inv[j] = softmax_unnormalized(&mut acc[j][..n]);
            }
            let mut o = [[0f32; D]; 4];
            for u in 0..n {
                let vv: &[f32; D] = v[u * D..(u + 1) * D].try_into().unwrap();
                for j in 0..4 {
                    let p = acc[j][u];
                    for x in 0..D {
                        o[j][x] = p.mul_add(vv[x], o[j][x]);
                    }
                }
            }
            for j in 0..nb {
                let off = at(qi + j);
                for (dst, &val) in att[off..off + D].iter_mut().zip(&o[j]) {
                    *dst = val * inv[j];
                }
            }
            qi += nb;
        }
        true
    }

    /// Row-wise softmax of a row-major matrix with rows of length `n`.
    #[inline(always)]
    fn softmax_rows_imp(p: &mut [f32], n: usize) {
        for row in p.chunks_exact_mut(n) {
            let inv = softmax_unnormalized(row);
            for v in row.iter_mut() {
                *v *= inv;
            }
        }
    }

    /// `exp(x)` for `x <= ~88`, Cephes-style polynomial (relative error ~1e-7),
    /// branch-free so that loops over it vectorize.
    #[inline(always)]
    pub(crate) fn exp(x: f32) -> f32 {
        let x = x.clamp(-87.0, 88.0);
        let fx = x * std::f32::consts::LOG2_E + 12582912.0; // round-to-nearest trick
        let n = fx - 12582912.0;
        // The integer n sits in the low mantissa bits of fx (|n| < 2^22); reading it from
        // the bits instead of `n as i32` (a saturating cast) keeps the loop vectorized.
        let ni = (fx.to_bits() as i32).wrapping_sub(0x4B40_0000);
        let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
        let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r
            + 5.000_000_1e-1;
        let y = p * r * r + r + 1.0;
        y * f32::from_bits((ni.wrapping_add(127) as u32) << 23)
    }

    /// `erf(x)` by a rational approximation on [-4, 4] (max abs error 3.3e-7, tested).
    #[inline(always)]
    pub(crate) fn erf(x: f32) -> f32 {
        let x = x.clamp(-4.0, 4.0);
        let x2 = x * x;
        let mut p = -2.726_142_3e-10f32;
        p = p * x2 + 2.770_681_4e-8;
        p = p * x2 + -2.101_024e-6;
        p = p * x2 + -5.692_506_4e-5;
        p = p * x2 + -7.349_906_3e-4;
        p = p * x2 + -2.954_600_0e-3;
        p = p * x2 + -1.609_603_3e-2;
        let mut q = -1.456_607_2e-5f32;
        q = q * x2 + -2.133_740_6e-4;
        q = q * x2 + -1.682_827e-3;
        q = q * x2 + -7.373_329_3e-3;
        q = q * x2 + -1.426_474e-2;
        x * p / q
    }

    /// Exact-erf GELU in place (inlined into the caller's target-feature context).
    #[inline(always)]
    pub(crate) fn gelu_inline(x: &mut [f32]) {
        for v in x.iter_mut() {
            *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2));
        }
    }

    #[inline(always)]
    fn sum8(x: &[f32]) -> f32 {
        let mut acc = [0f32; 8];
        let mut it = x.chunks_exact(8);
        for c in &mut it {
            for i in 0..8 {
                acc[i] += c[i];
            }
        }
        let mut s: f32 = it.remainder().iter().sum();
        for a in acc {
            s += a;
        }
        s
    }

    #[inline(always)]
    fn layer_norm_imp(x: &mut [f32], e: usize) {
        let inv = 1.0 / e as f32;
        for row in x.chunks_exact_mut(e) {
            let mean = sum8(row) * inv;
            let mut acc = [0f32; 8];
            let mut it = row.chunks_exact(8);
            for c in &mut it {
                for i in 0..8 {
                    let dv = c[i] - mean;
                    acc[i] += dv * dv;
                }
            }
            let mut var: f32 = it.remainder().iter().map(|v| (v - mean) * (v - mean)).sum();
            for a in acc {
                var += a;
            }
            let rstd = 1.0 / (var * inv + 1e-5).sqrt();
            for v in row.iter_mut() {
                *v = (*v - mean) * rstd;
            }
        }
    }

    /// Softmax attention of one query `q` over `n` keys `kv[u*stride + k_off..][..d]` and
    /// values `kv[u*stride + v_off..][..d]`; writes `d` outputs. Head sizes that are a
    /// multiple of 8 up to 64 use a copy with the size fixed at compile time, so the query,
    /// the dot products and the output accumulator stay in vector registers.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn attend(
        q: &[f32],
        kv: &[f32],
        n: usize,
        stride: usize,
        k_off: usize,
        v_off: usize,
        d: usize,
        scale: f32,
        scores: &mut [f32],
        out: &mut [f32],
    ) {
        match d {
            8 => attend_c::<8>(q, kv, n, stride, k_off, v_off, scale, scores, out),
            16 => attend_c::<16>(q, kv, n, stride, k_off, v_off, scale, scores, out),
            24 => attend_c::<24>(q, kv, n, stride, k_off, v_off, scale, scores, out),
            32 => attend_c::<32>(q, kv, n, stride, k_off, v_off, scale, scores, out),
            48 => attend_c::<48>(q, kv, n, stride, k_off, v_off, scale, scores, out),
            64 => attend_c::<64>(q, kv, n, stride, k_off, v_off, scale, scores, out),
            _ => attend_generic(q, kv, n, stride, k_off, v_off, d, scale, scores, out),
        }
    }

    /// Softmax of `s` in place; returns 1 / sum of the exponentials.
    #[inline(always)]
    fn softmax_unnormalized(s: &mut [f32]) -> f32 {
        let mut mx = [f32::NEG_INFINITY; 8];
        let mut it = s.chunks_exact(8);
        for c in &mut it {
            for i in 0..8 {
                mx[i] = mx[i].max(c[i]);
            }
        }
        let mut m = it.remainder().iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        for v in mx {
            m = m.max(v);
        }
        for x in s.iter_mut() {
            *x = exp(*x - m);
        }
        1.0 / sum8(s)
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn attend_c<const D: usize>(
        q: &[f32],
        kv: &[f32],
        n: usize,
        stride: usize,
        k_off: usize,
        v_off: usize,
        scale: f32,
        scores: &mut [f32],
        out: &mut [f32],
    ) {
        let mut qa = [0f32; D];
        for (a, &b) in qa.iter_mut().zip(&q[..D]) {
            *a = b * scale;
        }
        let s = &mut scores[..n];
        for (u, su) in s.iter_mut().enumerate() {
            let k: &[f32; D] = kv[u * stride + k_off..u * stride + k_off + D].try_into().unwrap();
            let mut acc = [0f32; 8];
            for c in 0..D / 8 {
                for i in 0..8 {
                    acc[i] = qa[c * 8 + i].mul_add(k[c * 8 + i], acc[i]);
                }
            }
            *su = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        }
        let inv = softmax_unnormalized(s);
        let mut o = [0f32; D];
        for (u, &p) in s.iter().enumerate() {
            let v: &[f32; D] = kv[u * stride + v_off..u * stride + v_off + D].try_into().unwrap();
            for i in 0..D {
                o[i] = p.mul_add(v[i], o[i]);
            }
        }
        for (dst, &v) in out[..D].iter_mut().zip(&o) {
            *dst = v * inv;
        }
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn attend_generic(
        q: &[f32],
        kv: &[f32],
        n: usize,
        stride: usize,
        k_off: usize,
        v_off: usize,
        d: usize,
        scale: f32,
        scores: &mut [f32],
        out: &mut [f32],
    ) {
        let s = &mut scores[..n];
        for (u, su) in s.iter_mut().enumerate() {
            let k = &kv[u * stride + k_off..u * stride + k_off + d];
            *su = q[..d].iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * scale;
        }
        let inv = softmax_unnormalized(s);
        let out = &mut out[..d];
        out.fill(0.0);
        for (u, &p) in s.iter().enumerate() {
            let v = &kv[u * stride + v_off..u * stride + v_off + d];
            for (o, &vv) in out.iter_mut().zip(v) {
                *o = p.mul_add(vv, *o);
            }
        }
        for o in out.iter_mut() {
            *o *= inv;
        }
    }

    /// Feature attention within each row: queries are tokens `q0..q0+nq` of each row
    /// (outputs written compactly, row-major rows x nq x E), keys/values all T tokens.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn feature_attention_imp(qkv: &[f32], att: &mut [f32], dm: &Dims, rows: usize, q0: usize, nq: usize, scores: &mut [f32]) {
        let Dims { e, h, d, t, .. } = *dm;
        let scale = 1.0 / (d as f32).sqrt();
        for r in 0..rows {
            let base = &qkv[r * t * 3 * e..(r + 1) * t * 3 * e];
            let att_row = &mut att[r * nq * e..(r + 1) * nq * e];
            let blocked = match (d, t.div_ceil(8) * 8) {
                (16, 8) => fa_row::<16, 8>(base, att_row, e, h, t, q0, nq, scale),
                (16, 16) => fa_row::<16, 16>(base, att_row, e, h, t, q0, nq, scale),
                (16, 24) => fa_row::<16, 24>(base, att_row, e, h, t, q0, nq, scale),
                (16, 32) => fa_row::<16, 32>(base, att_row, e, h, t, q0, nq, scale),
                (32, 8) => fa_row::<32, 8>(base, att_row, e, h, t, q0, nq, scale),
                (32, 16) => fa_row::<32, 16>(base, att_row, e, h, t, q0, nq, scale),
                (32, 24) => fa_row::<32, 24>(base, att_row, e, h, t, q0, nq, scale),
                (32, 32) => fa_row::<32, 32>(base, att_row, e, h, t, q0, nq, scale),
                _ => false,
            };
            if blocked {
                continue;
            }
            for qi in 0..nq {
                let tq = q0 + qi;
                for hh in 0..h {
                    let q = &base[tq * 3 * e + hh * d..tq * 3 * e + hh * d + d];
                    let out = &mut att[(r * nq + qi) * e + hh * d..(r * nq + qi) * e + hh * d + d];
                    attend(q, base, t, 3 * e, e + hh * d, 2 * e + hh * d, d, scale, scores, out);
                }
            }
        }
    }

    /// Feature attention of one row with head size `D` and `T <= NP` tokens (NP a multiple
    /// of 8): keys transposed into a zero-padded `D x NP` tile, scores of 4 queries at a
    /// time accumulated in registers (independent FMA chains), then softmax and `P V`.
    /// Returns true (handled).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn fa_row<const D: usize, const NP: usize>(
        base: &[f32],
        att_row: &mut [f32],
        e: usize,
        h: usize,
        t: usize,
        q0: usize,
        nq: usize,
        scale: f32,
    ) -> bool {
        for hh in 0..h {
            let mut kt = [[0f32; NP]; D];
            for u in 0..t {
                let k: &[f32; D] = base[u * 3 * e + e + hh * D..u * 3 * e + e + hh * D + D].try_into().unwrap();
                for dd in 0..D {
                    kt[dd][u] = k[dd];
                }
            }
            let mut qi = 0;
            while qi < nq {
                let nblk = (nq - qi).min(4);
                let mut qs = [[0f32; D]; 4];
                for j in 0..4 {
                    let tq = q0 + qi + j.min(nblk - 1);
                    let q: &[f32; D] = base[tq * 3 * e + hh * D..tq * 3 * e + hh * D + D].try_into().unwrap();
                    for dd in 0..D {
                        qs[j][dd] = q[dd] * scale;
                    }
                }
                let mut acc = [[0f32; NP]; 4];
                for dd in 0..D {
                    let k = &kt[dd];
                    for j in 0..4 {
                        let qv = qs[j][dd];
                        for i in 0..NP {
                            acc[j][i] = qv.mul_add(k[i], acc[j][i]);
                        }
                    }
                }
                let mut inv = [0f32; 4];
                for (j, a) in acc.iter_mut().enumerate() {
                    inv[j] = softmax_unnormalized(&mut a[..t]);
                }
                // P V for the 4 queries together: independent FMA chains.
                let mut o = [[0f32; D]; 4];
                for u in 0..t {
                    let v: &[f32; D] = base[u * 3 * e + 2 * e + hh * D..u * 3 * e + 2 * e + hh * D + D].try_into().unwrap();
                    for j in 0..4 {
                        let p = acc[j][u];
                        for dd in 0..D {
                            o[j][dd] = p.mul_add(v[dd], o[j][dd]);
                        }
                    }
                }
                for j in 0..nblk {
                    let out = &mut att_row[(qi + j) * e + hh * D..(qi + j) * e + hh * D + D];
                    for dd in 0..D {
                        out[dd] = o[j][dd] * inv[j];
                    }
                }
                qi += nblk;
            }
        }
        true
    }

    /// Item attention among the `n` train rows, per token column and head.
    #[inline(always)]
    fn item_attention_train_imp(qkv: &[f32], att: &mut [f32], dm: &Dims, n: usize, scores: &mut [f32]) {
        let Dims { e, h, d, t, .. } = *dm;
        let scale = 1.0 / (d as f32).sqrt();
        let stride = t * 3 * e;
        for col in 0..t {
            let kvcol = &qkv[col * 3 * e..];
            for r in 0..n {
                for hh in 0..h {
                    let q = &qkv[(r * t + col) * 3 * e + hh * d..(r * t + col) * 3 * e + hh * d + d];
                    let out = &mut att[(r * t + col) * e + hh * d..(r * t + col) * e + hh * d + d];
                    attend(q, kvcol, n, stride, e + hh * d, 2 * e + hh * d, d, scale, scores, out);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::kernels;

    /// erf by its Taylor series in f64 (accurate to ~1e-12 on [-4, 4]).
    fn erf_ref(x: f64) -> f64 {
        let mut term = x;
        let mut sum = x;
        for n in 1..200 {
            term *= -x * x / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    }

    #[test]
    fn fast_erf_and_exp_are_accurate() {
        let mut worst_erf = 0f64;
        let mut worst_exp = 0f64;
        for i in -4000..=4000 {
            let x = i as f32 * 1e-3 * 4.5;
            let e = kernels::erf(x) as f64;
            worst_erf = worst_erf.max((e - erf_ref(x.clamp(-4.0, 4.0) as f64)).abs());
            let y = i as f32 * 0.02;
            let ex = kernels::exp(y) as f64;
            worst_exp = worst_exp.max(((ex - (y as f64).exp()) / (y as f64).exp()).abs());
        }
        // Measured: 3.3e-7 absolute (a few f32 ulp near |erf| = 1); GELU needs ~1e-6.
        assert!(worst_erf < 5e-7, "erf error {worst_erf}");
        assert!(worst_exp < 3e-7, "exp relative error {worst_exp}");
        assert!((kernels::erf(10.0) - 1.0).abs() < 5e-7 && (kernels::erf(-10.0) + 1.0).abs() < 5e-7);
    }
}
