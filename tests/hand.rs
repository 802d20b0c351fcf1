//! The hand layer on the CPU: forward kinematics against hand-computed cases, pose correctives and
//! shape blend against their formulas, left hands as mirror images of right ones (both the
//! mirrored rig and the canonical right-space path), the hand format's round trip, its
//! validation errors, and the converter's committed fixture.

mod common;

use common::TempDir;

use std::collections::BTreeMap;
use std::f32::consts::FRAC_PI_2;
use std::fs;
use std::path::Path;

use common::synthetic_hand::{end_cap, joint_positions, ring_start, synthetic_parts, RING, VERTICES};
use duethoi::geometry::mirror::{mirror_axis_angle, mirror_point};
use duethoi::geometry::rotation::axis_angle_to_matrix;
use duethoi::hand::{
    HandBatch, HandModel, HandPose, HandRig, HandTrack, PosedHand, Side, HAND_FORMAT, MANO_PARENTS,
    NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES,
};
use duethoi::weights::Dtype;
use duethoi::{Error, HostTensor};
use glam::{Mat3, Vec3};
use safetensors::tensor::TensorView;
use safetensors::SafeTensors;
use serde_json::Value;

/// f32 positions of ~0.1 m through a few matrix products round to ~1e-8 m; 1 µm is far below any
/// logic error (which moves points by millimetres) and far above rounding.
const TOL_M: f32 = 1e-6;

fn rig(correctives: bool) -> HandRig {
    HandRig::new(synthetic_parts(11, correctives)).unwrap()
}

/// A pose from raw random rot6d numbers (not orthonormal, as a network emits them).
fn random_pose(seed: u64, i: u64) -> HandPose {
    let raw: Vec<f32> = (0..96).map(|k| duethoi::rng::normal(seed, i, k)).collect();
    HandPose::from_rot6d(&raw).unwrap()
}

fn random_betas(seed: u64, i: u64) -> [f32; NUM_BETAS] {
    std::array::from_fn(|k| duethoi::rng::normal(seed, 100 + i, k as u64))
}

fn random_wrist(seed: u64, i: u64) -> Vec3 {
    Vec3::new(duethoi::rng::normal(seed, 200 + i, 0), 1.0, duethoi::rng::normal(seed, 200 + i, 1)) * 0.5
}

fn pose_with(rotations: &[(usize, Mat3)]) -> HandPose {
    let mut all = [Mat3::IDENTITY; NUM_JOINTS];
    for &(j, r) in rotations {
        all[j] = r;
    }
    HandPose::from_matrices(all).unwrap()
}

fn assert_points(what: &str, got: &[Vec3], want: &[Vec3], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((*g - *w).length() <= tol, "{what}: point {i}: got {g}, want {w} (tolerance {tol} m)");
    }
}

fn mirrored(points: &[Vec3]) -> Vec<Vec3> {
    points.iter().map(|&p| mirror_point(p)).collect()
}

// ---- forward kinematics and skinning --------------------------------------------------------

#[test]
fn zero_pose_and_zero_betas_give_the_template_and_regressed_joints() {
    let rig = rig(true);
    let rest = joint_positions();
    let shaped = rig.shaped(&[0.0; NUM_BETAS]).unwrap();
    assert_points("regressed joints", shaped.rest_joints_m(), &rest, TOL_M);

    // Wrist at its rest position: the template itself, correctives vanish with R = I.
    let hand = rig.forward(&[0.0; NUM_BETAS], &HandPose::identity(), shaped.rest_joints_m()[0]).unwrap();
    assert_points("vertices", &hand.vertices_m, &rig.parts().v_template, TOL_M);
    assert_points("joints", &hand.joints_m[..16], &rest, TOL_M);
    let tips: Vec<Vec3> = [3, 6, 9, 12, 15].iter().map(|&j| rig.parts().v_template[end_cap(j)]).collect();
    assert_points("fingertips", &hand.joints_m[16..], &tips, TOL_M);

    // T moves everything rigidly and puts joint 0 on T.
    let t = Vec3::new(0.3, 1.1, -0.25);
    let moved = rig.forward(&[0.0; NUM_BETAS], &HandPose::identity(), t).unwrap();
    let shift = t - shaped.rest_joints_m()[0];
    let want: Vec<Vec3> = rig.parts().v_template.iter().map(|&v| v + shift).collect();
    assert_points("translated vertices", &moved.vertices_m, &want, TOL_M);
    assert!((moved.joints_m[0] - t).length() <= TOL_M);
}

#[test]
fn a_finger_joint_rotated_90_degrees_swings_its_children_about_it() {
    let rig = rig(false);
    // Index MCP (joint 1) at (0.085, 0, 0.025); its bones point along +x, 0.035 m and 0.024 m.
    // 90° about +y takes +x to −z, so the children land straight "behind" it in z.
    let pose = pose_with(&[(1, axis_angle_to_matrix(Vec3::Y * FRAC_PI_2))]);
    let hand = rig.forward(&[0.0; NUM_BETAS], &pose, Vec3::ZERO).unwrap();
    let want_index =
        [Vec3::new(0.085, 0.0, 0.025), Vec3::new(0.085, 0.0, -0.010), Vec3::new(0.085, 0.0, -0.034)];
    assert_points("index joints", &hand.joints_m[1..4], &want_index, TOL_M);
    // Every other joint stays put.
    let rest = joint_positions();
    for j in (0..16).filter(|j| !(2..4).contains(j)) {
        assert!((hand.joints_m[j] - rest[j]).length() <= TOL_M, "joint {j} moved to {}", hand.joints_m[j]);
    }
    // The middle ring of bone 2 is skinned rigidly to joint 2: it turns about joint 1 as well.
    let r = axis_angle_to_matrix(Vec3::Y * FRAC_PI_2);
    let pivot = rest[1];
    for v in ring_start(2, 1)..ring_start(2, 1) + RING {
        let want = pivot + r * (rig.parts().v_template[v] - pivot);
        assert!((hand.vertices_m[v] - want).length() <= TOL_M, "vertex {v}");
    }
    // The fingertip (end cap of bone 3) follows: 0.02 m beyond joint 3 along the bone.
    assert!((hand.joints_m[16] - Vec3::new(0.085, 0.0, -0.054)).length() <= TOL_M, "{}", hand.joints_m[16]);
}

#[test]
fn rotations_compose_down_the_tree_in_parent_frames() {
    let rig = rig(false);
    let rest = joint_positions();
    let (r1, r2) = (axis_angle_to_matrix(Vec3::Y * FRAC_PI_2), axis_angle_to_matrix(Vec3::Z * 0.7));
    let pose = pose_with(&[(1, r1), (2, r2)]);
    let hand = rig.forward(&[0.0; NUM_BETAS], &pose, Vec3::ZERO).unwrap();
    let j2 = rest[1] + r1 * (rest[2] - rest[1]);
    let j3 = j2 + r1 * r2 * (rest[3] - rest[2]);
    assert!((hand.joints_m[2] - j2).length() <= TOL_M);
    assert!((hand.joints_m[3] - j3).length() <= TOL_M, "{} vs {j3}", hand.joints_m[3]);
}

#[test]
fn the_global_orient_turns_the_whole_hand_about_the_wrist_placed_at_t() {
    let rig = rig(false);
    let r0 = axis_angle_to_matrix(Vec3::new(0.2, -1.0, 0.4).normalize() * 1.9);
    let t = Vec3::new(-0.4, 0.9, 0.3);
    let hand = rig.forward(&[0.0; NUM_BETAS], &pose_with(&[(0, r0)]), t).unwrap();
    let j0 = rig.shaped(&[0.0; NUM_BETAS]).unwrap().rest_joints_m()[0];
    let want: Vec<Vec3> = rig.parts().v_template.iter().map(|&v| t + r0 * (v - j0)).collect();
    assert_points("vertices", &hand.vertices_m, &want, TOL_M);
    assert!((hand.joints_m[0] - t).length() <= TOL_M);
}

#[test]
fn pose_correctives_add_posedirs_times_r_minus_identity() {
    let rig = rig(true);
    // Rotating joint 5 (middle PIP) leaves the palm rigid on the wrist, so a palm vertex moves
    // only by its correctives: Σ_k posedirs[v, c, k] · (R_5 − I)[row, col], k = 9·4 + 3·row + col.
    let r5 = axis_angle_to_matrix(Vec3::new(0.3, 0.5, -0.8) * 1.2);
    let hand = rig.forward(&[0.0; NUM_BETAS], &pose_with(&[(5, r5)]), Vec3::ZERO).unwrap();
    let p = rig.parts();
    for v in [0, 3, ring_start(0, 1) + 2, ring_start(0, 2) + 6] {
        let mut want = p.v_template[v].as_dvec3();
        for c in 0..3 {
            for row in 0..3 {
                for col in 0..3 {
                    let k = 9 * 4 + 3 * row + col;
                    let feature = f64::from(r5.col(col)[row]) - if row == col { 1.0 } else { 0.0 };
                    want[c] += f64::from(p.posedirs[(v * 3 + c) * NUM_POSE_FEATURES + k]) * feature;
                }
            }
        }
        assert!((hand.vertices_m[v].as_dvec3() - want).length() <= f64::from(TOL_M), "vertex {v}");
        assert!(
            (hand.vertices_m[v] - p.v_template[v]).length() > 1e-5,
            "the correctives should move vertex {v}"
        );
    }
}

#[test]
fn the_shape_blend_moves_vertices_and_the_regressed_joints() {
    let rig = rig(true);
    let betas = random_betas(3, 0);
    let shaped = rig.shaped(&betas).unwrap();
    let p = rig.parts();
    let mut blended = Vec::with_capacity(VERTICES);
    for v in 0..VERTICES {
        let mut x = p.v_template[v].as_dvec3();
        for c in 0..3 {
            for (k, b) in betas.iter().enumerate() {
                x[c] += f64::from(p.shapedirs[(v * 3 + c) * NUM_BETAS + k]) * f64::from(*b);
            }
        }
        blended.push(x.as_vec3());
    }
    assert_points("shaped vertices", shaped.vertices_m(), &blended, TOL_M);
    let joints: Vec<Vec3> =
        (0..16).map(|j| (0..VERTICES).map(|v| p.j_regressor[j * VERTICES + v] * blended[v]).sum()).collect();
    assert_points("shaped joints", shaped.rest_joints_m(), &joints, TOL_M);
    let rest = rig.shaped(&[0.0; NUM_BETAS]).unwrap();
    assert!((shaped.rest_joints_m()[3] - rest.rest_joints_m()[3]).length() > 1e-3, "β should move joints");
}

// ---- left hands ------------------------------------------------------------------------------

#[test]
fn a_left_hand_is_the_mirror_image_of_the_right_hand_for_mirrored_poses() {
    let model = HandModel::new(rig(true));
    assert_eq!(model.left().side(), Side::Left);
    for i in 0..8 {
        let (betas, pose, wrist) = (random_betas(5, i), random_pose(5, i), random_wrist(5, i));
        let right = model.right().forward(&betas, &pose, wrist).unwrap();
        let left = model.left().forward(&betas, &pose.mirrored(), mirror_point(wrist)).unwrap();
        assert_points("left vertices", &left.vertices_m, &mirrored(&right.vertices_m), TOL_M);
        assert_points("left joints", &left.joints_m, &mirrored(&right.joints_m), TOL_M);
    }
}

#[test]
fn the_batched_forward_runs_left_hands_through_the_right_rig_mirrored() {
    let model = HandModel::new(rig(true));
    let tracks = vec![
        HandTrack { side: Side::Left, betas: random_betas(6, 0) },
        HandTrack { side: Side::Right, betas: random_betas(6, 1) },
    ];
    let frames = 3;
    let mut poses = Vec::new();
    let mut wrists = Vec::new();
    for i in 0..(frames * 2) as u64 {
        poses.push(random_pose(6, i));
        wrists.push(random_wrist(6, i));
    }
    let batch = HandBatch::new(
        tracks.clone(),
        HostTensor::new(&[frames, 2, 96], poses.iter().flat_map(|p| p.to_rot6d()).collect()).unwrap(),
        HostTensor::new(&[frames, 2, 3], wrists.iter().flat_map(|w| w.to_array()).collect()).unwrap(),
    )
    .unwrap();
    let out = model.forward(&batch).unwrap();
    assert_eq!(out.vertices_m.shape(), [frames, 2, VERTICES, 3]);
    assert_eq!(out.joints_m.shape(), [frames, 2, 21, 3]);
    for i in 0..frames * 2 {
        let track = tracks[i % 2];
        // Each (frame, hand) equals that side's rig skinned directly.
        let direct: PosedHand = model.rig(track.side).forward(&track.betas, &poses[i], wrists[i]).unwrap();
        let vertices: Vec<Vec3> = out.vertices_m.data()[i * VERTICES * 3..(i + 1) * VERTICES * 3]
            .chunks(3)
            .map(Vec3::from_slice)
            .collect();
        let joints: Vec<Vec3> =
            out.joints_m.data()[i * 63..(i + 1) * 63].chunks(3).map(Vec3::from_slice).collect();
        assert_points(&format!("instance {i} vertices"), &vertices, &direct.vertices_m, TOL_M);
        assert_points(&format!("instance {i} joints"), &joints, &direct.joints_m, TOL_M);
        assert!((joints[0] - wrists[i]).length() <= TOL_M, "joint 0 sits on T");
    }
}

#[test]
fn the_left_rig_keeps_its_normals_outward_and_mirrors_back_exactly() {
    let model = HandModel::new(rig(true));
    let (right, left) = (model.right().template_mesh(), model.left().template_mesh());
    right.check_watertight().unwrap();
    left.check_watertight().unwrap();
    assert!(right.signed_volume() > 0.0, "outward faces enclose a positive volume");
    assert!((left.signed_volume() - right.signed_volume()).abs() < 1e-9);
    for f in 0..right.faces.len() {
        let (r, l) = (right.face_normal(f), left.face_normal(f));
        assert!((l - mirror_point(r)).length() < 1e-5, "face {f}: {l} vs mirrored {r}");
    }
    assert_eq!(model.left().mirrored(), *model.right(), "mirroring twice is the identity");
    assert_eq!(model.left().tip_vertex_ids(), model.right().tip_vertex_ids());
}

#[test]
fn a_left_rig_loads_into_the_canonical_right_rig() {
    let right = rig(true);
    let model = HandModel::new(right.mirrored());
    assert_eq!(*model.right(), right);
    assert_eq!(*model.left(), right.mirrored());
}

#[test]
fn the_pose_pca_mirrors_per_joint() {
    let model = HandModel::new(rig(true));
    let coefficients = [0.5, -1.0, 0.25, 2.0];
    let right = model.right().finger_pose_from_pca(&coefficients).unwrap();
    let left = model.left().finger_pose_from_pca(&coefficients).unwrap();
    let pca = model.right().parts().pose_pca.as_ref().unwrap();
    for j in 0..15 {
        let mut want = Vec3::from_slice(&pca.mean[3 * j..3 * j + 3]);
        for (i, c) in coefficients.iter().enumerate() {
            want += *c * Vec3::from_slice(&pca.components[45 * i + 3 * j..45 * i + 3 * j + 3]);
        }
        assert!((right[j] - want).length() < 1e-6, "joint {}", j + 1);
        assert!((left[j] - mirror_axis_angle(want)).length() < 1e-6, "left joint {}", j + 1);
    }
    assert!(model.right().finger_pose_from_pca(&[0.0; 46]).is_err());
    assert!(model.right().finger_pose_from_pca(&[f32::NAN]).is_err());
    let mut bare = synthetic_parts(1, true);
    bare.pose_pca = None;
    let err = HandRig::new(bare).unwrap().finger_pose_from_pca(&[1.0]).unwrap_err();
    assert!(err.to_string().contains("no pose PCA"), "{err}");
}

// ---- inputs ----------------------------------------------------------------------------------

#[test]
fn bad_poses_batches_and_shapes_are_refused() {
    let scaled = Mat3::from_diagonal(Vec3::splat(1.1));
    let mut rotations = [Mat3::IDENTITY; NUM_JOINTS];
    rotations[4] = scaled;
    let err = HandPose::from_matrices(rotations).unwrap_err();
    assert!(err.to_string().contains("joint 4"), "{err}");
    rotations[4] = Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0));
    assert!(HandPose::from_matrices(rotations).is_err(), "a reflection is not a rotation");
    assert!(HandPose::from_rot6d(&[1.0; 95]).is_err());
    let mut nan = HandPose::identity().to_rot6d();
    nan[40] = f32::NAN;
    assert!(HandPose::from_rot6d(&nan).unwrap_err().to_string().contains("element 40"));
    assert!(HandPose::from_axis_angle(&[Vec3::new(0.0, f32::INFINITY, 0.0); 16]).is_err());

    let track = HandTrack { side: Side::Right, betas: [0.0; NUM_BETAS] };
    let pose = |frames| HostTensor::zeros(&[frames, 1, 96]);
    let wrist = |frames| HostTensor::zeros(&[frames, 1, 3]);
    let err = HandBatch::new(vec![track], pose(2), wrist(3)).unwrap_err();
    assert!(matches!(err, Error::Shape { .. }) && err.to_string().contains("wrist_m"), "{err}");
    assert!(matches!(HandBatch::new(vec![], pose(2), wrist(2)), Err(Error::InvalidArgument { .. })));
    let mut bad_wrist = wrist(2);
    bad_wrist.data_mut()[4] = f32::NAN;
    let err = HandBatch::new(vec![track], pose(2), bad_wrist).unwrap_err();
    assert!(err.to_string().contains("wrist_m[frame 1, hand 0, 1]"), "{err}");
    let nan_betas = HandTrack { side: Side::Left, betas: [f32::NAN; NUM_BETAS] };
    assert!(HandBatch::new(vec![nan_betas], pose(1), wrist(1)).unwrap_err().to_string().contains("hand 0"));

    let rig = rig(true);
    let mut small = synthetic_parts(2, true);
    small.v_template.truncate(100);
    assert!(HandRig::new(small).is_err());
    assert!(rig.shaped(&[f32::NAN; NUM_BETAS]).is_err());
    let shaped = rig.shaped(&[0.0; NUM_BETAS]).unwrap();
    assert!(rig.pose(&shaped, &HandPose::identity(), Vec3::NAN).is_err());

    // An empty batch (no frames) is valid and gives empty outputs.
    let out = HandModel::new(rig).forward(&HandBatch::new(vec![track], pose(0), wrist(0)).unwrap()).unwrap();
    assert_eq!(out.vertices_m.shape(), [0, 1, VERTICES, 3]);
}

#[test]
fn hand_rig_new_lists_every_problem() {
    let mut parts = synthetic_parts(1, true);
    parts.weights[5 * 16] += 0.3;
    parts.faces[3][2] = VERTICES as u32;
    parts.tip_vertex_ids[4] = 9999;
    parts.shapedirs[7] = f32::NAN;
    let message = HandRig::new(parts).unwrap_err().to_string();
    for needle in ["vertex 5", "face 3", "fingertip 4", "`shapedirs` has 1 NaN/Inf"] {
        assert!(message.contains(needle), "{needle:?} not in {message}");
    }
}

// ---- the hand format -------------------------------------------------------------------------

/// A safetensors file's tensors (dtype, shape, bytes) and config, to edit and write back.
struct RawFile {
    tensors: BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>,
    config: Value,
}

impl RawFile {
    fn read(path: &Path) -> Self {
        let bytes = fs::read(path).unwrap();
        let (_, metadata) = SafeTensors::read_metadata(&bytes).unwrap();
        let config = serde_json::from_str(&metadata.metadata().as_ref().unwrap()["config"]).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(name, view)| (name, (view.dtype(), view.shape().to_vec(), view.data().to_vec())))
            .collect();
        Self { tensors, config }
    }

    fn write(&self, path: &Path) {
        let views: Vec<_> = self
            .tensors
            .iter()
            .map(|(name, (dtype, shape, bytes))| {
                (name.as_str(), TensorView::new(*dtype, shape.clone(), bytes).unwrap())
            })
            .collect();
        let metadata = std::collections::HashMap::from([("config".to_owned(), self.config.to_string())]);
        fs::write(path, safetensors::serialize(views, Some(metadata)).unwrap()).unwrap();
    }

    fn set_i64(&mut self, name: &str, shape: &[usize], values: &[i64]) {
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensors.insert(name.to_owned(), (Dtype::I64, shape.to_vec(), bytes));
    }

    fn f32_values(&self, name: &str) -> Vec<f32> {
        self.tensors[name].2.chunks(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
    }

    fn set_f32(&mut self, name: &str, values: &[f32]) {
        self.tensors.get_mut(name).unwrap().2 = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    }
}

/// Saves the synthetic rig, applies `edit` to the raw file, and returns the load error's message.
fn load_error_after(test: &str, edit: impl FnOnce(&mut RawFile)) -> (Error, String) {
    let dir = TempDir::new("hand", test);
    let path = dir.file("hand.safetensors");
    rig(true).save(&path).unwrap();
    let mut raw = RawFile::read(&path);
    edit(&mut raw);
    raw.write(&path);
    let err = HandModel::load(&path).expect_err("the edited file must not load");
    let message = err.to_string();
    assert!(message.contains(&path.display().to_string()), "the error names the file: {message}");
    (err, message)
}

#[test]
fn a_rig_round_trips_through_the_hand_format() {
    let dir = TempDir::new("hand", "round-trip");
    let path = dir.file("hand.safetensors");
    let original = rig(true);
    original.save(&path).unwrap();
    let loaded = HandRig::load(&path).unwrap();
    assert_eq!(loaded, original);

    let raw = RawFile::read(&path);
    assert_eq!(raw.config["format"], HAND_FORMAT);
    assert_eq!(raw.config["side"], "right");
    assert_eq!(raw.config["translation"], "wrist_joint");
    assert_eq!(raw.tensors["kintree_parents"].0, Dtype::I64);
    assert_eq!(raw.tensors["posedirs"].1, [VERTICES, 3, 135]);

    // Integer tensors may also be I32; a left file loads mirrored into the canonical right rig.
    let left_path = dir.file("left.safetensors");
    original.mirrored().save(&left_path).unwrap();
    let mut raw = RawFile::read(&left_path);
    let (_, shape, bytes) = raw.tensors["faces"].clone();
    let as_i32 = bytes
        .chunks(8)
        .flat_map(|b| (i64::from_le_bytes(b.try_into().unwrap()) as i32).to_le_bytes())
        .collect();
    raw.tensors.insert("faces".to_owned(), (Dtype::I32, shape, as_i32));
    raw.write(&left_path);
    let model = HandModel::load(&left_path).unwrap();
    assert_eq!(*model.right(), original);
}

#[test]
fn wrong_parents_are_refused() {
    let (err, message) = load_error_after("parents", |raw| {
        let mut parents = MANO_PARENTS.map(i64::from);
        parents[15] = 13;
        raw.set_i64("kintree_parents", &[16], &parents);
    });
    assert!(matches!(err, Error::WeightMismatch { .. }), "{err:?}");
    assert!(message.contains("`kintree_parents`") && message.contains("MANO's tree"), "{message}");
}

#[test]
fn weights_that_do_not_sum_to_one_are_refused() {
    let (_, message) = load_error_after("weights", |raw| {
        let mut w = raw.f32_values("weights");
        w[17 * 16..18 * 16].iter_mut().for_each(|x| *x *= 0.9);
        raw.set_f32("weights", &w);
    });
    assert!(
        message.contains("`weights`") && message.contains("vertex 17") && message.contains("0.9"),
        "{message}"
    );
}

#[test]
fn an_out_of_range_face_or_tip_index_is_refused() {
    let (_, message) = load_error_after("faces", |raw| {
        let (_, shape, bytes) = raw.tensors["faces"].clone();
        let mut faces: Vec<i64> =
            bytes.chunks(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect();
        faces[7 * 3 + 1] = VERTICES as i64;
        faces[9] = -1;
        raw.set_i64("faces", &shape, &faces);
        raw.set_i64("tip_vertex_ids", &[5], &[1, 2, 3, 4, 1 << 40]);
    });
    assert!(message.contains("`faces`: 2 indices lie outside 0..368"), "{message}");
    assert!(message.contains("the first is element 9, -1"), "{message}");
    assert!(message.contains("`tip_vertex_ids`: 1 indices"), "{message}");
}

#[test]
fn missing_misshapen_and_mistyped_tensors_are_listed_together() {
    let (err, message) = load_error_after("missing", |raw| {
        raw.tensors.remove("posedirs");
        let (_, shape, bytes) = raw.tensors["tip_vertex_ids"].clone();
        let floats = bytes
            .chunks(8)
            .flat_map(|b| (i64::from_le_bytes(b.try_into().unwrap()) as f32).to_le_bytes())
            .collect();
        raw.tensors.insert("tip_vertex_ids".to_owned(), (Dtype::F32, shape, floats));
        let (dtype, _, bytes) = raw.tensors["J_regressor"].clone();
        raw.tensors.insert("J_regressor".to_owned(), (dtype, vec![VERTICES, 16], bytes));
        raw.tensors.remove("hands_mean");
    });
    let Error::WeightMismatch { problems, .. } = &err else { panic!("{err:?}") };
    assert_eq!(problems.len(), 3, "{problems:#?}");
    assert!(message.contains("missing: `posedirs`"), "{message}");
    assert!(message.contains("`tip_vertex_ids` is F32"), "{message}");
    assert!(message.contains("`J_regressor` expected shape [16, 368], found [368, 16]"), "{message}");
    // The half-present PCA is a value rule, checked once the tensors themselves are sound.
    let (_, message) = load_error_after("half-pca", |raw| {
        raw.tensors.remove("hands_mean");
    });
    assert!(message.contains("`hands_components` is present but `hands_mean` is missing"), "{message}");
}

#[test]
fn a_missing_template_or_non_finite_values_are_refused() {
    let (_, message) = load_error_after("template", |raw| {
        raw.tensors.remove("v_template");
    });
    assert!(message.contains("missing: `v_template`"), "{message}");
    let (_, message) = load_error_after("nan", |raw| {
        let mut p = raw.f32_values("posedirs");
        p[100] = f32::NAN;
        p[200] = f32::INFINITY;
        raw.set_f32("posedirs", &p);
    });
    assert!(message.contains("`posedirs` has 2 NaN/Inf"), "{message}");
}

#[test]
fn a_config_that_is_not_a_hand_config_is_refused() {
    let (err, message) = load_error_after("format", |raw| raw.config["format"] = "duethoi.hand/2".into());
    assert!(matches!(err, Error::Config { .. }) && message.contains("duethoi.hand/2"), "{message}");
    let (err, message) =
        load_error_after("translation", |raw| raw.config["translation"] = "mano_transl".into());
    assert!(matches!(err, Error::Config { .. }) && message.contains("mano_transl"), "{message}");
    let (err, _) = load_error_after("side", |raw| raw.config["side"] = "both".into());
    assert!(matches!(err, Error::Config { .. }), "{err:?}");
}

// ---- the converter's fixture -----------------------------------------------------------------

/// `tests/fixtures/mano_synthetic_right.safetensors` is what `tools/mano_to_duethoi.py` writes
/// for the tiny synthetic MANO pickle of `tools/test_mano_to_duethoi.py` (`fixture_model`); the
/// values below are that model's formulas, evaluated in f64 and rounded to f32 as the converter
/// does, so they must match exactly.
#[test]
fn the_converter_fixture_loads_with_the_values_it_was_made_from() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/mano_synthetic_right.safetensors");
    let model = HandModel::load(path).unwrap();
    let p = model.right().parts();
    assert_eq!((p.side, p.name.as_str()), (Side::Right, "synthetic-mano"));
    assert!(p.source.contains("mano_to_duethoi.py") && p.source.contains("licence"), "{}", p.source);
    let corners = [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]];
    let shift = [0.01, -0.005, 0.003];
    let want_template: Vec<Vec3> = corners
        .iter()
        .map(|c: &[f64; 3]| {
            Vec3::new((c[0] + shift[0]) as f32, (c[1] + shift[1]) as f32, (c[2] + shift[2]) as f32)
        })
        .collect();
    assert_eq!(p.v_template, want_template);
    for v in 0..4 {
        for c in 0..3 {
            for k in 0..NUM_BETAS {
                let factor = if c == 1 { 1.0 } else { -0.5 };
                let want = (1e-3 * (v + 1) as f64 * (k + 1) as f64 * factor) as f32;
                assert_eq!(p.shapedirs[(v * 3 + c) * NUM_BETAS + k], want, "shapedirs[{v}, {c}, {k}]");
            }
            for k in 0..NUM_POSE_FEATURES {
                let want = (1e-4 * ((((v * 3 + c) * 135 + k) % 13) as f64 - 6.0)) as f32;
                assert_eq!(p.posedirs[(v * 3 + c) * NUM_POSE_FEATURES + k], want, "posedirs[{v}, {c}, {k}]");
            }
        }
    }
    for j in 0..NUM_JOINTS {
        let mut row = [0.0f32; 4];
        row[j % 4] = 0.75;
        row[(j + 1) % 4] += 0.25;
        assert_eq!(&p.j_regressor[j * 4..j * 4 + 4], &row, "J_regressor row {j} (from the sparse CSC)");
    }
    for v in 0..4 {
        let mut row = [0.0f32; NUM_JOINTS];
        (row[v], row[v + 6], row[15]) = (0.5, 0.3, 0.2);
        assert_eq!(&p.weights[v * 16..v * 16 + 16], &row, "weights row {v}");
    }
    assert_eq!(p.faces, [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]);
    assert_eq!(p.tip_vertex_ids, [1, 2, 3, 0, 1]);
    assert_eq!(p.pose_pca, None);

    // At rest with the wrist on J_0 = 0.75·v0 + 0.25·v1 the forward returns the template.
    let j0 = 0.75 * want_template[0] + 0.25 * want_template[1];
    let hand = model.right().forward(&[0.0; NUM_BETAS], &HandPose::identity(), j0).unwrap();
    assert_points("fixture at rest", &hand.vertices_m, &want_template, TOL_M);
    assert!((hand.joints_m[16] - want_template[1]).length() <= TOL_M, "index fingertip is vertex 1");
}
