//! SE(2) poses as `(x, y, theta)` (App. D-A, eqs. 81-83), with the SE(2) exponential and logarithm.

use crate::scalar::wrap_angle;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// A planar pose: translation `(x, y)` and heading `theta` (radians).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Pose2 {
    /// Translation, x component.
    pub x: f64,
    /// Translation, y component.
    pub y: f64,
    /// Heading in radians (not necessarily wrapped).
    pub theta: f64,
}

impl Pose2 {
    /// Builds a pose.
    #[inline]
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 { x, y, theta }
    }

    /// The identity pose.
    #[inline]
    pub fn identity() -> Self {
        Pose2::default()
    }

    /// Translation as a vector.
    #[inline]
    pub fn translation(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }

    /// Rotation matrix `R(theta)`.
    #[inline]
    pub fn rotation(&self) -> Matrix2<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// Homogeneous matrix (eq. 82).
    #[inline]
    pub fn to_matrix(&self) -> Matrix3<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix3::new(c, -s, self.x, s, c, self.y, 0.0, 0.0, 1.0)
    }

    /// From a homogeneous matrix (eq. 83).
    #[inline]
    pub fn from_matrix(t: &Matrix3<f64>) -> Self {
        Pose2::new(t[(0, 2)], t[(1, 2)], t[(1, 0)].atan2(t[(0, 0)]))
    }

    /// `self * other` in SE(2), heading wrapped to `(-pi, pi]`.
    #[inline]
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        self.compose_with(&self.rotation(), other)
    }

    /// [`Pose2::compose`] given `self`'s rotation matrix `rot` (bit for bit the same result when
    /// `rot` is [`Pose2::rotation`]'s): for loops that reuse one pose's rotation.
    #[inline]
    pub fn compose_with(&self, rot: &Matrix2<f64>, other: &Pose2) -> Pose2 {
        let t = self.translation() + rot * other.translation();
        Pose2::new(t[0], t[1], wrap_angle(self.theta + other.theta))
    }

    /// The inverse pose.
    #[inline]
    pub fn inverse(&self) -> Pose2 {
        self.inverse_with(&self.rotation())
    }

    /// [`Pose2::inverse`] given `self`'s rotation matrix (as [`Pose2::compose_with`]).
    #[inline]
    pub fn inverse_with(&self, rot: &Matrix2<f64>) -> Pose2 {
        let t = -(rot.transpose() * self.translation());
        Pose2::new(t[0], t[1], wrap_angle(-self.theta))
    }

    /// `self^-1 * other`: `other` seen from `self`.
    #[inline]
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.between_with(&self.rotation(), other)
    }

    /// [`Pose2::between`] given `self`'s rotation matrix (as [`Pose2::compose_with`]).
    #[inline]
    pub fn between_with(&self, rot: &Matrix2<f64>, other: &Pose2) -> Pose2 {
        let t = rot.transpose() * (other.translation() - self.translation());
        Pose2::new(t[0], t[1], wrap_angle(other.theta - self.theta))
    }

    /// SE(2) logarithm `(rho_x, rho_y, theta)`, with `theta` wrapped to `(-pi, pi]`.
    #[inline]
    pub fn log(&self) -> Vector3<f64> {
        self.log_with_sin_cos().0
    }

    /// [`Pose2::log`] and the sine and cosine of its angle `theta` (computed even where the log
    /// takes its series near 0 instead), for Jacobians of the same angle.
    #[inline]
    pub fn log_with_sin_cos(&self) -> (Vector3<f64>, (f64, f64)) {
        let th = wrap_angle(self.theta);
        let (s, c) = th.sin_cos();
        // V(theta)^-1 t with V = [[a, -b], [b, a]], a = sin(th)/th, b = (1 - cos th)/th.
        let (a, b) = v_coefficients(th, s, c);
        let det = a * a + b * b;
        let vinv = Matrix2::new(a, b, -b, a) / det;
        let rho = vinv * self.translation();
        (Vector3::new(rho[0], rho[1], th), (s, c))
    }

    /// SE(2) exponential of `(rho_x, rho_y, theta)`.
    #[inline]
    pub fn exp(v: &Vector3<f64>) -> Pose2 {
        let (s, c) = v[2].sin_cos();
        let (a, b) = v_coefficients(v[2], s, c);
        let t = Matrix2::new(a, -b, b, a) * Vector2::new(v[0], v[1]);
        Pose2::new(t[0], t[1], wrap_angle(v[2]))
    }

    /// `true` when all components are finite.
    #[inline]
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// `(sin th / th, (1 - cos th) / th)` from `s = sin th`, `c = cos th`; the series near 0.
fn v_coefficients(th: f64, s: f64, c: f64) -> (f64, f64) {
    if th.abs() < 1e-4 {
        let t2 = th * th;
        (1.0 - t2 / 6.0, th / 2.0 - th * t2 / 24.0)
    } else {
        (s / th, (1.0 - c) / th)
    }
}
