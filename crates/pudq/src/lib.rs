//! Planar unit dual quaternions (PUDQ): the Lie group of planar rigid motions used by PUDQ-PGO.
//!
//! Equation numbers refer to Warke et al., "Pose Graph Optimization over Planar Unit Dual Quaternions"
//! (`../shared/papers/000_37339885ed749618.txt`).
//!
//! A PUDQ is the 4-vector `x = [x0, x1, x2, x3]` with real part `x_r = [cos(theta/2), sin(theta/2)]`
//! and dual part `x_d = 1/2 R_phi t` (eqs. 33-34, 79). It lives on the embedded manifold
//! `M = { x in R^4 : x0^2 + x1^2 = 1 }` (eq. 39) and doubly covers SE(2): `x` and `-x` are the same pose.
//!
//! Conventions, stated once:
//! - Composition is the Hamilton product `x (+) y = Q_L(x) y = Q_R(y) x` (eqs. 1, 35-36).
//! - The tangent space at the identity is 3-dimensional, ordered `(phi, d1, d2)`: the half-angle first
//!   (eq. 56). It is *half* the se(2) logarithm with its components reordered (eq. 89):
//!   `Log_1(x) = 1/2 B Log_SE(2)(x)`, `B` mapping `(x, y, theta)` to `(theta, x, y)`.
//! - Perturbations are on the right: `x (+) Exp_1(v)`, as in the measurement model (eq. 8).
//! - The pointwise maps `Log_x`, `Exp_x` (eqs. 61-62) use the embedded (ambient `R^4`) representation of
//!   tangent vectors, `T_x M = { v : x0 v0 + x1 v1 = 0 }` (eq. 44), with the Euclidean metric of App. B-C.
//!   [`Pudq::tangent_basis`] is an orthonormal basis of that space.
#![warn(missing_docs)]

mod covariance;
mod pose2;
mod scalar;

pub use covariance::{
    b_matrix, euclidean_to_pudq_cov, euclidean_to_pudq_info, m_p, pudq_to_euclidean_cov,
    pudq_to_euclidean_info, pudq_to_se2_cov, pudq_to_se2_info, se2_to_pudq_cov, se2_to_pudq_info,
};
pub use pose2::Pose2;
pub use scalar::{inv_sinc, inv_sinc_derivative, sinc, wrap_angle};

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Matrix4x3, Vector3, Vector4};

/// A planar unit dual quaternion `[x0, x1, x2, x3]` (eq. 36 basis `{1, k, eps i, eps j}`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pudq(pub Vector4<f64>);

impl Default for Pudq {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pudq {
    /// The identity `1 = [1, 0, 0, 0]`.
    #[inline]
    pub fn identity() -> Self {
        Pudq(Vector4::new(1.0, 0.0, 0.0, 0.0))
    }

    /// Builds from raw components (not normalized).
    #[inline]
    pub fn new(x0: f64, x1: f64, x2: f64, x3: f64) -> Self {
        Pudq(Vector4::new(x0, x1, x2, x3))
    }

    /// The PUDQ of the planar pose `(t, theta)` (eq. 79).
    pub fn from_pose(p: &Pose2) -> Self {
        let (s, c) = (0.5 * p.theta).sin_cos();
        // x_d = 1/2 R_phi t with R_phi = [[c, s], [-s, c]] (eqs. 34, 79).
        Pudq::new(c, s, 0.5 * (c * p.x + s * p.y), 0.5 * (-s * p.x + c * p.y))
    }

    /// The planar pose of this PUDQ, `theta` in `(-pi, pi]` (eq. 80).
    pub fn to_pose(&self) -> Pose2 {
        let [x0, x1, x2, x3] = [self.0[0], self.0[1], self.0[2], self.0[3]];
        // t = 2 R_phi^T x_d (eq. 80); R_phi^T = [[x0, -x1], [x1, x0]] for a unit real part.
        let n2 = x0 * x0 + x1 * x1;
        let (a, b) = if n2 > 0.0 {
            (x0 / n2, x1 / n2)
        } else {
            (1.0, 0.0)
        };
        Pose2::new(
            2.0 * (a * x2 - b * x3),
            2.0 * (b * x2 + a * x3),
            wrap_angle(2.0 * self.half_angle()),
        )
    }

    /// Left composition matrix `Q_L(x)`: `x (+) y = Q_L(x) y` (eq. 36).
    #[inline]
    pub fn q_left(&self) -> Matrix4<f64> {
        let [x0, x1, x2, x3] = [self.0[0], self.0[1], self.0[2], self.0[3]];
        Matrix4::new(
            x0, -x1, 0.0, 0.0, //
            x1, x0, 0.0, 0.0, //
            x2, x3, x0, -x1, //
            x3, -x2, x1, x0,
        )
    }

    /// Right composition matrix `Q_R(y)`: `x (+) y = Q_R(y) x` (eq. 36).
    #[inline]
    pub fn q_right(&self) -> Matrix4<f64> {
        let [y0, y1, y2, y3] = [self.0[0], self.0[1], self.0[2], self.0[3]];
        Matrix4::new(
            y0, -y1, 0.0, 0.0, //
            y1, y0, 0.0, 0.0, //
            y2, -y3, y0, y1, //
            y3, y2, -y1, y0,
        )
    }

    /// Composition `self (+) other` (eq. 35).
    #[inline]
    pub fn compose(&self, other: &Pudq) -> Pudq {
        Pudq(self.q_left() * other.0)
    }

    /// Inverse `[x0, -x1, -x2, -x3]`.
    #[inline]
    pub fn inverse(&self) -> Pudq {
        Pudq::new(self.0[0], -self.0[1], -self.0[2], -self.0[3])
    }

    /// Half-angle `phi(x) = wrap(atan2(x1, x0))` in `(-pi/2, pi/2]` (eqs. 58-59).
    #[inline]
    pub fn half_angle(&self) -> f64 {
        half_angle_wrap(self.0[1].atan2(self.0[0]))
    }

    /// Logarithm at the identity, `Log_1(x) = [x1, x2, x3] / sinc(phi)` (eqs. 56-59).
    ///
    /// Continuous on `M` (Lemma 1). It inverts [`Pudq::exp`] on the half `x0 >= 0` of the double cover;
    /// on the other half `Log_1(-x) = -Log_1(x)`, so norms and quadratic costs are functions of the pose.
    #[inline]
    pub fn log(&self) -> Vector3<f64> {
        let g = inv_sinc(self.half_angle());
        Vector3::new(g * self.0[1], g * self.0[2], g * self.0[3])
    }

    /// Exponential at the identity, `Exp_1(v) = [cos v1, sinc(v1) v]` (eq. 60).
    #[inline]
    pub fn exp(v: &Vector3<f64>) -> Pudq {
        let s = sinc(v[0]);
        Pudq::new(v[0].cos(), s * v[0], s * v[1], s * v[2])
    }

    /// Jacobian of `Log_1` with respect to the ambient coordinates of `x` (3x4), evaluated at `x`.
    ///
    /// Differentiates eq. 56 with `phi = atan(x1 / x0)`; only its action on `T_x M` is intrinsic.
    pub fn log_jacobian(&self) -> Matrix3x4<f64> {
        self.log_with_jacobian().1
    }

    /// [`Pudq::log`] and [`Pudq::log_jacobian`] together, sharing the half-angle (one `atan2`);
    /// the same numbers as the two calls.
    #[inline]
    pub fn log_with_jacobian(&self) -> (Vector3<f64>, Matrix3x4<f64>) {
        let [x0, x1, x2, x3] = [self.0[0], self.0[1], self.0[2], self.0[3]];
        let phi = self.half_angle();
        let g = inv_sinc(phi);
        let dg = inv_sinc_derivative(phi);
        let n2 = (x0 * x0 + x1 * x1).max(f64::MIN_POSITIVE);
        let (dphi0, dphi1) = (-x1 / n2, x0 / n2);
        let u = [x1, x2, x3];
        let mut j = Matrix3x4::zeros();
        for r in 0..3 {
            j[(r, 0)] = u[r] * dg * dphi0;
            j[(r, 1)] = u[r] * dg * dphi1;
            j[(r, r + 1)] += g;
        }
        (Vector3::new(g * x1, g * x2, g * x3), j)
    }

    /// `m E_x` for a 3x4 `m`, using the structure of [`Pudq::tangent_basis`] (the same numbers as
    /// the dense product: only its zero terms are skipped).
    #[inline]
    pub fn mul_tangent_basis(&self, m: &Matrix3x4<f64>) -> Matrix3<f64> {
        let (c0, c1) = (m.column(0), m.column(1));
        let first = c0 * (-self.0[1]) + c1 * self.0[0];
        Matrix3::from_columns(&[first, m.column(2).into_owned(), m.column(3).into_owned()])
    }

    /// Orthogonal projector onto `T_x M`, `P_x = I - P~ x x^T P~` (eq. 46).
    pub fn projector(&self) -> Matrix4<f64> {
        let mut px = Vector4::zeros();
        px[0] = self.0[0];
        px[1] = self.0[1];
        Matrix4::identity() - px * px.transpose()
    }

    /// Orthonormal basis `E_x` of `T_x M` (columns): `[-x1, x0, 0, 0]`, `e_2`, `e_3`.
    ///
    /// `E_x^T E_x = I_3` and `E_x E_x^T = P_x` for `x` on `M`.
    #[inline]
    pub fn tangent_basis(&self) -> Matrix4x3<f64> {
        let mut e = Matrix4x3::zeros();
        e[(0, 0)] = -self.0[1];
        e[(1, 0)] = self.0[0];
        e[(2, 1)] = 1.0;
        e[(3, 2)] = 1.0;
        e
    }

    /// Pointwise logarithm `Log_x(y) = x (+) [0, Log_1(x^-1 (+) y)]` (eq. 61), an ambient tangent vector.
    #[inline]
    pub fn log_at(&self, y: &Pudq) -> Vector4<f64> {
        let v = self.inverse().compose(y).log();
        self.q_left() * Vector4::new(0.0, v[0], v[1], v[2])
    }

    /// Pointwise exponential `Exp_x(v) = x (+) Exp_1((x^-1 (+) v)_{1:3})` (eq. 62), `v` in `T_x M`.
    #[inline]
    pub fn exp_at(&self, v: &Vector4<f64>) -> Pudq {
        let w = self.inverse().q_left() * v;
        self.compose(&Pudq::exp(&Vector3::new(w[1], w[2], w[3])))
    }

    /// Retraction of a tangent vector given in the basis [`Pudq::tangent_basis`]: `Exp_x(E_x xi)`,
    /// with the real part renormalized to keep rounding from drifting off `M`.
    #[inline]
    pub fn retract(&self, xi: &Vector3<f64>) -> Pudq {
        self.exp_at(&(self.tangent_basis() * xi)).normalized()
    }

    /// Rescales the real part to unit norm (the dual part is free).
    #[inline]
    pub fn normalized(&self) -> Pudq {
        let n = (self.0[0] * self.0[0] + self.0[1] * self.0[1]).sqrt();
        if n > 0.0 && n.is_finite() {
            Pudq::new(self.0[0] / n, self.0[1] / n, self.0[2], self.0[3])
        } else {
            Pudq::identity()
        }
    }

    /// Residual of the defining function `h(x) = x0^2 + x1^2 - 1` (eq. 39).
    pub fn constraint_residual(&self) -> f64 {
        self.0[0] * self.0[0] + self.0[1] * self.0[1] - 1.0
    }
}

/// The half-angle wrap of eq. 59: maps `alpha in (-pi, pi]` to `(-pi/2, pi/2]`.
#[inline]
fn half_angle_wrap(alpha: f64) -> f64 {
    use std::f64::consts::FRAC_PI_2;
    if alpha <= -FRAC_PI_2 {
        alpha + std::f64::consts::PI
    } else if alpha > FRAC_PI_2 {
        alpha - std::f64::consts::PI
    } else {
        alpha
    }
}

#[cfg(test)]
mod tests;
