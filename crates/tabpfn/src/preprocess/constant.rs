//! Step 1: drop the columns that are constant over the train rows.

use super::Matrix;
use crate::error::{Error, Result};

/// Indices of the columns that are *not* constant over the rows of `x`
/// (`(X[0:1] == X).mean(0) < 1`; a NaN makes a column non-constant). Errors if every
/// column is constant, as the official code does.
///
/// Port of `tabpfn.preprocessors.remove_constant_features_step.RemoveConstantFeaturesStep._fit` (tabpfn
/// 2.2.1).
pub fn constant_feature_mask(x: &Matrix) -> Result<Vec<usize>> {
    let keep: Vec<usize> = (0..x.cols).filter(|&j| (0..x.rows).any(|i| !(x.at(i, j) == x.at(0, j)))).collect();
    if keep.is_empty() {
        return Err(Error::invalid("all features are constant over the training rows; TabPFN cannot predict"));
    }
    Ok(keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_constant_is_an_error() {
        let x = Matrix::new(3, 2, vec![1.0, 2.0, 1.0, 2.0, 1.0, 2.0]).unwrap();
        assert!(constant_feature_mask(&x).is_err());
    }
}
