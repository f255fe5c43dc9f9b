//! All hyperparameters in one struct, with the paper's / Fujimoto's defaults.
//!
//! The same `#[repr(C)]` struct is `tfms3_config` in the C header. Every field also has a
//! key name (`Config::set("lr_actor", "3e-4")`), and those names are the same everywhere:
//! the C setter, the CLI's `--set key=value`, the Python keyword arguments and the FMU
//! parameters. Unknown keys and out-of-range values are errors that name the key.

use crate::error::{Error, Result};
use std::os::raw::c_char;

/// Maximum number of hidden layers in `hidden_sizes`.
pub const TFMS3_MAX_HIDDEN: usize = 8;
/// Size of the `tabpfn_model` path buffer, including the terminating NUL.
pub const TFMS3_PATH_MAX: usize = 1024;

/// `variant`: plain TD3, no search.
pub const TFMS3_VARIANT_TD3: u32 = 0;
/// `variant`: TFM-S3 (K initial rollouts, then T surrogate-guided ones; Algorithm 2).
pub const TFMS3_VARIANT_TFMS3: u32 = 1;
/// `variant`: one-shot ablation (K + T - 1 initial rollouts, then one surrogate-guided rollout: the same budget as tfms3).
pub const TFMS3_VARIANT_ONESHOT: u32 = 2;
/// `variant`: random search (K + T random subspace candidates, best kept).
pub const TFMS3_VARIANT_RANDOM: u32 = 3;

/// `surrogate`: the pretrained TabPFN v2 regressor (the paper's choice).
pub const TFMS3_SURROGATE_TABPFN: u32 = 0;
/// `surrogate`: a Gaussian process (ARD Matern-5/2, marginal-likelihood hyperparameters).
pub const TFMS3_SURROGATE_GP: u32 = 1;

/// `accept`: always take the best evaluated candidate (the paper).
pub const TFMS3_ACCEPT_BEST: u32 = 0;
/// `accept`: take it only if its held-out mean beats the base policy's.
pub const TFMS3_ACCEPT_VALIDATED: u32 = 1;

/// Every hyperparameter of TD3 and of the TFM-S3 search.
///
/// Get the defaults from `tfms3_config_default()`, change fields directly or by name with
/// `tfms3_config_set()`, then pass it to `tfms3_agent_new()` (which copies it).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct tfms3_config {
    // ---- TD3 (Fujimoto et al., reference implementation defaults) ----
    /// `seed`: seed of every random number the agent draws (default 0).
    pub seed: u64,
    /// `start_steps`: initial uniform-random steps before the policy acts (25000).
    pub start_steps: u64,
    /// `batch_size`: mini-batch size of every update (256).
    pub batch_size: u32,
    /// `policy_delay`: critic updates per actor / target update (2).
    pub policy_delay: u32,
    /// `gamma`: discount (0.99).
    pub gamma: f64,
    /// `tau`: target network Polyak factor (0.005).
    pub tau: f64,
    /// `lr_actor`: Adam learning rate of the actor (3e-4).
    pub lr_actor: f64,
    /// `lr_critic`: Adam learning rate of the critics (3e-4).
    pub lr_critic: f64,
    /// `policy_noise`: target policy smoothing noise std, in units of the action scale (0.2).
    pub policy_noise: f64,
    /// `noise_clip`: clip of the target policy noise, in units of the action scale (0.5).
    pub noise_clip: f64,
    /// `expl_noise`: Gaussian exploration noise std, in units of the action scale (0.1).
    pub expl_noise: f64,
    /// `hidden_sizes`: widths of the hidden layers of actor and critics ("256,256").
    pub hidden_sizes: [u32; TFMS3_MAX_HIDDEN],
    /// Number of valid entries in `hidden_sizes` (1..=8).
    pub num_hidden: u32,
    /// `buffer_size`: replay buffer capacity in transitions (1000000).
    pub buffer_size: u64,

    // ---- TFM-S3 search (paper, Section IV) ----
    /// `variant`: one of `TFMS3_VARIANT_*` ("td3", "tfms3", "oneshot", "random"); default tfms3.
    pub variant: u32,
    /// `surrogate`: one of `TFMS3_SURROGATE_*` ("tabpfn", "gp"); default tabpfn.
    pub surrogate: u32,
    /// `search_start`: M_start, env step of the first search round (150000).
    pub search_start: u64,
    /// `search_period`: M, env steps between search rounds (10000).
    pub search_period: u64,
    /// `subspace_rank`: r, subspace dimension (15).
    pub subspace_rank: u32,
    /// `grad_window`: Q, number of actor-gradient snapshots kept (64).
    pub grad_window: u32,
    /// `grad_stride`: keep one actor gradient out of every `grad_stride` updates (1).
    pub grad_stride: u32,
    /// `context_size`: K, initial context rollouts, the center z = 0 included (16).
    pub context_size: u32,
    /// `inner_iters`: T, surrogate-guided refinement iterations (16).
    pub inner_iters: u32,
    /// `candidates`: N, candidates screened by the surrogate per iteration (256).
    pub candidates: u32,
    /// `trust_radius`: r_local, radius of the l2 ball candidates are projected onto (0.01).
    pub trust_radius: f64,
    /// `sample_sigma`: sigma, std of the Gaussian candidate perturbations (0.005).
    pub sample_sigma: f64,
    /// `episodes_per_candidate`: deterministic episodes averaged into one J(theta) (1).
    pub episodes_per_candidate: u32,
    /// `common_seed`: 1 = every candidate of a round uses the same reset seed(s) (1).
    pub common_seed: u32,
    /// `holdout_episodes`: H, fresh-seed episodes re-evaluating theta* and theta_base (0 = off).
    pub holdout_episodes: u32,
    /// `accept`: one of `TFMS3_ACCEPT_*` ("best", "validated"); default best.
    pub accept: u32,
    /// `tabpfn_n_estimators`: TabPFN ensemble members (8).
    pub tabpfn_n_estimators: u32,
    /// `tabpfn_threads`: threads the TabPFN screening runs its ensemble members on (1);
    /// the predictions do not depend on it.
    pub tabpfn_threads: u32,
    /// `tabpfn_model`: path of `tabpfn-v2-regressor.ckpt`, NUL-terminated; empty = look up
    /// `TFMS3_TABPFN_MODEL`, then the official package's cache folder.
    pub tabpfn_model: [c_char; TFMS3_PATH_MAX],
}

pub type Config = tfms3_config;

impl Default for tfms3_config {
    fn default() -> Self {
        let mut hidden = [0u32; TFMS3_MAX_HIDDEN];
        hidden[0] = 256;
        hidden[1] = 256;
        tfms3_config {
            seed: 0,
            start_steps: 25_000,
            batch_size: 256,
            policy_delay: 2,
            gamma: 0.99,
            tau: 0.005,
            lr_actor: 3e-4,
            lr_critic: 3e-4,
            policy_noise: 0.2,
            noise_clip: 0.5,
            expl_noise: 0.1,
            hidden_sizes: hidden,
            num_hidden: 2,
            buffer_size: 1_000_000,
            variant: TFMS3_VARIANT_TFMS3,
            surrogate: TFMS3_SURROGATE_TABPFN,
            search_start: 150_000,
            search_period: 10_000,
            subspace_rank: 15,
            grad_window: 64,
            grad_stride: 1,
            context_size: 16,
            inner_iters: 16,
            candidates: 256,
            trust_radius: 0.01,
            sample_sigma: 0.005,
            episodes_per_candidate: 1,
            common_seed: 1,
            holdout_episodes: 0,
            accept: TFMS3_ACCEPT_BEST,
            tabpfn_n_estimators: 8,
            tabpfn_threads: 1,
            tabpfn_model: [0; TFMS3_PATH_MAX],
        }
    }
}

/// Every key `Config::set` accepts, in the order `to_json` writes them.
pub const KEYS: &[&str] = &[
    "seed",
    "start_steps",
    "batch_size",
    "gamma",
    "tau",
    "lr_actor",
    "lr_critic",
    "policy_noise",
    "noise_clip",
    "policy_delay",
    "expl_noise",
    "hidden_sizes",
    "buffer_size",
    "variant",
    "surrogate",
    "search_start",
    "search_period",
    "subspace_rank",
    "grad_window",
    "grad_stride",
    "context_size",
    "inner_iters",
    "candidates",
    "trust_radius",
    "sample_sigma",
    "episodes_per_candidate",
    "common_seed",
    "holdout_episodes",
    "accept",
    "tabpfn_n_estimators",
    "tabpfn_threads",
    "tabpfn_model",
];

const VARIANTS: &[(&str, u32)] = &[
    ("td3", TFMS3_VARIANT_TD3),
    ("tfms3", TFMS3_VARIANT_TFMS3),
    ("oneshot", TFMS3_VARIANT_ONESHOT),
    ("random", TFMS3_VARIANT_RANDOM),
];
const SURROGATES: &[(&str, u32)] = &[("tabpfn", TFMS3_SURROGATE_TABPFN), ("gp", TFMS3_SURROGATE_GP)];
const ACCEPTS: &[(&str, u32)] = &[("best", TFMS3_ACCEPT_BEST), ("validated", TFMS3_ACCEPT_VALIDATED)];

fn parse_int(key: &str, v: &str, lo: u64, hi: u64) -> Result<u64> {
    let t = v.trim().replace('_', "");
    let x: u64 = match t.parse::<u64>() {
        Ok(x) => x,
        // Accept integral floats such as "1e6" or "25000.0".
        Err(_) => match t.parse::<f64>() {
            Ok(f) if f.is_finite() && f >= 0.0 && f.fract() == 0.0 && f <= u64::MAX as f64 => f as u64,
            _ => return Err(Error::invalid(format!("{key}: '{v}' is not a non-negative integer"))),
        },
    };
    if x < lo || x > hi {
        return Err(Error::invalid(format!("{key}: {x} is out of range [{lo}, {hi}]")));
    }
    Ok(x)
}

fn parse_float(key: &str, v: &str, lo: f64, hi: f64, lo_open: bool) -> Result<f64> {
    let x: f64 = v
        .trim()
        .parse()
        .map_err(|_| Error::invalid(format!("{key}: '{v}' is not a number")))?;
    let below = if lo_open { x <= lo } else { x < lo };
    if !x.is_finite() || below || x > hi {
        let open = if lo_open { "(" } else { "[" };
        return Err(Error::invalid(format!("{key}: {v} is out of range {open}{lo}, {hi}]")));
    }
    Ok(x)
}

fn parse_bool(key: &str, v: &str) -> Result<u32> {
    match v.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "on" | "yes" => Ok(1),
        "0" | "false" | "off" | "no" => Ok(0),
        _ => Err(Error::invalid(format!("{key}: '{v}' is not a boolean (true/false, on/off, 1/0)"))),
    }
}

fn parse_choice(key: &str, v: &str, table: &[(&str, u32)]) -> Result<u32> {
    let t = v.trim().to_ascii_lowercase();
    if let Some((_, x)) = table.iter().find(|(n, _)| *n == t) {
        return Ok(*x);
    }
    if let Ok(x) = t.parse::<u32>() {
        if table.iter().any(|(_, c)| *c == x) {
            return Ok(x);
        }
    }
    let names: Vec<&str> = table.iter().map(|(n, _)| *n).collect();
    Err(Error::invalid(format!("{key}: '{v}' is not one of {}", names.join(", "))))
}

fn choice_name(table: &'static [(&'static str, u32)], x: u32) -> &'static str {
    table.iter().find(|(_, c)| *c == x).map(|(n, _)| *n).unwrap_or("?")
}

const U32MAX: u64 = u32::MAX as u64;

impl tfms3_config {
    /// Set one hyperparameter by name from its text value.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let mut c = *self;
        match key {
            "seed" => c.seed = parse_int(key, value, 0, u64::MAX)?,
            "start_steps" => c.start_steps = parse_int(key, value, 0, u64::MAX / 2)?,
            "batch_size" => c.batch_size = parse_int(key, value, 1, 1 << 20)? as u32,
            "policy_delay" => c.policy_delay = parse_int(key, value, 1, 1 << 20)? as u32,
            "gamma" => c.gamma = parse_float(key, value, 0.0, 1.0, false)?,
            "tau" => c.tau = parse_float(key, value, 0.0, 1.0, false)?,
            "lr_actor" => c.lr_actor = parse_float(key, value, 0.0, 1.0, false)?,
            "lr_critic" => c.lr_critic = parse_float(key, value, 0.0, 1.0, false)?,
            "policy_noise" => c.policy_noise = parse_float(key, value, 0.0, 1e3, false)?,
            "noise_clip" => c.noise_clip = parse_float(key, value, 0.0, 1e3, false)?,
            "expl_noise" => c.expl_noise = parse_float(key, value, 0.0, 1e3, false)?,
            "hidden_sizes" => {
                let parts: Vec<&str> =
                    value.split(|ch| ch == ',' || ch == 'x' || ch == ' ').filter(|s| !s.is_empty()).collect();
                if parts.is_empty() || parts.len() > TFMS3_MAX_HIDDEN {
                    return Err(Error::invalid(format!(
                        "hidden_sizes: '{value}' must list 1 to {TFMS3_MAX_HIDDEN} widths, e.g. \"256,256\""
                    )));
                }
                let mut h = [0u32; TFMS3_MAX_HIDDEN];
                for (i, p) in parts.iter().enumerate() {
                    h[i] = parse_int(key, p, 1, 65536)? as u32;
                }
                c.hidden_sizes = h;
                c.num_hidden = parts.len() as u32;
            }
            "buffer_size" => c.buffer_size = parse_int(key, value, 1, 1 << 31)?,
            "variant" => c.variant = parse_choice(key, value, VARIANTS)?,
            "surrogate" => c.surrogate = parse_choice(key, value, SURROGATES)?,
            "search_start" => c.search_start = parse_int(key, value, 0, u64::MAX / 2)?,
            "search_period" => c.search_period = parse_int(key, value, 1, u64::MAX / 2)?,
            "subspace_rank" => c.subspace_rank = parse_int(key, value, 1, 4096)? as u32,
            "grad_window" => c.grad_window = parse_int(key, value, 1, 65536)? as u32,
            "grad_stride" => c.grad_stride = parse_int(key, value, 1, U32MAX)? as u32,
            "context_size" => c.context_size = parse_int(key, value, 1, 65536)? as u32,
            "inner_iters" => c.inner_iters = parse_int(key, value, 0, 65536)? as u32,
            "candidates" => c.candidates = parse_int(key, value, 1, 1 << 20)? as u32,
            "trust_radius" => c.trust_radius = parse_float(key, value, 0.0, 1e6, true)?,
            "sample_sigma" => c.sample_sigma = parse_float(key, value, 0.0, 1e6, false)?,
            "episodes_per_candidate" => c.episodes_per_candidate = parse_int(key, value, 1, 10_000)? as u32,
            "common_seed" => c.common_seed = parse_bool(key, value)?,
            "holdout_episodes" => c.holdout_episodes = parse_int(key, value, 0, 100_000)? as u32,
            "accept" => c.accept = parse_choice(key, value, ACCEPTS)?,
            "tabpfn_n_estimators" => c.tabpfn_n_estimators = parse_int(key, value, 1, 256)? as u32,
            "tabpfn_threads" => c.tabpfn_threads = parse_int(key, value, 1, 256)? as u32,
            "tabpfn_model" => {
                let bytes = value.as_bytes();
                if bytes.len() >= TFMS3_PATH_MAX || bytes.contains(&0) {
                    return Err(Error::invalid(format!(
                        "tabpfn_model: path must be shorter than {TFMS3_PATH_MAX} bytes and contain no NUL"
                    )));
                }
                c.tabpfn_model = [0; TFMS3_PATH_MAX];
                for (d, s) in c.tabpfn_model.iter_mut().zip(bytes) {
                    *d = *s as c_char;
                }
            }
            _ => {
                return Err(Error::invalid(format!(
                    "unknown config key '{key}' (known keys: {})",
                    KEYS.join(", ")
                )))
            }
        }
        c.validate()?;
        *self = c;
        Ok(())
    }

    /// Parse "key=value".
    pub fn set_pair(&mut self, pair: &str) -> Result<()> {
        match pair.split_once('=') {
            Some((k, v)) => self.set(k.trim(), v),
            None => Err(Error::invalid(format!("'{pair}' is not of the form key=value"))),
        }
    }

    /// The hidden layer widths as a slice.
    pub fn hidden(&self) -> &[u32] {
        let n = (self.num_hidden as usize).min(TFMS3_MAX_HIDDEN);
        &self.hidden_sizes[..n]
    }

    /// The TabPFN checkpoint path, if one was set.
    pub fn tabpfn_model_path(&self) -> Option<String> {
        let n = self.tabpfn_model.iter().position(|&b| b == 0)?;
        if n == 0 {
            return None;
        }
        let bytes: Vec<u8> = self.tabpfn_model[..n].iter().map(|&b| b as u8).collect();
        Some(String::from_utf8_lossy(&bytes).into_owned())
    }

    /// Check every field (a struct filled in by hand from C may hold anything).
    pub fn validate(&self) -> Result<()> {
        let bad = |k: &str, why: String| Err(Error::invalid(format!("{k}: {why}")));
        let unit = |k: &str, v: f64| -> Result<()> {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return bad(k, format!("{v} is out of range [0, 1]"));
            }
            Ok(())
        };
        let nonneg = |k: &str, v: f64| -> Result<()> {
            if !(v.is_finite() && v >= 0.0) {
                return bad(k, format!("{v} must be finite and >= 0"));
            }
            Ok(())
        };
        unit("gamma", self.gamma)?;
        unit("tau", self.tau)?;
        unit("lr_actor", self.lr_actor)?;
        unit("lr_critic", self.lr_critic)?;
        nonneg("policy_noise", self.policy_noise)?;
        nonneg("noise_clip", self.noise_clip)?;
        nonneg("expl_noise", self.expl_noise)?;
        nonneg("sample_sigma", self.sample_sigma)?;
        if !(self.trust_radius.is_finite() && self.trust_radius > 0.0) {
            return bad("trust_radius", format!("{} must be finite and > 0", self.trust_radius));
        }
        if self.batch_size == 0 || self.batch_size > 1 << 20 {
            return bad("batch_size", format!("{} is out of range [1, 1048576]", self.batch_size));
        }
        if self.policy_delay == 0 {
            return bad("policy_delay", "must be >= 1".into());
        }
        if self.num_hidden == 0 || self.num_hidden as usize > TFMS3_MAX_HIDDEN {
            return bad("hidden_sizes", format!("needs 1 to {TFMS3_MAX_HIDDEN} layers, got {}", self.num_hidden));
        }
        if let Some(w) = self.hidden().iter().find(|&&w| w == 0 || w > 65536) {
            return bad("hidden_sizes", format!("width {w} is out of range [1, 65536]"));
        }
        if self.buffer_size == 0 || self.buffer_size > 1 << 31 {
            return bad("buffer_size", format!("{} is out of range [1, 2^31]", self.buffer_size));
        }
        if !VARIANTS.iter().any(|(_, v)| *v == self.variant) {
            return bad("variant", format!("{} is not a TFMS3_VARIANT_* value", self.variant));
        }
        if !SURROGATES.iter().any(|(_, v)| *v == self.surrogate) {
            return bad("surrogate", format!("{} is not a TFMS3_SURROGATE_* value", self.surrogate));
        }
        if !ACCEPTS.iter().any(|(_, v)| *v == self.accept) {
            return bad("accept", format!("{} is not a TFMS3_ACCEPT_* value", self.accept));
        }
        if self.search_period == 0 {
            return bad("search_period", "must be >= 1".into());
        }
        if self.subspace_rank == 0 || self.subspace_rank > 4096 {
            return bad("subspace_rank", format!("{} is out of range [1, 4096]", self.subspace_rank));
        }
        if self.grad_window == 0 || self.grad_window > 65536 {
            return bad("grad_window", format!("{} is out of range [1, 65536]", self.grad_window));
        }
        if self.grad_stride == 0 {
            return bad("grad_stride", "must be >= 1".into());
        }
        if self.context_size == 0 || self.context_size > 65536 {
            return bad("context_size", format!("{} is out of range [1, 65536]", self.context_size));
        }
        if self.inner_iters > 65536 {
            return bad("inner_iters", format!("{} is out of range [0, 65536]", self.inner_iters));
        }
        if self.candidates == 0 || self.candidates > 1 << 20 {
            return bad("candidates", format!("{} is out of range [1, 1048576]", self.candidates));
        }
        if self.episodes_per_candidate == 0 || self.episodes_per_candidate > 10_000 {
            return bad("episodes_per_candidate", format!("{} is out of range [1, 10000]", self.episodes_per_candidate));
        }
        if self.common_seed > 1 {
            return bad("common_seed", format!("{} must be 0 or 1", self.common_seed));
        }
        if self.holdout_episodes > 100_000 {
            return bad("holdout_episodes", format!("{} is out of range [0, 100000]", self.holdout_episodes));
        }
        if self.tabpfn_n_estimators == 0 || self.tabpfn_n_estimators > 256 {
            return bad("tabpfn_n_estimators", format!("{} is out of range [1, 256]", self.tabpfn_n_estimators));
        }
        if self.tabpfn_threads == 0 || self.tabpfn_threads > 256 {
            return bad("tabpfn_threads", format!("{} is out of range [1, 256]", self.tabpfn_threads));
        }
        if !self.tabpfn_model.contains(&0) {
            return bad("tabpfn_model", "path is not NUL-terminated".into());
        }
        Ok(())
    }

    /// The value of one key as text (the inverse of `set`).
    pub fn get(&self, key: &str) -> Result<String> {
        Ok(match key {
            "seed" => self.seed.to_string(),
            "start_steps" => self.start_steps.to_string(),
            "batch_size" => self.batch_size.to_string(),
            "policy_delay" => self.policy_delay.to_string(),
            "gamma" => fmt_f(self.gamma),
            "tau" => fmt_f(self.tau),
            "lr_actor" => fmt_f(self.lr_actor),
            "lr_critic" => fmt_f(self.lr_critic),
            "policy_noise" => fmt_f(self.policy_noise),
            "noise_clip" => fmt_f(self.noise_clip),
            "expl_noise" => fmt_f(self.expl_noise),
            "hidden_sizes" => self.hidden().iter().map(|h| h.to_string()).collect::<Vec<_>>().join(","),
            "buffer_size" => self.buffer_size.to_string(),
            "variant" => choice_name(VARIANTS, self.variant).into(),
            "surrogate" => choice_name(SURROGATES, self.surrogate).into(),
            "search_start" => self.search_start.to_string(),
            "search_period" => self.search_period.to_string(),
            "subspace_rank" => self.subspace_rank.to_string(),
            "grad_window" => self.grad_window.to_string(),
            "grad_stride" => self.grad_stride.to_string(),
            "context_size" => self.context_size.to_string(),
            "inner_iters" => self.inner_iters.to_string(),
            "candidates" => self.candidates.to_string(),
            "trust_radius" => fmt_f(self.trust_radius),
            "sample_sigma" => fmt_f(self.sample_sigma),
            "episodes_per_candidate" => self.episodes_per_candidate.to_string(),
            "common_seed" => (if self.common_seed != 0 { "true" } else { "false" }).into(),
            "holdout_episodes" => self.holdout_episodes.to_string(),
            "accept" => choice_name(ACCEPTS, self.accept).into(),
            "tabpfn_n_estimators" => self.tabpfn_n_estimators.to_string(),
            "tabpfn_threads" => self.tabpfn_threads.to_string(),
            "tabpfn_model" => self.tabpfn_model_path().unwrap_or_default(),
            _ => return Err(Error::invalid(format!("unknown config key '{key}'"))),
        })
    }

    /// All keys as one JSON object (numbers as numbers, names as strings).
    pub fn to_json(&self) -> String {
        let mut s = String::from("{\n");
        for (i, k) in KEYS.iter().enumerate() {
            let v = self.get(k).unwrap_or_default();
            let quoted = matches!(*k, "hidden_sizes" | "variant" | "surrogate" | "accept" | "tabpfn_model");
            let val = if *k == "hidden_sizes" {
                format!("[{v}]")
            } else if *k == "common_seed" {
                v
            } else if quoted {
                json_string(&v)
            } else {
                v
            };
            s.push_str(&format!("  \"{k}\": {val}{}\n", if i + 1 < KEYS.len() { "," } else { "" }));
        }
        s.push('}');
        s
    }
}

fn fmt_f(x: f64) -> String {
    // Shortest representation that round-trips.
    let s = format!("{x:?}");
    s
}

/// Quote a string for JSON.
pub fn json_string(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            '\r' => o.push_str("\\r"),
            '\t' => o.push_str("\\t"),
            c if (c as u32) < 0x20 => o.push_str(&format!("\\u{:04x}", c as u32)),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers() {
        let c = Config::default();
        assert_eq!(c.start_steps, 25_000);
        assert_eq!(c.batch_size, 256);
        assert_eq!(c.hidden(), &[256, 256]);
        assert_eq!(c.search_start, 150_000);
        assert_eq!(c.search_period, 10_000);
        assert_eq!((c.subspace_rank, c.context_size, c.inner_iters, c.candidates), (15, 16, 16, 256));
        c.validate().unwrap();
    }

    #[test]
    fn every_key_round_trips() {
        let c = Config::default();
        for k in KEYS {
            let v = c.get(k).unwrap();
            let mut d = Config::default();
            d.set(k, &v).unwrap_or_else(|e| panic!("{k}={v}: {e}"));
            assert_eq!(c, d, "{k}");
        }
    }

    #[test]
    fn errors_name_the_key() {
        let mut c = Config::default();
        let e = c.set("gamma", "1.5").unwrap_err();
        assert!(e.message.contains("gamma"), "{}", e.message);
        let e = c.set("no_such_key", "1").unwrap_err();
        assert!(e.message.contains("no_such_key"));
        let e = c.set("batch_size", "-3").unwrap_err();
        assert!(e.message.contains("batch_size"));
        let e = c.set("hidden_sizes", "").unwrap_err();
        assert!(e.message.contains("hidden_sizes"));
        assert_eq!(c, Config::default(), "a failed set changes nothing");
        c.set("hidden_sizes", "64x32").unwrap();
        assert_eq!(c.hidden(), &[64, 32]);
        c.set_pair("variant=random").unwrap();
        assert_eq!(c.variant, TFMS3_VARIANT_RANDOM);
        c.set("start_steps", "1e3").unwrap();
        assert_eq!(c.start_steps, 1000);
    }
}
