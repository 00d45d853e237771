//! Accuracy metrics of an estimate against ground truth: RPE-L (eq. 31), RPE-E (eq. 32), ATE.

use crate::graph::PoseGraph;
use pudq::{Pose2, Pudq, wrap_angle};

/// RPE-L, RPE-E and ATE of one estimate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Metrics {
    /// Lie-theoretic relative pose error, eq. 31 (PUDQ tangent, i.e. half-angle units).
    pub rpe_l: f64,
    /// Euclidean relative pose error, eq. 32 (metres and radians).
    pub rpe_e: f64,
    /// Absolute trajectory error: RMSE of positions after the best rigid 2D alignment.
    pub ate: f64,
}

/// RPE-L, eq. 31: `sqrt(1/M sum ||Log_1(zhat_ij^-1 (+) z*_ij)||^2)` over the given vertex pairs.
pub fn rpe_l(pairs: &[(usize, usize)], estimate: &[Pose2], truth: &[Pose2]) -> f64 {
    if pairs.is_empty() {
        return 0.0;
    }
    let est: Vec<Pudq> = estimate.iter().map(Pudq::from_pose).collect();
    let tru: Vec<Pudq> = truth.iter().map(Pudq::from_pose).collect();
    let sum: f64 = pairs
        .iter()
        .map(|&(i, j)| {
            let zhat = est[i].inverse().compose(&est[j]);
            let ztrue = tru[i].inverse().compose(&tru[j]);
            if zhat == ztrue {
                return 0.0; // exact agreement is exactly zero error (no rounding in the composition)
            }
            zhat.inverse().compose(&ztrue).log().norm_squared()
        })
        .sum();
    (sum / pairs.len() as f64).sqrt()
}

/// RPE-E, eq. 32: `sqrt(1/M sum (||t^_ij - t*_ij||^2 + d(theta^_ij, theta*_ij)^2))`.
pub fn rpe_e(pairs: &[(usize, usize)], estimate: &[Pose2], truth: &[Pose2]) -> f64 {
    if pairs.is_empty() {
        return 0.0;
    }
    let sum: f64 = pairs
        .iter()
        .map(|&(i, j)| {
            let a = estimate[i].between(&estimate[j]);
            let b = truth[i].between(&truth[j]);
            let dt = (a.translation() - b.translation()).norm_squared();
            let dth = wrap_angle(a.theta - b.theta);
            dt + dth * dth
        })
        .sum();
    (sum / pairs.len() as f64).sqrt()
}

/// The rigid 2D motion `g` (rotation + translation, no scale) minimizing
/// `sum ||g * p_i - q_i||^2` over positions, in closed form (Umeyama/Horn, as `evo` aligns).
pub fn align_rigid(estimate: &[Pose2], truth: &[Pose2]) -> Pose2 {
    let n = estimate.len().min(truth.len());
    if n == 0 {
        return Pose2::identity();
    }
    let mean = |ps: &[Pose2]| {
        let (sx, sy) = ps[..n]
            .iter()
            .fold((0.0, 0.0), |(a, b), p| (a + p.x, b + p.y));
        (sx / n as f64, sy / n as f64)
    };
    let (ex, ey) = mean(estimate);
    let (tx, ty) = mean(truth);
    // Cross-covariance of centred points; optimal angle = atan2(sum cross, sum dot).
    let (mut dot, mut cross) = (0.0, 0.0);
    for (p, q) in estimate[..n].iter().zip(&truth[..n]) {
        let (px, py) = (p.x - ex, p.y - ey);
        let (qx, qy) = (q.x - tx, q.y - ty);
        dot += px * qx + py * qy;
        cross += px * qy - py * qx;
    }
    let a = cross.atan2(dot);
    let (s, c) = a.sin_cos();
    Pose2::new(tx - (c * ex - s * ey), ty - (s * ex + c * ey), a)
}

/// ATE: RMSE of positions after [`align_rigid`].
pub fn ate(estimate: &[Pose2], truth: &[Pose2]) -> f64 {
    let n = estimate.len().min(truth.len());
    if n == 0 || estimate[..n] == truth[..n] {
        return 0.0;
    }
    let g = align_rigid(estimate, truth);
    let (s, c) = g.theta.sin_cos();
    let sum: f64 = estimate[..n]
        .iter()
        .zip(&truth[..n])
        .map(|(p, q)| {
            let (rx, ry) = (c * p.x - s * p.y + g.x, s * p.x + c * p.y + g.y);
            (rx - q.x).powi(2) + (ry - q.y).powi(2)
        })
        .sum();
    (sum / n as f64).sqrt()
}

/// All three metrics of `estimate` against `truth` over the edges of `graph` (pose vectors in the
/// graph's vertex order).
pub fn evaluate(graph: &PoseGraph, estimate: &[Pose2], truth: &[Pose2]) -> Metrics {
    let pairs: Vec<(usize, usize)> = graph.edges.iter().map(|e| (e.i, e.j)).collect();
    Metrics {
        rpe_l: rpe_l(&pairs, estimate, truth),
        rpe_e: rpe_e(&pairs, estimate, truth),
        ate: ate(estimate, truth),
    }
}
