//! Fixed-size aliases nalgebra does not ship (it stops at 6): all on the stack, no allocation.

/// One value per Panda joint.
pub type Vector7 = nalgebra::SVector<f64, 7>;
/// Joint-space matrix (projectors, inertia).
pub type Matrix7 = nalgebra::SMatrix<f64, 7, 7>;
/// TCP Jacobian: rows linear (0..3) then angular (3..6), one column per joint.
pub type Matrix6x7 = nalgebra::SMatrix<f64, 6, 7>;
/// Transposed Jacobian.
pub type Matrix7x6 = nalgebra::SMatrix<f64, 7, 6>;
