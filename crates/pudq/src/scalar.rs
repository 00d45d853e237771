//! Scalar helpers with the singularities guarded (sinc near 0, angle wrap at pi).

/// `sin(x) / x`, exact Taylor series near 0.
#[inline]
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        let x2 = x * x;
        1.0 - x2 / 6.0 + x2 * x2 / 120.0
    } else {
        x.sin() / x
    }
}

/// `x / sin(x)` (the `1 / gamma` of eq. 56) for `|x| <= pi/2`, Taylor series near 0.
#[inline]
pub fn inv_sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        let x2 = x * x;
        1.0 + x2 / 6.0 + 7.0 * x2 * x2 / 360.0
    } else {
        x / x.sin()
    }
}

/// Derivative of [`inv_sinc`]: `(sin x - x cos x) / sin^2 x`, Taylor series near 0.
#[inline]
pub fn inv_sinc_derivative(x: f64) -> f64 {
    if x.abs() < 2e-2 {
        let x2 = x * x;
        x * (1.0 / 3.0 + x2 * (7.0 / 90.0 + x2 * 31.0 / 2520.0))
    } else {
        let (s, c) = x.sin_cos();
        (s - x * c) / (s * s)
    }
}

/// Wraps an angle to `(-pi, pi]`.
///
/// Within a few turns `rem_euclid` by the double `2 pi` is exact up to that constant's rounding
/// (2.4e-16 per turn); beyond, that error grows with the number of turns (4e-5 rad at 1e12 rad), so
/// large angles are reduced through `atan2(sin a, cos a)`, whose argument reduction is exact.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    if a > -PI && a <= PI {
        return a;
    }
    if a.abs() >= 8.0 * PI || a.is_nan() {
        let (s, c) = a.sin_cos();
        let w = s.atan2(c);
        return if w == -PI { PI } else { w };
    }
    let mut w = a.rem_euclid(2.0 * PI); // [0, 2pi)
    if w > PI {
        w -= 2.0 * PI;
    }
    w
}
