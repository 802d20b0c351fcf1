//! Left ↔ right mirroring (DESIGN.md §3). Left hands are processed in the canonical right-hand
//! space by reflecting across the world's y–z plane, `M = diag(−1, 1, 1)`:
//! - points and positions (metres): `p → M p`, i.e. `x → −x`;
//! - rotations: `R → M R M`, which keeps them proper rotations (`det = +1`) and satisfies
//!   `M (R p) = (M R M)(M p)`, so a mirrored pose applied to mirrored points gives the mirror image;
//! - axis-angle `(x, y, z) → (x, −y, −z)`, quaternions `[x y z w] → [x −y −z w]`;
//! - rot6d: the two stored columns of `M R M` are `M R M e₀ = −M c₀` and `M R M e₁ = M c₁`, so
//!   `[c0.x c0.y c0.z c1.x c1.y c1.z] → [c0.x −c0.y −c0.z −c1.x c1.y c1.z]`. This commutes with the
//!   Gram–Schmidt decode, so even a non-orthonormal network output mirrors consistently.
//!
//! Every map here is its own inverse, exactly (sign flips only).

use glam::{Mat3, Vec3};

/// The reflection `M = diag(−1, 1, 1)` across the y–z plane.
pub const MIRROR: Mat3 = Mat3::from_cols(Vec3::NEG_X, Vec3::Y, Vec3::Z);

/// The mirror image of a point or position (metres): `x → −x`.
pub fn mirror_point(p: Vec3) -> Vec3 {
    Vec3::new(-p.x, p.y, p.z)
}

/// The mirror image of a rotation matrix: `M R M`.
pub fn mirror_matrix(r: Mat3) -> Mat3 {
    // M R M negates the elements of row 0 and of column 0 (the corner twice, so it stays).
    let flip = |c: Vec3, col0: bool| {
        let s = if col0 { -1.0 } else { 1.0 };
        Vec3::new(-c.x * s, c.y * s, c.z * s)
    };
    Mat3::from_cols(flip(r.x_axis, true), flip(r.y_axis, false), flip(r.z_axis, false))
}

/// The mirror image of an axis-angle rotation (axis · angle in radians): `(x, y, z) → (x, −y, −z)`.
pub fn mirror_axis_angle(axis_angle: Vec3) -> Vec3 {
    Vec3::new(axis_angle.x, -axis_angle.y, -axis_angle.z)
}

/// The mirror image of a unit quaternion `[x y z w]`: `[x −y −z w]`.
pub fn mirror_quaternion(q: [f32; 4]) -> [f32; 4] {
    [q[0], -q[1], -q[2], q[3]]
}

/// The mirror image of a rot6d rotation `[c0.x c0.y c0.z c1.x c1.y c1.z]`: the rot6d of `M R M`.
pub fn mirror_rot6d(r: [f32; 6]) -> [f32; 6] {
    [r[0], -r[1], -r[2], -r[3], r[4], r[5]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::rotation::tests::{random_quaternion, random_rotation};
    use crate::geometry::rotation::{
        axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, quaternion_to_matrix, rot6d_to_matrix,
    };
    use crate::rng;

    fn max_abs_diff(a: Mat3, b: Mat3) -> f32 {
        (a - b).to_cols_array().iter().fold(0.0, |m, v| m.max(v.abs()))
    }

    fn random_vec(seed: u64, i: u64) -> Vec3 {
        Vec3::new(rng::normal(seed, 20, i), rng::normal(seed, 21, i), rng::normal(seed, 22, i))
    }

    #[test]
    fn mirror_matrix_is_m_r_m() {
        for i in 0..200 {
            let r = random_rotation(3, i);
            // Sign flips are exact, and so is the product with a ±1 diagonal matrix.
            assert_eq!(mirror_matrix(r), MIRROR * r * MIRROR, "{i}");
            assert!((mirror_matrix(r).determinant() - r.determinant()).abs() < 1e-6);
        }
    }

    #[test]
    fn mirroring_twice_is_the_identity() {
        for i in 0..500 {
            let r = random_rotation(4, i);
            let p = random_vec(4, i);
            let q = random_quaternion(4, i);
            let six = matrix_to_rot6d(r);
            let aa = matrix_to_axis_angle(r);
            assert_eq!(mirror_matrix(mirror_matrix(r)), r);
            assert_eq!(mirror_point(mirror_point(p)), p);
            assert_eq!(mirror_quaternion(mirror_quaternion(q)), q);
            assert_eq!(mirror_rot6d(mirror_rot6d(six)), six);
            assert_eq!(mirror_axis_angle(mirror_axis_angle(aa)), aa);
        }
    }

    #[test]
    fn every_representation_mirrors_to_the_same_rotation() {
        // Each representation's rule, decoded, must equal M R M of the decoded original; the
        // conversions themselves round to ~1e-6.
        for i in 0..500 {
            let q = random_quaternion(5, i);
            let r = quaternion_to_matrix(q);
            let want = mirror_matrix(r);
            let aa = matrix_to_axis_angle(r);
            assert!(max_abs_diff(axis_angle_to_matrix(mirror_axis_angle(aa)), want) < 2e-6, "axis-angle {i}");
            assert!(max_abs_diff(quaternion_to_matrix(mirror_quaternion(q)), want) < 2e-6, "quaternion {i}");
            let six = matrix_to_rot6d(r);
            assert!(max_abs_diff(rot6d_to_matrix(mirror_rot6d(six)), want) < 2e-6, "rot6d {i}");
        }
    }

    #[test]
    fn rot6d_mirroring_commutes_with_gram_schmidt_on_raw_outputs() {
        // Unnormalised, non-orthogonal 6-vectors, as a network emits them.
        for i in 0..500 {
            let raw: [f32; 6] = std::array::from_fn(|k| rng::normal(6, k as u64, i));
            let want = mirror_matrix(rot6d_to_matrix(raw));
            assert!(max_abs_diff(rot6d_to_matrix(mirror_rot6d(raw)), want) < 2e-6, "{i}: {raw:?}");
        }
    }

    #[test]
    fn a_mirrored_rotation_moves_mirrored_points_to_the_mirror_image() {
        for i in 0..200 {
            let r = random_rotation(7, i);
            let p = random_vec(7, i);
            let direct = mirror_point(r * p);
            let via_mirror = mirror_matrix(r) * mirror_point(p);
            assert!((direct - via_mirror).length() < 1e-5 * (1.0 + p.length()), "{i}");
        }
    }
}
