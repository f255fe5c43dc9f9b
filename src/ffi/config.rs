//! `tfms3_config`: the C mirror of `crate::config::Config`, its constants, the conversions
//! both ways and the `tfms3_config_*` functions. The struct is passed by value; a host
//! may fill it by hand, so every conversion into the core validates.

use super::{cstr, guard, out_ref, tfms3_status, write_str};
use crate::config::{Accept, Choice, Config, Device, SearchMode, SurrogateKind, Variant, MAX_HIDDEN_LAYERS, MAX_PATH_BYTES};
use crate::error::{Error, Result};
use std::ffi::c_char;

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
/// `surrogate = "pfn"`: the PFN that ships with tfms3 (`models/`).
pub const TFMS3_SURROGATE_PFN: u32 = 2;

/// `accept`: always take the best evaluated candidate (the paper).
pub const TFMS3_ACCEPT_BEST: u32 = 0;
/// `accept`: take it only if its held-out mean beats the base policy's.
pub const TFMS3_ACCEPT_VALIDATED: u32 = 1;

/// `search_mode`: candidates rolled out by the library in a second env (default).
pub const TFMS3_SEARCH_MODE_ROLLOUT: u32 = 0;
/// `search_mode`: candidates evaluated on the live `tfms3_step` stream, one per episode.
pub const TFMS3_SEARCH_MODE_STREAM: u32 = 1;

/// `tabpfn_device`: the pure-Rust forward on the CPU.
pub const TFMS3_DEVICE_CPU: u32 = 0;
/// `tabpfn_device`: CUDA device 0; `TFMS3_DEVICE_CUDA0 + N` is `cuda:N`.
pub const TFMS3_DEVICE_CUDA0: u32 = 1;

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
    /// `surrogate`: one of `TFMS3_SURROGATE_*` ("tabpfn", "gp", "pfn"); default tabpfn (the
    /// official weights when found, else the shipped PFN).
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
    /// `tabpfn_device`: `TFMS3_DEVICE_CPU` (0, the pure-Rust forward) or
    /// `TFMS3_DEVICE_CUDA0 + N` for `cuda:N` (libtorch; needs a build with the `tch`
    /// feature and a GPU, checked at agent creation). Text: "cpu", "cuda", "cuda:N".
    pub tabpfn_device: u32,
    /// `pfn_n_estimators`: ensemble members of the shipped PFN (1).
    pub pfn_n_estimators: u32,
    /// `diag_every`: ground-truth pool diagnostic every k-th round (0 = off); outside every
    /// budget (own RNG stream, own counter `diagnostic_env_steps`).
    pub diag_every: u32,
    /// `diag_pool`: how many of the N screened candidates the diagnostic rolls out (256).
    pub diag_pool: u32,
    /// `diag_episodes`: E fresh reset seeds each pool candidate is also averaged over (0).
    pub diag_episodes: u32,
    /// `search_to_replay`: 1 = the K + T search rollouts' transitions go into the replay
    /// buffer (the paper discards them; held-out and diagnostic episodes never do) (0).
    pub search_to_replay: u32,
    /// `search_mode`: one of `TFMS3_SEARCH_MODE_*` ("rollout", "stream"); default rollout.
    pub search_mode: u32,
    /// `stream_window`: stream mode, W steps per candidate evaluation instead of an episode (0).
    pub stream_window: u64,
    /// `stream_store`: stream mode, 1 = candidate transitions go into the replay buffer (1).
    pub stream_store: u32,
    /// `stream_critic_updates`: stream mode, 1 = the critics keep training during a round (0).
    pub stream_critic_updates: u32,
}

const _: () = assert!(TFMS3_MAX_HIDDEN == MAX_HIDDEN_LAYERS && TFMS3_PATH_MAX == MAX_PATH_BYTES + 1);

/// A C boolean field: 0 or 1, anything else is refused (not silently truthy).
fn flag(key: &str, v: u32) -> Result<bool> {
    match v {
        0 => Ok(false),
        1 => Ok(true),
        v => Err(Error::invalid(format!("{key}: {v} must be 0 or 1"))),
    }
}

/// A C enum value (`TFMS3_VARIANT_*` etc.) as the core enum: the values are the
/// positions in the core's name list (a test checks the constants).
fn choice<T: Choice>(key: &str, v: u32) -> Result<T> {
    T::from_index(v as usize)
        .ok_or_else(|| Error::invalid(format!("{key}: {v} is not one of 0..{} ({})", T::NAMES.len(), T::NAMES.join(", "))))
}

/// Build `$to` from `$from`: the fields with the same name and type in both structs are
/// copied, the others are given in braces.
macro_rules! mirror {
    ($from:ident => $to:ident { $($rest:tt)* }) => {
        $to {
            seed: $from.seed, start_steps: $from.start_steps, batch_size: $from.batch_size, gamma: $from.gamma,
            tau: $from.tau, lr_actor: $from.lr_actor, lr_critic: $from.lr_critic, policy_noise: $from.policy_noise,
            noise_clip: $from.noise_clip, policy_delay: $from.policy_delay, expl_noise: $from.expl_noise,
            buffer_size: $from.buffer_size, search_start: $from.search_start, search_period: $from.search_period,
            subspace_rank: $from.subspace_rank, grad_window: $from.grad_window, grad_stride: $from.grad_stride,
            context_size: $from.context_size, inner_iters: $from.inner_iters, candidates: $from.candidates,
            trust_radius: $from.trust_radius, sample_sigma: $from.sample_sigma,
            episodes_per_candidate: $from.episodes_per_candidate, holdout_episodes: $from.holdout_episodes,
            tabpfn_n_estimators: $from.tabpfn_n_estimators, tabpfn_threads: $from.tabpfn_threads,
            pfn_n_estimators: $from.pfn_n_estimators, diag_every: $from.diag_every, diag_pool: $from.diag_pool, diag_episodes: $from.diag_episodes,
            $($rest)*
        }
    };
}

impl TryFrom<&tfms3_config> for Config {
    type Error = Error;
    /// Validates every field (a struct filled in by hand from C may hold anything).
    fn try_from(c: &tfms3_config) -> Result<Config> {
        if c.num_hidden == 0 || c.num_hidden as usize > TFMS3_MAX_HIDDEN {
            return Err(Error::invalid(format!("hidden_sizes: needs 1 to {TFMS3_MAX_HIDDEN} layers, got {}", c.num_hidden)));
        }
        let n = c
            .tabpfn_model
            .iter()
            .position(|&b| b == 0)
            .ok_or_else(|| Error::invalid("tabpfn_model: path is not NUL-terminated"))?;
        let path: Vec<u8> = c.tabpfn_model[..n].iter().map(|&b| b as u8).collect();
        let cfg = mirror!(c => Config {
            hidden_sizes: c.hidden_sizes[..c.num_hidden as usize].to_vec(),
            variant: choice::<Variant>("variant", c.variant)?,
            surrogate: choice::<SurrogateKind>("surrogate", c.surrogate)?,
            common_seed: match c.common_seed {
                0 => false,
                1 => true,
                v => return Err(Error::invalid(format!("common_seed: {v} must be 0 or 1"))),
            },
            search_to_replay: flag("search_to_replay", c.search_to_replay)?,
            search_mode: choice::<SearchMode>("search_mode", c.search_mode)?,
            stream_window: c.stream_window,
            stream_store: flag("stream_store", c.stream_store)?,
            stream_critic_updates: flag("stream_critic_updates", c.stream_critic_updates)?,
            accept: choice::<Accept>("accept", c.accept)?,
            tabpfn_model: String::from_utf8(path).map_err(|_| Error::invalid("tabpfn_model: path is not valid UTF-8"))?,
            tabpfn_device: match c.tabpfn_device {
                TFMS3_DEVICE_CPU => Device::Cpu,
                d => Device::Cuda(d - TFMS3_DEVICE_CUDA0),
            },
        });
        cfg.validate()?;
        Ok(cfg)
    }
}

impl From<&Config> for tfms3_config {
    fn from(c: &Config) -> tfms3_config {
        let mut hidden_sizes = [0u32; TFMS3_MAX_HIDDEN];
        hidden_sizes[..c.hidden_sizes.len()].copy_from_slice(&c.hidden_sizes);
        let mut tabpfn_model = [0 as c_char; TFMS3_PATH_MAX];
        for (d, s) in tabpfn_model.iter_mut().zip(c.tabpfn_model.as_bytes()) {
            *d = *s as c_char;
        }
        mirror!(c => tfms3_config {
            hidden_sizes,
            num_hidden: c.hidden_sizes.len() as u32,
            variant: c.variant.index() as u32,
            surrogate: c.surrogate.index() as u32,
            common_seed: c.common_seed as u32,
            search_to_replay: c.search_to_replay as u32,
            search_mode: c.search_mode.index() as u32,
            stream_window: c.stream_window,
            stream_store: c.stream_store as u32,
            stream_critic_updates: c.stream_critic_updates as u32,
            accept: c.accept.index() as u32,
            tabpfn_model,
            tabpfn_device: match c.tabpfn_device {
                Device::Cpu => TFMS3_DEVICE_CPU,
                Device::Cuda(n) => TFMS3_DEVICE_CUDA0 + n,
            },
        })
    }
}

/// The default configuration: Fujimoto's TD3 defaults and the paper's search defaults.
#[no_mangle]
pub extern "C" fn tfms3_config_default() -> tfms3_config {
    super::guard_or_default(|| tfms3_config::from(&Config::default()))
}

impl super::PanicOrDefault for tfms3_config {
    fn panic_value() -> Self {
        tfms3_config::from(&Config::default())
    }
}

/// The bytes an agent with this configuration and these sizes needs once its replay buffer
/// is full (networks, optimizer state, buffer, batch workspaces, the search's history and
/// basis), computed without allocating. `tfms3_agent_new` refuses a configuration that needs
/// more than this process may use (the machine's memory or `ulimit -v`).
///
/// # Safety
/// `cfg` points to a `tfms3_config`; `bytes_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_memory_bytes(
    cfg: *const tfms3_config,
    obs_dim: u32,
    act_dim: u32,
    bytes_out: *mut u64,
) -> tfms3_status {
    guard(|| {
        let c = Config::try_from(cfg.as_ref().ok_or_else(|| Error::null("cfg"))?)?;
        let out = bytes_out.as_mut().ok_or_else(|| Error::null("bytes_out"))?;
        *out = u64::try_from(crate::memory::bytes_needed(&c, obs_dim as usize, act_dim as usize)).unwrap_or(u64::MAX);
        Ok(())
    })
}

/// Set one hyperparameter by name from text, e.g. `("lr_actor", "1e-3")`,
/// `("hidden_sizes", "256,256")`, `("variant", "tfms3")`. Unknown keys and out-of-range
/// values give `TFMS3_INVALID_ARGUMENT` with a message naming the key; `cfg` is then
/// unchanged. The keys are listed in the README and in `tfms3_config`'s field comments.
/// Rules across keys (e.g. `accept = validated` needs `holdout_episodes > 0`) are checked by
/// `tfms3_config_validate()` and `tfms3_agent_new()`, so keys can be set in any order.
///
/// # Safety
/// `cfg` must point to a `tfms3_config`; `key` and `value` to NUL-terminated strings.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_set(cfg: *mut tfms3_config, key: *const c_char, value: *const c_char) -> tfms3_status {
    guard(|| {
        let c = out_ref(cfg, "cfg")?;
        let k = cstr(key, "key")?;
        let v = cstr(value, "value")?;
        let mut core = Config::try_from(&*c)?;
        core.set(k, v)?;
        *c = tfms3_config::from(&core);
        Ok(())
    })
}

/// Write the value of one key as text (NUL-terminated) into `buf` of `buf_len` bytes.
///
/// # Safety
/// `cfg` valid; `key` NUL-terminated; `buf` writable for `buf_len` bytes.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_get(
    cfg: *const tfms3_config,
    key: *const c_char,
    buf: *mut c_char,
    buf_len: usize,
) -> tfms3_status {
    guard(|| {
        let c = cfg.as_ref().ok_or_else(|| Error::null("cfg"))?;
        let v = Config::try_from(c)?.get(cstr(key, "key")?)?;
        write_str(&v, buf, buf_len, std::ptr::null_mut())
    })
}

/// Write the whole configuration as a JSON object (NUL-terminated) into `buf`.
/// `needed_out` (may be NULL) receives the size needed; call with `buf_len = 0` to ask.
///
/// # Safety
/// `cfg` valid; `buf` writable for `buf_len` bytes (may be NULL when `buf_len` is 0).
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_to_json(
    cfg: *const tfms3_config,
    buf: *mut c_char,
    buf_len: usize,
    needed_out: *mut usize,
) -> tfms3_status {
    guard(|| {
        let c = cfg.as_ref().ok_or_else(|| Error::null("cfg"))?;
        let s = Config::try_from(c)?.to_json();
        if buf_len == 0 && !needed_out.is_null() {
            *needed_out = s.len() + 1;
            return Ok(());
        }
        write_str(&s, buf, buf_len, needed_out)
    })
}

/// Check every field of a configuration (useful after filling the struct by hand).
///
/// # Safety
/// `cfg` must be valid or NULL.
#[no_mangle]
pub unsafe extern "C" fn tfms3_config_validate(cfg: *const tfms3_config) -> tfms3_status {
    guard(|| Config::try_from(cfg.as_ref().ok_or_else(|| Error::null("cfg"))?).map(|_| ()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constants_are_the_core_positions() {
        for (c, v) in [
            (TFMS3_VARIANT_TD3, Variant::Td3),
            (TFMS3_VARIANT_TFMS3, Variant::Tfms3),
            (TFMS3_VARIANT_ONESHOT, Variant::Oneshot),
            (TFMS3_VARIANT_RANDOM, Variant::Random),
        ] {
            assert_eq!(c as usize, v.index());
        }
        assert_eq!(TFMS3_SURROGATE_TABPFN as usize, SurrogateKind::Tabpfn.index());
        assert_eq!(TFMS3_SURROGATE_GP as usize, SurrogateKind::Gp.index());
        assert_eq!(TFMS3_SURROGATE_PFN as usize, SurrogateKind::Pfn.index());
        assert_eq!(TFMS3_ACCEPT_BEST as usize, Accept::Best.index());
        assert_eq!(TFMS3_ACCEPT_VALIDATED as usize, Accept::Validated.index());
        assert_eq!(TFMS3_SEARCH_MODE_ROLLOUT as usize, SearchMode::Rollout.index());
        assert_eq!(TFMS3_SEARCH_MODE_STREAM as usize, SearchMode::Stream.index());
    }

    #[test]
    fn round_trip_through_the_c_struct() {
        let mut core = Config::default();
        for (k, v) in [("hidden_sizes", "64,32,16"), ("variant", "oneshot"), ("common_seed", "off"), ("tabpfn_model", "/m.ckpt"), ("tabpfn_device", "cuda:3")]
        {
            core.set(k, v).unwrap();
        }
        let c = tfms3_config::from(&core);
        assert_eq!(Config::try_from(&c).unwrap(), core);
        assert_eq!(c.tabpfn_device, TFMS3_DEVICE_CUDA0 + 3);
        let mut bad = c;
        bad.tabpfn_device = u32::MAX;
        assert!(Config::try_from(&bad).unwrap_err().message.contains("tabpfn_device"));
        let mut bad = c;
        bad.variant = 9;
        assert!(Config::try_from(&bad).unwrap_err().message.contains("variant"));
        let mut bad = c;
        bad.tabpfn_model = [b'x' as c_char; TFMS3_PATH_MAX];
        assert!(Config::try_from(&bad).unwrap_err().message.contains("NUL"));
    }
}
