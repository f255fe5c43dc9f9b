//! Loading: the checkpoint's weights looked up by their official state-dict names and
//! packed for the GEMM.

use super::config::parse_config;
use super::{corrupt, Layer, TabPfnModel};
use crate::checkpoint::Checkpoint;
use crate::error::{Error, Result};
use crate::gemm::PackedB;
use crate::pickle::Id;
use std::collections::HashMap;
use std::path::Path;

impl TabPfnModel {
    /// Loads a checkpoint file. Errors: [`ErrorKind::NotFound`](crate::ErrorKind::NotFound)
    /// if the file does not exist, [`ErrorKind::Io`](crate::ErrorKind::Io) if it cannot be
    /// read, [`ErrorKind::Corrupt`](crate::ErrorKind::Corrupt) if it is not a valid TabPFN v2
    /// regressor checkpoint.
    ///
    /// Port of `tabpfn.model_loading.load_model` (tabpfn 2.2.1): `torch.load`, `parse_config`, the criterion
    /// borders and a strict `load_state_dict`; never downloads (unlike
    /// `tabpfn.model_loading.load_model_criterion_config`).
    pub fn load(path: &Path) -> Result<TabPfnModel> {
        load_file(path, Self::from_bytes)
    }

    /// Parses a checkpoint held in memory (see [`TabPfnModel::load`]).
    ///
    /// Port of `tabpfn.model_loading.load_model` (tabpfn 2.2.1) on an in-memory file.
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
}

/// Read the checkpoint file at `path` and parse it with `parse`; errors name the file. Shared by
/// the pure-Rust and the libtorch model.
pub(crate) fn load_file<T>(path: &Path, parse: impl FnOnce(&[u8]) -> Result<T>) -> Result<T> {
    let bytes = std::fs::read(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::not_found(format!("TabPFN checkpoint '{}' not found", path.display()))
        } else {
            Error::io(format!("cannot read TabPFN checkpoint '{}': {e}", path.display()))
        }
    })?;
    parse(&bytes).map_err(|e| Error::new(e.kind(), format!("{}: {}", path.display(), e.message())))
}
