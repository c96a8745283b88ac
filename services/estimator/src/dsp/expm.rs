//! The matrix exponential that every zero-order-hold discretisation here builds on (the
//! Kalman model, the ARX road model and the IRI's Golden Car).

use nalgebra::DMatrix;

/// e^M by scaling and squaring a Taylor series: M/2^s has a row-sum norm ≤ 1/2, so 20 terms
/// are accurate to machine precision (truncation below 1e-25 relative); then s squarings.
///
/// Our own rather than a decomposition, so nothing inside can fail; used at design time only.
pub(crate) fn expm(m: &DMatrix<f64>) -> DMatrix<f64> {
    let n = m.nrows();
    let norm = m.abs().row_sum().max();
    let squarings = if norm > 0.5 {
        ((norm / 0.5).log2().ceil() as i32).min(60)
    } else {
        0
    };
    let scaled = m / 2f64.powi(squarings);
    let mut sum = DMatrix::<f64>::identity(n, n);
    let mut term = DMatrix::<f64>::identity(n, n);
    for k in 1..=20 {
        term = &term * &scaled / k as f64;
        sum += &term;
    }
    for _ in 0..squarings {
        sum = &sum * &sum;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_closed_forms() {
        // Rotation generator: e^{[[0, -θ], [θ, 0]]} is the rotation by θ.
        let theta = 2.5;
        let e = expm(&DMatrix::from_row_slice(2, 2, &[0.0, -theta, theta, 0.0]));
        let want = [theta.cos(), -theta.sin(), theta.sin(), theta.cos()];
        for (got, want) in e.transpose().iter().zip(want) {
            assert!((got - want).abs() < 1e-13, "{got} vs {want}");
        }
        // A large diagonal needs many squarings.
        let e = expm(&DMatrix::from_diagonal_element(3, 3, -40.0));
        assert!((e[(1, 1)] / (-40f64).exp() - 1.0).abs() < 1e-12);
        assert_eq!(expm(&DMatrix::zeros(4, 4)), DMatrix::identity(4, 4));
    }
}
