//! The architecture hyperparameters, read from the checkpoint's `config` dict.

use super::corrupt;
use crate::checkpoint::Checkpoint;
use crate::error::Result;
use crate::pickle::{Id, Node};
use std::collections::HashMap;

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

impl TabPfnConfig {
    /// A config for a model built in code (e.g. trained from scratch) rather than read from
    /// a checkpoint: `features_per_group` 2 and `seed` 0 (the released models' values), the
    /// other sizes as given. Every other architecture setting is the one this crate
    /// supports (the `ModelConfig` defaults). Errors (`InvalidArgument`) when a size is 0 or
    /// `emsize` is not divisible by `nhead` and by 4.
    pub fn small(
        emsize: usize,
        nlayers: usize,
        nhead: usize,
        nhid_factor: usize,
        num_buckets: usize,
    ) -> crate::Result<TabPfnConfig> {
        if emsize == 0 || nlayers == 0 || nhead == 0 || nhid_factor == 0 || num_buckets == 0 {
            return Err(crate::Error::invalid("TabPfnConfig::small: every size must be at least 1"));
        }
        if !emsize.is_multiple_of(nhead) || !emsize.is_multiple_of(4) {
            return Err(crate::Error::invalid(format!(
                "TabPfnConfig::small: emsize {emsize} must be divisible by nhead {nhead} and by 4"
            )));
        }
        Ok(TabPfnConfig { emsize, nhead, nlayers, nhid_factor, features_per_group: 2, num_buckets, seed: 0 })
    }
}

/// Reads the config dict. Unknown keys are ignored (as the official `parse_config` does);
/// settings this implementation does not support are refused.
///
/// Port of `tabpfn.architectures.base.parse_config` (with `ModelConfig.upgrade_config` and the
/// `tabpfn.architectures.base.config.ModelConfig` defaults) (tabpfn 2.2.1).
pub(super) fn parse_config(ck: &Checkpoint, cfg: Id) -> Result<TabPfnConfig> {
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
            Some(other) => Err(corrupt(format!("config '{key}' is a {}, expected an int", crate::pickle::kind(other)))),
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
            Some(other) => Err(corrupt(format!("config '{key}' is a {}, expected a bool", crate::pickle::kind(other)))),
        }
    };
    let string = |key: &str, default: &str| -> Result<String> {
        match map.get(key) {
            None => Ok(default.to_owned()),
            Some(Node::Str(s)) => Ok(s.clone()),
            Some(other) => Err(corrupt(format!("config '{key}' is a {}, expected a str", crate::pickle::kind(other)))),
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
    if !emsize.is_multiple_of(nhead) || !emsize.is_multiple_of(4) {
        return Err(corrupt(format!("config emsize {emsize} must be divisible by nhead {nhead} and by 4")));
    }
    let fpe = string("feature_positional_embedding", "subspace")?;
    if fpe != "subspace" {
        return Err(corrupt(format!("unsupported feature_positional_embedding '{fpe}' (only 'subspace')")));
    }
    // Each setting must have its default value (a missing key takes it).
    for (key, want) in [
        ("multiquery_item_attention", false),
        ("multiquery_item_attention_for_test_set", true),
        ("nan_handling_enabled", true),
        ("nan_handling_y_encoder", true),
        ("normalize_by_used_features", true),
        ("normalize_on_train_only", true),
        ("normalize_x", true),
        ("normalize_to_ranking", false),
        ("remove_outliers", false),
        ("remove_empty_features", true),
        ("use_separate_decoder", false),
        ("encoder_use_bias", false),
        ("remove_duplicate_features", false),
    ] {
        require(key, want, want)?;
    }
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
