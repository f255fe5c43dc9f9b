//! All hyperparameters in one struct, with the paper's / Fujimoto's defaults, and the one
//! table that describes every key.
//!
//! Each row of the `config_table!` below gives a key's name (= the field), type, default,
//! range and one-line doc. That table drives everything that handles keys: `set` / `get`
//! from text, `validate`, the JSON written to config.json, the checkpoint's config text
//! and the README's key list (a test checks the README against the table). The same
//! names are used everywhere: the C setter, the CLI's `--set key=value`, the Python
//! keyword arguments and the FMU parameters. Unknown keys and out-of-range values are
//! errors that name the key.
//!
//! The C handle `tfms3_config` (src/ffi/config.rs) wraps this struct; C reaches it by key only.

use crate::error::{Error, Result};

/// A key whose value is one of a fixed list of names. The position in `NAMES` is the
/// value's number (`set` accepts it as well as the name).
pub trait Choice: Copy + Sized + 'static {
    /// The values' names, in the order of their numbers.
    const NAMES: &'static [&'static str];
    /// The value's number (its position in `NAMES`).
    fn index(self) -> usize;
    /// The value numbered `i`, if any.
    fn from_index(i: usize) -> Option<Self>;
    /// The value's name.
    fn name(self) -> &'static str {
        Self::NAMES[self.index()]
    }
}

macro_rules! choice_enum {
    ($(#[doc = $doc:literal])* $ty:ident { $($(#[doc = $vdoc:literal])* $variant:ident = $name:literal),+ $(,)? }) => {
        $(#[doc = $doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $ty { $($(#[doc = $vdoc])* $variant),+ }
        impl Choice for $ty {
            const NAMES: &'static [&'static str] = &[$($name),+];
            fn index(self) -> usize {
                self as usize
            }
            fn from_index(i: usize) -> Option<Self> {
                const ALL: &[$ty] = &[$($ty::$variant),+];
                ALL.get(i).copied()
            }
        }
    };
}

choice_enum! {
    /// `variant`: which algorithm runs (search_round.rs has the budget table).
    Variant {
        /// Plain TD3, no search.
        Td3 = "td3",
        /// TFM-S3: K initial rollouts, then T surrogate-guided ones (Algorithm 2).
        Tfms3 = "tfms3",
        /// One-shot ablation: K + T - 1 initial rollouts, then one guided rollout.
        Oneshot = "oneshot",
        /// Random search: K + T random subspace candidates, best kept.
        Random = "random",
    }
}

choice_enum! {
    /// `surrogate`: the model that screens candidates.
    SurrogateKind {
        /// The pretrained TabPFN v2 regressor (the paper's choice).
        Tabpfn = "tabpfn",
        /// A Gaussian process (ARD Matern-5/2, marginal-likelihood hyperparameters).
        Gp = "gp",
        /// The PFN that ships with tfms3 (`models/`, TabPFN v2 architecture, trained on a
        /// prior of search rounds); `tabpfn` falls back to it when the official weights are
        /// not found.
        Pfn = "pfn",
    }
}

choice_enum! {
    /// `accept`: when the actor takes the round's best candidate.
    Accept {
        /// Always take the best evaluated candidate (the paper).
        Best = "best",
        /// Take it only if its held-out mean beats the base policy's.
        Validated = "validated",
    }
}

choice_enum! {
    /// `search_mode`: where a round's candidates are evaluated.
    SearchMode {
        /// The library rolls candidates out in an env the host hands to `tfms3_search_round`
        /// (or to `tfms3_train`), resetting it at will.
        Rollout = "rollout",
        /// On the live stream of `tfms3_step`: each of the next episodes (or windows) acts with
        /// one candidate; no second environment, no reset by the library.
        Stream = "stream",
    }
}

/// `tabpfn_device`: where the TabPFN screening runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Device {
    /// The pure-Rust forward (no libtorch).
    Cpu,
    /// CUDA device N through libtorch (needs the `tch` cargo feature and a GPU).
    Cuda(u32),
}

impl Device {
    /// Most CUDA device index accepted.
    pub const MAX_CUDA_INDEX: u32 = 255;

    /// "cpu", "cuda" (= cuda:0) or "cuda:N".
    pub fn parse(key: &str, v: &str) -> Result<Device> {
        let t = v.trim().to_ascii_lowercase();
        let bad = || Error::invalid(format!("{key}: '{v}' is not cpu, cuda or cuda:N (N in 0..={})", Device::MAX_CUDA_INDEX));
        match t.as_str() {
            "cpu" => Ok(Device::Cpu),
            "cuda" => Ok(Device::Cuda(0)),
            _ => match t.strip_prefix("cuda:").map(|n| n.parse::<u32>()) {
                Some(Ok(n)) if n <= Device::MAX_CUDA_INDEX => Ok(Device::Cuda(n)),
                _ => Err(bad()),
            },
        }
    }

    /// "cpu" or "cuda:N" (what `parse` reads back).
    pub fn name(self) -> String {
        match self {
            Device::Cpu => "cpu".into(),
            Device::Cuda(n) => format!("cuda:{n}"),
        }
    }
}

/// Most hidden layers `hidden_sizes` may list.
pub const MAX_HIDDEN_LAYERS: usize = 8;
/// Longest `stream_window`. A window carries on through truncations, so on a task that only
/// truncates nothing but W ends it: bounded, every round of stream mode ends after at most
/// (K + T) x episodes_per_candidate x W steps (`tfms3_train` in stream mode returns).
pub const MAX_STREAM_WINDOW: u64 = 1_000_000;
/// Longest `tabpfn_model` path in bytes.
pub const MAX_PATH_BYTES: usize = 1023;

/// A key's type and range, and how to reach its field.
pub enum Field {
    /// An unsigned integer in `[lo, hi]`.
    // The variants' fields are the bounds their docs name and the `Config` field's getter and
    // setter: one doc line each would only repeat that.
    #[allow(missing_docs)]
    Int { lo: u64, hi: u64, get: fn(&Config) -> u64, set: fn(&mut Config, u64) },
    /// A finite float in `[lo, hi]` (`(lo, hi]` when `lo_open`).
    #[allow(missing_docs)] // as Int
    Float { lo: f64, hi: f64, lo_open: bool, get: fn(&Config) -> f64, set: fn(&mut Config, f64) },
    /// true / false (text: true/false, on/off, yes/no, 1/0).
    #[allow(missing_docs)] // as Int
    Bool { get: fn(&Config) -> bool, set: fn(&mut Config, bool) },
    /// One of `names` (text: the name, or its position).
    #[allow(missing_docs)] // as Int
    Choice { names: &'static [&'static str], get: fn(&Config) -> usize, set: fn(&mut Config, usize) },
    /// 1 to `max_len` integers in `[lo, hi]` (text: "256,256").
    #[allow(missing_docs)] // as Int
    Widths { max_len: usize, lo: u64, hi: u64, get: fn(&Config) -> &[u32], set: fn(&mut Config, Vec<u32>) },
    /// `cpu`, `cuda` or `cuda:N`.
    #[allow(missing_docs)] // as Int
    Device { get: fn(&Config) -> Device, set: fn(&mut Config, Device) },
    /// `min_len` to `max_len` integers in `[lo, hi]` (text: "300000,490000"; "" = none, where
    /// `min_len` is 0).
    #[allow(missing_docs)] // as Int
    List { min_len: usize, max_len: usize, lo: u64, hi: u64, get: fn(&Config) -> &[u64], set: fn(&mut Config, Vec<u64>) },
    /// A file path of at most `max_bytes` bytes without NUL; empty = not set.
    #[allow(missing_docs)] // as Int
    Path { max_bytes: usize, get: fn(&Config) -> &str, set: fn(&mut Config, String) },
}

/// One row of the key table.
pub struct Key {
    /// The key's name (= the `Config` field's).
    pub name: &'static str,
    /// One line.
    pub doc: &'static str,
    /// Its type, range and accessors.
    pub field: Field,
}

macro_rules! field {
    (Int, $name:ident, $lo:expr, $hi:expr) => {
        Field::Int { lo: $lo, hi: $hi, get: |c| c.$name as u64, set: |c, v| c.$name = v as _ }
    };
    (Float, $name:ident, $lo:expr, $hi:expr) => {
        Field::Float { lo: $lo, hi: $hi, lo_open: false, get: |c| c.$name, set: |c, v| c.$name = v }
    };
    (FloatPos, $name:ident, $lo:expr, $hi:expr) => {
        Field::Float { lo: $lo, hi: $hi, lo_open: true, get: |c| c.$name, set: |c, v| c.$name = v }
    };
    (Bool, $name:ident,) => {
        Field::Bool { get: |c| c.$name, set: |c, v| c.$name = v }
    };
    (Choice, $name:ident, $t:ty) => {
        Field::Choice {
            names: <$t as Choice>::NAMES,
            get: |c| c.$name.index(),
            set: |c, i| c.$name = <$t as Choice>::from_index(i).expect("index of a NAMES entry"),
        }
    };
    (Widths, $name:ident, $max:expr, $lo:expr, $hi:expr) => {
        Field::Widths { max_len: $max, lo: $lo, hi: $hi, get: |c| &c.$name[..], set: |c, v| c.$name = v }
    };
    (List, $name:ident, $min:expr, $max:expr, $lo:expr, $hi:expr) => {
        Field::List { min_len: $min, max_len: $max, lo: $lo, hi: $hi, get: |c| &c.$name[..], set: |c, v| c.$name = v }
    };
    (Device, $name:ident,) => {
        Field::Device { get: |c| c.$name, set: |c, v| c.$name = v }
    };
    (Path, $name:ident, $max:expr) => {
        Field::Path { max_bytes: $max, get: |c| c.$name.as_str(), set: |c, v| c.$name = v }
    };
}

macro_rules! config_table {
    ($(#[doc = $doc:literal] $name:ident: $ty:ty = $default:expr, $kind:ident($($arg:tt)*);)*) => {
        /// Every hyperparameter of TD3 and of the TFM-S3 search (the key table's rows).
        #[derive(Clone, Debug, PartialEq)]
        pub struct Config {
            $(#[doc = $doc] pub $name: $ty,)*
        }

        impl Default for Config {
            fn default() -> Self {
                Config { $($name: $default,)* }
            }
        }

        /// The key table, in the order `to_json` and checkpoints write the keys.
        pub static KEYS: &[Key] = &[$(Key { name: stringify!($name), doc: $doc, field: field!($kind, $name, $($arg)*) },)*];
    };
}

config_table! {
    // ---- TD3 (Fujimoto et al., reference implementation defaults) ----
    /// seed of every random number the agent draws
    seed: u64 = 0, Int(0, u64::MAX);
    /// initial uniform-random steps before the policy acts
    start_steps: u64 = 25_000, Int(0, u64::MAX / 2);
    /// mini-batch size of every update
    batch_size: u32 = 256, Int(1, 1 << 20);
    /// discount
    gamma: f64 = 0.99, Float(0.0, 1.0);
    /// target network Polyak factor
    tau: f64 = 0.005, Float(0.0, 1.0);
    /// Adam learning rate of the actor
    lr_actor: f64 = 3e-4, Float(0.0, 1.0);
    /// Adam learning rate of the critics
    lr_critic: f64 = 3e-4, Float(0.0, 1.0);
    /// target policy smoothing noise std, in units of the action scale
    policy_noise: f64 = 0.2, Float(0.0, 1e3);
    /// clip of the target policy noise, in units of the action scale
    noise_clip: f64 = 0.5, Float(0.0, 1e3);
    /// critic updates per actor / target update
    policy_delay: u32 = 2, Int(1, 1 << 20);
    /// Gaussian exploration noise std, in units of the action scale
    expl_noise: f64 = 0.1, Float(0.0, 1e3);
    /// widths of the hidden layers of actor and critics, e.g. "256,256"
    hidden_sizes: Vec<u32> = vec![256, 256], Widths(MAX_HIDDEN_LAYERS, 1, 65536);
    /// replay buffer capacity in transitions
    buffer_size: u64 = 1_000_000, Int(1, 1 << 31);
    /// threads of the TD3 update and the round's subspace basis: 1, or 2 (critics, actor products, Gram and projection split; bit-identical to 1)
    threads: u32 = 1, Int(1, 2);
    // ---- TFM-S3 search (paper, Section IV) ----
    /// td3 (no search), tfms3, oneshot or random
    variant: Variant = Variant::Tfms3, Choice(Variant);
    /// tabpfn (official weights if found, else the shipped PFN), pfn (the shipped PFN) or gp
    surrogate: SurrogateKind = SurrogateKind::Tabpfn, Choice(SurrogateKind);
    /// M_start, env step of the first search round
    search_start: u64 = 150_000, Int(0, u64::MAX / 2);
    /// M, env steps between search rounds
    search_period: u64 = 10_000, Int(1, u64::MAX / 2);
    /// r, subspace dimension
    subspace_rank: u32 = 15, Int(1, 4096);
    /// Q, number of actor-gradient snapshots kept
    grad_window: u32 = 64, Int(1, 65536);
    /// keep one actor gradient out of every grad_stride updates
    grad_stride: u32 = 1, Int(1, u32::MAX as u64);
    /// K, initial context rollouts, the center z = 0 included
    context_size: u32 = 16, Int(1, 65536);
    /// T, surrogate-guided refinement iterations
    inner_iters: u32 = 16, Int(0, 65536);
    /// N, candidates screened by the surrogate per iteration
    candidates: u32 = 256, Int(1, 1 << 20);
    /// r_local, radius of the l2 ball candidates are projected onto
    trust_radius: f64 = 0.01, FloatPos(0.0, 1e6);
    /// sigma, std of the Gaussian candidate perturbations
    sample_sigma: f64 = 0.005, Float(0.0, 1e6);
    /// deterministic episodes averaged into one J(theta)
    episodes_per_candidate: u32 = 1, Int(1, 10_000);
    /// every candidate of a round uses the same reset seed(s)
    common_seed: bool = true, Bool();
    /// H, fresh-seed episodes re-evaluating theta* and theta_base (0 = off)
    holdout_episodes: u32 = 0, Int(0, 100_000);
    /// best (always take the best candidate) or validated (only if its held-out mean wins)
    accept: Accept = Accept::Best, Choice(Accept);
    /// ensemble members of the shipped PFN (surrogate pfn, or tabpfn without official weights)
    pfn_n_estimators: u32 = 1, Int(1, 256);
    /// TabPFN ensemble members (official weights)
    tabpfn_n_estimators: u32 = 8, Int(1, 256);
    /// threads the TabPFN screening runs its ensemble members on (same predictions)
    tabpfn_threads: u32 = 1, Int(1, 256);
    /// path of tabpfn-v2-regressor.ckpt; empty = $TFMS3_TABPFN_MODEL, then the official cache
    tabpfn_model: String = String::new(), Path(MAX_PATH_BYTES);
    /// where the TabPFN screening runs: cpu (pure Rust) or cuda / cuda:N (libtorch, feature tch)
    tabpfn_device: Device = Device::Cpu, Device();
    // ---- diagnostics (outside every budget: own RNG stream, own counter) ----
    /// ground-truth pool diagnostic every k-th round (0 = off): roll out the first guided iteration's screened candidates
    diag_every: u32 = 0, Int(0, u32::MAX as u64);
    /// how many of the N screened candidates the diagnostic rolls out (all N when larger)
    diag_pool: u32 = 256, Int(1, 1 << 20);
    /// E: the diagnostic also averages each candidate over E fresh reset seeds (0 = only the round's seed)
    diag_episodes: u32 = 0, Int(0, 10_000);
    /// P: the diagnostic's signal floor: theta_base on P fresh seeds, and P subspace perturbations of norm 1e-6 and of 1e-4 on the round's seed (0 = off)
    diag_floor: u32 = 0, Int(0, 65_536);
    /// variant td3: a measurement-only round (tfms3's K, T, N, radius, surrogate) every k-th scheduled round, at the end of the episode it falls in; never applied, training unchanged (0 = off; tfms3_train* only)
    probe_every: u32 = 0, Int(0, u32::MAX as u64);
    /// env steps after which (at the end of the episode they fall in) every round design runs once on the current actor, measured only (empty = none; tfms3_train* only)
    design_steps: Vec<u64> = Vec::new(), List(0, 64, 1, u64::MAX / 2);
    /// round designs: trust_radius and sample_sigma multipliers
    design_radii: Vec<u64> = vec![1, 3, 10, 30, 100], List(1, 16, 1, 1_000_000);
    /// round designs: episodes_per_candidate values (each crossed with every radius and with the pfn / gp / random pickers)
    design_episodes: Vec<u64> = vec![1, 2, 4], List(1, 16, 1, 10_000);
    // ---- beyond the paper ----
    /// store the K + T search rollouts' transitions in the replay buffer (the paper discards them)
    search_to_replay: bool = false, Bool();
    // ---- streaming search (search_mode = stream) ----
    /// rollout (the library rolls candidates out in a second env) or stream (on the live tfms3_step stream, one candidate per episode)
    search_mode: SearchMode = SearchMode::Rollout, Choice(SearchMode);
    /// stream mode: evaluate a candidate over W steps instead of an episode (0 = episodes; for long or continuing tasks)
    stream_window: u64 = 0, Int(0, MAX_STREAM_WINDOW);
    /// stream mode: store the candidates' transitions in the replay buffer (real experience)
    stream_store: bool = true, Bool();
    /// stream mode: keep updating the critics during a round (the actor stays fixed; off = pause all updates)
    stream_critic_updates: bool = false, Bool();
}

/// A float literal; one that is not zero but rounds to 0 or to a subnormal ("1e-400",
/// "1e-310") is refused rather than silently taken as (almost) zero.
fn parse_float(key: &str, v: &str) -> Result<f64> {
    let t = v.trim();
    let x: f64 = t.parse().map_err(|_| Error::invalid(format!("{key}: '{v}' is not a number")))?;
    let mantissa = t.split(['e', 'E']).next().unwrap_or("");
    let nonzero = mantissa.chars().any(|ch| ch.is_ascii_digit() && ch != '0');
    if nonzero && (x == 0.0 || !x.is_normal()) && x.is_finite() {
        return Err(Error::invalid(format!("{key}: '{v}' underflows to {x:e} (too small to be represented)")));
    }
    Ok(x)
}

/// `_` only as a thousands separator ("1_000_000"), as people write it; "4_2" is a typo.
fn digit_groups_ok(t: &str) -> bool {
    let mut groups = t.split('_');
    let first = groups.next().unwrap_or("");
    !first.is_empty() && first.len() <= 3 && groups.all(|g| g.len() == 3)
}

fn parse_int(key: &str, v: &str, lo: u64, hi: u64) -> Result<u64> {
    let raw = v.trim();
    if raw.contains('_') && !digit_groups_ok(raw) {
        return Err(Error::invalid(format!("{key}: '{v}' puts '_' where a thousands separator cannot be (write 1_000_000 or 1000000)")));
    }
    let t = raw.replace('_', "");
    let x: u64 = match t.parse::<u64>() {
        Ok(x) => x,
        // Accept integral decimals such as "1e6" or "25000.0", read exactly from the digits:
        // through an f64, "18446744073709551616" (2^64) saturated to 2^64 - 1 and
        // "9007199254740993.0" rounded to ...992, numbers bent silently.
        Err(_) => match exact_decimal(&t) {
            Some(Some(x)) => x,
            Some(None) => return Err(Error::invalid(format!("{key}: {} is out of range [{lo}, {hi}]", t))),
            None => return Err(Error::invalid(format!("{key}: '{v}' is not a non-negative integer"))),
        },
    };
    check_int(key, x, lo, hi)?;
    Ok(x)
}

/// `t` as an exact non-negative integer written in decimal ("25000", "25000.0", "2.5e4",
/// "1E6"): Some(Some(x)); Some(None) when it is such an integer but above u64::MAX; None when
/// it is not an integer (a fraction, a sign, anything else).
fn exact_decimal(t: &str) -> Option<Option<u64>> {
    let (mant, exp) = match t.find(['e', 'E']) {
        Some(i) => (&t[..i], t[i + 1..].strip_prefix('+').unwrap_or(&t[i + 1..]).parse::<i32>().ok()?),
        None => (t, 0),
    };
    let (int, frac) = mant.split_once('.').unwrap_or((mant, ""));
    if int.is_empty() && frac.is_empty() || !int.bytes().chain(frac.bytes()).all(|b| b.is_ascii_digit()) {
        return None;
    }
    // digits * 10^(exp - frac digits), an integer iff the digits shifted out are zeros.
    let digits = format!("{int}{frac}");
    let shift = exp as i64 - frac.len() as i64;
    let digits = digits.trim_start_matches('0');
    let (kept, dropped) = if shift >= 0 {
        (digits, "")
    } else {
        digits.split_at(digits.len().saturating_sub((-shift) as usize))
    };
    if dropped.bytes().any(|b| b != b'0') {
        return None;
    }
    let mut x: u64 = 0;
    for b in kept.bytes() {
        x = match x.checked_mul(10).and_then(|x| x.checked_add((b - b'0') as u64)) {
            Some(x) => x,
            None => return Some(None),
        };
    }
    for _ in 0..shift.max(0) {
        if x == 0 {
            break;
        }
        x = match x.checked_mul(10) {
            Some(x) => x,
            None => return Some(None),
        };
    }
    Some(Some(x))
}

fn check_int(key: &str, x: u64, lo: u64, hi: u64) -> Result<()> {
    if x < lo || x > hi {
        return Err(Error::invalid(format!("{key}: {x} is out of range [{lo}, {hi}]")));
    }
    Ok(())
}

fn check_float(key: &str, x: f64, lo: f64, hi: f64, lo_open: bool) -> Result<()> {
    let below = if lo_open { x <= lo } else { x < lo };
    if !x.is_finite() || below || x > hi {
        let open = if lo_open { "(" } else { "[" };
        return Err(Error::invalid(format!("{key}: {x} is out of range {open}{lo}, {hi}]")));
    }
    Ok(())
}

fn parse_bool(key: &str, v: &str) -> Result<bool> {
    match v.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "on" | "yes" => Ok(true),
        "0" | "false" | "off" | "no" => Ok(false),
        _ => Err(Error::invalid(format!("{key}: '{v}' is not a boolean (true/false, on/off, 1/0)"))),
    }
}

fn parse_choice(key: &str, v: &str, names: &[&str]) -> Result<usize> {
    let t = v.trim().to_ascii_lowercase();
    if let Some(i) = names.iter().position(|n| *n == t) {
        return Ok(i);
    }
    if let Ok(i) = t.parse::<usize>() {
        if i < names.len() {
            return Ok(i);
        }
    }
    Err(Error::invalid(format!("{key}: '{v}' is not one of {}", names.join(", "))))
}

fn check_path(key: &str, s: &str, max_bytes: usize) -> Result<()> {
    if s.len() > max_bytes || s.contains('\0') {
        return Err(Error::invalid(format!("{key}: path must be shorter than {} bytes and contain no NUL", max_bytes + 1)));
    }
    Ok(())
}

fn check_widths(key: &str, w: &[u32], max_len: usize, lo: u64, hi: u64) -> Result<()> {
    if w.is_empty() || w.len() > max_len {
        return Err(Error::invalid(format!("{key}: needs 1 to {max_len} layers, got {}", w.len())));
    }
    if let Some(&x) = w.iter().find(|&&x| (x as u64) < lo || x as u64 > hi) {
        return Err(Error::invalid(format!("{key}: width {x} is out of range [{lo}, {hi}]")));
    }
    Ok(())
}

/// The table row of `name`.
pub fn key(name: &str) -> Result<&'static Key> {
    KEYS.iter().find(|k| k.name == name).ok_or_else(|| {
        let names: Vec<&str> = KEYS.iter().map(|k| k.name).collect();
        Error::invalid(format!("unknown config key '{name}' (known keys: {})", names.join(", ")))
    })
}

impl Key {
    /// Parse `value` and store it into `c` (range-checked, nothing else validated).
    fn parse_into(&self, c: &mut Config, value: &str) -> Result<()> {
        let k = self.name;
        match &self.field {
            Field::Int { lo, hi, set, .. } => set(c, parse_int(k, value, *lo, *hi)?),
            Field::Float { lo, hi, lo_open, set, .. } => {
                let x = parse_float(k, value)?;
                check_float(k, x, *lo, *hi, *lo_open)?;
                set(c, x)
            }
            Field::Bool { set, .. } => set(c, parse_bool(k, value)?),
            Field::Device { set, .. } => set(c, Device::parse(k, value)?),
            Field::Choice { names, set, .. } => set(c, parse_choice(k, value, names)?),
            Field::Widths { max_len, lo, hi, set, .. } => {
                // Comma-separated, nothing else: "256,,256" or "16 x 16" are mistakes to report,
                // not layouts to guess.
                let parts: Vec<&str> = value.split(',').map(str::trim).collect();
                if let Some(i) = parts.iter().position(|p| p.is_empty()) {
                    return Err(Error::invalid(format!(
                        "{k}: '{value}' has an empty width at position {i} (write widths as \"256,256\")"
                    )));
                }
                if parts.is_empty() || parts.len() > *max_len {
                    return Err(Error::invalid(format!("{k}: '{value}' must list 1 to {max_len} widths, e.g. \"256,256\"")));
                }
                let w = parts.iter().map(|p| parse_int(k, p, *lo, *hi).map(|x| x as u32)).collect::<Result<Vec<u32>>>()?;
                set(c, w)
            }
            Field::List { min_len, max_len, lo, hi, set, .. } => {
                let t = value.trim();
                let parts: Vec<&str> = if t.is_empty() { Vec::new() } else { t.split(',').map(str::trim).collect() };
                if let Some(i) = parts.iter().position(|p| p.is_empty()) {
                    return Err(Error::invalid(format!("{k}: '{value}' has an empty entry at position {i} (write \"1,3,10\")")));
                }
                if parts.len() < *min_len || parts.len() > *max_len {
                    return Err(Error::invalid(format!("{k}: '{value}' must list {min_len} to {max_len} integers")));
                }
                set(c, parts.iter().map(|p| parse_int(k, p, *lo, *hi)).collect::<Result<Vec<u64>>>()?)
            }
            Field::Path { max_bytes, set, .. } => {
                check_path(k, value, *max_bytes)?;
                set(c, value.to_string())
            }
        }
        Ok(())
    }

    /// Check the field's value in `c` against the row's type and range.
    fn check(&self, c: &Config) -> Result<()> {
        let k = self.name;
        match &self.field {
            Field::Int { lo, hi, get, .. } => check_int(k, get(c), *lo, *hi),
            Field::Float { lo, hi, lo_open, get, .. } => check_float(k, get(c), *lo, *hi, *lo_open),
            Field::Bool { .. } | Field::Choice { .. } => Ok(()),
            Field::Device { get, .. } => match get(c) {
                Device::Cuda(n) if n > Device::MAX_CUDA_INDEX => Err(Error::invalid(format!("{k}: cuda:{n} is out of range"))),
                _ => Ok(()),
            },
            Field::Widths { max_len, lo, hi, get, .. } => check_widths(k, get(c), *max_len, *lo, *hi),
            Field::List { min_len, max_len, lo, hi, get, .. } => {
                let v = get(c);
                if v.len() < *min_len || v.len() > *max_len {
                    return Err(Error::invalid(format!("{k}: needs {min_len} to {max_len} entries, got {}", v.len())));
                }
                match v.iter().find(|&&x| x < *lo || x > *hi) {
                    Some(x) => Err(Error::invalid(format!("{k}: {x} is out of range [{lo}, {hi}]"))),
                    None => Ok(()),
                }
            }
            Field::Path { max_bytes, get, .. } => check_path(k, get(c), *max_bytes),
        }
    }

    /// The field's value in `c` as text (what `set` parses back).
    pub fn text(&self, c: &Config) -> String {
        match &self.field {
            Field::Int { get, .. } => get(c).to_string(),
            // Shortest representation that round-trips.
            Field::Float { get, .. } => format!("{:?}", get(c)),
            Field::Bool { get, .. } => get(c).to_string(),
            Field::Device { get, .. } => get(c).name(),
            Field::Choice { names, get, .. } => names[get(c)].to_string(),
            Field::Widths { get, .. } => get(c).iter().map(|h| h.to_string()).collect::<Vec<_>>().join(","),
            Field::List { get, .. } => get(c).iter().map(|h| h.to_string()).collect::<Vec<_>>().join(","),
            Field::Path { get, .. } => get(c).to_string(),
        }
    }

    /// The field's value in `c` as a JSON value.
    fn json(&self, c: &Config) -> String {
        match &self.field {
            Field::Int { .. } | Field::Float { .. } | Field::Bool { .. } => self.text(c),
            Field::Widths { .. } | Field::List { .. } => format!("[{}]", self.text(c)),
            Field::Choice { .. } | Field::Path { .. } | Field::Device { .. } => json_string(&self.text(c)),
        }
    }

    /// The type and range for documentation, e.g. "integer in [1, 1048576]".
    pub fn range_doc(&self) -> String {
        match &self.field {
            Field::Int { lo, hi, .. } => format!("integer in [{lo}, {hi}]"),
            Field::Float { lo, hi, lo_open, .. } => format!("number in {}{lo:?}, {hi:?}]", if *lo_open { "(" } else { "[" }),
            Field::Bool { .. } => "true / false".into(),
            Field::Device { .. } => "cpu / cuda / cuda:N".into(),
            Field::Choice { names, .. } => names.join(" / "),
            Field::Widths { max_len, lo, hi, .. } => format!("1 to {max_len} integers in [{lo}, {hi}]"),
            Field::List { min_len, max_len, lo, hi, .. } => format!("{min_len} to {max_len} integers in [{lo}, {hi}]"),
            Field::Path { max_bytes, .. } => format!("path of at most {max_bytes} bytes"),
        }
    }
}

impl Config {
    /// Set one hyperparameter by name from its text value. A failed set changes nothing.
    /// Only the key's own range is checked here: rules across keys (`validate`) run when the
    /// configuration is used (agent creation, `tfms3_config_validate`), so that the order in
    /// which keys are set does not matter.
    pub fn set(&mut self, key_name: &str, value: &str) -> Result<()> {
        let k = key(key_name)?;
        let mut c = self.clone();
        k.parse_into(&mut c, value)?;
        k.check(&c)?;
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

    /// The value of one key as text (the inverse of `set`).
    pub fn get(&self, key_name: &str) -> Result<String> {
        Ok(key(key_name)?.text(self))
    }

    /// The TabPFN checkpoint path, if one was set.
    pub fn tabpfn_model_path(&self) -> Option<&str> {
        (!self.tabpfn_model.is_empty()).then_some(self.tabpfn_model.as_str())
    }

    /// Check every field against its table row.
    pub fn validate(&self) -> Result<()> {
        KEYS.iter().try_for_each(|k| k.check(self))?;
        // Rules across keys: a configuration that cannot work fails here, not at a round.
        if self.probe_every > 0 && self.variant != Variant::Td3 {
            return Err(Error::invalid(format!(
                "probe_every = {}: probe rounds measure a td3 run (variant td3); a {} run's own rounds are measured \
                 (holdout_episodes, diag_every)",
                self.probe_every,
                self.variant.name()
            )));
        }
        if self.measures() && self.inner_iters == 0 {
            return Err(Error::invalid(
                "probe_every / design_steps: probe rounds and the surrogate pickers of the round designs need inner_iters >= 1",
            ));
        }
        if !self.design_steps.is_empty() && self.holdout_episodes == 0 {
            return Err(Error::invalid(
                "design_steps: a round design is measured by its held-out gain, so it needs holdout_episodes > 0",
            ));
        }
        let probed = self.variant == Variant::Td3 && self.probe_every > 0;
        if self.diag_every > 0
            && !probed
            && (!matches!(self.variant, Variant::Tfms3 | Variant::Oneshot) || (self.variant == Variant::Tfms3 && self.inner_iters == 0))
        {
            return Err(Error::invalid(format!(
                "diag_every = {}: the pool diagnostic rolls out the candidates a surrogate screened, so it needs \
                 variant tfms3 (with inner_iters >= 1) or oneshot, or td3 with probe_every > 0, not {}",
                self.diag_every,
                self.variant.name()
            )));
        }
        if self.search_mode == SearchMode::Stream {
            let what = if self.holdout_episodes > 0 {
                Some("holdout_episodes > 0 (a held-out check needs fresh-seed episodes)")
            } else if self.diag_every > 0 {
                Some("diag_every > 0 (the pool diagnostic needs hundreds of extra episodes)")
            } else if self.measures() {
                Some("probe_every / design_steps (measurement rounds need episodes of their own)")
            } else {
                None
            };
            if let Some(w) = what {
                return Err(Error::invalid(format!(
                    "search_mode = stream does not support {w}: on a single live plant they would be extra \
                     episodes; measure them with search_mode = rollout"
                )));
            }
        }
        self.check_surrogate_context()?;
        if self.accept == Accept::Validated && self.holdout_episodes == 0 && self.variant != Variant::Td3 {
            return Err(Error::invalid(
                "accept = validated needs holdout_episodes > 0: it takes theta* only if its held-out mean beats theta_base's",
            ));
        }
        Ok(())
    }

    /// Whether the run has measurement-only rounds (`crate::search::measure`): td3 probe rounds
    /// or round designs.
    pub fn measures(&self) -> bool {
        (self.variant == Variant::Td3 && self.probe_every > 0) || !self.design_steps.is_empty()
    }

    /// The largest context a round's surrogate is fitted on: K rows for one-shot, K + T - 1
    /// for TFM-S3 (the last iteration's fit holds every earlier pick; so for a run's probe
    /// rounds and round designs); 0 without a surrogate.
    pub fn max_surrogate_context(&self) -> u64 {
        let tfms3 = self.context_size as u64 + (self.inner_iters as u64).saturating_sub(1);
        if self.measures() {
            return tfms3.max(if self.variant == Variant::Oneshot { self.context_size as u64 } else { 0 });
        }
        match self.variant {
            Variant::Tfms3 => self.context_size as u64 + (self.inner_iters as u64).saturating_sub(1),
            Variant::Oneshot => self.context_size as u64,
            Variant::Td3 | Variant::Random => 0,
        }
    }

    /// A TabPFN surrogate (the official weights or the shipped PFN) is held to tabpfn 2.2.1's
    /// pretraining limits, as every other TabPFN entry point is: `subspace_rank` features at
    /// most `MAX_NUMBER_OF_FEATURES`, a context of at most `MAX_NUMBER_OF_SAMPLES` rows, and
    /// on the CPU `MAX_CPU_SAMPLES` (the attention over the context is quadratic in its rows;
    /// `$TABPFN_ALLOW_CPU_LARGE_DATASET` lifts that one, as in the official package).
    fn check_surrogate_context(&self) -> Result<()> {
        use crate::search::tabpfn_limits::check_pretraining_limits;
        let rows = self.max_surrogate_context();
        if rows == 0 || self.surrogate == SurrogateKind::Gp {
            return Ok(());
        }
        // The fit-time rule of every TabPFN entry point, with the keys that set its sizes.
        let on_cpu = self.tabpfn_device == Device::Cpu;
        let how = "lower the keys named above, or set surrogate = gp,";
        let name = self.surrogate.name();
        check_pretraining_limits(0, self.subspace_rank as usize, on_cpu, false, how)
            .map_err(|e| Error::invalid(format!("subspace_rank = {} (surrogate = {name}): {}", self.subspace_rank, e.message)))?;
        let ctx = if self.variant == Variant::Tfms3 || self.measures() {
            format!("context_size + inner_iters - 1 = {} + {} - 1 = {rows}", self.context_size, self.inner_iters)
        } else {
            format!("context_size = {rows}")
        };
        check_pretraining_limits(usize::try_from(rows).unwrap_or(usize::MAX), 0, on_cpu, false, how)
            .map_err(|e| Error::invalid(format!("{ctx} context rows (surrogate = {name}): {}", e.message)))
    }

    /// All keys as one JSON object (numbers as numbers, names as strings).
    pub fn to_json(&self) -> String {
        let mut s = String::from("{\n");
        for (i, k) in KEYS.iter().enumerate() {
            s.push_str(&format!("  \"{}\": {}{}\n", k.name, k.json(self), if i + 1 < KEYS.len() { "," } else { "" }));
        }
        s.push('}');
        s
    }

    /// The checkpoint's config text: one `key=value` line per key, in table order.
    pub fn to_text(&self) -> String {
        KEYS.iter().map(|k| format!("{}={}\n", k.name, k.text(self))).collect()
    }

    /// The README's key list: one markdown table row per key (`tfms3 config-keys` prints it).
    pub fn markdown_table() -> String {
        let d = Config::default();
        let mut s = String::from("| key | default | type / range | meaning |\n|---|---|---|---|\n");
        for k in KEYS {
            let def = k.text(&d);
            let def = if def.is_empty() { "(empty)".to_string() } else { format!("`{def}`") };
            s.push_str(&format!("| `{}` | {def} | {} | {} |\n", k.name, k.range_doc(), k.doc.trim()));
        }
        s
    }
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
        assert_eq!(c.hidden_sizes, [256, 256]);
        assert_eq!(c.search_start, 150_000);
        assert_eq!(c.search_period, 10_000);
        assert_eq!((c.subspace_rank, c.context_size, c.inner_iters, c.candidates), (15, 16, 16, 256));
        c.validate().unwrap();
    }

    #[test]
    fn every_key_round_trips() {
        let c = Config::default();
        for k in KEYS {
            let v = c.get(k.name).unwrap();
            let mut d = Config::default();
            d.set(k.name, &v).unwrap_or_else(|e| panic!("{}={v}: {e}", k.name));
            assert_eq!(c, d, "{}", k.name);
        }
        // And a non-default value of every key, through set -> get -> set.
        let mut e = Config::default();
        for (k, v) in [
            ("seed", "7"),
            ("gamma", "0.5"),
            ("hidden_sizes", "64,32,16"),
            ("variant", "random"),
            ("common_seed", "false"),
            ("accept", "validated"),
            ("tabpfn_model", "/x/y.ckpt"),
            ("trust_radius", "0.25"),
        ] {
            e.set(k, v).unwrap();
        }
        let mut f = Config::default();
        for line in e.to_text().lines() {
            f.set_pair(line).unwrap();
        }
        assert_eq!(e, f);
    }

    #[test]
    fn keys_are_unique_and_documented() {
        let mut names: Vec<&str> = KEYS.iter().map(|k| k.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), KEYS.len());
        assert!(KEYS.iter().all(|k| !k.doc.trim().is_empty() && !k.doc.contains('\n')));
    }

    #[test]
    fn validate_uses_the_table_ranges() {
        // set's range and validate's range are the same row (they used to disagree).
        let c = Config { policy_noise: 2e3, ..Config::default() };
        assert!(c.validate().unwrap_err().message.contains("policy_noise"));
        let c = Config { hidden_sizes: vec![], ..Config::default() };
        assert!(c.validate().unwrap_err().message.contains("hidden_sizes"));
        let c = Config { trust_radius: 0.0, ..Config::default() };
        assert!(c.validate().unwrap_err().message.contains("trust_radius"));
    }

    #[test]
    fn a_tabpfn_context_beyond_the_pretraining_limits_fails_at_validate() {
        let mut c = Config::default();
        c.validate().unwrap();
        c.context_size = 990;
        c.inner_iters = 11; // 990 + 10 = 1000 rows: the CPU limit itself
        c.validate().unwrap();
        c.inner_iters = 12;
        let e = c.validate().unwrap_err().message;
        assert!(e.contains("context_size + inner_iters - 1") && e.contains("1001") && e.contains("1000"), "{e}");
        // The GP has no such limit; one-shot fits K rows only; td3 has no surrogate.
        c.surrogate = SurrogateKind::Gp;
        c.validate().unwrap();
        c.surrogate = SurrogateKind::Pfn;
        assert!(c.validate().is_err());
        c.variant = Variant::Oneshot;
        c.validate().unwrap();
        c.variant = Variant::Td3;
        c.context_size = 65536;
        c.validate().unwrap();
        // Off the CPU the limit is 10000 rows.
        c.variant = Variant::Tfms3;
        c.tabpfn_device = Device::Cuda(0);
        c.context_size = 9000;
        c.validate().unwrap();
        c.context_size = 10_001;
        c.inner_iters = 1;
        assert!(c.validate().unwrap_err().message.contains("10000"));
        let mut c = Config { subspace_rank: 501, ..Config::default() };
        assert!(c.validate().unwrap_err().message.contains("subspace_rank = 501"));
        c.surrogate = SurrogateKind::Gp;
        c.validate().unwrap();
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
        // Widths are comma-separated only: "64x32" is refused, not guessed.
        assert!(c.set("hidden_sizes", "64x32").unwrap_err().message.contains("hidden_sizes"));
        c.set("hidden_sizes", "64,32").unwrap();
        assert_eq!(c.hidden_sizes, [64, 32]);
        c.set_pair("variant=random").unwrap();
        assert_eq!(c.variant, Variant::Random);
        c.set("start_steps", "1e3").unwrap();
        assert_eq!(c.start_steps, 1000);
    }

    #[test]
    fn readme_lists_every_key() {
        let readme = include_str!("../README.md");
        for k in KEYS {
            assert!(readme.contains(&format!("| `{}` |", k.name)), "README.md's key table lacks `{}`", k.name);
        }
        assert!(
            readme.contains(&Config::markdown_table()),
            "README.md's key table differs from the config table: paste the output of `tfms3 config-keys`"
        );
    }
}
