//! TabPFN v2 regressor in pure Rust: the `torch.save` checkpoint loader, the
//! `PerFeatureTransformer` forward pass and the regressor pipeline around it.
//! See `shared/docs/tabpfn-v2-spec.md` for the behaviour reproduced here.

pub mod checkpoint;
pub mod model;
pub mod pickle;
pub mod torch_randn;
// Added by the regressor branch (tabpfn-reg):
// pub mod numpy_rng;
// pub mod preprocess;
// pub mod regressor;
// pub mod weights;

pub use model::{TabPfnConfig, TabPfnModel};
