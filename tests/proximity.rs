//! Proximity queries: the CPU scene against analytic answers (cube faces, edges and vertices, an
//! icosphere, overlapping and separate parts) and against a brute-force f64 reference over every
//! triangle; the GPU kernel against the same reference and the CPU scene; bad input.
//!
//! Tolerances. Every query is a handful of f32 products and sums of coordinates, so a nearest
//! point or distance is off by a few ulps of the coordinates involved (ulp(x) ≤ 1.2e-7·|x|):
//! `tol_far(p)` = `TOL_M` (5e-7 m, about 4 ulps of 1 m) + 4e-7·|p|. Measured worst: 3e-8 m for
//! points within 1.5 m of the origin, 9.5e-7 m (one ulp) for points 5–10 m away, a quarter of
//! the tolerance there.

mod common;

use common::gpu;
use duethoi::geometry::proximity::{ProxiCueParams, ProximityScene, SurfacePoint, JOINT_CUE_WIDTH};
use duethoi::geometry::TriMesh;
use duethoi::{Backend, Error, GpuBackend, HostTensor};
use glam::{Affine3A, Quat, Vec3};

const TOL_M: f32 = 5e-7;

fn tol_far(p: Vec3) -> f32 {
    TOL_M + 4e-7 * p.length()
}

fn v(x: f32, y: f32, z: f32) -> Vec3 {
    Vec3::new(x, y, z)
}

// ---- test meshes -------------------------------------------------------------------------------

/// The axis-aligned box `[lo, hi]` as 8 vertices and 12 outward triangles.
fn box_mesh(lo: Vec3, hi: Vec3) -> TriMesh {
    let corner = |i: u32| Vec3::select(glam::BVec3::new(i & 1 != 0, i & 2 != 0, i & 4 != 0), hi, lo);
    let quads = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
    let faces = quads.iter().flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]]).collect();
    TriMesh::new("box", (0..8).map(corner).collect(), faces).unwrap()
}

/// The same box with its own 4 vertices per side (flat shading), so corners are not shared.
fn split_vertex_box(lo: Vec3, hi: Vec3) -> TriMesh {
    let welded = box_mesh(lo, hi);
    let positions = (0..welded.faces.len()).flat_map(|f| welded.triangle(f)).collect();
    let faces = (0..welded.faces.len() as u32).map(|f| [3 * f, 3 * f + 1, 3 * f + 2]).collect();
    TriMesh::new("split box", positions, faces).unwrap()
}

/// An icosphere: the icosahedron subdivided `levels` times (20·4^levels faces), vertices on the
/// sphere of `radius` about `centre`, faces wound outward.
fn icosphere(centre: Vec3, radius: f32, levels: u32) -> TriMesh {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut positions: Vec<Vec3> = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ]
    .iter()
    .map(|&p| Vec3::from_array(p).normalize())
    .collect();
    let mut faces: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..levels {
        let mut midpoint = std::collections::HashMap::new();
        let mut mid = |a: u32, b: u32, positions: &mut Vec<Vec3>| {
            *midpoint.entry((a.min(b), a.max(b))).or_insert_with(|| {
                positions.push((positions[a as usize] + positions[b as usize]).normalize());
                positions.len() as u32 - 1
            })
        };
        faces = faces
            .iter()
            .flat_map(|&[a, b, c]| {
                let (ab, bc, ca) =
                    (mid(a, b, &mut positions), mid(b, c, &mut positions), mid(c, a, &mut positions));
                [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
            })
            .collect();
    }
    // Wind every face outward (its normal along its centroid's direction).
    for f in &mut faces {
        let [a, b, c] = f.map(|v| positions[v as usize]);
        if (b - a).cross(c - a).dot(a + b + c) < 0.0 {
            f.swap(1, 2);
        }
    }
    TriMesh::new("icosphere", positions.iter().map(|&p| centre + radius * p).collect(), faces).unwrap()
}

#[test]
fn the_test_meshes_are_closed_and_face_outward() {
    let meshes = [
        box_mesh(Vec3::ZERO, Vec3::ONE),
        icosphere(Vec3::ZERO, 1.0, 2),
        split_vertex_box(Vec3::ZERO, Vec3::ONE),
    ];
    for m in &meshes[..2] {
        assert!(m.check_watertight().is_ok());
    }
    assert!((meshes[0].signed_volume() - 1.0).abs() < 1e-6);
    assert!((meshes[2].signed_volume() - 1.0).abs() < 1e-6);
    // An icosphere of 320 faces holds ~97 % of the ball's volume.
    let ball = 4.0 / 3.0 * std::f32::consts::PI;
    assert!((0.95 * ball..ball).contains(&meshes[1].signed_volume()));
    assert_eq!(meshes[1].faces.len(), 320);
}

// ---- brute-force reference ----------------------------------------------------------------------

/// The exact answer for one query point over all triangles of `parts`.
struct Reference {
    distance: f32,
    point: Vec3,
    /// (part, face) of every triangle within `TIE_M` of the nearest distance.
    near_faces: Vec<(u32, u32)>,
    /// Whether all those triangles' nearest points coincide (within `TIE_M`): then the nearest
    /// point is unique and results must match it, not just its distance.
    unique: bool,
}

/// Distances closer than this count as ties: well above f32 error (`TOL_M`), well below the
/// test meshes' feature sizes.
const TIE_M: f64 = 1e-4;

fn reference(parts: &[TriMesh], p: Vec3) -> Reference {
    let pd = p.as_dvec3();
    let mut all = Vec::new();
    for (pi, part) in parts.iter().enumerate() {
        for (f, face) in part.faces.iter().enumerate() {
            let [a, b, c] = face.map(|v| part.positions[v as usize].as_dvec3());
            let q = common::closest_on_triangle(pd, a, b, c);
            all.push((q.distance(pd), q, (pi as u32, f as u32)));
        }
    }
    let (best, q, _) = *all.iter().min_by(|x, y| x.0.total_cmp(&y.0)).unwrap();
    let near: Vec<_> = all.iter().filter(|x| x.0 <= best + TIE_M).collect();
    Reference {
        distance: best as f32,
        point: q.as_vec3(),
        near_faces: near.iter().map(|x| x.2).collect(),
        unique: near.iter().all(|x| x.1.distance(q) <= TIE_M),
    }
}

/// Checks one result against the reference: distance, a nearest face, and the point where it is
/// unique. Returns the largest error as a fraction of its tolerance, for reporting.
fn check_against_reference(what: &str, p: Vec3, got: &SurfacePoint, want: &Reference) -> f32 {
    let tol = tol_far(p);
    let err = (got.distance - want.distance).abs();
    assert!(
        err <= tol,
        "{what}: point {p}: distance {} vs exact {} (tol {tol})",
        got.distance,
        want.distance
    );
    assert!(
        want.near_faces.contains(&(got.part, got.face)),
        "{what}: point {p}: (part, face) {:?} is not among the nearest {:?}",
        (got.part, got.face),
        want.near_faces
    );
    assert!(
        ((got.point - p).length() - got.distance).abs() <= tol,
        "{what}: point {p}: distance != |p - nearest|"
    );
    let mut off = 0.0;
    if want.unique {
        off = (got.point - want.point).length();
        assert!(
            off <= tol,
            "{what}: point {p}: nearest {} vs exact {} ({off} m apart)",
            got.point,
            want.point
        );
    }
    err.max(off) / tol
}

fn uniform_points(n: usize, seed: u64, lo: Vec3, hi: Vec3) -> Vec<Vec3> {
    let u = |i: usize, k: u64| duethoi::rng::uniform(seed, k, i as u64);
    (0..n).map(|i| lo + (hi - lo) * v(u(i, 0), u(i, 1), u(i, 2))).collect()
}

/// An object of three parts: an icosphere (1280 faces), two overlapping boxes as one part, and
/// an open fin of one triangle plus one without area (collinear corners): 1306 triangles, more
/// than one 64-triangle tile and not a multiple of it.
fn parity_object() -> Vec<TriMesh> {
    let sphere = icosphere(v(0.2, 0.1, 0.0), 0.08, 3);
    let boxes = box_mesh(v(-0.2, -0.1, -0.1), v(0.0, 0.05, 0.1))
        .merged(&box_mesh(v(-0.1, 0.0, -0.05), v(0.05, 0.1, 0.05)));
    let fin = TriMesh::new(
        "fin",
        vec![v(0.0, 0.2, 0.0), v(0.1, 0.25, 0.0), v(0.0, 0.3, 0.05), v(0.2, 0.2, 0.0), v(0.3, 0.2, 0.0)],
        vec![[0, 1, 2], [0, 3, 4]],
    )
    .unwrap();
    vec![sphere, boxes, fin]
}

/// Query points for `object`: random in and around it, far away (5–10 m), on its surface
/// (vertices, edge midpoints, face centroids) and inside the sphere; 1337 in all, not a multiple
/// of the GPU's 64-point workgroup.
fn parity_points(object: &[TriMesh]) -> Vec<Vec3> {
    let mut points = uniform_points(600, 11, v(-0.35, -0.25, -0.25), v(0.4, 0.4, 0.25));
    points.extend(uniform_points(60, 12, v(-1.0, -1.0, -1.0), v(1.0, 1.0, 1.0)).iter().map(|p| {
        let dir = p.normalize_or(Vec3::X);
        dir * (5.0 + 5.0 * p.length() / 3f32.sqrt())
    }));
    let sphere = &object[0];
    points.extend(sphere.positions.iter().step_by(7));
    for f in sphere.faces.iter().step_by(9) {
        let [a, b, c] = f.map(|v| sphere.positions[v as usize]);
        points.push((a + b + c) / 3.0);
        points.push((a + b) / 2.0);
    }
    let centre = v(0.2, 0.1, 0.0);
    points.extend(uniform_points(400, 13, centre - 0.05, centre + 0.05));
    points.truncate(1337);
    assert_eq!(points.len(), 1337);
    points
}

// ---- CPU: analytic cases ------------------------------------------------------------------------

#[test]
fn cube_distances_to_faces_edges_and_vertices_are_exact() {
    let cube = box_mesh(Vec3::ZERO, Vec3::ONE);
    let scene = ProximityScene::new(std::slice::from_ref(&cube)).unwrap();
    // (query, nearest point, distance, outward normal of the nearest face if it is a face).
    let cases = [
        (v(0.5, 0.5, 1.3), v(0.5, 0.5, 1.0), 0.3, Some(Vec3::Z)),
        (v(0.25, -0.4, 0.75), v(0.25, 0.0, 0.75), 0.4, Some(-Vec3::Y)),
        (v(-0.125, 0.6, 0.3), v(0.0, 0.6, 0.3), 0.125, Some(-Vec3::X)),
        (v(1.3, 0.5, 1.4), v(1.0, 0.5, 1.0), 0.5, None),
        (v(-0.3, -0.4, 0.2), v(0.0, 0.0, 0.2), 0.5, None),
        (v(1.3, 1.4, -1.2), v(1.0, 1.0, 0.0), 1.3, None),
        (v(-0.6, -0.8, -0.0), v(0.0, 0.0, 0.0), 1.0, None),
    ];
    let points: Vec<Vec3> = cases.iter().map(|c| c.0).collect();
    let got = scene.nearest(&points).unwrap();
    let signed = scene.signed_distance(&points).unwrap();
    for ((p, q, d, normal), (s, sd)) in cases.iter().zip(got.iter().zip(&signed)) {
        assert!((s.point - *q).length() <= TOL_M, "{p}: nearest {} want {q}", s.point);
        assert!((s.distance - d).abs() <= TOL_M, "{p}: distance {} want {d}", s.distance);
        assert!((sd - d).abs() <= TOL_M, "{p}: outside, so the signed distance {sd} is the distance {d}");
        assert_eq!(s.part, 0);
        match normal {
            Some(n) => assert_eq!(cube.face_normal(s.face as usize), *n, "{p}: face {}", s.face),
            None => {
                let [a, b, c] = cube.triangle(s.face as usize).map(|x| x.as_dvec3());
                let on = common::closest_on_triangle(q.as_dvec3(), a, b, c).distance(q.as_dvec3());
                assert!(on < 1e-9, "{p}: the reported face {} does not hold the nearest point", s.face);
            }
        }
    }
}

#[test]
fn inside_a_cube_the_signed_distance_is_minus_the_distance_to_the_nearest_face() {
    let scene = ProximityScene::new(&[box_mesh(Vec3::ZERO, Vec3::ONE)]).unwrap();
    let inside = uniform_points(500, 1, Vec3::splat(0.01), Vec3::splat(0.99));
    let signed = scene.signed_distance(&inside).unwrap();
    let parts = scene.containing_part(&inside).unwrap();
    for ((p, sd), part) in inside.iter().zip(&signed).zip(&parts) {
        let depth = p.min_element().min((Vec3::ONE - *p).min_element());
        assert!((sd + depth).abs() <= TOL_M, "{p}: signed {sd}, want {}", -depth);
        assert_eq!(*part, Some(0), "{p}");
    }
    // Outside, the signed distance is the exact distance to the box.
    let outside: Vec<Vec3> = uniform_points(500, 2, Vec3::splat(-1.0), Vec3::splat(2.0))
        .into_iter()
        .filter(|p| p.cmplt(Vec3::splat(-0.01)).any() || p.cmpgt(Vec3::splat(1.01)).any())
        .collect();
    assert!(outside.len() > 300);
    let signed = scene.signed_distance(&outside).unwrap();
    let parts = scene.containing_part(&outside).unwrap();
    for ((p, sd), part) in outside.iter().zip(&signed).zip(&parts) {
        let want = ((*p - 0.5).abs() - 0.5).max(Vec3::ZERO).length();
        assert!((sd - want).abs() <= TOL_M, "{p}: signed {sd}, want {want}");
        assert_eq!(*part, None, "{p}");
    }
    // On the surface the signed distance is zero (its sign is a coin toss of rounding).
    let on = [v(0.3, 0.4, 1.0), v(0.0, 0.7, 0.2), v(1.0, 1.0, 0.5), v(0.0, 0.0, 0.0)];
    for (p, sd) in on.iter().zip(scene.signed_distance(&on).unwrap()) {
        assert!(sd.abs() <= TOL_M, "{p}: {sd}");
    }
}

#[test]
fn icosphere_distances_along_face_and_vertex_normals_are_exact() {
    let centre = v(0.3, -0.2, 0.1);
    let sphere = icosphere(centre, 0.1, 2);
    let scene = ProximityScene::new(std::slice::from_ref(&sphere)).unwrap();
    // Along a face's normal through the foot of the centre on its plane (the circumcentre of an
    // acute face) the face is nearest: outside at any height, inside within 2 mm of it.
    let mut points = Vec::new();
    let mut want = Vec::new();
    for f in 0..sphere.faces.len() {
        let n = sphere.face_normal(f);
        let h = n.dot(sphere.triangle(f)[0] - centre);
        for delta in [0.03, 0.001, -0.002] {
            points.push(centre + n * (h + delta));
            want.push((centre + n * h, delta, f as u32));
        }
    }
    // Radially out of a vertex, that vertex is nearest (vertices lie on the sphere, so the
    // radial direction is in every vertex's normal cone).
    for &p in &sphere.positions {
        points.push(centre + (p - centre) * 1.2);
        want.push((p, 0.02, u32::MAX));
    }
    let got = scene.nearest(&points).unwrap();
    let signed = scene.signed_distance(&points).unwrap();
    for (i, (p, &(q, delta, face))) in points.iter().zip(&want).enumerate() {
        assert!((got[i].point - q).length() <= TOL_M, "{p}: nearest {} want {q}", got[i].point);
        assert!(
            (got[i].distance - delta.abs()).abs() <= TOL_M,
            "{p}: {} want {}",
            got[i].distance,
            delta.abs()
        );
        assert!((signed[i] - delta).abs() <= TOL_M, "{p}: signed {} want {delta}", signed[i]);
        if face != u32::MAX {
            assert_eq!(got[i].face, face);
        }
    }
    // The centre lies deepest below the nearest face plane.
    let h_min = (0..sphere.faces.len())
        .map(|f| sphere.face_normal(f).dot(sphere.triangle(f)[0] - centre))
        .fold(f32::INFINITY, f32::min);
    let sd = scene.signed_distance(&[centre]).unwrap()[0];
    assert!((sd + h_min).abs() <= TOL_M, "centre: {sd} want {}", -h_min);
}

#[test]
fn overlapping_shells_of_one_part_are_inside_as_a_union() {
    // A = [0,2]×[0,1]×[0,1] and B = [1,3]×[0.5,1.5]×[0,1], one part.
    let a = box_mesh(v(0.0, 0.0, 0.0), v(2.0, 1.0, 1.0));
    let b = box_mesh(v(1.0, 0.5, 0.0), v(3.0, 1.5, 1.0));
    let scene = ProximityScene::new(&[a.merged(&b)]).unwrap();
    // (point, inside?, signed distance): inside one shell the depth in it, inside both the larger
    // depth, outside the distance to the nearer box.
    let cases = [
        (v(0.5, 0.5, 0.5), true, -0.5),
        (v(2.5, 1.2, 0.5), true, -0.3),
        (v(1.95, 0.9, 0.5), true, -0.4),
        // In B only, 5 cm from A's face at x = 2 that lies inside B: a single pseudo-normal test
        // on the nearest face would call this point outside.
        (v(2.05, 0.9, 0.5), true, -0.4),
        (v(2.5, 0.25, 0.5), false, 0.25),
        (v(0.5, 1.2, 0.5), false, 0.2),
        (v(1.5, 1.7, 1.2), false, (0.2f32 * 0.2 + 0.2 * 0.2).sqrt()),
    ];
    let points: Vec<Vec3> = cases.iter().map(|c| c.0).collect();
    let parts = scene.containing_part(&points).unwrap();
    let signed = scene.signed_distance(&points).unwrap();
    for ((p, inside, sd), (part, got)) in cases.iter().zip(parts.iter().zip(&signed)) {
        assert_eq!(part.is_some(), *inside, "{p}");
        assert!((got - sd).abs() <= TOL_M, "{p}: signed {got}, want {sd}");
    }
    // The nearest surface point is over all triangles, internal faces included.
    let near = scene.nearest(&[v(2.05, 0.9, 0.5)]).unwrap()[0];
    assert!((near.distance - 0.05).abs() <= TOL_M && (near.point - v(2.0, 0.9, 0.5)).length() <= TOL_M);
}

#[test]
fn separate_parts_report_their_own_ids_and_faces() {
    let parts = [
        box_mesh(Vec3::ZERO, Vec3::ONE),
        box_mesh(v(3.0, 0.0, 0.0), v(4.0, 1.0, 1.0)),
        box_mesh(v(0.5, 0.0, 0.0), v(1.5, 1.0, 1.0)),
    ];
    let scene = ProximityScene::new(&parts).unwrap();
    assert_eq!((scene.part_count(), scene.triangle_count()), (3, 36));
    let points = [v(1.7, 0.5, 0.5), v(2.7, 0.5, 0.5), v(4.2, 0.5, 0.5), v(-0.1, 0.5, 0.5)];
    let want = [(2, Vec3::X, 0.2), (1, -Vec3::X, 0.3), (1, Vec3::X, 0.2), (0, -Vec3::X, 0.1)];
    for (s, (part, normal, d)) in scene.nearest(&points).unwrap().iter().zip(want) {
        assert_eq!(s.part, part);
        assert_eq!(
            parts[part as usize].face_normal(s.face as usize),
            normal,
            "face {} of part {part}",
            s.face
        );
        assert!((s.distance - d).abs() <= TOL_M);
    }
    // Inside tests: the lowest containing part id where parts 0 and 2 overlap.
    let inside = [v(0.2, 0.5, 0.5), v(0.7, 0.5, 0.5), v(1.2, 0.5, 0.5), v(3.5, 0.5, 0.5), v(2.2, 0.5, 0.5)];
    assert_eq!(scene.containing_part(&inside).unwrap(), [Some(0), Some(0), Some(2), Some(1), None]);
    let signed = scene.signed_distance(&inside).unwrap();
    for (got, want) in signed.iter().zip([-0.2, -0.3, -0.3, -0.5, 0.7]) {
        assert!((got - want).abs() <= TOL_M, "{got} vs {want}");
    }
}

#[test]
fn split_vertices_weld_and_flat_shells_enclose_nothing() {
    // Flat-shaded meshes repeat corners per side; welding makes them one closed shell.
    let scene = ProximityScene::new(&[split_vertex_box(Vec3::ZERO, Vec3::ONE)]).unwrap();
    let points = [v(0.5, 0.5, 0.9), v(0.2, 0.5, 1.1)];
    assert_eq!(scene.containing_part(&points).unwrap(), [Some(0), None]);
    let sd = scene.signed_distance(&points).unwrap();
    assert!((sd[0] + 0.1).abs() <= TOL_M && (sd[1] - 0.1).abs() <= TOL_M, "{sd:?}");
    // A closed shell of zero volume (a tetrahedron squashed flat, then tilted so its bounds are
    // not flat) encloses nothing, on either side of its plane. Its overlapping faces face both
    // ways, so a pseudo-normal test alone would call about a fifth of these points inside.
    let tilt = Affine3A::from_quat(Quat::from_rotation_x(0.5) * Quat::from_rotation_z(0.3));
    let flat = TriMesh::new(
        "flat tetrahedron",
        vec![v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(0.0, 0.0, 1.0), v(0.3, 0.0, 0.3)],
        vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
    )
    .unwrap()
    .transformed(&tilt);
    assert!(flat.check_watertight().is_ok());
    let scene = ProximityScene::new(&[flat]).unwrap();
    let points: Vec<Vec3> = uniform_points(2000, 5, v(-0.2, -0.1, -0.2), v(1.2, 0.1, 1.2))
        .iter()
        .map(|&p| tilt.transform_point3(p))
        .collect();
    assert!(scene.containing_part(&points).unwrap().iter().all(Option::is_none));
    let nearest = scene.nearest(&points).unwrap();
    for (sd, s) in scene.signed_distance(&points).unwrap().iter().zip(&nearest) {
        assert_eq!(*sd, s.distance);
    }
    // A sheet with both windings on shared vertices is not a 2-manifold: every edge has four
    // faces. It has no inside, and the scene says so.
    let sheet = TriMesh::new(
        "sheet",
        vec![v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), v(1.0, 0.0, 1.0), v(0.0, 0.0, 1.0)],
        vec![[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]],
    )
    .unwrap();
    let scene = ProximityScene::new(&[sheet]).unwrap();
    assert!(invalid_message(scene.containing_part(&points[..1])).contains("not closed"));
}

#[test]
fn a_small_object_far_from_the_origin_stays_solid() {
    // A 1 cm cube 150 m out: its volume (1e-6 m³) is far below the terms a·(b×c) of the volume
    // sum about the origin (~2e2 m³), so the scene must measure it about the cube's own centre.
    let lo = v(100.0, 50.0, -100.0);
    let scene = ProximityScene::new(&[box_mesh(lo, lo + 0.01)]).unwrap();
    let p = lo + v(0.005, 0.004, 0.005);
    assert_eq!(scene.containing_part(&[p]).unwrap(), [Some(0)]);
    let sd = scene.signed_distance(&[p]).unwrap()[0];
    assert!((sd + 0.004).abs() <= tol_far(p), "{sd}");
}

#[test]
fn random_points_match_a_brute_force_reference() {
    let object = parity_object();
    let scene = ProximityScene::new(&object).unwrap();
    let points = parity_points(&object);
    let got = scene.nearest(&points).unwrap();
    let mut worst = 0.0f32;
    for (p, s) in points.iter().zip(&got) {
        worst = worst.max(check_against_reference("cpu", *p, s, &reference(&object, *p)));
    }
    eprintln!("cpu: worst error {worst:.3} of the tolerance over {} points", points.len());
}

#[test]
fn the_proxi_cue_is_offset_distance_and_weight_with_a_two_centimetre_mask() {
    let scene = ProximityScene::new(&[box_mesh(Vec3::ZERO, Vec3::ONE)]).unwrap();
    let joints = [v(0.5, 0.5, 1.01), v(0.5, 0.5, 1.03), v(1.005, 0.5, 0.5), v(0.5, 0.5, 0.9)];
    let data: Vec<f32> = joints.iter().flat_map(|j| j.to_array()).collect();
    let joints_t = HostTensor::new(&[2, 2, 3], data).unwrap();
    let params = ProxiCueParams::default();
    assert_eq!((params.eta_per_m, params.mask_below_m), (100.0, 0.02));
    let cue = scene.proxi_cue(&joints_t, &params).unwrap();
    assert_eq!(cue.cue.shape(), [2, 2, JOINT_CUE_WIDTH]);
    assert_eq!(cue.mask.shape(), [2, 2]);
    // d is unsigned: the joint 0.1 m inside the cube has d = 0.1.
    let want: [[f32; 5]; 4] = [
        [0.0, 0.0, 0.01, 0.01, (-1.0f32).exp()],
        [0.0, 0.0, 0.03, 0.03, (-3.0f32).exp()],
        [0.005, 0.0, 0.0, 0.005, (-0.5f32).exp()],
        [0.0, 0.0, -0.1, 0.1, (-10.0f32).exp()],
    ];
    let want = HostTensor::new(&[2, 2, JOINT_CUE_WIDTH], want.concat()).unwrap();
    // 1e-6: offsets of ~1 m coordinates carry an ulp of 1 (1.2e-7), exp adds one of its own.
    common::assert_close("cue", &cue.cue, &want, 1e-6, 1e-6);
    assert_eq!(cue.mask.data(), [1.0, 0.0, 1.0, 0.0]);
    assert_eq!(cue.nearest.len(), 4);
    assert!((cue.nearest[3].point - v(0.5, 0.5, 1.0)).length() <= TOL_M);
    // The constants are parameters.
    let wide = ProxiCueParams { eta_per_m: 50.0, mask_below_m: 0.05 };
    let cue = scene.proxi_cue(&joints_t, &wide).unwrap();
    assert_eq!(cue.mask.data(), [1.0, 1.0, 1.0, 0.0]);
    assert!((cue.cue.data()[4] - (-0.5f32).exp()).abs() <= 1e-6);
}

// ---- CPU: bad input -----------------------------------------------------------------------------

fn invalid_message<T: std::fmt::Debug>(r: duethoi::Result<T>) -> String {
    match r {
        Err(e @ (Error::InvalidArgument { .. } | Error::Shape { .. })) => e.to_string(),
        other => panic!("expected an invalid-argument or shape error, got {other:?}"),
    }
}

#[test]
fn bad_input_gives_clear_errors() {
    assert!(invalid_message(ProximityScene::new(&[])).contains("no parts"));
    let cube = box_mesh(Vec3::ZERO, Vec3::ONE);
    let mut broken = cube.clone();
    broken.faces.push([0, 1, 99]);
    let msg = invalid_message(ProximityScene::new(&[cube.clone(), broken]));
    assert!(msg.contains("part 1") && msg.contains("face 12"), "{msg}");

    let scene = ProximityScene::new(std::slice::from_ref(&cube)).unwrap();
    let bad = [v(0.0, 0.0, 0.0), v(1.0, 2.0, 3.0), v(f32::NAN, 0.0, 0.0)];
    for msg in [
        invalid_message(scene.nearest(&bad)),
        invalid_message(scene.signed_distance(&bad)),
        invalid_message(scene.containing_part(&bad)),
    ] {
        assert!(msg.contains("point 2") && msg.contains("not finite"), "{msg}");
    }
    assert!(invalid_message(scene.nearest(&[v(0.0, f32::INFINITY, 0.0)])).contains("point 0"));
    // Finite but beyond what f32 distances can hold.
    assert!(invalid_message(scene.nearest(&[v(1e30, 0.0, 0.0)])).contains("point 0"));
    assert!(scene.nearest(&[]).unwrap().is_empty());

    let joints = HostTensor::new(&[4, 2], vec![0.0; 8]).unwrap();
    assert!(invalid_message(scene.proxi_cue(&joints, &ProxiCueParams::default())).contains("[.., 3]"));
    let joints = HostTensor::new(&[1, 3], vec![0.0; 3]).unwrap();
    for params in [
        ProxiCueParams { eta_per_m: f32::NAN, ..Default::default() },
        ProxiCueParams { mask_below_m: -0.01, ..Default::default() },
    ] {
        assert!(invalid_message(scene.proxi_cue(&joints, &params)).contains("ProxiCueParams"));
    }
}

#[test]
fn posing_the_object_from_its_slots_refuses_bad_slots_naming_the_frame() {
    use duethoi::backend::ops::proximity::ProximityOps;
    let cpu = duethoi::CpuBackend::new();
    let laptop = duethoi::object::library::builtin("laptop").unwrap();
    let mut slots = vec![0.0f32; 30];
    for o in slots.chunks_exact_mut(10) {
        o[3] = 1.0;
        o[7] = 1.0;
    }
    let good = cpu.upload(&HostTensor::new(&[3, 10], slots.clone()).unwrap()).unwrap();
    assert_eq!(cpu.to_host(&cpu.object_states(&laptop, &good).unwrap()).unwrap().shape(), &[3, 10]);
    assert_eq!(cpu.pose_soups(&laptop, &good).unwrap().len(), 3);
    slots[2 * 10 + 9] = f32::NAN;
    let bad = cpu.upload(&HostTensor::new(&[3, 10], slots).unwrap()).unwrap();
    let msg = invalid_message(cpu.object_states(&laptop, &bad));
    assert!(msg.contains("frame 2") && msg.contains("NaN"), "{msg}");
    let msg = invalid_message(cpu.pose_soups(&laptop, &bad));
    assert!(msg.contains("frame 2") && msg.contains("NaN"), "{msg}");
    let points =
        cpu.upload(&HostTensor::new(&[2, 4], vec![0.1, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 1.0]).unwrap()).unwrap();
    assert_eq!(
        cpu.to_host(&cpu.pose_points(&laptop, &good, &points, true).unwrap()).unwrap().shape(),
        &[3, 2, 3]
    );
    let msg = invalid_message(cpu.pose_points(&laptop, &bad, &points, false));
    assert!(msg.contains("pose_points") && msg.contains("frame 2") && msg.contains("NaN"), "{msg}");
    let wrong = cpu.upload(&HostTensor::new(&[3, 9], vec![0.0; 27]).unwrap()).unwrap();
    assert!(invalid_message(cpu.object_states(&laptop, &wrong)).contains("[frames, 10]"));
    assert!(invalid_message(cpu.pose_soups(&laptop, &wrong)).contains("[frames, 10]"));
    if let Some(g) = gpu() {
        let wrong = g.upload(&HostTensor::new(&[3, 9], vec![0.0; 27]).unwrap()).unwrap();
        assert!(invalid_message(g.object_states(&laptop, &wrong)).contains("[frames, 10]"));
        assert!(invalid_message(g.pose_soups(&laptop, &wrong)).contains("[frames, 10]"));
    }
}

#[test]
fn open_or_inward_shells_refuse_the_inside_test_but_answer_nearest() {
    let cube = box_mesh(Vec3::ZERO, Vec3::ONE);
    let mut open = cube.clone();
    open.faces.pop();
    let mut inward = cube.clone();
    inward.faces.iter_mut().for_each(|f| f.swap(1, 2));
    for (mesh, why) in [(open, "not closed"), (inward, "winds inward")] {
        let scene = ProximityScene::new(&[cube.clone(), mesh]).unwrap();
        let p = [v(0.5, 0.5, 1.5)];
        assert!((scene.nearest(&p).unwrap()[0].distance - 0.5).abs() <= TOL_M);
        for msg in [
            invalid_message(scene.check_solid()),
            invalid_message(scene.signed_distance(&p)),
            invalid_message(scene.containing_part(&p)),
        ] {
            assert!(msg.contains("part 1") && msg.contains(why), "{msg}");
        }
    }
}

// ---- GPU ----------------------------------------------------------------------------------------

fn upload_points(gpu: &GpuBackend, shape: &[usize], points: &[Vec3]) -> duethoi::GpuTensor {
    let data = points.iter().flat_map(|p| p.to_array()).collect();
    gpu.upload(&HostTensor::new(shape, data).unwrap()).unwrap()
}

/// Downloads a GPU result as host `SurfacePoint`s.
fn download_nearest(gpu: &GpuBackend, n: &duethoi::backend::gpu::GpuNearest) -> Vec<SurfacePoint> {
    let point = gpu.to_host(&n.point).unwrap();
    let distance = gpu.to_host(&n.distance).unwrap();
    let part_face = gpu.to_host(&n.part_face).unwrap();
    (0..distance.numel())
        .map(|i| SurfacePoint {
            point: Vec3::from_slice(&point.data()[3 * i..]),
            distance: distance.data()[i],
            part: part_face.data()[2 * i] as u32,
            face: part_face.data()[2 * i + 1] as u32,
        })
        .collect()
}

#[test]
fn gpu_nearest_matches_the_reference_and_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let object = parity_object();
    let points = parity_points(&object);
    let scene = ProximityScene::new(&object).unwrap();
    let cpu = scene.nearest(&points).unwrap();
    let triangles = gpu.upload_triangles(&[&object]).unwrap();
    assert_eq!((triangles.batch(), triangles.triangle_count()), (1, 1306));
    let result = gpu.nearest_surface(&triangles, &upload_points(gpu, &[points.len(), 3], &points)).unwrap();
    assert_eq!(result.point.shape(), [points.len(), 3]);
    assert_eq!(result.distance.shape(), [points.len()]);
    assert_eq!(result.part_face.shape(), [points.len(), 2]);
    let got = download_nearest(gpu, &result);
    let (mut worst_ref, mut worst_cpu) = (0.0f32, 0.0f32);
    for ((p, g), c) in points.iter().zip(&got).zip(&cpu) {
        worst_ref = worst_ref.max(check_against_reference("gpu", *p, g, &reference(&object, *p)));
        let diff = (g.distance - c.distance).abs();
        assert!(diff <= tol_far(*p), "{p}: gpu {} vs cpu {}", g.distance, c.distance);
        worst_cpu = worst_cpu.max(diff / tol_far(*p));
    }
    eprintln!(
        "gpu: worst error {worst_ref:.3} of the tolerance vs exact; distances {worst_cpu:.3} of it vs cpu"
    );
}

#[test]
fn gpu_nearest_batches_one_soup_per_pose_or_shares_one() {
    let Some(gpu) = gpu() else { return };
    let object = parity_object();
    let pose = Affine3A::from_rotation_translation(Quat::from_rotation_y(0.7), v(0.3, -0.2, 0.1));
    let posed: Vec<TriMesh> = object.iter().map(|m| m.transformed(&pose)).collect();
    let n = 150;
    let points = uniform_points(2 * n, 21, v(-0.4, -0.4, -0.3), v(0.6, 0.4, 0.4));
    // One soup per batch element: element b queries pose b.
    let soups = gpu.upload_triangles(&[&object, &posed]).unwrap();
    let got = download_nearest(
        gpu,
        &gpu.nearest_surface(&soups, &upload_points(gpu, &[2, n, 3], &points)).unwrap(),
    );
    for (b, parts) in [&object, &posed].into_iter().enumerate() {
        let range = b * n..(b + 1) * n;
        for (p, g) in points[range.clone()].iter().zip(&got[range]) {
            check_against_reference(&format!("gpu batch {b}"), *p, g, &reference(parts, *p));
        }
    }
    // One soup for points of any leading shape.
    let shared = gpu.upload_triangles(&[&posed]).unwrap();
    let got = download_nearest(
        gpu,
        &gpu.nearest_surface(&shared, &upload_points(gpu, &[3, 10, 10, 3], &points)).unwrap(),
    );
    for (p, g) in points.iter().zip(&got) {
        check_against_reference("gpu shared soup", *p, g, &reference(&posed, *p));
    }
}

#[test]
fn gpu_proxi_cue_matches_the_cpu() {
    let Some(gpu) = gpu() else { return };
    let object = parity_object();
    let scene = ProximityScene::new(&object).unwrap();
    // Two hands of 21 joints over 5 frames, most within a few centimetres of the surface.
    let joints = uniform_points(5 * 2 * 21, 31, v(-0.25, -0.15, -0.15), v(0.3, 0.3, 0.15));
    let data: Vec<f32> = joints.iter().flat_map(|p| p.to_array()).collect();
    let host = HostTensor::new(&[5, 2, 21, 3], data).unwrap();
    let params = ProxiCueParams::default();
    let want = scene.proxi_cue(&host, &params).unwrap();
    let triangles = gpu.upload_triangles(&[&object]).unwrap();
    let got = gpu.proxi_cue(&triangles, &gpu.upload(&host).unwrap(), &params).unwrap();
    let (cue, mask) = (gpu.to_host(&got.cue).unwrap(), gpu.to_host(&got.mask).unwrap());
    assert_eq!(cue.shape(), [5, 2, 21, JOINT_CUE_WIDTH]);
    assert_eq!(mask.shape(), [5, 2, 21]);
    // Offsets and d carry the nearest-point tolerance; exp(−η d) moves by η·TOL_M = 5e-5 at
    // most (its slope is η·exp(−η d) ≤ η), plus an ulp of the device's exp.
    let columns = |t: &HostTensor, cols: std::ops::Range<usize>| {
        let data: Vec<f32> =
            t.data().chunks(JOINT_CUE_WIDTH).flat_map(|r| r[cols.clone()].to_vec()).collect();
        HostTensor::new(&[t.numel() / JOINT_CUE_WIDTH, cols.len()], data).unwrap()
    };
    common::assert_close("cue offsets and d", &columns(&cue, 0..4), &columns(&want.cue, 0..4), TOL_M, 0.0);
    let weight_tol = params.eta_per_m * TOL_M + 1e-6;
    common::assert_close("cue weights", &columns(&cue, 4..5), &columns(&want.cue, 4..5), weight_tol, 0.0);
    let mut in_mask = 0;
    for (i, (g, w)) in mask.data().iter().zip(want.mask.data()).enumerate() {
        // Joints within TOL_M of the threshold may fall on either side of it.
        if (want.nearest[i].distance - params.mask_below_m).abs() > TOL_M {
            assert_eq!(g, w, "joint {i} at {} m", want.nearest[i].distance);
        }
        in_mask += *w as usize;
    }
    assert!(in_mask > 10 && in_mask < 200, "{in_mask} of 210 joints in the mask: the test needs both kinds");
}

#[test]
fn gpu_bad_input_gives_clear_errors() {
    let Some(gpu) = gpu() else { return };
    let cube = box_mesh(Vec3::ZERO, Vec3::ONE);
    let small = box_mesh(Vec3::ZERO, Vec3::ONE).merged(&box_mesh(Vec3::ONE, Vec3::splat(2.0)));
    assert!(invalid_message(gpu.upload_triangles(&[])).contains("no objects"));
    let no_parts: &[TriMesh] = &[];
    assert!(invalid_message(gpu.upload_triangles(&[no_parts])).contains("no parts"));
    let msg =
        invalid_message(gpu.upload_triangles(&[std::slice::from_ref(&cube), std::slice::from_ref(&small)]));
    assert!(msg.contains("object 1 has 24 triangles"), "{msg}");
    let mut broken = cube.clone();
    broken.positions[3].x = f32::NAN;
    assert!(invalid_message(gpu.upload_triangles(&[&[broken]])).contains("vertex 3"));

    let one = gpu.upload_triangles(&[std::slice::from_ref(&cube)]).unwrap();
    let two = gpu.upload_triangles(&[std::slice::from_ref(&cube), std::slice::from_ref(&cube)]).unwrap();
    let flat = gpu.upload(&HostTensor::zeros(&[4, 2])).unwrap();
    assert!(invalid_message(gpu.nearest_surface(&one, &flat)).contains("[.., 3]"));
    let three = gpu.upload(&HostTensor::zeros(&[3, 4, 3])).unwrap();
    assert!(invalid_message(gpu.nearest_surface(&two, &three)).contains("2 soups"));
    let params = ProxiCueParams { eta_per_m: -1.0, ..Default::default() };
    let joints = gpu.upload(&HostTensor::zeros(&[2, 4, 3])).unwrap();
    assert!(invalid_message(gpu.proxi_cue(&two, &joints, &params)).contains("eta_per_m"));
    // Zero points is an empty answer, not an error.
    let none = gpu.upload(&HostTensor::zeros(&[0, 3])).unwrap();
    assert_eq!(gpu.to_host(&gpu.nearest_surface(&one, &none).unwrap().distance).unwrap().numel(), 0);
}
