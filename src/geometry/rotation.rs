//! Rotation representations (DESIGN.md §3): `rot6d` is the first two columns of the rotation
//! matrix, `[c0.x c0.y c0.z c1.x c1.y c1.z]`, decoded by Gram–Schmidt (Zhou et al. 2019).

use glam::{Mat3, Vec3};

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rot6d_round_trips_and_orthonormalises() {
        let m = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 1.3);
        let back = rot6d_to_matrix(matrix_to_rot6d(m));
        assert!(back.abs_diff_eq(m, 1e-6));
        let skewed = rot6d_to_matrix([2.0, 0.0, 0.0, 1.0, 3.0, 0.0]);
        assert!(skewed.abs_diff_eq(Mat3::IDENTITY, 1e-6));
        assert!((rot6d_to_matrix([1.0, 1.0, 0.0, 0.0, 1.0, 1.0]).determinant() - 1.0).abs() < 1e-6);
    }
}
