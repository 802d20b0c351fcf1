//! The project's procedural right-hand rig (`src/hand/procedural`, shipped as
//! `weights/hand/duethoi_right.safetensors`): the file rebuilds byte for byte (library and CLI);
//! the mesh is one closed, outward, self-intersection-free manifold of adult size; the joints sit
//! inside it and the fingertips at the tips; skin weights are smooth partitions of unity over at
//! most four joints; each shape direction changes what it names; a fist keeps the fingers out of
//! the palm; pose correctives keep a fist's volume; the left hand is the mirror image; the GPU
//! skins it as the CPU does; the contact sheet renders.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use duethoi::geometry::mirror::mirror_point;
use duethoi::geometry::TriMesh;
use duethoi::hand::procedural::{procedural_right_rig, rig_contact_sheet, RigPose, ShapeDirection};
use duethoi::hand::{
    GpuHandModel, HandBatch, HandModel, HandPose, HandRig, HandTrack, Side, NUM_BETAS, NUM_JOINTS,
};
use duethoi::HostTensor;
use glam::Vec3;

/// The shipped rig.
fn shipped_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/hand/duethoi_right.safetensors")
}

fn rig() -> HandRig {
    procedural_right_rig().unwrap()
}

/// A fresh directory per test under the system temp dir, removed when the test ends.
struct TempDir(PathBuf);

impl TempDir {
    fn new(test: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("duethoi-hand-rig-{}-{test}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

fn template(rig: &HandRig) -> TriMesh {
    TriMesh::new("rig", rig.parts().v_template.clone(), rig.faces().to_vec()).unwrap()
}

fn weight(rig: &HandRig, v: usize, j: usize) -> f32 {
    rig.parts().weights[v * NUM_JOINTS + j]
}

/// The weight of vertex `v` on the thumb's joints.
fn thumb_weight(rig: &HandRig, v: usize) -> f32 {
    (13..16).map(|j| weight(rig, v, j)).sum()
}

// ---- geometry helpers --------------------------------------------------------------------------

/// The generalised winding number of `p` with respect to the closed mesh (1 inside, 0 outside),
/// from the solid angles of its triangles (Van Oosterom and Strackee 1983).
fn winding_number(mesh: &TriMesh, p: Vec3) -> f32 {
    let mut total = 0.0f64;
    for f in 0..mesh.faces.len() {
        let [a, b, c] = mesh.triangle(f).map(|v| (v - p).as_dvec3());
        let (la, lb, lc) = (a.length(), b.length(), c.length());
        let det = a.dot(b.cross(c));
        let div = la * lb * lc + a.dot(b) * lc + b.dot(c) * la + c.dot(a) * lb;
        total += 2.0 * det.atan2(div);
    }
    (total / (4.0 * std::f64::consts::PI)) as f32
}

fn distance_to_surface(mesh: &TriMesh, faces: &[usize], p: Vec3) -> f32 {
    faces
        .iter()
        .map(|&f| {
            ({
                let [a, b, c] = mesh.triangle(f).map(|v| v.as_dvec3());
                common::closest_on_triangle(p.as_dvec3(), a, b, c).as_vec3()
            } - p)
                .length()
        })
        .fold(f32::INFINITY, f32::min)
}

/// Where the segment `p → q` crosses triangle `t`, as the fraction along the segment (Möller and
/// Trumbore 1997), strictly inside both.
fn segment_hits_triangle(p: Vec3, q: Vec3, [a, b, c]: [Vec3; 3]) -> Option<f32> {
    let dir = q - p;
    let (e1, e2) = (b - a, c - a);
    let h = dir.cross(e2);
    let det = e1.dot(h);
    if det.abs() < 1e-14 {
        return None;
    }
    let s = p - a;
    let u = s.dot(h) / det;
    let qv = s.cross(e1);
    let v = dir.dot(qv) / det;
    let t = e2.dot(qv) / det;
    (u > 0.0 && v > 0.0 && u + v < 1.0 && t > 0.0 && t < 1.0).then_some(t)
}

/// Pairs of faces that share no vertex and cross each other (an edge of one passes through the
/// other), found with a sweep over the faces' bounding boxes.
fn self_intersections(mesh: &TriMesh) -> Vec<(usize, usize)> {
    let boxes: Vec<(Vec3, Vec3)> = (0..mesh.faces.len())
        .map(|f| {
            let t = mesh.triangle(f);
            (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]))
        })
        .collect();
    let mut order: Vec<usize> = (0..boxes.len()).collect();
    order.sort_by(|&a, &b| boxes[a].0.x.total_cmp(&boxes[b].0.x));
    let crosses = |f: usize, g: usize| {
        let (tf, tg) = (mesh.triangle(f), mesh.triangle(g));
        (0..3).any(|k| segment_hits_triangle(tf[k], tf[(k + 1) % 3], tg).is_some())
            || (0..3).any(|k| segment_hits_triangle(tg[k], tg[(k + 1) % 3], tf).is_some())
    };
    let mut hits = Vec::new();
    for (i, &f) in order.iter().enumerate() {
        for &g in &order[i + 1..] {
            if boxes[g].0.x > boxes[f].1.x {
                break;
            }
            let overlap = (1..3).all(|k| boxes[g].0[k] <= boxes[f].1[k] && boxes[f].0[k] <= boxes[g].1[k]);
            let adjacent = mesh.faces[f].iter().any(|v| mesh.faces[g].contains(v));
            if overlap && !adjacent && crosses(f, g) {
                hits.push((f, g));
            }
        }
    }
    hits
}

/// The lowest (palm-side) y at which a vertical line through `(x, z)` meets `faces`, if it does.
fn palm_side_y(mesh: &TriMesh, faces: &[usize], x: f32, z: f32) -> Option<f32> {
    let (p, q) = (Vec3::new(x, -1.0, z), Vec3::new(x, 1.0, z));
    faces
        .iter()
        .filter_map(|&f| segment_hits_triangle(p, q, mesh.triangle(f)))
        .map(|t| -1.0 + 2.0 * t)
        .reduce(f32::min)
}

fn axis_angle_pose(rotations: &[(usize, Vec3)]) -> HandPose {
    let mut aa = [Vec3::ZERO; NUM_JOINTS];
    for &(j, r) in rotations {
        aa[j] = r;
    }
    HandPose::from_axis_angle(&aa).unwrap()
}

// ---- the file ----------------------------------------------------------------------------------

#[test]
fn the_shipped_file_is_rebuilt_byte_for_byte() {
    let dir = TempDir::new("rebuild");
    let path = dir.0.join("rebuilt.safetensors");
    rig().save(&path).unwrap();
    let rebuilt = fs::read(&path).unwrap();
    let shipped = fs::read(shipped_path()).expect("weights/hand/duethoi_right.safetensors is shipped");
    assert!(
        rebuilt == shipped,
        "the procedural rig no longer rebuilds the shipped file ({} vs {} bytes); if the change is \
         meant, run `cargo run --release -- hand-rig --out weights/hand/duethoi_right.safetensors \
         --picture docs/img/hand_rig.png` and update the sha256 in weights/hand/README.md",
        rebuilt.len(),
        shipped.len()
    );
    assert_eq!(HandModel::load(shipped_path()).unwrap().right(), &rig());
}

#[test]
fn the_cli_writes_the_rig_and_its_picture() {
    let dir = TempDir::new("cli");
    let (out, picture) = (dir.0.join("rig.safetensors"), dir.0.join("rig.png"));
    let status = Command::new(env!("CARGO_BIN_EXE_duethoi"))
        .args(["hand-rig", "--out"])
        .arg(&out)
        .arg("--picture")
        .arg(&picture)
        .status()
        .unwrap();
    assert!(status.success());
    assert!(fs::read(&out).unwrap() == fs::read(shipped_path()).unwrap());
    assert_eq!(&fs::read(&picture).unwrap()[1..4], b"PNG");
}

// ---- the mesh ----------------------------------------------------------------------------------

#[test]
fn the_mesh_is_one_closed_outward_genus_0_manifold_of_800_to_1500_vertices() {
    let rig = rig();
    let mesh = template(&rig);
    let v = mesh.positions.len();
    assert!((800..=1500).contains(&v), "{v} vertices");
    mesh.check_watertight().unwrap_or_else(|e| panic!("edge {e:?} is not shared by exactly two faces"));
    // Every vertex's faces form one fan (no pinched vertices), and V − E + F = 2: one sphere.
    let mut around: Vec<Vec<(u32, u32)>> = vec![Vec::new(); v];
    for f in &mesh.faces {
        for k in 0..3 {
            around[f[k] as usize].push((f[(k + 1) % 3], f[(k + 2) % 3]));
        }
    }
    for (i, fan) in around.iter().enumerate() {
        assert!(fan.len() >= 3, "vertex {i} is in {} faces", fan.len());
        let mut next = fan[0].1;
        for _ in 1..fan.len() {
            next = fan.iter().find(|e| e.0 == next).unwrap_or_else(|| panic!("vertex {i}'s fan is broken")).1;
        }
        assert_eq!(next, fan[0].0, "vertex {i}'s faces form more than one fan");
    }
    let edges = 3 * mesh.faces.len() / 2;
    assert_eq!(v as i64 - edges as i64 + mesh.faces.len() as i64, 2, "Euler characteristic");
    let volume_cm3 = mesh.signed_volume() * 1e6;
    assert!((200.0..450.0).contains(&volume_cm3), "volume {volume_cm3} cm³ (outward faces give > 0)");
}

#[test]
fn the_rest_hand_does_not_intersect_itself_nor_at_two_units_of_any_shape_direction() {
    let rig = rig();
    let hits = self_intersections(&template(&rig));
    assert!(hits.is_empty(), "{} crossing face pairs at rest, e.g. {:?}", hits.len(), hits[0]);
    for direction in ShapeDirection::ALL {
        for amount in [-2.0, 2.0] {
            let mut betas = [0.0; NUM_BETAS];
            betas[direction.beta_index()] = amount;
            let shaped = rig.shaped(&betas).unwrap();
            let mesh = TriMesh::new("shaped", shaped.vertices_m().to_vec(), rig.faces().to_vec()).unwrap();
            let hits = self_intersections(&mesh);
            assert!(hits.is_empty(), "{direction:?} × {amount}: {} crossing face pairs", hits.len());
            assert!(mesh.signed_volume() > 0.0);
        }
    }
}

/// Measurements of a shaped hand at rest, metres.
#[derive(Debug)]
struct Measures {
    /// Wrist joint to the middle fingertip.
    hand_length: f32,
    /// Across the knuckles (MCP level), thumb excluded.
    palm_width: f32,
    /// Wrist joint to the middle finger's MCP.
    palm_length: f32,
    /// MCP to fingertip of index, middle, pinky, ring; CMC to tip of the thumb.
    digit_lengths: [f32; 5],
    /// Mean distance of the middle finger's surface from its bone, half-way along the proximal
    /// phalanx.
    finger_radius: f32,
    /// Back to palm, half-way from the wrist to the middle MCP, thumb excluded.
    palm_thickness: f32,
}

fn measure(rig: &HandRig, betas: &[f32; NUM_BETAS]) -> Measures {
    let shaped = rig.shaped(betas).unwrap();
    let (v, j) = (shaped.vertices_m(), shaped.rest_joints_m());
    let tips = rig.tip_vertex_ids().map(|t| v[t as usize]);
    let not_thumb = |i: usize| thumb_weight(rig, i) < 0.1;
    let extent = |axis: usize, near_x: f32| {
        let band = (0..v.len()).filter(|&i| not_thumb(i) && (v[i].x - near_x).abs() < 0.005);
        let (lo, hi) = band
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), i| (lo.min(v[i][axis]), hi.max(v[i][axis])));
        hi - lo
    };
    let mcp_x = [1, 4, 7, 10].iter().map(|&k| j[k].x).sum::<f32>() / 4.0;
    let (base, pip) = (j[4], j[5]);
    let bone = (pip - base).normalize();
    let mid = base.lerp(pip, 0.5);
    let ring: Vec<f32> = (0..v.len())
        .filter(|&i| weight(rig, i, 4) > 0.99 && (v[i] - mid).dot(bone).abs() < 0.003)
        .map(|i| ((v[i] - mid) - bone * (v[i] - mid).dot(bone)).length())
        .collect();
    Measures {
        hand_length: (tips[1] - j[0]).length(),
        palm_width: extent(2, mcp_x),
        palm_length: (j[4] - j[0]).length(),
        digit_lengths: std::array::from_fn(|k| (tips[k] - j[[1, 4, 7, 10, 13][k]]).length()),
        finger_radius: ring.iter().sum::<f32>() / ring.len() as f32,
        palm_thickness: extent(1, 0.5 * j[4].x),
    }
}

#[test]
fn the_hand_has_adult_proportions() {
    let m = measure(&rig(), &[0.0; NUM_BETAS]);
    assert!((0.18..=0.19).contains(&m.hand_length), "wrist to middle fingertip {} m", m.hand_length);
    assert!((0.08..=0.09).contains(&m.palm_width), "palm width {} m", m.palm_width);
    // Middle longest, then ring ≈ index, then little finger; thumb shorter than the middle finger.
    let [index, middle, pinky, ring, thumb] = m.digit_lengths;
    assert!(
        middle > ring && middle > index && index > pinky && ring > pinky && thumb < middle + 0.01,
        "{m:?}"
    );
    assert!((0.007..0.011).contains(&m.finger_radius), "{m:?}");
    assert!((0.022..0.034).contains(&m.palm_thickness), "{m:?}");
}

// ---- joints, fingertips, weights ---------------------------------------------------------------

#[test]
fn rest_joints_lie_inside_the_mesh_and_fingertips_at_the_tips() {
    let rig = rig();
    let mesh = template(&rig);
    let p = rig.parts();
    let v = rig.vertex_count();
    for j in 0..NUM_JOINTS {
        let sum: f32 = p.j_regressor[j * v..(j + 1) * v].iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "regressor row {j} sums to {sum}");
        assert!(p.j_regressor[j * v..(j + 1) * v].iter().all(|&w| w >= 0.0), "row {j} has negative weights");
    }
    let rest = rig.forward(&[0.0; NUM_BETAS], &HandPose::identity(), Vec3::ZERO).unwrap();
    let all_faces: Vec<usize> = (0..mesh.faces.len()).collect();
    for (j, &joint) in rest.joints_m[..NUM_JOINTS].iter().enumerate() {
        let w = winding_number(&mesh, joint);
        assert!((w - 1.0).abs() < 1e-3, "joint {j} at {joint}: winding number {w}");
        let depth = distance_to_surface(&mesh, &all_faces, joint);
        assert!(depth > 0.002, "joint {j} is only {depth} m under the skin");
    }
    // The fingertips (joints 16..20) are the tip vertices, each the vertex of its digit farthest
    // along the digit's last bone.
    let tips = rig.tip_vertex_ids();
    for (k, last) in [3, 6, 9, 12, 15].into_iter().enumerate() {
        assert!((rest.joints_m[NUM_JOINTS + k] - p.v_template[tips[k] as usize]).length() < 1e-6);
        let (joint, bone) = (rest.joints_m[last], p.v_template[tips[k] as usize] - rest.joints_m[last]);
        let along = |i: usize| (p.v_template[i] - joint).dot(bone);
        let farthest =
            (0..v).filter(|&i| weight(&rig, i, last) > 0.5).max_by(|&a, &b| along(a).total_cmp(&along(b)));
        assert_eq!(farthest, Some(tips[k] as usize), "fingertip {k}");
        assert!(bone.length() > 0.015, "fingertip {k} is {} m from the last joint", bone.length());
    }
}

#[test]
fn skin_weights_are_smooth_partitions_of_unity_over_at_most_four_joints() {
    let rig = rig();
    let mesh = template(&rig);
    let v = rig.vertex_count();
    for i in 0..v {
        let row = &rig.parts().weights[i * NUM_JOINTS..(i + 1) * NUM_JOINTS];
        let sum: f32 = row.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "vertex {i} sums to {sum}");
        assert!(row.iter().all(|&w| (0.0..=1.0).contains(&w)), "vertex {i}: {row:?}");
        assert!(row.iter().filter(|&&w| w > 0.0).count() <= 4, "vertex {i}: {row:?}");
    }
    // No seams (a seam jumps by 1 across an edge): every blend spans more than one edge. The
    // largest jumps, about 0.65, are on the palm by the webs, where two fingers part.
    for f in &mesh.faces {
        for k in 0..3 {
            let (a, b) = (f[k] as usize, f[(k + 1) % 3] as usize);
            let jump =
                (0..NUM_JOINTS).map(|j| (weight(&rig, a, j) - weight(&rig, b, j)).abs()).fold(0.0, f32::max);
            assert!(jump <= 0.7, "edge {a}–{b}: a weight jumps by {jump}");
        }
    }
    // The middle of the palm (between the wrist and the knuckles, over the middle and ring
    // metacarpals) is the wrist joint's but for a little of the thumb's CMC reaching in from the
    // thenar; each digit's far end is its last joint's alone.
    let p = &rig.parts().v_template;
    let centre: Vec<usize> =
        (0..v).filter(|&i| p[i].x < -0.01 && p[i].x > -0.06 && p[i].z.abs() < 0.008).collect();
    assert!(centre.len() > 10, "{} vertices in the palm's centre", centre.len());
    for &i in &centre {
        assert!(
            weight(&rig, i, 0) > 0.9,
            "vertex {i} at {} in the palm's centre has weight {} on the wrist",
            p[i],
            weight(&rig, i, 0)
        );
    }
    let mean = centre.iter().map(|&i| weight(&rig, i, 0)).sum::<f32>() / centre.len() as f32;
    assert!(mean > 0.97, "the palm's centre is {mean} on the wrist");
    for (k, last) in [3, 6, 9, 12, 15].into_iter().enumerate() {
        assert_eq!(weight(&rig, rig.tip_vertex_ids()[k] as usize, last), 1.0);
    }
}

// ---- shape -------------------------------------------------------------------------------------

#[test]
fn each_shape_direction_changes_what_it_names() {
    let rig = rig();
    let zero = measure(&rig, &[0.0; NUM_BETAS]);
    let mm = |x: f32| x * 1000.0;
    for direction in ShapeDirection::ALL {
        let mut betas = [0.0; NUM_BETAS];
        betas[direction.beta_index()] = 1.0;
        let m = measure(&rig, &betas);
        let d_length = mm(m.hand_length - zero.hand_length);
        let d_width = mm(m.palm_width - zero.palm_width);
        let d_palm = mm(m.palm_length - zero.palm_length);
        let d_digits: Vec<f32> =
            m.digit_lengths.iter().zip(zero.digit_lengths).map(|(a, b)| mm(a - b)).collect();
        let d_radius = mm(m.finger_radius - zero.finger_radius);
        let d_thick = mm(m.palm_thickness - zero.palm_thickness);
        let what = format!("{direction:?}: Δ length {d_length} width {d_width} palm {d_palm} digits {d_digits:?} radius {d_radius} thickness {d_thick} (mm)");
        let still = |x: f32, tol: f32| x.abs() < tol;
        let ok = match direction {
            ShapeDirection::Size => {
                let ratio = m.hand_length / zero.hand_length;
                (1.055..1.065).contains(&ratio)
                    && (m.palm_width / zero.palm_width - 1.06).abs() < 0.01
                    && (m.finger_radius / zero.finger_radius - 1.06).abs() < 0.01
            }
            ShapeDirection::PalmWidth => d_width > 3.0 && still(d_length, 1.0) && still(d_palm, 1.0),
            ShapeDirection::PalmLength => d_palm > 3.0 && still(d_width, 1.0) && d_length > 3.0,
            ShapeDirection::FingerLength => {
                d_digits[1] > 4.0
                    && d_digits[..4].iter().all(|&d| d > 2.0)
                    && still(d_palm, 0.5)
                    && still(d_digits[4], 0.5)
            }
            ShapeDirection::FingerThickness => d_radius > 0.5 && still(d_length, 1.0) && still(d_palm, 0.5),
            ShapeDirection::ThumbLength => d_digits[4] > 4.0 && still(d_length, 0.5) && still(d_width, 0.5),
            ShapeDirection::IndexLength => {
                d_digits[0] > 3.0 && still(d_digits[1], 0.5) && still(d_digits[3], 0.5)
            }
            ShapeDirection::RingLength => {
                d_digits[3] > 3.0 && still(d_digits[1], 0.5) && still(d_digits[0], 0.5)
            }
            ShapeDirection::PinkyLength => {
                d_digits[2] > 3.0 && still(d_digits[1], 0.5) && still(d_digits[3], 0.5)
            }
            ShapeDirection::HandThickness => d_thick > 2.0 && still(d_width, 1.0) && still(d_length, 0.5),
        };
        assert!(ok, "{what}");
    }
}

// ---- poses -------------------------------------------------------------------------------------

/// In the fist (MCP 80°, PIP 100°, DIP 70°) every fingertip comes back to the palm: it lies over
/// the palm, on its palm side, within 1.5 cm of the palm's surface; and no vertex of a middle or
/// distal phalanx sinks more than 5 mm into the palm.
#[test]
fn a_fist_brings_the_fingertips_to_the_palm_without_passing_through_it() {
    let rig = rig();
    let fist = rig.forward(&[0.0; NUM_BETAS], &RigPose::Fist.hand_pose(), Vec3::ZERO).unwrap();
    let mesh = TriMesh::new("fist", fist.vertices_m.clone(), rig.faces().to_vec()).unwrap();
    // The palm: faces mostly on the wrist joint (they barely move in the fist).
    let palm: Vec<usize> = (0..mesh.faces.len())
        .filter(|&f| mesh.faces[f].iter().all(|&i| weight(&rig, i as usize, 0) > 0.5))
        .collect();
    for (k, first) in [1, 4, 7, 10].into_iter().enumerate() {
        let tip = fist.joints_m[NUM_JOINTS + k];
        let palm_y = palm_side_y(&mesh, &palm, tip.x, tip.z)
            .unwrap_or_else(|| panic!("fingertip {k} at {tip} is not over the palm"));
        assert!(tip.y < palm_y, "fingertip {k} at {tip} is inside the palm (palm side at y = {palm_y})");
        let gap = distance_to_surface(&mesh, &palm, tip);
        assert!(gap < 0.015, "fingertip {k} stays {gap} m from the palm");
        for i in 0..mesh.positions.len() {
            let on_far_phalanges = weight(&rig, i, first + 1) + weight(&rig, i, first + 2) > 0.5;
            let p = mesh.positions[i];
            if let (true, Some(palm_y)) = (on_far_phalanges, palm_side_y(&mesh, &palm, p.x, p.z)) {
                assert!(p.y - palm_y < 0.005, "finger {k}: vertex {i} is {} m inside the palm", p.y - palm_y);
            }
        }
    }
}

/// Linear blend skinning alone loses volume at bent joints; the pose correctives (fitted to
/// dual-quaternion skinning) must win back most of it in a fist, a good part at a single
/// knuckle, and must vanish at rest.
#[test]
fn pose_correctives_keep_the_volume_of_a_fist() {
    let rig = rig();
    let mut parts = rig.parts().clone();
    parts.posedirs.iter_mut().for_each(|x| *x = 0.0);
    let plain = HandRig::new(parts).unwrap();
    let rest = template(&rig).signed_volume();
    let volume = |r: &HandRig, pose: &HandPose| {
        let hand = r.forward(&[0.0; NUM_BETAS], pose, Vec3::ZERO).unwrap();
        TriMesh::new("posed", hand.vertices_m, r.faces().to_vec()).unwrap().signed_volume()
    };
    let fist = RigPose::Fist.hand_pose();
    let (lost_plain, lost_corrected) = (rest - volume(&plain, &fist), rest - volume(&rig, &fist));
    assert!(lost_plain > 0.02 * rest, "plain skinning loses only {lost_plain} m³ of {rest}");
    assert!(
        lost_corrected.abs() < 0.5 * lost_plain,
        "correctives: {lost_corrected} m³ lost, plain {lost_plain} m³"
    );
    // A single knuckle, the middle finger's PIP bent 90° about its flexion axis (+Z): dual
    // quaternions keep more of a lone hinge's volume than linear blending, not all of it.
    let bent = axis_angle_pose(&[(5, Vec3::Z * std::f32::consts::FRAC_PI_2)]);
    let (plain_pip, corrected_pip) = (rest - volume(&plain, &bent), rest - volume(&rig, &bent));
    assert!(
        plain_pip > 0.0 && corrected_pip.abs() < 0.7 * plain_pip,
        "PIP: corrected {corrected_pip}, plain {plain_pip} m³"
    );
    assert!((volume(&rig, &HandPose::identity()) - rest).abs() < 1e-6 * rest);
}

#[test]
fn the_left_hand_is_the_mirror_image_of_the_right() {
    let model = HandModel::new(rig());
    let (right, left) = (model.right(), model.left());
    let left_mesh = template(left);
    left_mesh.check_watertight().unwrap();
    let (vr, vl) = (template(right).signed_volume(), left_mesh.signed_volume());
    assert!(vl > 0.0 && (vl - vr).abs() < 1e-6 * vr, "left volume {vl}, right {vr}");
    let pose = RigPose::Point.hand_pose();
    let wrist = Vec3::new(0.1, 0.9, -0.2);
    let r = right.forward(&[0.5; NUM_BETAS], &pose, wrist).unwrap();
    let l = left.forward(&[0.5; NUM_BETAS], &pose.mirrored(), mirror_point(wrist)).unwrap();
    for (a, b) in r.vertices_m.iter().chain(&r.joints_m).zip(l.vertices_m.iter().chain(&l.joints_m)) {
        assert!(
            (mirror_point(*a) - *b).length() < 1e-6,
            "{a} mirrors to {}, left gives {b}",
            mirror_point(*a)
        );
    }
}

/// The shipped rig through `shaders/skinning.wgsl`: every named pose, both hands, shaped, matches
/// the CPU forward. Tolerances as in `tests/hand_gpu.rs`: the backends sum in different orders,
/// a few f32 ulps on positions of ~0.2 m.
#[test]
fn the_gpu_skins_the_rig_as_the_cpu_does() {
    let Some(gpu) = common::gpu() else { return };
    let model = HandModel::new(rig());
    let tracks = vec![
        HandTrack { side: Side::Right, betas: std::array::from_fn(|k| 0.5 - 0.1 * k as f32) },
        HandTrack { side: Side::Left, betas: [0.0; NUM_BETAS] },
    ];
    let poses: Vec<f32> = RigPose::ALL
        .iter()
        .flat_map(|p| {
            let right = p.hand_pose();
            [right.to_rot6d(), right.mirrored().to_rot6d()]
        })
        .flatten()
        .collect();
    let frames = RigPose::ALL.len();
    let wrists: Vec<f32> =
        (0..frames * 2).flat_map(|i| [0.3 * (i % 2) as f32 - 0.15, 1.0, 0.1 * i as f32]).collect();
    let batch = HandBatch::new(
        tracks,
        HostTensor::new(&[frames, 2, 96], poses).unwrap(),
        HostTensor::new(&[frames, 2, 3], wrists).unwrap(),
    )
    .unwrap();
    let want = model.forward(&batch).unwrap();
    let got = GpuHandModel::new(gpu, &model).unwrap().forward_batch(&batch).unwrap();
    common::assert_close("vertices", &got.vertices_m, &want.vertices_m, 2e-6, 1e-6);
    common::assert_close("joints", &got.joints_m, &want.joints_m, 2e-6, 1e-6);
}

#[test]
fn the_contact_sheet_shows_six_hands() {
    let sheet = rig_contact_sheet(&HandModel::new(rig())).unwrap();
    assert_eq!((sheet.width, sheet.height % 2), (3 * 360, 0));
    // Each tile's centre region holds skin, not background.
    let tile_h = sheet.height / 2;
    for t in 0..6 {
        let (x0, y0) = ((t % 3) * 360, (t / 3) * tile_h);
        let skin = (0..60u32 * 60)
            .filter(|&k| {
                let [r, g, b] = sheet.pixel(x0 + 150 + k % 60, y0 + 120 + k / 60);
                r > g + 20 && g > b
            })
            .count();
        assert!(skin > 200, "tile {t} shows {skin} skin pixels in its centre");
    }
}
