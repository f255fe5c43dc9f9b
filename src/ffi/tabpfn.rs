//! The TabPFN v2 regressor on its own: a `tfms3_tabpfn` handle over
//! `tabpfn_v2::TabPfnRegressor`, for hosts that want the pure-Rust TabPFN without an agent.
//! Settings and results are those of `tfms3 tabpfn-predict` (same defaults, same
//! computation), so a C or Python caller gets the CLI's predictions bit for bit.

use super::{cstr, guard, guard_or_default, set_error, slice, slice_mut, tfms3_status};
use crate::error::{check_finite, f32_finite, Error, Result};
use crate::search::tabpfn::{
    MAX_CPU_SAMPLES, MAX_ESTIMATORS, MAX_NUMBER_OF_FEATURES, MAX_NUMBER_OF_SAMPLES, MAX_THREADS,
    SHIPPED_PFN,
};
use std::cell::UnsafeCell;
use std::ffi::c_char;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use tabpfn_v2::{MemberKinds, RegressorConfig, TabPfnModel, TabPfnRegressor};

/// Number of quantiles `tfms3_tabpfn_predict_full` writes per row, at the levels
/// 0.1, 0.2, ..., 0.9 (tabpfn's default list).
pub const TFMS3_TABPFN_N_QUANTILES: usize = 9;
/// Largest accepted `n_estimators` (the agent's `tabpfn_n_estimators` has the same bound).
pub const TFMS3_TABPFN_MAX_ESTIMATORS: usize = 256;
/// Most training rows `tfms3_tabpfn_fit` accepts without the `ignore_pretraining_limits`
/// setting: tabpfn 2.2.1's `MAX_NUMBER_OF_SAMPLES`.
pub const TFMS3_TABPFN_MAX_SAMPLES: usize = 10_000;
/// Most features `tfms3_tabpfn_fit` accepts without the `ignore_pretraining_limits` setting:
/// tabpfn 2.2.1's `MAX_NUMBER_OF_FEATURES`.
pub const TFMS3_TABPFN_MAX_FEATURES: usize = 500;
/// Most training rows `tfms3_tabpfn_fit` accepts on the CPU (where this handle runs) without
/// `ignore_pretraining_limits` or `TABPFN_ALLOW_CPU_LARGE_DATASET=1`: tabpfn 2.2.1's CPU rule.
pub const TFMS3_TABPFN_MAX_CPU_SAMPLES: usize = 1_000;

// cbindgen copies a constant's expression, not its value, so the header's constants are
// literals that repeat the shared Rust ones; these asserts keep the two from drifting apart.
const _: () = assert!(TFMS3_TABPFN_N_QUANTILES == tabpfn_v2::QUANTILES.len());
const _: () = assert!(TFMS3_TABPFN_MAX_ESTIMATORS == MAX_ESTIMATORS);
const _: () = assert!(TFMS3_TABPFN_MAX_SAMPLES == MAX_NUMBER_OF_SAMPLES);
const _: () = assert!(TFMS3_TABPFN_MAX_FEATURES == MAX_NUMBER_OF_FEATURES);
const _: () = assert!(TFMS3_TABPFN_MAX_CPU_SAMPLES == MAX_CPU_SAMPLES);

/// The regressor's state behind the handle's in-use flag.
struct Inner {
    model: Arc<TabPfnModel>,
    cfg: RegressorConfig,
    /// The `ignore_pretraining_limits` setting (tabpfn's parameter of that name): it lives here,
    /// not in `RegressorConfig`, because the limits are a policy of the entry points, not of
    /// the pipeline.
    ignore_pretraining_limits: bool,
    /// The regressor of the last successful fit. It is rebuilt at every fit (cheap: the
    /// model is shared) so that a failing fit leaves the previous one usable.
    fitted: Option<TabPfnRegressor>,
}

/// A TabPFN v2 regressor: a checkpoint, its settings and (after `tfms3_tabpfn_fit`) the
/// fitted ensemble. Opaque. Like an agent it takes one call at a time: a second call
/// meanwhile gets `TFMS3_BUSY` and changes nothing.
pub struct tfms3_tabpfn {
    busy: AtomicBool,
    inner: UnsafeCell<Inner>,
}

/// The handle, held for one call (the flag is released on drop, panics included).
struct Held<'a> {
    busy: &'a AtomicBool,
    inner: &'a mut Inner,
}

impl Drop for Held<'_> {
    fn drop(&mut self) {
        self.busy.store(false, Ordering::Release);
    }
}

unsafe fn hold<'a>(h: *const tfms3_tabpfn) -> Result<Held<'a>> {
    let h = h.as_ref().ok_or_else(|| Error::null("tabpfn"))?;
    if h.busy.compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed).is_err() {
        return Err(Error::busy(
            "the TabPFN regressor is already in a call (from another thread): nothing was done; \
             a tfms3_tabpfn takes one call at a time",
        ));
    }
    Ok(Held { busy: &h.busy, inner: &mut *h.inner.get() })
}

/// `rows x cols` doubles, refusing a product that overflows or that no allocation can hold
/// (`slice::from_raw_parts` requires at most isize::MAX bytes).
fn matrix_len(rows: usize, cols: usize, what: &str) -> Result<usize> {
    rows.checked_mul(cols)
        .filter(|&len| len.checked_mul(std::mem::size_of::<f64>()).is_some_and(|b| b <= isize::MAX as usize))
        .ok_or_else(|| Error::invalid(format!("{what}: {rows} rows x {cols} columns overflows the address space")))
}

/// NaN marks a missing feature (as in tabpfn); everything else must be finite as an f32,
/// the project's one rule, because the members' inputs reach the model as f32.
fn check_features(x: &[f64], what: &str) -> Result<()> {
    match x.iter().position(|v| !v.is_nan() && !f32_finite(*v)) {
        None => Ok(()),
        Some(i) => Err(Error::non_finite(format!(
            "{what}[{i}] is {} (NaN marks a missing value; any other value must be finite as a \
             32-bit float, |x| <= 3.4e38)",
            x[i]
        ))),
    }
}

fn check_estimators(n: usize) -> Result<()> {
    if (1..=MAX_ESTIMATORS).contains(&n) {
        Ok(())
    } else {
        Err(Error::invalid(format!("n_estimators = {n}: must be in 1..={MAX_ESTIMATORS}")))
    }
}

pub use crate::search::tabpfn::check_pretraining_limits;

fn load_model(path: Option<&str>) -> Result<TabPfnModel> {
    match path {
        None => Ok(TabPfnModel::from_bytes(SHIPPED_PFN)?),
        Some(p) => {
            let p = std::path::Path::new(p);
            // A FIFO or device must not block or stream forever, a file larger than memory
            // must not abort: read like a tfms3 checkpoint.
            let bytes = crate::files::read_bounded(p, "TabPFN checkpoint", crate::files::max_read_bytes())?;
            TabPfnModel::from_bytes(&bytes).map_err(|e| {
                let e = Error::from(e);
                Error::new(e.kind, format!("{}: {}", p.display(), e.message))
            })
        }
    }
}

/// Create a TabPFN v2 regressor over the checkpoint at `model_path` (a TabPFN v2 regressor
/// `.ckpt`, e.g. the official `tabpfn-v2-regressor.ckpt`), or over the PFN shipped inside
/// libtfms3 (`models/tfms3-pfn-v2.ckpt`) when `model_path` is NULL. `n_estimators` (the
/// ensemble size, 1..=`TFMS3_TABPFN_MAX_ESTIMATORS`; tabpfn's default is 8) and
/// `random_state` (the seed of the ensemble configuration) are tabpfn's parameters of the
/// same names. The other settings are those of `tfms3 tabpfn-predict` by default (official
/// members, fingerprint on, 1 thread); change them with `tfms3_tabpfn_set`.
///
/// On success `*out` receives a handle to free with `tfms3_tabpfn_free`; on failure it is
/// set to NULL. Errors: `TFMS3_NOT_FOUND` (no such file), `TFMS3_IO_ERROR`,
/// `TFMS3_CORRUPT_FILE` (not a valid TabPFN v2 regressor checkpoint),
/// `TFMS3_INVALID_ARGUMENT` (`n_estimators` out of range, a path that is not a regular file).
///
/// # Safety
/// `model_path` NUL-terminated or NULL; `out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_new(
    model_path: *const c_char,
    n_estimators: usize,
    random_state: u64,
    out: *mut *mut tfms3_tabpfn,
) -> tfms3_status {
    guard(|| {
        if out.is_null() {
            return Err(Error::null("out"));
        }
        *out = std::ptr::null_mut();
        check_estimators(n_estimators)?;
        let path = if model_path.is_null() { None } else { Some(cstr(model_path, "model_path")?) };
        let model = Arc::new(load_model(path)?);
        let cfg = RegressorConfig { n_estimators, random_state, ..RegressorConfig::default() };
        let inner = Inner { model, cfg, ignore_pretraining_limits: false, fitted: None };
        *out = Box::into_raw(Box::new(tfms3_tabpfn { busy: AtomicBool::new(false), inner: UnsafeCell::new(inner) }));
        Ok(())
    })
}

/// Free a regressor. NULL is a no-op.
///
/// # Safety
/// `tabpfn` must come from `tfms3_tabpfn_new` and not be used afterwards.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_free(tabpfn: *mut tfms3_tabpfn) {
    if !tabpfn.is_null() {
        guard_or_default(|| match hold(tabpfn) {
            // Freeing a regressor that another thread is using is refused: it stays valid.
            Ok(held) => {
                std::mem::forget(held);
                drop(Box::from_raw(tabpfn))
            }
            Err(e) => set_error(&format!("tfms3_tabpfn_free refused: {}", e.message)),
        });
    }
}

/// Change a setting by name (`value` as text), as `tfms3 tabpfn-predict`'s options:
///
/// * `n_estimators`: ensemble size, 1..=`TFMS3_TABPFN_MAX_ESTIMATORS`;
/// * `random_state`: seed of the ensemble configuration (a non-negative integer);
/// * `members`: `official` (default: quantile + SVD and safepower members, as tabpfn 2.2.1)
///   or `safepower` (only safepower members: what the search runs on the shipped PFN,
///   with `n_estimators` = 1);
/// * `fingerprint`: `true` (default) or `false`: the salted row-hash feature;
/// * `n_threads`: threads the ensemble members run on, 1..=256 (default 1; same result);
/// * `ignore_pretraining_limits`: `false` (default) or `true`, tabpfn's parameter of that
///   name: whether `tfms3_tabpfn_fit` accepts more than `TFMS3_TABPFN_MAX_SAMPLES` rows,
///   `TFMS3_TABPFN_MAX_FEATURES` features, or (this handle runs on the CPU)
///   `TFMS3_TABPFN_MAX_CPU_SAMPLES` rows.
///
/// A change discards the current fit (`tfms3_tabpfn_predict` then needs a new
/// `tfms3_tabpfn_fit`); an invalid key or value gives `TFMS3_INVALID_ARGUMENT` and changes
/// nothing.
///
/// # Safety
/// `tabpfn` valid; `key` and `value` NUL-terminated.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_set(tabpfn: *mut tfms3_tabpfn, key: *const c_char, value: *const c_char) -> tfms3_status {
    guard(|| {
        let h = hold(tabpfn)?;
        let key = cstr(key, "key")?;
        let value = cstr(value, "value")?;
        let v = value.trim();
        let mut cfg = h.inner.cfg.clone();
        let mut ignore_limits = h.inner.ignore_pretraining_limits;
        let bad = |what: &str| Error::invalid(format!("tabpfn setting {key} = {value:?}: {what}"));
        match key {
            "n_estimators" => {
                cfg.n_estimators = v.parse().map_err(|_| bad("not a non-negative integer"))?;
                check_estimators(cfg.n_estimators)?;
            }
            "random_state" => cfg.random_state = v.parse().map_err(|_| bad("not a non-negative integer"))?,
            "members" => {
                cfg.members = match v {
                    "official" => MemberKinds::Official,
                    "safepower" => MemberKinds::SafePower,
                    _ => return Err(bad("must be official or safepower")),
                }
            }
            "fingerprint" => cfg.fingerprint = parse_bool(v).ok_or_else(|| bad("must be true or false"))?,
            "n_threads" => {
                cfg.n_threads = v
                    .parse()
                    .ok()
                    .filter(|n| (1..=MAX_THREADS).contains(n))
                    .ok_or_else(|| bad(&format!("must be an integer in 1..={MAX_THREADS}")))?
            }
            "ignore_pretraining_limits" => ignore_limits = parse_bool(v).ok_or_else(|| bad("must be true or false"))?,
            _ => {
                return Err(Error::invalid(format!(
                    "unknown tabpfn setting {key:?} (known: n_estimators, random_state, members, fingerprint, \
                     n_threads, ignore_pretraining_limits)"
                )))
            }
        }
        h.inner.cfg = cfg;
        h.inner.ignore_pretraining_limits = ignore_limits;
        h.inner.fitted = None;
        Ok(())
    })
}

fn parse_bool(v: &str) -> Option<bool> {
    match v {
        "true" | "1" => Some(true),
        "false" | "0" => Some(false),
        _ => None,
    }
}

/// Fit on `n` rows of `d` features: `x` is `n x d` row-major (NaN = a missing value; any
/// other value finite as a 32-bit float), `y` holds the `n` targets (finite as a 32-bit
/// float). Only preprocessing runs here; the model runs at predict time. A new fit replaces
/// the previous one; a failing fit leaves the previous one in place.
///
/// The official tabpfn 2.2.1 limits apply, as there: more than `TFMS3_TABPFN_MAX_FEATURES`
/// features, more than `TFMS3_TABPFN_MAX_SAMPLES` rows, or (the CPU rule) more than
/// `TFMS3_TABPFN_MAX_CPU_SAMPLES` rows are refused unless the `ignore_pretraining_limits`
/// setting is true (`tfms3_tabpfn_set`); the CPU rule also yields to the environment variable
/// `TABPFN_ALLOW_CPU_LARGE_DATASET=1`. They keep the cost bounded: a fit-and-predict grows
/// quadratically with the rows.
///
/// Errors: `TFMS3_DIMENSION_MISMATCH` (`n` or `d` is 0), `TFMS3_NON_FINITE`,
/// `TFMS3_INVALID_ARGUMENT` (`n * d` overflows, a limit above is exceeded).
///
/// # Safety
/// `tabpfn` valid; `x` readable for `n * d` doubles, `y` for `n`.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_fit(
    tabpfn: *mut tfms3_tabpfn,
    x: *const f64,
    n: usize,
    d: usize,
    y: *const f64,
) -> tfms3_status {
    guard(|| {
        let h = hold(tabpfn)?;
        if n == 0 {
            return Err(Error::dim("n = 0: at least one training row is needed"));
        }
        if d == 0 {
            return Err(Error::dim("d = 0: at least one feature is needed"));
        }
        // Before touching x: a refused size must cost nothing.
        check_pretraining_limits(
            n,
            d,
            true,
            h.inner.ignore_pretraining_limits,
            "call tfms3_tabpfn_set(t, \"ignore_pretraining_limits\", \"true\")",
        )?;
        let len = matrix_len(n, d, "x")?;
        let xs = slice(x, len, "x")?;
        let ys = slice(y, n, "y")?;
        check_features(xs, "x")?;
        check_finite(ys, "y")?;
        let mut reg = TabPfnRegressor::new(h.inner.model.clone(), h.inner.cfg.clone());
        reg.fit(xs, ys, d)?;
        h.inner.fitted = Some(reg);
        Ok(())
    })
}

/// The fitted regressor, after checking a predict call's `d` against the fit's.
fn fitted(inner: &Inner, d: usize) -> Result<&TabPfnRegressor> {
    let reg = inner
        .fitted
        .as_ref()
        .ok_or_else(|| Error::state("predict before fit: call tfms3_tabpfn_fit first (a settings change discards the fit)"))?;
    let want = reg.ensemble().map_or(0, |e| e.n_features());
    if d != want {
        return Err(Error::dim(format!("d = {d}, but the regressor was fitted on {want} features")));
    }
    Ok(reg)
}

/// Predict the `m` rows of `x` (`m x d` row-major, `d` as at fit; NaN = missing): writes
/// the predictive mean of each row to `mean_out` (`m` doubles). `m` = 0 writes nothing.
///
/// Errors: `TFMS3_INVALID_STATE` (no fit yet), `TFMS3_DIMENSION_MISMATCH` (`d` differs from
/// the fit's), `TFMS3_NON_FINITE` (a non-finite input, or a prediction that would not be
/// finite: targets too large for the model's f32 arithmetic), `TFMS3_INVALID_ARGUMENT`
/// (`m * d` overflows). Nothing is written on failure.
///
/// # Safety
/// `tabpfn` valid; `x` readable for `m * d` doubles; `mean_out` writable for `m`.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_predict(
    tabpfn: *mut tfms3_tabpfn,
    x: *const f64,
    m: usize,
    d: usize,
    mean_out: *mut f64,
) -> tfms3_status {
    guard(|| {
        let h = hold(tabpfn)?;
        let reg = fitted(h.inner, d)?;
        let len = matrix_len(m, d, "x")?;
        let xs = slice(x, len, "x")?;
        let mean = slice_mut(mean_out, m, "mean_out")?;
        check_features(xs, "x")?;
        let o = reg.predict(xs)?;
        crate::search::tabpfn::check_output(&o)?;
        mean.copy_from_slice(&o.mean);
        Ok(())
    })
}

/// `tfms3_tabpfn_predict` with the whole predictive distribution, as the CLI's output
/// columns: the mean (`mean_out`, `m` doubles), the median (`median_out`, `m`) and the
/// quantiles at 0.1, 0.2, ..., 0.9 (`quantiles_out`, `m x TFMS3_TABPFN_N_QUANTILES`
/// row-major). Each output may be NULL (not written); one model call gives all three.
///
/// # Safety
/// As `tfms3_tabpfn_predict`; each non-NULL output writable for its size.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_predict_full(
    tabpfn: *mut tfms3_tabpfn,
    x: *const f64,
    m: usize,
    d: usize,
    mean_out: *mut f64,
    median_out: *mut f64,
    quantiles_out: *mut f64,
) -> tfms3_status {
    guard(|| {
        let h = hold(tabpfn)?;
        let reg = fitted(h.inner, d)?;
        let len = matrix_len(m, d, "x")?;
        let qlen = matrix_len(m, TFMS3_TABPFN_N_QUANTILES, "quantiles_out")?;
        let xs = slice(x, len, "x")?;
        check_features(xs, "x")?;
        let o = reg.predict(xs)?;
        crate::search::tabpfn::check_output(&o)?;
        if !mean_out.is_null() {
            slice_mut(mean_out, m, "mean_out")?.copy_from_slice(&o.mean);
        }
        if !median_out.is_null() {
            slice_mut(median_out, m, "median_out")?.copy_from_slice(&o.median);
        }
        if !quantiles_out.is_null() {
            let q = slice_mut(quantiles_out, qlen, "quantiles_out")?;
            for (dst, src) in q.chunks_exact_mut(TFMS3_TABPFN_N_QUANTILES).zip(&o.quantiles) {
                dst.copy_from_slice(src);
            }
        }
        Ok(())
    })
}

/// The number of features the regressor was fitted on (0 before a fit, or after a settings
/// change), to `*d_out`.
///
/// # Safety
/// `tabpfn` valid; `d_out` writable.
#[no_mangle]
pub unsafe extern "C" fn tfms3_tabpfn_n_features(tabpfn: *mut tfms3_tabpfn, d_out: *mut usize) -> tfms3_status {
    guard(|| {
        let h = hold(tabpfn)?;
        let out = super::out_ref(d_out, "d_out")?;
        *out = h.inner.fitted.as_ref().and_then(|r| r.ensemble()).map_or(0, |e| e.n_features());
        Ok(())
    })
}
