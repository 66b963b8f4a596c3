//! Fixtures shared by the certification tests.

use nalgebra::DMatrix;
use teleop_certify::Gains;

/// The symmetric 2×2 matrix [[a, b], [b, c]].
pub fn spd(a: f64, b: f64, c: f64) -> DMatrix<f64> {
    DMatrix::from_row_slice(2, 2, &[a, b, b, c])
}

/// Three slaves with different, non-diagonal gains.
pub fn mixed_gains() -> Gains {
    Gains::new(
        vec![
            spd(10.0, 2.0, 14.0),
            spd(20.0, -3.0, 18.0),
            spd(30.0, 1.0, 25.0),
        ],
        vec![
            spd(20.0, 1.0, 22.0),
            spd(18.0, 0.5, 20.0),
            spd(24.0, -2.0, 21.0),
        ],
    )
    .expect("gains")
}
