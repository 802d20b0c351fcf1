// Rotations shared by the skinning and object kernels: rot6d's Gram–Schmidt decode
// (geometry::rotation::rot6d_to_matrix on the CPU) and the axis–angle matrix (glam's
// Mat3::from_axis_angle).

// v / |v|, or `fallback` where that is not finite (glam's normalize_or, as the CPU decode uses;
// the threshold stands in for "1/|v| overflows", which only differs for |v| below 1e-30).
fn normalize_or(v: vec3<f32>, fallback: vec3<f32>) -> vec3<f32> {
    let len = length(v);
    if (len > 1e-30) {
        return v * (1.0 / len);
    }
    return fallback;
}

// A unit vector orthogonal to the unit vector `n` (Duff et al. 2017, as glam's
// any_orthonormal_vector): the fallback second column when rot6d's columns are parallel.
fn any_orthonormal(n: vec3<f32>) -> vec3<f32> {
    let sign = select(1.0, -1.0, (bitcast<u32>(n.z) >> 31u) == 1u);
    let a = -1.0 / (sign + n.z);
    return vec3<f32>(n.x * n.y * a, sign + n.y * n.y * a, -n.y);
}

// The rotation whose first two columns are rot6d's (a, b) made orthonormal by Gram–Schmidt
// (geometry::rot6d_to_matrix on the CPU).
fn gram_schmidt(a: vec3<f32>, b: vec3<f32>) -> mat3x3<f32> {
    let c0 = normalize_or(a, vec3<f32>(1.0, 0.0, 0.0));
    let c1 = normalize_or(b - c0 * dot(c0, b), any_orthonormal(c0));
    return mat3x3<f32>(c0, c1, cross(c0, c1));
}

// The rotation by `angle` radians about the unit `axis`, right-handed (glam's
// Mat3::from_axis_angle, term for term).
fn axis_angle_matrix(axis: vec3<f32>, angle: f32) -> mat3x3<f32> {
    let s = sin(angle);
    let c = cos(angle);
    let omc = 1.0 - c;
    let xy = axis.x * axis.y * omc;
    let xz = axis.x * axis.z * omc;
    let yz = axis.y * axis.z * omc;
    let sa = axis * s;
    return mat3x3<f32>(
        vec3<f32>(axis.x * axis.x * omc + c, xy + sa.z, xz - sa.y),
        vec3<f32>(xy - sa.z, axis.y * axis.y * omc + c, yz + sa.x),
        vec3<f32>(xz + sa.y, yz - sa.x, axis.z * axis.z * omc + c),
    );
}
