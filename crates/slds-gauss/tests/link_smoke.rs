use ndarray::array;
use ndarray_linalg::{Cholesky, UPLO};
#[test]
fn lapack_links() {
    let a = array![[4.0_f64, 2.0], [2.0, 3.0]];
    let l = a.cholesky(UPLO::Lower).unwrap();
    assert!((l[[0, 0]] - 2.0).abs() < 1e-12);
}
