//! Rotation representations (DESIGN.md §3) and the conversions between them:
//! - `rot6d`: the first two columns of the rotation matrix, `[c0.x c0.y c0.z c1.x c1.y c1.z]`, decoded
//!   by Gram–Schmidt (Zhou et al. 2019). What the models read and write.
//! - rotation matrices ([`Mat3`], column-major as glam stores them), acting on column vectors.
//! - axis-angle: a vector along the rotation axis whose length is the angle in radians
//!   (right-hand rule), as MANO's pose parameters. At the edges (I/O).
//! - unit quaternions `[x y z w]` (vector part first, as glTF stores them). At the edges (I/O).
//!
//! Every conversion is total: it never panics and never returns NaN for finite input. Conversions
//! to axis-angle return the angle in `[0, π]`; near 0 and near π they stay accurate to f32
//! rounding (no division by a vanishing sine, no `acos` of a value near ±1).

use glam::{Mat3, Vec3};

/// Below this rotation angle (radians) `sin(θ/2)/θ` is evaluated by its Taylor series: the next
/// term, θ⁴/3840, is under 2.6e-20 here, far below f32 rounding of 0.5.
const SMALL_ANGLE_RAD: f32 = 1e-4;

/// The rotation a `rot6d` vector stands for: Gram–Schmidt on its two columns, third column their
/// cross product. Any input with two non-parallel columns decodes to a proper rotation.
pub fn rot6d_to_matrix(r: [f32; 6]) -> Mat3 {
    let a = Vec3::new(r[0], r[1], r[2]);
    let b = Vec3::new(r[3], r[4], r[5]);
    let c0 = a.normalize_or(Vec3::X);
    let c1 = (b - c0 * c0.dot(b)).normalize_or(c0.any_orthonormal_vector());
    Mat3::from_cols(c0, c1, c0.cross(c1))
}

/// The `rot6d` of a rotation matrix: its first two columns.
pub fn matrix_to_rot6d(m: Mat3) -> [f32; 6] {
    [m.x_axis.x, m.x_axis.y, m.x_axis.z, m.y_axis.x, m.y_axis.y, m.y_axis.z]
}

/// The unit quaternion `[x y z w]` of an axis-angle vector `axis_angle` (axis · angle in radians;
/// any length, also beyond π). The zero vector gives the identity `[0, 0, 0, 1]`.
pub fn axis_angle_to_quaternion(axis_angle: Vec3) -> [f32; 4] {
    let angle = axis_angle.length();
    let half = 0.5 * angle;
    // q = (axis · sin(θ/2), cos(θ/2)) = (axis_angle · sin(θ/2)/θ, cos(θ/2)).
    let scale = if angle < SMALL_ANGLE_RAD { 0.5 - angle * angle / 48.0 } else { half.sin() / angle };
    let v = axis_angle * scale;
    [v.x, v.y, v.z, half.cos()]
}

/// The axis-angle vector (axis · angle, angle in `[0, π]` radians) of the quaternion `q = [x y z w]`.
/// `q` need not be unit length; `q` and `−q` give the same result. A zero or non-finite `q` gives
/// the zero vector (the identity).
pub fn quaternion_to_axis_angle(q: [f32; 4]) -> Vec3 {
    let [x, y, z, w] = normalize_quaternion(q);
    // q and −q are the same rotation; w ≥ 0 picks the one with angle ≤ π.
    let sign = if w < 0.0 { -1.0 } else { 1.0 };
    let v = Vec3::new(x, y, z) * sign;
    let w = w * sign;
    let sin_half = v.length();
    if sin_half == 0.0 {
        return Vec3::ZERO;
    }
    // atan2 stays accurate at both ends, where acos(w) or asin(|v|) lose half their digits.
    let angle = 2.0 * sin_half.atan2(w);
    v * (angle / sin_half)
}

/// The rotation matrix of the quaternion `q = [x y z w]`. `q` need not be unit length; a zero or
/// non-finite `q` gives the identity.
pub fn quaternion_to_matrix(q: [f32; 4]) -> Mat3 {
    let [x, y, z, w] = normalize_quaternion(q);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (wx, wy, wz) = (w * x, w * y, w * z);
    Mat3::from_cols(
        Vec3::new(1.0 - 2.0 * (yy + zz), 2.0 * (xy + wz), 2.0 * (xz - wy)),
        Vec3::new(2.0 * (xy - wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz + wx)),
        Vec3::new(2.0 * (xz + wy), 2.0 * (yz - wx), 1.0 - 2.0 * (xx + yy)),
    )
}

/// The unit quaternion `[x y z w]` of a rotation matrix `m`, with `w ≥ 0`.
///
/// Shepperd's method: the square root is taken of the largest of the four `4·q_i²` candidates,
/// so no branch divides by a small number, including at angles near π (where `w → 0`). A matrix
/// that is not quite orthonormal gives the normalised quaternion of its nearest reading.
pub fn matrix_to_quaternion(m: Mat3) -> [f32; 4] {
    // m.col(j)[i] is the element of row i, column j.
    let (m00, m10, m20) = m.x_axis.into();
    let (m01, m11, m21) = m.y_axis.into();
    let (m02, m12, m22) = m.z_axis.into();
    let trace = m00 + m11 + m22;
    let q = if trace >= m00 && trace >= m11 && trace >= m22 {
        let s = 2.0 * (1.0 + trace).max(0.0).sqrt(); // 4w
        [(m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s]
    } else if m00 >= m11 && m00 >= m22 {
        let s = 2.0 * (1.0 + m00 - m11 - m22).max(0.0).sqrt(); // 4x
        [0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s]
    } else if m11 >= m22 {
        let s = 2.0 * (1.0 - m00 + m11 - m22).max(0.0).sqrt(); // 4y
        [(m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s]
    } else {
        let s = 2.0 * (1.0 - m00 - m11 + m22).max(0.0).sqrt(); // 4z
        [(m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s]
    };
    let q = normalize_quaternion(q);
    if q[3] < 0.0 {
        q.map(|c| -c)
    } else {
        q
    }
}

/// The rotation matrix of an axis-angle vector (axis · angle in radians).
pub fn axis_angle_to_matrix(axis_angle: Vec3) -> Mat3 {
    quaternion_to_matrix(axis_angle_to_quaternion(axis_angle))
}

/// The axis-angle vector (axis · angle, angle in `[0, π]` radians) of a rotation matrix. At
/// exactly π the axis's sign is a free choice (both describe the same rotation).
pub fn matrix_to_axis_angle(m: Mat3) -> Vec3 {
    quaternion_to_axis_angle(matrix_to_quaternion(m))
}

/// `q / |q|`, or the identity for a zero or non-finite `q`.
fn normalize_quaternion(q: [f32; 4]) -> [f32; 4] {
    let norm = q.iter().map(|c| c * c).sum::<f32>().sqrt();
    if norm > 0.0 && norm.is_finite() {
        q.map(|c| c / norm)
    } else {
        [0.0, 0.0, 0.0, 1.0]
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rng;
    use std::f32::consts::PI;

    /// A uniformly distributed random rotation: a normalised 4-D Gaussian is uniform on the unit
    /// quaternions (Shoemake), drawn from the engine's counter-based RNG.
    pub(crate) fn random_quaternion(seed: u64, i: u64) -> [f32; 4] {
        let q = [0, 1, 2, 3].map(|k| rng::normal(seed, k, i));
        normalize_quaternion(q)
    }

    pub(crate) fn random_rotation(seed: u64, i: u64) -> Mat3 {
        quaternion_to_matrix(random_quaternion(seed, i))
    }

    /// An axis-angle vector with a uniformly random axis and an angle uniform in `[0, max_angle)`.
    fn random_axis_angle(seed: u64, i: u64, max_angle: f32) -> Vec3 {
        let axis = Vec3::new(rng::normal(seed, 10, i), rng::normal(seed, 11, i), rng::normal(seed, 12, i));
        axis.normalize_or(Vec3::Y) * (rng::uniform(seed, 13, i) * max_angle)
    }

    fn max_abs_diff(a: Mat3, b: Mat3) -> f32 {
        (a - b).to_cols_array().iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    fn assert_rotation(m: Mat3, what: &str) {
        // f32 rotation matrices built from a unit quaternion are orthonormal to a few ulps.
        assert!(max_abs_diff(m.transpose() * m, Mat3::IDENTITY) < 2e-6, "{what}: not orthonormal: {m}");
        assert!((m.determinant() - 1.0).abs() < 2e-6, "{what}: determinant {}", m.determinant());
    }

    #[test]
    fn rot6d_round_trips_and_orthonormalises() {
        let m = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 1.3);
        let back = rot6d_to_matrix(matrix_to_rot6d(m));
        assert!(back.abs_diff_eq(m, 1e-6));
        let skewed = rot6d_to_matrix([2.0, 0.0, 0.0, 1.0, 3.0, 0.0]);
        assert!(skewed.abs_diff_eq(Mat3::IDENTITY, 1e-6));
        assert!((rot6d_to_matrix([1.0, 1.0, 0.0, 0.0, 1.0, 1.0]).determinant() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn matrices_agree_with_glam_on_a_known_rotation() {
        // A 90° turn about +z takes +x to +y (right-hand rule): an independent check of the
        // formulas' signs.
        let m = axis_angle_to_matrix(Vec3::Z * (PI / 2.0));
        assert!((m * Vec3::X - Vec3::Y).length() < 1e-6, "{m}");
        let axis = Vec3::new(0.3, -0.8, 0.52).normalize();
        let glam_m = Mat3::from_axis_angle(axis, 2.1);
        assert!(max_abs_diff(axis_angle_to_matrix(axis * 2.1), glam_m) < 2e-6);
        let q = glam::Quat::from_axis_angle(axis, 2.1).to_array();
        let ours = axis_angle_to_quaternion(axis * 2.1);
        assert!(q.iter().zip(ours).all(|(a, b)| (a - b).abs() < 1e-6), "{q:?} vs {ours:?}");
    }

    #[test]
    fn random_rotations_round_trip_through_every_representation() {
        // 2000 uniform rotations; f32 conversions keep matrix entries within a few ulps of 1
        // (2e-6), and axis-angle within 1e-5 rad except where the angle is near π (there the
        // axis sign is ambiguous and the matrix comparison stands in).
        for i in 0..2000 {
            let q = random_quaternion(1, i);
            let m = quaternion_to_matrix(q);
            assert_rotation(m, "from quaternion");

            let via_6d = rot6d_to_matrix(matrix_to_rot6d(m));
            assert!(max_abs_diff(via_6d, m) < 2e-6, "rot6d round trip {i}");

            let q_back = matrix_to_quaternion(m);
            let same = q.iter().zip(q_back).all(|(a, b)| (a - b).abs() < 2e-6);
            let negated = q.iter().zip(q_back).all(|(a, b)| (a + b).abs() < 2e-6);
            assert!(same || negated, "quaternion round trip {i}: {q:?} vs {q_back:?}");
            assert!(q_back[3] >= 0.0);

            let aa = matrix_to_axis_angle(m);
            assert!(aa.length() <= PI + 1e-6, "angle {} beyond π", aa.length());
            assert!(max_abs_diff(axis_angle_to_matrix(aa), m) < 2e-6, "axis-angle round trip {i}");
        }
        for i in 0..2000 {
            let aa = random_axis_angle(2, i, PI - 1e-3);
            let back = matrix_to_axis_angle(axis_angle_to_matrix(aa));
            assert!((back - aa).length() < 1e-5, "{i}: {aa} came back as {back}");
            let back_q = quaternion_to_axis_angle(axis_angle_to_quaternion(aa));
            assert!((back_q - aa).length() < 1e-5, "{i}: {aa} came back as {back_q} via quaternion");
        }
    }

    #[test]
    fn axis_angle_is_accurate_near_zero() {
        for angle in [0.0, 1e-30, 1e-12, 1e-8, 1e-6, 9.9e-5, 1e-4, 1.01e-4, 1e-3] {
            let aa = Vec3::new(0.6, -0.0, 0.8) * angle;
            let m = axis_angle_to_matrix(aa);
            assert_rotation(m, "small angle");
            // First order: R ≈ I + [aa]×, so the off-diagonal elements carry the vector exactly.
            assert!((m.y_axis.z - aa.x).abs() <= 1e-7 + 1e-3 * aa.x.abs(), "{angle}: {m}");
            let back = matrix_to_axis_angle(m);
            // Relative accuracy in the vector itself: cos(θ/2) rounds to 1, yet the result keeps
            // the full digits of the tiny vector part.
            assert!((back - aa).length() <= 1e-6 * angle + 1e-30, "{angle}: {aa} came back as {back}");
            assert!(back.is_finite());
        }
        assert_eq!(matrix_to_axis_angle(Mat3::IDENTITY), Vec3::ZERO);
        assert_eq!(axis_angle_to_quaternion(Vec3::ZERO), [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn axis_angle_is_accurate_near_pi() {
        let axis = Vec3::new(-0.36, 0.48, 0.8);
        for eps in [0.0, 1e-7, 1e-5, 1e-3] {
            let aa = axis * (PI - eps);
            let m = axis_angle_to_matrix(aa);
            assert_rotation(m, "near π");
            let back = matrix_to_axis_angle(m);
            // At π, −axis·π is the same rotation; otherwise the vector itself comes back. The
            // angle is recovered to ~1e-6 rad (a few ulps of π through atan2).
            let err = (back - aa).length().min((back + aa).length());
            assert!(err < 5e-6, "π−{eps}: {aa} came back as {back}");
            assert!(max_abs_diff(axis_angle_to_matrix(back), m) < 2e-6);
        }
        // A half turn about x: the matrix is diag(1, −1, −1), trace −1, w = 0.
        let half_turn = Mat3::from_diagonal(Vec3::new(1.0, -1.0, -1.0));
        let aa = matrix_to_axis_angle(half_turn);
        assert!((aa.abs() - Vec3::X * PI).length() < 1e-6, "{aa}");
    }

    #[test]
    fn angles_beyond_pi_wrap_to_the_short_way_round() {
        let aa = Vec3::Y * (1.5 * PI);
        let back = matrix_to_axis_angle(axis_angle_to_matrix(aa));
        assert!((back - Vec3::NEG_Y * (0.5 * PI)).length() < 1e-5, "{back}");
        let q = axis_angle_to_quaternion(Vec3::Z * (2.0 * PI));
        assert!((q[3] + 1.0).abs() < 1e-6, "a full turn is −identity as a quaternion: {q:?}");
        assert!(quaternion_to_axis_angle(q).length() < 1e-6);
    }

    #[test]
    fn degenerate_quaternions_decode_to_the_identity() {
        assert_eq!(quaternion_to_matrix([0.0; 4]), Mat3::IDENTITY);
        assert_eq!(quaternion_to_matrix([f32::NAN, 0.0, 0.0, 1.0]), Mat3::IDENTITY);
        assert_eq!(quaternion_to_axis_angle([0.0; 4]), Vec3::ZERO);
        let scaled = quaternion_to_matrix([0.0, 0.0, 3.0, 3.0]);
        assert!(max_abs_diff(scaled, axis_angle_to_matrix(Vec3::Z * (PI / 2.0))) < 1e-6);
    }
}
