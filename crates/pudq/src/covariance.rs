//! Covariance and information conversions between `R^3` (Euclidean `(x, y, theta)`), se(2) and the
//! PUDQ tangent `(phi, d1, d2)` (App. D-B, eqs. 84-91).

use crate::scalar::inv_sinc;
use nalgebra::Matrix3;

/// `B_p`: maps `(x, y, theta)` to `(theta, x, y)` (eq. 84).
pub fn b_matrix() -> Matrix3<f64> {
    Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
}

/// `M_p(theta)` of eq. 84, with `omega(theta) = cos(theta/2) / sinc(theta/2)`, so that
/// `Log_1(psi_p(x_e)) = 1/2 B_p M_p(theta) x_e` for the pose `x_e = (t, theta)`.
pub fn m_p(theta: f64) -> Matrix3<f64> {
    let h = 0.5 * theta;
    let omega = h.cos() * inv_sinc(h);
    Matrix3::new(omega, h, 0.0, -h, omega, 0.0, 0.0, 0.0, 1.0)
}

/// se(2) covariance to PUDQ tangent covariance, `Sigma_p = 1/4 B Sigma_s B^T` (eq. 90).
pub fn se2_to_pudq_cov(sigma_s: &Matrix3<f64>) -> Matrix3<f64> {
    let b = b_matrix();
    0.25 * b * sigma_s * b.transpose()
}

/// PUDQ tangent covariance to se(2) covariance (inverse of eq. 90).
pub fn pudq_to_se2_cov(sigma_p: &Matrix3<f64>) -> Matrix3<f64> {
    let b = b_matrix();
    4.0 * b.transpose() * sigma_p * b
}

/// se(2) information to PUDQ tangent information, `Omega_p = 4 B Omega_s B^T` (eq. 91).
pub fn se2_to_pudq_info(omega_s: &Matrix3<f64>) -> Matrix3<f64> {
    let b = b_matrix();
    4.0 * b * omega_s * b.transpose()
}

/// PUDQ tangent information to se(2) information (inverse of eq. 91).
pub fn pudq_to_se2_info(omega_p: &Matrix3<f64>) -> Matrix3<f64> {
    let b = b_matrix();
    0.25 * b.transpose() * omega_p * b
}

/// Euclidean covariance at heading `theta` to PUDQ tangent covariance,
/// `Sigma_p = 1/4 B M_p Sigma_e M_p^T B^T` (eq. 85).
pub fn euclidean_to_pudq_cov(sigma_e: &Matrix3<f64>, theta: f64) -> Matrix3<f64> {
    let a = b_matrix() * m_p(theta);
    0.25 * a * sigma_e * a.transpose()
}

/// PUDQ tangent covariance to Euclidean covariance at heading `theta` (inverse of eq. 85).
/// Returns `None` only if `M_p(theta)` is singular (it is not for `|theta| < 2 pi`).
pub fn pudq_to_euclidean_cov(sigma_p: &Matrix3<f64>, theta: f64) -> Option<Matrix3<f64>> {
    let ainv = (b_matrix() * m_p(theta)).try_inverse()?;
    Some(4.0 * ainv * sigma_p * ainv.transpose())
}

/// Euclidean information at heading `theta` to PUDQ tangent information (eq. 86).
///
/// The extracted eq. 86 reads `4 M_p^-T B Omega_e B^T M_p^-1`; inverting eq. 85 gives
/// `Omega_p = 4 B M_p^-T Omega_e M_p^-1 B^T` (B and M_p act on different index orders), which is what
/// is implemented and checked against eq. 85 in the tests.
pub fn euclidean_to_pudq_info(omega_e: &Matrix3<f64>, theta: f64) -> Option<Matrix3<f64>> {
    let minv = m_p(theta).try_inverse()?;
    let b = b_matrix();
    Some(4.0 * b * minv.transpose() * omega_e * minv * b.transpose())
}

/// PUDQ tangent information to Euclidean information at heading `theta` (inverse of eq. 86).
pub fn pudq_to_euclidean_info(omega_p: &Matrix3<f64>, theta: f64) -> Matrix3<f64> {
    let a = b_matrix() * m_p(theta);
    0.25 * a.transpose() * omega_p * a
}
