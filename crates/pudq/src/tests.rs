use super::*;
use nalgebra::{Matrix3, Vector3, Vector4};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use std::f64::consts::{FRAC_PI_2, PI};

fn random_pose(rng: &mut StdRng) -> Pose2 {
    Pose2::new(
        rng.random_range(-10.0..10.0),
        rng.random_range(-10.0..10.0),
        rng.random_range(-PI..PI),
    )
}

fn random_pudq(rng: &mut StdRng) -> Pudq {
    Pudq::from_pose(&random_pose(rng))
}

fn assert_vec_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len());
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + y.abs()),
            "{what}: component {k}: {x} vs {y}"
        );
    }
}

/// Same pose up to the double cover `x ~ -x`.
fn assert_same_pose(a: &Pudq, b: &Pudq, tol: f64) {
    let d1 = (a.0 - b.0).norm();
    let d2 = (a.0 + b.0).norm();
    assert!(d1.min(d2) < tol, "{a:?} vs {b:?}");
}

const ANGLES: [f64; 11] = [
    PI,
    -PI + 1e-9,
    -FRAC_PI_2,
    FRAC_PI_2,
    1e-12,
    -1e-12,
    0.0,
    2.5,
    -2.5,
    PI - 1e-9,
    1e-5,
];

#[test]
fn group_axioms_on_random_elements() {
    let mut rng = StdRng::seed_from_u64(1);
    let id = Pudq::identity();
    for _ in 0..200 {
        let (a, b, c) = (
            random_pudq(&mut rng),
            random_pudq(&mut rng),
            random_pudq(&mut rng),
        );
        assert_vec_close(
            a.compose(&b).compose(&c).0.as_slice(),
            a.compose(&b.compose(&c)).0.as_slice(),
            1e-12,
            "associativity",
        );
        assert_vec_close(
            a.compose(&id).0.as_slice(),
            a.0.as_slice(),
            0.0,
            "right identity",
        );
        assert_vec_close(
            id.compose(&a).0.as_slice(),
            a.0.as_slice(),
            0.0,
            "left identity",
        );
        assert_vec_close(
            a.compose(&a.inverse()).0.as_slice(),
            id.0.as_slice(),
            1e-14,
            "inverse",
        );
        assert_vec_close(
            a.inverse().compose(&a).0.as_slice(),
            id.0.as_slice(),
            1e-14,
            "inverse",
        );
        // Closure: the product stays on M (eq. 39).
        assert!(a.compose(&b).constraint_residual().abs() < 1e-14);
        // Q_L and Q_R agree (eq. 36).
        assert_vec_close(
            (a.q_left() * b.0).as_slice(),
            (b.q_right() * a.0).as_slice(),
            1e-14,
            "Q_L vs Q_R",
        );
    }
}

#[test]
fn composition_agrees_with_se2_matrix_products() {
    let mut rng = StdRng::seed_from_u64(2);
    for _ in 0..200 {
        let (p, q) = (random_pose(&mut rng), random_pose(&mut rng));
        let product = Pose2::from_matrix(&(p.to_matrix() * q.to_matrix()));
        let via_pudq = Pudq::from_pose(&p).compose(&Pudq::from_pose(&q)).to_pose();
        assert_vec_close(
            &[via_pudq.x, via_pudq.y],
            &[product.x, product.y],
            1e-12,
            "t",
        );
        assert!(wrap_angle(via_pudq.theta - product.theta).abs() < 1e-12);
        let inv = Pudq::from_pose(&p).inverse().to_pose();
        let minv = Pose2::from_matrix(&p.to_matrix().try_inverse().unwrap());
        assert_vec_close(&[inv.x, inv.y], &[minv.x, minv.y], 1e-12, "inverse t");
        assert!(wrap_angle(inv.theta - minv.theta).abs() < 1e-12);
    }
}

#[test]
fn pose_round_trip_including_pi() {
    let mut rng = StdRng::seed_from_u64(3);
    for &th in &ANGLES {
        let p = Pose2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), th);
        let q = Pudq::from_pose(&p).to_pose();
        assert_vec_close(&[q.x, q.y], &[p.x, p.y], 1e-12, "translation");
        assert!(
            wrap_angle(q.theta - p.theta).abs() < 1e-12,
            "{th} -> {}",
            q.theta
        );
        assert!(q.theta > -PI && q.theta <= PI);
    }
    // Exactly pi stays pi (not -pi).
    assert_eq!(
        Pudq::from_pose(&Pose2::new(0.0, 0.0, PI)).to_pose().theta,
        PI
    );
}

#[test]
fn exp_log_inverse_each_other() {
    let mut rng = StdRng::seed_from_u64(4);
    for &th in &ANGLES {
        for _ in 0..10 {
            let x = Pudq::from_pose(&Pose2::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                th,
            ));
            let back = Pudq::exp(&x.log());
            assert_vec_close(back.0.as_slice(), x.0.as_slice(), 1e-12, "Exp(Log(x))");
            // Tangent vectors with half-angle in (-pi/2, pi/2].
            let v = Vector3::new(
                th / 2.0,
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            assert_vec_close(
                Pudq::exp(&v).log().as_slice(),
                v.as_slice(),
                1e-12,
                "Log(Exp(v))",
            );
        }
    }
}

#[test]
fn log_is_odd_under_the_double_cover() {
    let mut rng = StdRng::seed_from_u64(5);
    for _ in 0..100 {
        let x = random_pudq(&mut rng);
        let neg = Pudq(-x.0);
        assert_vec_close(
            neg.log().as_slice(),
            (-x.log()).as_slice(),
            1e-13,
            "Log(-x)",
        );
        assert_vec_close(
            x.inverse().log().as_slice(),
            (-x.log()).as_slice(),
            1e-13,
            "Log(x^-1)",
        );
    }
}

#[test]
fn log_is_continuous_across_the_wrap_points() {
    // Lemma 1: across x0 = 0 (half-angle +-pi/2, i.e. rotation pi) and across (x0, x1) = (-1, 0).
    for &(x2, x3) in &[(0.3, -0.7), (0.0, 0.0), (-2.0, 1.5)] {
        for eps in [1e-6, 1e-9, 1e-12] {
            // Crossing x0 = 0 with x1 near 1.
            let a = Pudq::new(eps, (1.0 - eps * eps).sqrt(), x2, x3).log();
            let b = Pudq::new(-eps, (1.0 - eps * eps).sqrt(), x2, x3).log();
            assert!((a - b).norm() < 10.0 * eps, "x0 = +-{eps}: {a:?} vs {b:?}");
            // Crossing x1 = 0 with x0 near -1.
            let c = Pudq::new(-(1.0 - eps * eps).sqrt(), eps, x2, x3).log();
            let d = Pudq::new(-(1.0 - eps * eps).sqrt(), -eps, x2, x3).log();
            assert!((c - d).norm() < 10.0 * eps, "x1 = +-{eps}: {c:?} vs {d:?}");
        }
    }
}

#[test]
#[allow(clippy::needless_range_loop)]
fn log_is_half_the_se2_log_reordered() {
    // eq. 89: Log_PUDQ = 1/2 B Log_SE(2), against the independent SE(2) log of Pose2.
    let mut rng = StdRng::seed_from_u64(6);
    let b = b_matrix();
    for k in 0..300 {
        let mut p = random_pose(&mut rng);
        if k < ANGLES.len() {
            p.theta = ANGLES[k];
        }
        let lhs = Pudq::from_pose(&p).log();
        let rhs = 0.5 * b * p.log();
        assert_vec_close(lhs.as_slice(), rhs.as_slice(), 1e-11, "eq. 89");
        // And SE(2) exp inverts the SE(2) log.
        let q = Pose2::exp(&p.log());
        assert_vec_close(&[q.x, q.y], &[p.x, p.y], 1e-10, "SE(2) exp/log");
    }
}

#[test]
fn euclidean_log_map_eq_84_is_exact() {
    let mut rng = StdRng::seed_from_u64(7);
    for _ in 0..200 {
        let p = random_pose(&mut rng);
        let xe = Vector3::new(p.x, p.y, p.theta);
        let lhs = Pudq::from_pose(&p).log();
        let rhs = 0.5 * b_matrix() * m_p(p.theta) * xe;
        assert_vec_close(lhs.as_slice(), rhs.as_slice(), 1e-11, "eq. 84");
    }
}

fn random_spd(rng: &mut StdRng) -> Matrix3<f64> {
    let a = Matrix3::from_fn(|_, _| rng.random_range(-1.0..1.0));
    a * a.transpose() + Matrix3::identity() * 0.1
}

#[test]
fn covariance_and_information_conversions_are_consistent() {
    let mut rng = StdRng::seed_from_u64(8);
    for _ in 0..100 {
        let s = random_spd(&mut rng);
        let th = rng.random_range(-PI..PI);
        // se(2) <-> PUDQ: round trips and info = cov^-1.
        let sp = se2_to_pudq_cov(&s);
        assert!((pudq_to_se2_cov(&sp) - s).norm() < 1e-12);
        let op = se2_to_pudq_info(&s.try_inverse().unwrap());
        assert!((op * sp - Matrix3::identity()).norm() < 1e-9);
        assert!((pudq_to_se2_info(&op) - s.try_inverse().unwrap()).norm() < 1e-9);
        // Euclidean <-> PUDQ at theta (eqs. 85-86).
        let ep = euclidean_to_pudq_cov(&s, th);
        assert!((pudq_to_euclidean_cov(&ep, th).unwrap() - s).norm() < 1e-10);
        let eo = euclidean_to_pudq_info(&s.try_inverse().unwrap(), th).unwrap();
        assert!(
            (eo * ep - Matrix3::identity()).norm() < 1e-8,
            "eq. 86 is the inverse of eq. 85"
        );
        assert!((pudq_to_euclidean_info(&eo, th) - s.try_inverse().unwrap()).norm() < 1e-8);
        // Quadratic forms agree: x_e^T Omega_e x_e = v_p^T Omega_p v_p with v_p = 1/2 B M_p x_e.
        let xe = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.3,
        );
        let vp = 0.5 * b_matrix() * m_p(th) * xe;
        let oe = s.try_inverse().unwrap();
        let lhs = (xe.transpose() * oe * xe)[0];
        let rhs = (vp.transpose() * eo * vp)[0];
        assert!((lhs - rhs).abs() < 1e-8 * lhs.abs().max(1.0));
    }
    // At theta = 0 the Euclidean and se(2) conversions coincide (M_p(0) = I).
    let s = random_spd(&mut rng);
    assert!((euclidean_to_pudq_cov(&s, 0.0) - se2_to_pudq_cov(&s)).norm() < 1e-14);
}

#[test]
fn log_jacobian_matches_central_differences() {
    let mut rng = StdRng::seed_from_u64(9);
    for k in 0..200 {
        let mut p = random_pose(&mut rng);
        if k < 20 {
            p.theta = [1e-7, -1e-7, 0.01, -0.03, 3.0][k % 5];
        }
        let x = Pudq::from_pose(&p);
        let j = x.log_jacobian();
        let h = 1e-6;
        for c in 0..4 {
            let mut d = Vector4::zeros();
            d[c] = h;
            let fd = (Pudq(x.0 + d).log() - Pudq(x.0 - d).log()) / (2.0 * h);
            assert_vec_close(j.column(c).as_slice(), fd.as_slice(), 1e-6, "dLog/dx");
        }
    }
}

#[test]
fn structured_products_are_the_dense_ones_bit_for_bit() {
    let mut rng = StdRng::seed_from_u64(12);
    for _ in 0..200 {
        let x = random_pudq(&mut rng);
        let m = nalgebra::Matrix3x4::from_fn(|_, _| rng.random_range(-10.0..10.0));
        assert_eq!(x.mul_tangent_basis(&m), m * x.tangent_basis());
        let (log, jac) = x.log_with_jacobian();
        assert_eq!(log, x.log());
        assert_eq!(jac, x.log_jacobian());
    }
}

#[test]
fn projector_and_tangent_basis() {
    let mut rng = StdRng::seed_from_u64(10);
    for _ in 0..100 {
        let x = random_pudq(&mut rng);
        let p = x.projector();
        assert!((p * p - p).norm() < 1e-14, "idempotent");
        assert!((p - p.transpose()).norm() == 0.0, "symmetric");
        let e = x.tangent_basis();
        assert!((e.transpose() * e - Matrix3::identity()).norm() < 1e-14);
        assert!((e * e.transpose() - p).norm() < 1e-14);
        // Tangent vectors satisfy x^T P~ v = 0 (eq. 44).
        let v = e * Vector3::new(0.3, -1.0, 2.0);
        assert!((x.0[0] * v[0] + x.0[1] * v[1]).abs() < 1e-15);
    }
}

#[test]
fn pointwise_exp_and_log() {
    let mut rng = StdRng::seed_from_u64(11);
    for _ in 0..100 {
        let x = random_pudq(&mut rng);
        let mut y = random_pudq(&mut rng);
        // Log_1 inverts Exp_1 on the half x0 >= 0 of the double cover; pick that representative
        // of x^-1 (+) y (on the other half Log_1(-w) = -Log_1(w), see log_is_odd_under_the_double_cover).
        if x.inverse().compose(&y).0[0] < 0.0 {
            y = Pudq(-y.0);
        }
        let v = x.log_at(&y);
        assert!(
            (x.0[0] * v[0] + x.0[1] * v[1]).abs() < 1e-12,
            "Log_x(y) is tangent at x"
        );
        assert_same_pose(&x.exp_at(&v), &y, 1e-10);
        // Exp_x is a retraction: Exp_x(0) = x and d/dt Exp_x(t v)|0 = v.
        let xi = Vector3::new(0.2, -0.5, 0.8);
        let u = x.tangent_basis() * xi;
        assert_vec_close(
            x.exp_at(&Vector4::zeros()).0.as_slice(),
            x.0.as_slice(),
            0.0,
            "Exp_x(0)",
        );
        let h = 1e-6;
        let d = (x.exp_at(&(u * h)).0 - x.exp_at(&(-u * h)).0) / (2.0 * h);
        assert_vec_close(d.as_slice(), u.as_slice(), 1e-8, "D Exp_x(0)");
        assert!(x.retract(&xi).constraint_residual().abs() < 1e-15);
    }
}

#[test]
fn scalar_helpers_are_stable() {
    for &x in &[0.0, 1e-300, 1e-12, 1e-5, 1e-4, 0.019, 0.021, 0.5, FRAC_PI_2] {
        let exact_inv = if x == 0.0 { 1.0 } else { x / x.sin() };
        assert!((inv_sinc(x) - exact_inv).abs() < 1e-14, "{x}");
        assert!((sinc(x) * inv_sinc(x) - 1.0).abs() < 1e-14, "{x}");
        // Derivative against a high-precision reference away from 0; series value near 0.
        let h = 1e-5;
        if x > 1e-3 {
            let fd = (inv_sinc(x + h) - inv_sinc(x - h)) / (2.0 * h);
            assert!((inv_sinc_derivative(x) - fd).abs() < 1e-9, "{x}");
        }
        assert!(inv_sinc_derivative(x).is_finite());
    }
    // Continuity of the derivative at the series switch.
    assert!((inv_sinc_derivative(0.02 - 1e-12) - inv_sinc_derivative(0.02 + 1e-12)).abs() < 1e-11);
    for (a, w) in [
        (PI, PI),
        (-PI, PI),
        (3.0 * PI, PI),
        (-3.5 * PI, 0.5 * PI),
        (7.0, 7.0 - 2.0 * PI),
    ] {
        assert!((wrap_angle(a) - w).abs() < 1e-12, "{a}");
    }
    // Many turns: references reduced with 50-digit pi (mpmath), so 1e12 rad keeps 1e-15 accuracy.
    for (a, w) in [
        (1e12, -0.657_624_759_136_786_5),
        (-1e12, 0.657_624_759_136_786_5),
        (123_456_789.0, 1.430_072_642_774_822_5),
        (1e15, 2.109_698_117_070_112_6),
    ] {
        assert!((wrap_angle(a) - w).abs() < 1e-15, "{a}: {}", wrap_angle(a));
    }
    // The switch at 8 pi is continuous and the range stays (-pi, pi].
    for k in -2000..2000 {
        let a = 8.0 * PI + k as f64 * 1e-3;
        let w = wrap_angle(a);
        assert!(w > -PI && w <= PI);
        assert!((w - (a - 8.0 * PI)).abs() < 1e-13 || (w.abs() - PI).abs() < 1e-12);
    }
}
