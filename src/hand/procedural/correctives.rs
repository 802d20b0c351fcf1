//! Pose correctives of the procedural hand, fitted so that linear blend skinning plus the
//! correctives follows dual-quaternion skinning (Kavan et al. 2007) of the same weights, which
//! keeps a bent joint's volume where plain linear blending collapses it.
//!
//! For each finger joint `j` (1..15) and each vertex that `j` moves only partly (the share of
//! `j` and its descendants in the vertex's weights is strictly between 0 and 1), a grid of
//! rotations of `j` alone (flexion −30°…110°, abduction ±20°, twist ±20°) is skinned both ways.
//! The rest-pose offset that makes linear blending land on the dual-quaternion result is
//! `c = M⁻¹(p_dq) − v` for the blended transform `M`. A ridge least-squares fit over the grid
//! maps MANO's pose feature of `j`, `(R_j − I)` row-major, to `c`: 27 numbers per vertex and joint.
//! Vertices that `j` moves rigidly or not at all get none.

use glam::{DMat3, DVec3};

use super::params::{Digit, HandParams};
use super::portable_math::{radians, sin_cos, solve};
use crate::error::{Error, Result};
use crate::hand::{NUM_JOINTS, NUM_POSE_FEATURES};

/// Flexion angles of the fitting grid, degrees.
const FLEXION_DEG: [f64; 6] = [-30.0, 0.0, 30.0, 60.0, 90.0, 110.0];
/// Abduction and twist angles of the fitting grid, degrees.
const SIDEWAYS_DEG: [f64; 3] = [-20.0, 0.0, 20.0];
/// Ridge of the fit, relative to the mean diagonal of the features' Gram matrix.
const RIDGE: f64 = 1e-6;

/// A quaternion `w + v` in f64.
#[derive(Clone, Copy, Debug)]
struct Quat64 {
    w: f64,
    v: DVec3,
}

impl Quat64 {
    fn about(axis: DVec3, angle: f64) -> Self {
        let (s, c) = sin_cos(0.5 * angle);
        Self { w: c, v: axis * s }
    }

    fn mul(self, o: Self) -> Self {
        Self { w: self.w * o.w - self.v.dot(o.v), v: o.v * self.w + self.v * o.w + self.v.cross(o.v) }
    }

    fn scaled(self, k: f64) -> Self {
        Self { w: self.w * k, v: self.v * k }
    }

    fn add(self, o: Self) -> Self {
        Self { w: self.w + o.w, v: self.v + o.v }
    }

    fn conjugate(self) -> Self {
        Self { w: self.w, v: -self.v }
    }

    /// The rotation matrix of a unit quaternion.
    fn matrix(self) -> DMat3 {
        let col = |e: DVec3| self.mul(Quat64 { w: 0.0, v: e }).mul(self.conjugate()).v;
        DMat3::from_cols(col(DVec3::X), col(DVec3::Y), col(DVec3::Z))
    }
}

/// One joint's rotation of the fitting grid: the quaternion, its matrix and its pose feature.
struct Sample {
    q: Quat64,
    r: DMat3,
    feature: [f64; 9],
}

/// `[V, 3, 135]` pose correctives for `rest` vertices with skin weights `weights` (see the
/// module's documentation).
pub(super) fn pose_correctives(
    rest: &[DVec3],
    weights: &[[f64; NUM_JOINTS]],
    params: &HandParams,
) -> Result<Vec<f64>> {
    let joints = params.joints_m();
    let mut posedirs = vec![0.0; rest.len() * 3 * NUM_POSE_FEATURES];
    for digit in Digit::ALL {
        let d = params.digit(digit);
        for bone in 0..3 {
            let j = digit.first_joint() + bone;
            let axis = d.directions[bone];
            let dorsal = (d.dorsal - axis * d.dorsal.dot(axis)).normalize();
            let samples = rotation_grid(dorsal.cross(axis), dorsal, axis);
            let gram = gram_with_ridge(&samples);
            let moved_by_j = digit.first_joint() + bone..digit.first_joint() + 3;
            for (v, (&p, w)) in rest.iter().zip(weights).enumerate() {
                let share: f64 = w[moved_by_j.clone()].iter().sum();
                if share <= 1e-9 || share >= 1.0 - 1e-9 {
                    continue;
                }
                let mut rhs = vec![0.0; 27];
                for s in &samples {
                    let c = rest_offset_to_dual_quaternion(p, share, s, joints[j]);
                    for (k, f) in s.feature.iter().enumerate() {
                        for (axis, c) in c.to_array().iter().enumerate() {
                            rhs[k * 3 + axis] += f * c;
                        }
                    }
                }
                let fit = solve(gram.clone(), rhs, 9, 3).ok_or_else(|| {
                    Error::invalid(
                        "procedural hand rig",
                        format!("joint {j}: the corrective fit is singular"),
                    )
                })?;
                for k in 0..9 {
                    for axis in 0..3 {
                        posedirs[(v * 3 + axis) * NUM_POSE_FEATURES + 9 * (j - 1) + k] = fit[k * 3 + axis];
                    }
                }
            }
        }
    }
    Ok(posedirs)
}

/// Rotations `R_flex(lateral) · R_abd(dorsal) · R_twist(axis)` over the grid's angles.
fn rotation_grid(lateral: DVec3, dorsal: DVec3, axis: DVec3) -> Vec<Sample> {
    let mut samples = Vec::new();
    for flex in FLEXION_DEG {
        for abduction in SIDEWAYS_DEG {
            for twist in SIDEWAYS_DEG {
                let q = Quat64::about(lateral, radians(flex))
                    .mul(Quat64::about(dorsal, radians(abduction)))
                    .mul(Quat64::about(axis, radians(twist)));
                let r = q.matrix();
                let feature = std::array::from_fn(|k| {
                    let (row, col) = (k / 3, k % 3);
                    r.col(col)[row] - if row == col { 1.0 } else { 0.0 }
                });
                samples.push(Sample { q, r, feature });
            }
        }
    }
    samples
}

/// `Σ f fᵀ + ridge · I` over the samples' features, `[9, 9]` row-major.
fn gram_with_ridge(samples: &[Sample]) -> Vec<f64> {
    let mut gram = vec![0.0; 81];
    for s in samples {
        for r in 0..9 {
            for c in 0..9 {
                gram[r * 9 + c] += s.feature[r] * s.feature[c];
            }
        }
    }
    let ridge = RIDGE * (0..9).map(|k| gram[k * 10]).sum::<f64>() / 9.0;
    (0..9).for_each(|k| gram[k * 10] += ridge);
    gram
}

/// The rest-pose offset that moves `p`, skinned by linear blending with `share` of its weight on
/// the rotation `s` about `joint` (the rest on the identity), onto its dual-quaternion skinned
/// position.
fn rest_offset_to_dual_quaternion(p: DVec3, share: f64, s: &Sample, joint: DVec3) -> DVec3 {
    let t = joint - s.r * joint;
    // Linear blending: M = (1 − share) I + share [R | t].
    let m = DMat3::IDENTITY * (1.0 - share) + s.r * share;
    let m_t = t * share;
    // Dual quaternions: blend (1, 0) and (q, ½ t q), normalise, apply.
    let real = Quat64 { w: 1.0 - share, v: DVec3::ZERO }.add(s.q.scaled(share));
    let dual = Quat64 { w: 0.0, v: t }.mul(s.q).scaled(0.5 * share);
    let norm = (real.w * real.w + real.v.dot(real.v)).sqrt();
    let (real, dual) = (real.scaled(1.0 / norm), dual.scaled(1.0 / norm));
    let translation = dual.mul(real.conjugate()).v * 2.0;
    let target = real.matrix() * p + translation;
    m.inverse() * (target - m_t) - p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rigid_shares_need_no_correction() {
        let grid = rotation_grid(DVec3::Z, DVec3::Y, DVec3::NEG_X);
        let joint = DVec3::new(0.1, 0.02, -0.03);
        let p = DVec3::new(0.12, 0.01, -0.02);
        for s in &grid {
            for share in [0.0, 1.0] {
                assert!(rest_offset_to_dual_quaternion(p, share, s, joint).length() < 1e-12);
            }
        }
    }

    #[test]
    fn a_half_bent_joint_is_pushed_outward() {
        // A point on the inside of a 90° bend, half on each bone: linear blending pulls it toward
        // the joint; dual quaternions keep its distance, so the correction points away from it.
        let q = Quat64::about(DVec3::Z, radians(90.0));
        let s = Sample { q, r: q.matrix(), feature: [0.0; 9] };
        let p = DVec3::new(0.0, -0.01, 0.0);
        let c = rest_offset_to_dual_quaternion(p, 0.5, &s, DVec3::ZERO);
        assert!(c.dot(p) > 0.0, "{c}");
    }
}
