//! # tabpfn-v2
//!
//! A pure-Rust port of the inference of the **TabPFN v2 regressor** as the official
//! [`tabpfn`](https://github.com/PriorLabs/TabPFN) package 2.2.1 runs it — no libtorch,
//! no Python, no GPU. It reads the official `tabpfn-v2-regressor.ckpt` (a `torch.save`
//! archive) and reproduces `TabPFNRegressor.fit` / `.predict` with the package's defaults:
//!
//! * the checkpoint loader: the zip archive and an allow-list unpickler in the spirit of
//!   `torch.load(weights_only=True)`, bounded against hostile input;
//! * the model forward, [`TabPfnModel::forward`]: `PerFeatureTransformer` ("base"
//!   architecture) in f32, weights looked up by their official state-dict names, the
//!   feature positional embedding drawn with a port of `torch.randn` (CPU Mersenne
//!   Twister);
//! * the ensemble, [`TabPfnRegressor`]: the member configurations drawn from
//!   `random_state` with a port of `numpy.random.Generator` (PCG64), each member's
//!   preprocessing (quantile transformer + truncated SVD or Yeo-Johnson power transform,
//!   safe standard scaler, fingerprint feature, feature shuffle, target transform) and the
//!   bar-distribution post-processing (border translation, averaging, mean, median,
//!   quantiles).
//!
//! Bit-faithful where that is possible: the preprocessing follows numpy / scipy /
//! scikit-learn's floating-point order (pairwise sums, Brent's method), so the member
//! matrices are bit-identical to the official ones computed with numpy's libm code paths
//! (the truncated-SVD columns are the correctly rounded exact values, ARPACK's are within
//! ~3e-14 of them), and the golden tests of this crate check the model forward and the
//! end-to-end predictions against outputs recorded from tabpfn 2.2.1.
//!
//! ## Map to the official package
//!
//! Every ported function names, in its doc comment, the tabpfn 2.2.1 (or torch / numpy / scipy /
//! scikit-learn) function it reproduces. Per module:
//!
//! | this crate | tabpfn 2.2.1 module(s) it ports (sklearn / scipy / numpy / torch code they call: see each function) |
//! |---|---|
//! | `checkpoint`, `pickle` | `torch.load` of `tabpfn.model_loading.load_model` (`torch.serialization._load`, weights-only) |
//! | [`weights`] | `tabpfn.model_loading` (`resolve_model_path`, `_user_cache_dir`), `tabpfn.settings` |
//! | `model::config`, `model::load` | `tabpfn.architectures.base` (`parse_config`, `config`), `tabpfn.model_loading` |
//! | `model::encoder`, `model::forward` | `tabpfn.architectures.base.transformer`, `tabpfn.architectures.base.encoders` |
//! | `model::layer`, `model::kernels` | `tabpfn.architectures.base.layer`, `.mlp`, `.attention.full_attention` |
//! | `gemm`, `simd` | `torch.nn.functional` (`linear`, `gelu`, `layer_norm`, `scaled_dot_product_attention`), `torch.softmax` |
//! | `torch_randn` | `torch.manual_seed` + `torch.randn` on CPU (ATen `mt19937`, `normal_fill_16`) |
//! | `numpy_rng` | `numpy.random` (`default_rng`, `Generator`, `PCG64`, `SeedSequence`) |
//! | `preprocess::pipeline` | `tabpfn.preprocessing`, `tabpfn.preprocessors.preprocessing_helpers`, `.shuffle_features_step` |
//! | `preprocess::constant` | `tabpfn.preprocessors.remove_constant_features_step` |
//! | `preprocess::fingerprint` | `tabpfn.preprocessors.add_fingerprint_features_step` |
//! | `preprocess::quantile` | `tabpfn.preprocessors.adaptive_quantile_transformer`; `sklearn.preprocessing.QuantileTransformer` |
//! | `preprocess::scaler` | `tabpfn.preprocessors.reshape_feature_distribution_step`; `StandardScaler`, `SimpleImputer` |
//! | `preprocess::svd` | `tabpfn.preprocessors.reshape_feature_distribution_step`; `sklearn.decomposition.TruncatedSVD` |
//! | `preprocess::yeo_johnson` | `tabpfn.preprocessors.safe_power_transformer`; `PowerTransformer`, `scipy.optimize.fminbound` |
//! | `preprocess::reductions` | numpy's pairwise summation (`numpy.sum`, `numpy.var`), `sklearn.preprocessing._data` |
//! | [`writer`] | `torch.save` (`PyTorchStreamWriter`, pickle protocol 2) of `tabpfn.model_loading.save_tabpfn_model` |
//! | `regressor` | `tabpfn.regressor`, `.preprocessing`, `.utils`, `.inference`, `.architectures.base.bar_distribution` |
//!
//! Not ported: the classifier, categorical-feature inference
//! ([`official_categorical_columns`] tells when the official package would infer some),
//! string columns, row subsampling, fine-tuning.
//!
//! ```no_run
//! use std::sync::Arc;
//! use tabpfn_v2::{weights, RegressorConfig, TabPfnModel, TabPfnRegressor};
//!
//! # fn main() -> tabpfn_v2::Result<()> {
//! let path = weights::resolve_model_path(None)?; // never downloads
//! let model = Arc::new(TabPfnModel::load(&path)?);
//! let mut reg = TabPfnRegressor::new(model, RegressorConfig::default());
//! let (x_train, y_train) = (vec![0.0, 1.0, 1.0, 0.5, 2.0, 0.2], vec![1.0, 2.0, 3.0]);
//! reg.fit(&x_train, &y_train, 2)?; // 3 rows x 2 features, row-major
//! let out = reg.predict(&[1.5, 0.3])?;
//! println!("mean {} median {} q10 {}", out.mean[0], out.median[0], out.quantiles[0][0]);
//! # Ok(())
//! # }
//! ```

#![warn(missing_docs)]

mod checkpoint;
mod error;
mod gemm;
mod model;
mod numpy_rng;
mod pickle;
mod preprocess;
mod regressor;
mod simd;
mod torch_randn;
pub mod weights;
pub mod writer;
#[cfg(feature = "tch")]
pub mod torch;

pub use simd::simd_level_name;
pub use error::{Error, ErrorKind, Result};
pub use model::{TabPfnConfig, TabPfnModel};
pub use regressor::{
    official_categorical_columns, Forward, ForwardInput, MemberKinds, RegressorConfig, RegressorOutput, TabPfnRegressor, QUANTILES,
};
pub use writer::{read_checkpoint, write_checkpoint, CheckpointConfig, ConfigValue};

/// Not part of the supported API: the ported building blocks that this crate's golden
/// tests check one by one (archive reader, random number generators, preprocessing steps,
/// ensemble internals). They may change in any release.
#[doc(hidden)]
pub mod internals {
    pub use crate::checkpoint::ZipArchive;
    pub use crate::numpy_rng::NumpyGenerator;
    pub use crate::preprocess::{
        fingerprint_hash, fingerprint_test, fingerprint_train, ColumnSource, FeatureTransform, FittedMember, Matrix, MemberSpec,
    };
    pub use crate::regressor::{ensemble_members, standardize_target, FittedEnsemble, MemberBorders};
    pub use crate::torch_randn::randn;
}
