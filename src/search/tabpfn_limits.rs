//! The bounds shared by every entry point that fits a TabPFN: the `tfms3` CLI
//! (src/bin/tfms3.rs), the C API (src/ffi/tabpfn.rs) and the search's own fits, checked when a
//! config is validated (`Config::validate`). A module of its own, depending on nothing but the
//! error type, so that the config can check them without importing the surrogate that imports
//! the config. [`super::tabpfn`] re-exports them under their public paths.

use crate::error::{Error, Result};

// ---- Bounds shared by the entry points that fit a TabPFN on outside data: the `tfms3` CLI
// (src/bin/tfms3.rs) and the C API (src/ffi/tabpfn.rs). One definition, so that neither can
// accept what the other refuses. ----

/// Largest ensemble size (`--n-estimators`, `tfms3_tabpfn_new` / `n_estimators`; the config
/// keys `tabpfn_n_estimators` and `pfn_n_estimators` have the same bound). tabpfn itself has
/// no cap; this one keeps a typo from costing hours, and the cost is linear in it.
pub const MAX_ESTIMATORS: usize = 256;
/// Largest thread count (`--threads`, the `n_threads` setting, the `tabpfn_threads` key).
pub const MAX_THREADS: usize = 256;

/// tabpfn 2.2.1's `ModelInterfaceConfig.MAX_NUMBER_OF_SAMPLES` (tabpfn/config.py:149): a fit
/// on more training rows raises a ValueError unless `ignore_pretraining_limits=True`
/// (`validate_Xy_fit`, tabpfn/utils.py:465). The official package does not subsample
/// (`SUBSAMPLE_SAMPLES = None`, config.py:83), it refuses; so do we.
pub const MAX_NUMBER_OF_SAMPLES: usize = 10_000;
/// tabpfn 2.2.1's `MAX_NUMBER_OF_FEATURES` (tabpfn/config.py:144), checked the same way
/// (tabpfn/utils.py:458).
pub const MAX_NUMBER_OF_FEATURES: usize = 500;
/// tabpfn 2.2.1's `check_cpu_warning` (tabpfn/base.py:323, called from regressor.py:563):
/// on a CPU device a fit on more training rows raises a RuntimeError unless
/// `ignore_pretraining_limits=True` or `$TABPFN_ALLOW_CPU_LARGE_DATASET` is true
/// (tabpfn/settings.py:34). The attention over the context is quadratic in the rows (issue
/// 15: 3000 rows take 3.5 s, 10^4 take 70 s), which is what this bounds.
pub const MAX_CPU_SAMPLES: usize = 1_000;
/// The official package's environment override of [`MAX_CPU_SAMPLES`], honoured as there.
pub const ENV_ALLOW_CPU_LARGE_DATASET: &str = "TABPFN_ALLOW_CPU_LARGE_DATASET";
// The search's own fits (K + t rows, t < T, of `subspace_rank` features; 16 + 15 rows of 15
// features by default) are bounded by the same limits when its config is validated
// (`Config::validate`), so that a config beyond them fails when it is given, not at the
// first round hours later.

/// Whether `$TABPFN_ALLOW_CPU_LARGE_DATASET` is true, read as the official package's pydantic
/// settings read a boolean (so a shell set up for tabpfn behaves the same here).
pub(crate) fn cpu_large_dataset_allowed() -> bool {
    std::env::var(ENV_ALLOW_CPU_LARGE_DATASET)
        .is_ok_and(|v| matches!(v.trim().to_ascii_lowercase().as_str(), "1" | "true" | "t" | "yes" | "y" | "on"))
}

/// tabpfn 2.2.1's refusals at fit (`validate_Xy_fit` and `check_cpu_warning`, in that
/// order), for `n` training rows of `d` features on the CPU or not. `how_to_override` ends
/// the message: the CLI names its flag, the C API its setting. The official limits are
/// pretraining ranges, but they are also what keeps a fit's cost (quadratic in the rows)
/// bounded, which is why every entry point that takes outside data checks them.
pub fn check_pretraining_limits(n: usize, d: usize, on_cpu: bool, ignore: bool, how_to_override: &str) -> Result<()> {
    if ignore {
        return Ok(());
    }
    if d > MAX_NUMBER_OF_FEATURES {
        return Err(Error::invalid(format!(
            "{d} features is more than the {MAX_NUMBER_OF_FEATURES} that TabPFN v2 was pretrained for \
             (tabpfn 2.2.1 refuses them too); {how_to_override} to fit anyway"
        )));
    }
    if n > MAX_NUMBER_OF_SAMPLES {
        return Err(Error::invalid(format!(
            "{n} training rows is more than the {MAX_NUMBER_OF_SAMPLES} that TabPFN v2 was pretrained for \
             (tabpfn 2.2.1 refuses them too); {how_to_override} to fit anyway (the cost grows \
             quadratically with the rows)"
        )));
    }
    if on_cpu && n > MAX_CPU_SAMPLES && !cpu_large_dataset_allowed() {
        return Err(Error::invalid(format!(
            "{n} training rows on the cpu: more than {MAX_CPU_SAMPLES} is refused by default, as in \
             tabpfn 2.2.1, because the cost grows quadratically with the rows; {how_to_override} \
             or set {ENV_ALLOW_CPU_LARGE_DATASET}=1 to fit anyway"
        )));
    }
    Ok(())
}
