//! Builders of closed, outward-oriented triangle meshes (every result passes
//! [`TriMesh::check_watertight`] and has a positive [`TriMesh::signed_volume`]).
//!
//! Lengths are in metres, angles in radians, in the engine's right-handed, +Y-up frame. Symmetric
//! shapes are centred at the origin; place them with [`TriMesh::transformed`]. Round shapes take a
//! segment count (the number of straight pieces that stand for a full turn), at least 3.
//! Bad parameters (non-finite, non-positive sizes, a rounding radius too large for the box, a
//! profile that crosses the axis) are an [`Error::InvalidArgument`].

use std::collections::HashMap;
use std::f32::consts::{FRAC_PI_4, PI, TAU};

use glam::{Vec2, Vec3};

use super::TriMesh;
use crate::error::{Error, Result};

fn bad(what: &'static str, message: impl Into<String>) -> Error {
    Error::invalid(what, message)
}

fn check_positive(what: &'static str, name: &str, value: f32) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(bad(what, format!("{name} must be finite and positive, got {value}")))
    }
}

fn check_segments(what: &'static str, segments: u32) -> Result<()> {
    if segments >= 3 {
        Ok(())
    } else {
        Err(bad(what, format!("needs at least 3 segments, got {segments}")))
    }
}

/// An axis-aligned box of `size` (full extents in x, y, z, metres) centred at the origin,
/// 8 vertices and 12 triangles.
pub fn cuboid(size: Vec3) -> Result<TriMesh> {
    rounded_cuboid(size, 0.0, 0)
}

/// An axis-aligned box of `size` (full extents, metres) centred at the origin whose edges and
/// corners are rounded with `radius` (metres, `0 ≤ radius < min(size)/2`). Each rounded edge is
/// made of `quarter_steps` straight pieces per quarter turn (rounded up to an even number, at least
/// 2); with `radius = 0` the box is the plain 12-triangle cuboid whatever `quarter_steps` is.
///
/// The surface is a subdivided cube whose points are pushed onto the rounded box, so faces stay
/// flat and large while the rounded zones get the subdivisions.
pub fn rounded_cuboid(size: Vec3, radius: f32, quarter_steps: u32) -> Result<TriMesh> {
    const WHAT: &str = "rounded cuboid";
    for (name, v) in [("width (x)", size.x), ("height (y)", size.y), ("depth (z)", size.z)] {
        check_positive(WHAT, name, v)?;
    }
    let half = size * 0.5;
    if !(radius.is_finite() && radius >= 0.0 && radius < half.min_element()) {
        return Err(bad(
            WHAT,
            format!("radius {radius} must lie in [0, {}) for a box of size {size}", half.min_element()),
        ));
    }
    let half_steps = quarter_steps.div_ceil(2).max(1);
    // Grid lines along one axis: the flat face spans ±(h − r); in each rounded zone the lines sit
    // at (h − r) + r·tan(θ) for θ evenly spaced in [0, 45°], so that after projection onto the
    // rounding cylinder the pieces have equal angles (the other 45° lie on the adjacent face).
    let lines = |h: f32| -> Vec<f32> {
        if radius == 0.0 {
            return vec![-h, h];
        }
        let upper: Vec<f32> = (0..=half_steps)
            .map(|j| {
                if j == half_steps {
                    h
                } else {
                    (h - radius) + radius * (FRAC_PI_4 * j as f32 / half_steps as f32).tan()
                }
            })
            .collect();
        upper.iter().rev().map(|v| -v).chain(upper.iter().copied()).collect()
    };
    let axis_lines = [lines(half.x), lines(half.y), lines(half.z)];
    let inner = half - Vec3::splat(radius);

    let mut index_of: HashMap<[u32; 3], u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut vertex = |p: Vec3| -> u32 {
        *index_of.entry(p.to_array().map(f32::to_bits)).or_insert_with(|| {
            positions.push(if radius == 0.0 {
                p
            } else {
                let core = p.clamp(-inner, inner);
                core + (p - core).normalize() * radius
            });
            positions.len() as u32 - 1
        })
    };
    let mut faces = Vec::new();
    for a in 0..3 {
        // (a, b, c) cyclic, so e_b × e_c = e_a: grid cells wound (b, c) face +a.
        let (b, c) = ((a + 1) % 3, (a + 2) % 3);
        for sign in [1.0f32, -1.0] {
            let (lb, lc) = (&axis_lines[b], &axis_lines[c]);
            let corner = |i: usize, j: usize| {
                let mut p = Vec3::ZERO;
                p[a] = sign * half[a];
                p[b] = lb[i];
                p[c] = lc[j];
                p
            };
            for i in 0..lb.len() - 1 {
                for j in 0..lc.len() - 1 {
                    let q = [corner(i, j), corner(i + 1, j), corner(i + 1, j + 1), corner(i, j + 1)]
                        .map(&mut vertex);
                    if sign > 0.0 {
                        faces.extend([[q[0], q[1], q[2]], [q[0], q[2], q[3]]]);
                    } else {
                        faces.extend([[q[0], q[2], q[1]], [q[0], q[3], q[2]]]);
                    }
                }
            }
        }
    }
    TriMesh::new(WHAT, positions, faces)
}

/// `steps + 1` points on the arc of `radius` about `centre` from angle `start_rad` to `end_rad`
/// (counter-clockwise for `end_rad > start_rad`, measured from +x towards +y), both ends included.
/// A helper for the profiles of [`lathe`] and the polygons of [`extrude`].
pub fn arc(centre: Vec2, radius: f32, start_rad: f32, end_rad: f32, steps: u32) -> Vec<Vec2> {
    let steps = steps.max(1);
    (0..=steps)
        .map(|i| {
            let t = start_rad + (end_rad - start_rad) * i as f32 / steps as f32;
            centre + radius * Vec2::new(t.cos(), t.sin())
        })
        .collect()
}

/// The surface of revolution of `profile` about the +Y axis, with `segments` pieces per turn.
///
/// Profile points are `(radius, y)` in metres, radius ≥ 0. Two forms:
/// - **solid**: the first and the last point lie on the axis (radius 0) and all others off it; the
///   ends become poles. A mug is one profile: up the outside, over the rim, down the inside, across
///   the inner floor to the axis.
/// - **ring**: no point lies on the axis; the profile is a closed loop (the last point joins the
///   first), as a circle for a torus.
///
/// The profile may run either way round; the mesh is oriented outward in both cases. It must not
/// cross itself.
pub fn lathe(profile: &[Vec2], segments: u32) -> Result<TriMesh> {
    const WHAT: &str = "lathe";
    check_segments(WHAT, segments)?;
    if profile.len() < 3 {
        return Err(bad(WHAT, format!("the profile needs at least 3 points, got {}", profile.len())));
    }
    if let Some(p) = profile.iter().find(|p| !p.is_finite() || p.x < 0.0) {
        return Err(bad(WHAT, format!("profile point {p} must be finite with radius ≥ 0")));
    }
    let on_axis: Vec<usize> = (0..profile.len()).filter(|&i| profile[i].x == 0.0).collect();
    let n = profile.len();
    let solid = match on_axis.as_slice() {
        [] => false,
        [0, last] if *last == n - 1 => true,
        _ => {
            return Err(bad(
                WHAT,
                format!(
                    "profile points {on_axis:?} lie on the axis; only the first and the last may \
                     (a solid), or none (a ring)"
                ),
            ))
        }
    };
    if let Some(i) = (0..n - 1).find(|&i| profile[i] == profile[i + 1]) {
        return Err(bad(WHAT, format!("profile points {i} and {} coincide", i + 1)));
    }
    // Shoelace area in the (radius, y) plane, closed along the axis for a solid or by the loop for
    // a ring; counter-clockwise profiles give outward faces with the winding below.
    let area: f32 = (0..n).map(|i| profile[i].perp_dot(profile[(i + 1) % n])).sum();
    if area == 0.0 {
        return Err(bad(WHAT, "the profile encloses no area"));
    }
    let profile: Vec<Vec2> =
        if area > 0.0 { profile.to_vec() } else { profile.iter().rev().copied().collect() };

    let s = segments as usize;
    let ring_point = |p: Vec2, j: usize| {
        let phi = TAU * j as f32 / s as f32;
        Vec3::new(p.x * phi.cos(), p.y, p.x * phi.sin())
    };
    let mut positions = Vec::new();
    // Index of profile point i at segment j; a pole has one vertex for all j.
    let mut index = vec![vec![0u32; s]; n];
    for (i, &p) in profile.iter().enumerate() {
        if solid && (i == 0 || i == n - 1) {
            positions.push(Vec3::new(0.0, p.y, 0.0));
            index[i].fill(positions.len() as u32 - 1);
        } else {
            for (j, slot) in index[i].iter_mut().enumerate() {
                positions.push(ring_point(p, j));
                *slot = positions.len() as u32 - 1;
            }
        }
    }
    let bands = if solid { n - 1 } else { n };
    let mut faces = Vec::new();
    for i in 0..bands {
        let next = (i + 1) % n;
        for j in 0..s {
            let k = (j + 1) % s;
            let (a, b, c, d) = (index[i][j], index[next][j], index[next][k], index[i][k]);
            // Edges along the profile, then around the axis: (∂s × ∂φ) points outward. At a pole
            // one of the two triangles collapses and is left out.
            faces.extend([[a, b, c], [a, c, d]].into_iter().filter(|&[x, y, z]| x != y && y != z && x != z));
        }
    }
    TriMesh::new(WHAT, positions, faces)
}

/// A solid cylinder of `radius` and `height` (metres) along +Y, centred at the origin, with flat
/// caps and `segments` pieces per turn.
pub fn cylinder(radius: f32, height: f32, segments: u32) -> Result<TriMesh> {
    check_positive("cylinder", "radius", radius)?;
    check_positive("cylinder", "height", height)?;
    let h = height * 0.5;
    lathe(&[Vec2::new(0.0, -h), Vec2::new(radius, -h), Vec2::new(radius, h), Vec2::new(0.0, h)], segments)
}

/// A sphere of `radius` (metres) centred at the origin, `segments` pieces around the equator and
/// `segments / 2` (at least 2) from pole to pole.
pub fn sphere(radius: f32, segments: u32) -> Result<TriMesh> {
    check_positive("sphere", "radius", radius)?;
    lathe(&with_poles(arc(Vec2::ZERO, radius, -PI / 2.0, PI / 2.0, (segments / 2).max(2))), segments)
}

/// A capsule along +Y centred at the origin: a cylinder of `radius` and straight `length`
/// (metres, ≥ 0) between two hemispheres, so its total length is `length + 2·radius`.
pub fn capsule(radius: f32, length: f32, segments: u32) -> Result<TriMesh> {
    check_positive("capsule", "radius", radius)?;
    if !(length.is_finite() && length >= 0.0) {
        return Err(bad("capsule", format!("length must be finite and ≥ 0, got {length}")));
    }
    let h = length * 0.5;
    let quarter = (segments / 4).max(1);
    let mut profile = arc(Vec2::new(0.0, -h), radius, -PI / 2.0, 0.0, quarter);
    let top = arc(Vec2::new(0.0, h), radius, 0.0, PI / 2.0, quarter);
    profile.extend(if length > 0.0 { &top[..] } else { &top[1..] });
    lathe(&with_poles(profile), segments)
}

/// `profile` with its ends put exactly on the axis: `cos(±π/2)` is not exactly 0 in `f32`, and a
/// lathe profile point with a radius of −4e−8 would be refused.
fn with_poles(mut profile: Vec<Vec2>) -> Vec<Vec2> {
    let last = profile.len() - 1;
    profile[0].x = 0.0;
    profile[last].x = 0.0;
    profile
}

/// A torus about +Y centred at the origin (the ring lies in the XZ plane): tube centre line of
/// radius `major`, tube radius `minor < major` (metres); `segments` pieces around the ring and
/// `tube_segments` around the tube.
pub fn torus(major: f32, minor: f32, segments: u32, tube_segments: u32) -> Result<TriMesh> {
    check_positive("torus", "major radius", major)?;
    check_positive("torus", "minor radius", minor)?;
    check_segments("torus tube", tube_segments)?;
    if minor >= major {
        return Err(bad("torus", format!("minor radius {minor} must be below the major radius {major}")));
    }
    let steps = tube_segments as usize;
    let circle: Vec<Vec2> = (0..steps)
        .map(|i| {
            let t = TAU * i as f32 / steps as f32;
            Vec2::new(major + minor * t.cos(), minor * t.sin())
        })
        .collect();
    lathe(&circle, segments)
}

/// A tube of `radius` (metres) swept along the polyline `path` (at least 2 points, metres), closed
/// by flat caps at both ends, `sides` pieces around. The cross-section follows the path with
/// parallel-transported (twist-free) frames. The path must bend gently compared with the radius
/// (radius of curvature above `radius`), or the tube folds into itself.
pub fn swept_tube(path: &[Vec3], radius: f32, sides: u32) -> Result<TriMesh> {
    const WHAT: &str = "swept tube";
    check_positive(WHAT, "radius", radius)?;
    check_segments(WHAT, sides)?;
    if path.len() < 2 {
        return Err(bad(WHAT, format!("the path needs at least 2 points, got {}", path.len())));
    }
    if let Some(p) = path.iter().find(|p| !p.is_finite()) {
        return Err(bad(WHAT, format!("path point {p} is not finite")));
    }
    if let Some(i) = (0..path.len() - 1).find(|&i| path[i] == path[i + 1]) {
        return Err(bad(WHAT, format!("path points {i} and {} coincide", i + 1)));
    }
    let n = path.len();
    let segment_dir = |i: usize| (path[i + 1] - path[i]).normalize();
    let tangents: Vec<Vec3> = (0..n)
        .map(|i| match i {
            0 => segment_dir(0),
            _ if i == n - 1 => segment_dir(n - 2),
            _ => (segment_dir(i - 1) + segment_dir(i)).normalize_or(segment_dir(i)),
        })
        .collect();
    let mut normal = tangents[0].any_orthonormal_vector();
    let sides = sides as usize;
    let mut positions = Vec::with_capacity(n * sides + 2);
    for (&p, &t) in path.iter().zip(&tangents) {
        normal = (normal - t * normal.dot(t)).normalize_or(t.any_orthonormal_vector());
        let binormal = t.cross(normal);
        positions.extend((0..sides).map(|j| {
            let theta = TAU * j as f32 / sides as f32;
            p + radius * (theta.cos() * normal + theta.sin() * binormal)
        }));
    }
    let at = |i: usize, j: usize| (i * sides + j % sides) as u32;
    let mut faces = Vec::with_capacity(2 * n * sides);
    for i in 0..n - 1 {
        for j in 0..sides {
            let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            // Edges around the tube, then along it: (∂θ × ∂s) points outward.
            faces.extend([[a, d, c], [a, c, b]]);
        }
    }
    let (start, end) = (positions.len() as u32, positions.len() as u32 + 1);
    positions.extend([path[0], path[n - 1]]);
    for j in 0..sides {
        faces.push([start, at(0, j + 1), at(0, j)]);
        faces.push([end, at(n - 1, j), at(n - 1, j + 1)]);
    }
    TriMesh::new(WHAT, positions, faces)
}

/// A prism: the simple polygon `outline` (points `(x, y)` in metres, either way round, not
/// crossing itself, no three consecutive points on a line) in the XY plane, extruded along Z from
/// `z = −depth/2` to `z = +depth/2`. The caps are triangulated by ear clipping, so the outline may
/// be concave.
pub fn extrude(outline: &[Vec2], depth: f32) -> Result<TriMesh> {
    const WHAT: &str = "extrusion";
    check_positive(WHAT, "depth", depth)?;
    let caps = triangulate_polygon(outline)?;
    let n = outline.len();
    let ccw = polygon_area(outline) > 0.0;
    let h = depth * 0.5;
    let positions: Vec<Vec3> =
        outline.iter().map(|p| p.extend(-h)).chain(outline.iter().map(|p| p.extend(h))).collect();
    let (bottom, top) = (|i: usize| i as u32, |i: usize| (n + i) as u32);
    let mut faces = Vec::with_capacity(4 * n);
    for &[a, b, c] in &caps {
        // The triangulation is counter-clockwise seen from +Z: the top faces +Z as is.
        faces.push([top(a), top(b), top(c)]);
        faces.push([bottom(a), bottom(c), bottom(b)]);
    }
    for i in 0..n {
        let k = (i + 1) % n;
        let (i, k) = if ccw { (i, k) } else { (k, i) };
        faces.push([bottom(i), bottom(k), top(k)]);
        faces.push([bottom(i), top(k), top(i)]);
    }
    TriMesh::new(WHAT, positions, faces)
}

/// Twice the signed area of a polygon (positive when counter-clockwise).
fn polygon_area(polygon: &[Vec2]) -> f32 {
    (0..polygon.len()).map(|i| polygon[i].perp_dot(polygon[(i + 1) % polygon.len()])).sum()
}

/// Whether the closed segments `p0–p1` and `q0–q1` share a point.
fn segments_touch(p0: Vec2, p1: Vec2, q0: Vec2, q1: Vec2) -> bool {
    let side = |a: Vec2, b: Vec2, c: Vec2| (b - a).perp_dot(c - a);
    let within = |a: Vec2, b: Vec2, c: Vec2| c.cmpge(a.min(b)).all() && c.cmple(a.max(b)).all();
    let (d1, d2) = (side(q0, q1, p0), side(q0, q1, p1));
    let (d3, d4) = (side(p0, p1, q0), side(p0, p1, q1));
    if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
        return true;
    }
    (d1 == 0.0 && within(q0, q1, p0))
        || (d2 == 0.0 && within(q0, q1, p1))
        || (d3 == 0.0 && within(p0, p1, q0))
        || (d4 == 0.0 && within(p0, p1, q1))
}

/// Triangles (indices into `polygon`, counter-clockwise seen from +Z) covering a simple polygon,
/// by ear clipping.
fn triangulate_polygon(polygon: &[Vec2]) -> Result<Vec<[usize; 3]>> {
    const WHAT: &str = "polygon";
    let n = polygon.len();
    if n < 3 {
        return Err(bad(WHAT, format!("needs at least 3 points, got {n}")));
    }
    if let Some(p) = polygon.iter().find(|p| !p.is_finite()) {
        return Err(bad(WHAT, format!("point {p} is not finite")));
    }
    for i in 0..n {
        for j in i + 1..n {
            let adjacent = j == i + 1 || (i == 0 && j == n - 1);
            if !adjacent && segments_touch(polygon[i], polygon[(i + 1) % n], polygon[j], polygon[(j + 1) % n])
            {
                return Err(bad(WHAT, format!("edges {i} and {j} cross or touch: not a simple polygon")));
            }
        }
    }
    let area = polygon_area(polygon);
    if area == 0.0 {
        return Err(bad(WHAT, "the polygon encloses no area"));
    }
    let mut remaining: Vec<usize> = if area > 0.0 { (0..n).collect() } else { (0..n).rev().collect() };
    let mut triangles = Vec::with_capacity(n - 2);
    while remaining.len() > 3 {
        let m = remaining.len();
        let ear = (0..m).find(|&k| {
            let (a, b, c) = (remaining[(k + m - 1) % m], remaining[k], remaining[(k + 1) % m]);
            let (pa, pb, pc) = (polygon[a], polygon[b], polygon[c]);
            let convex = (pb - pa).perp_dot(pc - pb) > 0.0;
            convex
                && remaining
                    .iter()
                    .all(|&v| v == a || v == b || v == c || !point_in_triangle(polygon[v], pa, pb, pc))
        });
        let Some(k) = ear else {
            return Err(bad(WHAT, "no ear to clip: points on a line or a polygon that is not simple"));
        };
        triangles.push([remaining[(k + m - 1) % m], remaining[k], remaining[(k + 1) % m]]);
        remaining.remove(k);
    }
    triangles.push([remaining[0], remaining[1], remaining[2]]);
    Ok(triangles)
}

/// Whether `p` lies in the closed counter-clockwise triangle `a b c`.
fn point_in_triangle(p: Vec2, a: Vec2, b: Vec2, c: Vec2) -> bool {
    (b - a).perp_dot(p - a) >= 0.0 && (c - b).perp_dot(p - b) >= 0.0 && (a - c).perp_dot(p - c) >= 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Closed, outward, and with a volume within `rel` of `expected` (m³).
    fn assert_solid(mesh: &TriMesh, expected: f32, rel: f32) {
        assert_eq!(mesh.check_watertight(), Ok(()));
        let v = mesh.signed_volume();
        assert!((v - expected).abs() <= rel * expected, "volume {v}, expected {expected}");
    }

    #[test]
    fn cuboids_plain_and_rounded() {
        let plain = cuboid(Vec3::new(0.1, 0.2, 0.3)).unwrap();
        assert_eq!((plain.positions.len(), plain.faces.len()), (8, 12));
        assert_solid(&plain, 0.006, 1e-5);
        let (r, size) = (0.02, Vec3::new(0.1, 0.2, 0.3));
        let rounded = rounded_cuboid(size, r, 8).unwrap();
        // Exact volume of a box with rounded edges and corners of radius r.
        let inner = size - Vec3::splat(2.0 * r);
        let exact = inner.x * inner.y * inner.z
            + 2.0 * r * (inner.x * inner.y + inner.y * inner.z + inner.z * inner.x)
            + PI * r * r * (inner.x + inner.y + inner.z)
            + 4.0 / 3.0 * PI * r.powi(3);
        assert_solid(&rounded, exact, 2e-3);
        let (lo, hi) = rounded.bounds();
        assert!((hi - lo - size).abs().max_element() < 1e-6);
        assert!(rounded_cuboid(size, 0.05, 4).is_err());
        assert!(cuboid(Vec3::new(0.1, 0.0, 0.1)).is_err());
        assert!(cuboid(Vec3::new(0.1, f32::NAN, 0.1)).is_err());
    }

    #[test]
    fn lathe_solids_and_rings_are_closed_either_way_round() {
        let s = sphere(0.5, 64).unwrap();
        assert_solid(&s, 4.0 / 3.0 * PI * 0.125, 5e-3);
        let c = cylinder(0.2, 1.0, 64).unwrap();
        assert_solid(&c, PI * 0.04, 5e-3);
        let reversed = [Vec2::new(0.0, 0.5), Vec2::new(0.2, 0.5), Vec2::new(0.2, -0.5), Vec2::new(0.0, -0.5)];
        assert_solid(&lathe(&reversed, 64).unwrap(), PI * 0.04, 5e-3);
        let t = torus(0.3, 0.1, 128, 64).unwrap();
        assert_solid(&t, 2.0 * PI * PI * 0.3 * 0.01, 5e-3);
        let cap = capsule(0.1, 0.3, 64).unwrap();
        assert_solid(&cap, PI * 0.01 * 0.3 + 4.0 / 3.0 * PI * 1e-3, 5e-3);
        // A cup: outer wall up, over the rim, inner wall down to the floor.
        let cup = [
            Vec2::new(0.0, 0.0),
            Vec2::new(0.1, 0.0),
            Vec2::new(0.1, 0.2),
            Vec2::new(0.09, 0.2),
            Vec2::new(0.09, 0.01),
            Vec2::new(0.0, 0.01),
        ];
        let wall = PI * (0.01 - 0.0081) * 0.19 + PI * 0.01 * 0.01;
        assert_solid(&lathe(&cup, 128).unwrap(), wall, 5e-3);
    }

    #[test]
    fn lathe_refuses_bad_profiles() {
        let axis_inside =
            [Vec2::new(0.0, 0.0), Vec2::new(0.1, 0.0), Vec2::new(0.0, 0.1), Vec2::new(0.1, 0.2)];
        assert!(lathe(&axis_inside, 16).is_err());
        let one_pole = [Vec2::new(0.0, 0.0), Vec2::new(0.1, 0.0), Vec2::new(0.1, 0.1)];
        assert!(lathe(&one_pole, 16).is_err());
        let negative = [Vec2::new(0.0, 0.0), Vec2::new(-0.1, 0.0), Vec2::new(0.0, 0.1)];
        assert!(lathe(&negative, 16).is_err());
        assert!(lathe(&[Vec2::new(0.0, 0.0), Vec2::new(0.1, 0.0), Vec2::new(0.0, 0.1)], 2).is_err());
        assert!(torus(0.1, 0.1, 16, 8).is_err());
    }

    #[test]
    fn swept_tubes_are_closed_along_straight_and_bent_paths() {
        let straight = swept_tube(&[Vec3::ZERO, Vec3::new(0.0, 0.0, 1.0)], 0.1, 64).unwrap();
        assert_solid(&straight, PI * 0.01, 5e-3);
        // A half ring of centre-line radius 0.5: volume π r² · (π · 0.5).
        let half_ring: Vec<Vec3> =
            arc(Vec2::ZERO, 0.5, -PI / 2.0, PI / 2.0, 64).iter().map(|p| p.extend(0.0)).collect();
        assert_solid(&swept_tube(&half_ring, 0.05, 64).unwrap(), PI * 0.0025 * PI * 0.5, 5e-3);
        assert!(swept_tube(&[Vec3::ZERO, Vec3::ZERO], 0.1, 8).is_err());
        assert!(swept_tube(&[Vec3::ZERO], 0.1, 8).is_err());
    }

    #[test]
    fn extrusions_of_concave_polygons_are_closed() {
        let l_shape = [
            Vec2::new(0.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(2.0, 1.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(1.0, 2.0),
            Vec2::new(0.0, 2.0),
        ];
        let prism = extrude(&l_shape, 0.5).unwrap();
        assert_solid(&prism, 1.5, 1e-5);
        let reversed: Vec<Vec2> = l_shape.iter().rev().copied().collect();
        assert_solid(&extrude(&reversed, 0.5).unwrap(), 1.5, 1e-5);
        let bow_tie = [Vec2::new(0.0, 0.0), Vec2::new(1.0, 1.0), Vec2::new(1.0, 0.0), Vec2::new(0.0, 1.0)];
        assert!(extrude(&bow_tie, 0.5).is_err());
        assert!(extrude(&l_shape[..2], 0.5).is_err());
    }
}
