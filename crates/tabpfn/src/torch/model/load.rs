//! Building a [`TchModel`]: from a checkpoint (file or bytes), or with fresh random weights;
//! and reading the weights back out.

use super::{LayerW, TchModel, Weights};
use crate::checkpoint::Checkpoint;
use crate::error::{Error, Result};
use crate::torch_randn::Mt19937;
use crate::{TabPfnConfig, TabPfnModel};
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, Device, Kind, Tensor};

impl TchModel {
    /// Loads a checkpoint file (the official `tabpfn-v2-regressor.ckpt` format, or one this
    /// project wrote) onto `device`. Same errors as [`TabPfnModel::load`].
    pub fn load(path: &Path, device: Device) -> Result<TchModel> {
        crate::model::load::load_file(path, |b| Self::from_bytes(b, device))
    }

    /// Parses a checkpoint held in memory (see [`TchModel::load`]). The file is validated by
    /// the pure-Rust loader ([`TabPfnModel::from_bytes`]: config, names, shapes, strictness,
    /// borders), then every state-dict tensor is read as f32 and copied to `device`.
    pub fn from_bytes(bytes: &[u8], device: Device) -> Result<TchModel> {
        let pure = TabPfnModel::from_bytes(bytes)?;
        let config = pure.config.clone();
        let borders = pure.borders().to_vec();
        drop(pure);
        let ck = Checkpoint::parse(bytes)?;
        let p = &ck.pickle;
        let corrupt = |m: &str| Error::corrupt(m.to_owned());
        let sd_id = p.get(p.root, "state_dict").ok_or_else(|| corrupt("checkpoint has no 'state_dict'"))?;
        let sd = p.dict(sd_id).ok_or_else(|| corrupt("checkpoint 'state_dict' is not a dict"))?;
        let mut entries = Vec::with_capacity(sd.len());
        for &(k, v) in sd {
            let name = p.str(k).ok_or_else(|| corrupt("state_dict key is not a string"))?.to_owned();
            let t = ck.tensor_ref(v, &name)?;
            let shape: Vec<usize> = t.size.iter().map(|&s| s as usize).collect();
            let data = ck.tensor_f32(t, &name)?;
            entries.push((name, shape, data));
        }
        Self::build(config, entries, borders, device)
    }

    /// A model with fresh weights for `config` (for training from scratch), on `device`.
    ///
    /// Initialisation follows the official `PerFeatureTransformer` defaults (tabpfn 2.2.1,
    /// `zero_init=True`, `attention_init_gain=1`): `_w_qkv` uniform in
    /// `±sqrt(3) * sqrt(2 / (nhead*d + emsize))`; the attention outputs `_w_out` and
    /// `mlp.linear2.weight` zero (each layer starts as the identity before its norm); every
    /// `nn.Linear` (encoders, positional embedding, decoder) weight and bias uniform in
    /// `±1/sqrt(fan_in)` (torch's default). The numbers come from this crate's MT19937
    /// (seeded with `seed`; the same on every device, torch's global RNG is not touched).
    /// `criterion.borders`: `num_buckets + 1` evenly spaced values on [-3, 3] (replace them
    /// with [`set_borders`](Self::set_borders)); `criterion.losses_per_bucket`: zeros.
    pub fn new_random(config: &TabPfnConfig, seed: i64, device: Device) -> Result<TchModel> {
        let c = config;
        if c.emsize == 0 || c.nhead == 0 || c.emsize % c.nhead != 0 || c.emsize % 4 != 0 || c.nlayers == 0 {
            return Err(Error::invalid("new_random: emsize must be a positive multiple of nhead and 4, nlayers >= 1"));
        }
        if c.num_buckets == 0 || c.nhid_factor == 0 || c.features_per_group == 0 {
            return Err(Error::invalid("new_random: num_buckets, nhid_factor, features_per_group must be >= 1"));
        }
        let mut rng = Mt19937::new(seed as u64);
        let (e, d) = (c.emsize as f64, (c.emsize / c.nhead) as f64);
        let nb = c.num_buckets;
        let mut entries = Vec::new();
        let borders: Vec<f32> = (0..=nb).map(|i| (-3.0 + 6.0 * i as f64 / nb as f64) as f32).collect();
        for (name, shape) in crate::writer::state_dict_shapes(c) {
            let n: usize = shape.iter().product();
            let bound = if name.ends_with("._w_qkv") {
                3f64.sqrt() * (2.0 / (c.nhead as f64 * d + e)).sqrt()
            } else if name.ends_with("._w_out") || name.ends_with("mlp.linear2.weight") || name.starts_with("criterion.") {
                0.0
            } else {
                // nn.Linear: fan_in is the weight's second dimension (the bias uses the weight's).
                let fan_in = match name.as_str() {
                    "y_encoder.1.layer.bias" => 2,
                    "decoder_dict.standard.0.bias" => c.emsize,
                    "decoder_dict.standard.2.bias" => c.emsize * c.nhid_factor,
                    "feature_positional_embedding_embeddings.bias" => c.emsize / 4,
                    _ => shape[1],
                };
                1.0 / (fan_in as f64).sqrt()
            };
            let data: Vec<f32> = if name == "criterion.borders" {
                borders.clone()
            } else {
                (0..n).map(|_| (bound * (2.0 * (rng.next_u32() as f64 / 4294967296.0) - 1.0)) as f32).collect()
            };
            entries.push((name, shape, data));
        }
        Self::build(c.clone(), entries, borders, device)
    }

    /// The model from every state-dict entry (name, shape, data) in checkpoint order.
    fn build(
        config: TabPfnConfig,
        entries: Vec<(String, Vec<usize>, Vec<f32>)>,
        borders: Vec<f32>,
        device: Device,
    ) -> Result<TchModel> {
        let vs = nn::VarStore::new(device);
        let mut vars: HashMap<String, Tensor> = HashMap::new();
        let mut order = Vec::with_capacity(entries.len());
        let mut buffers = Vec::new();
        for (name, shape, data) in entries {
            order.push((name.clone(), shape.clone()));
            if name.starts_with("criterion.") {
                buffers.push((name, data));
                continue;
            }
            let dims: Vec<i64> = shape.iter().map(|&s| s as i64).collect();
            let t = Tensor::from_slice(&data).reshape(&dims[..]);
            let parts: Vec<&str> = name.split('.').collect();
            let mut path = vs.root();
            for seg in &parts[..parts.len() - 1] {
                path = &path / *seg;
            }
            let v = path
                .f_var_copy(parts[parts.len() - 1], &t)
                .map_err(|e| Error::invalid(format!("state_dict '{name}': {e}")))?;
            vars.insert(name, v);
        }
        let mut take = |name: &str| -> Result<Tensor> {
            vars.remove(name).ok_or_else(|| Error::corrupt(format!("state_dict has no '{name}'")))
        };
        let mut layers = Vec::with_capacity(config.nlayers);
        for l in 0..config.nlayers {
            let p = format!("transformer_encoder.layers.{l}.");
            layers.push(LayerW {
                fa_qkv: take(&format!("{p}self_attn_between_features._w_qkv"))?,
                fa_out: take(&format!("{p}self_attn_between_features._w_out"))?,
                ia_qkv: take(&format!("{p}self_attn_between_items._w_qkv"))?,
                ia_out: take(&format!("{p}self_attn_between_items._w_out"))?,
                mlp1: take(&format!("{p}mlp.linear1.weight"))?,
                mlp2: take(&format!("{p}mlp.linear2.weight"))?,
            });
        }
        let w = Weights {
            enc_w: take("encoder.5.layer.weight")?,
            y_w: take("y_encoder.1.layer.weight")?,
            y_b: take("y_encoder.1.layer.bias")?,
            pe_w: take("feature_positional_embedding_embeddings.weight")?,
            pe_b: take("feature_positional_embedding_embeddings.bias")?,
            layers,
            dec1_w: take("decoder_dict.standard.0.weight")?,
            dec1_b: take("decoder_dict.standard.0.bias")?,
            dec2_w: take("decoder_dict.standard.2.weight")?,
            dec2_b: take("decoder_dict.standard.2.bias")?,
        };
        if let Some(extra) = vars.keys().next() {
            return Err(Error::corrupt(format!("unexpected state_dict key '{extra}'")));
        }
        Ok(TchModel { config, device, vs, w, order, buffers, borders })
    }

    /// Every state-dict tensor as `(official name, shape, f32 data)`, in checkpoint order:
    /// the order of the file it was loaded from, or for [`new_random`](Self::new_random) the
    /// order of the official `state_dict()` (model weights, then `criterion.borders` and
    /// `criterion.losses_per_bucket`). Model weights are read from the var store (so they
    /// reflect training), `criterion.*` from the buffers. With [`config`](Self::config) this
    /// is everything a checkpoint writer needs.
    pub fn named_tensors(&self) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let vars = self.vs.variables();
        self.order
            .iter()
            .map(|(name, shape)| {
                let data = match vars.get(name) {
                    Some(t) => tch::no_grad(|| {
                        let t = t.to_device(Device::Cpu).to_kind(Kind::Float).contiguous().view(-1);
                        Vec::<f32>::try_from(&t).expect("f32 tensor")
                    }),
                    None => self.buffers.iter().find(|(n, _)| n == name).map(|(_, d)| d.clone()).unwrap_or_default(),
                };
                (name.clone(), shape.clone(), data)
            })
            .collect()
    }
}
