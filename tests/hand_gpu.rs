//! The GPU hand forward (`shaders/skinning.wgsl`) against the CPU reference, over frames × hands
//! with both sides, random shapes, raw (non-orthonormal and degenerate) rot6d poses and wrists
//! far from the origin; device-resident reuse of the uploaded shapes; and bad input. Runs on
//! whatever adapter `GpuBackend::headless` finds (Mesa's lavapipe in CI).

mod common;

use common::synthetic_hand::{synthetic_parts, VERTICES};
use common::{assert_close, gpu, rand_tensor};
use duethoi::hand::{GpuHandModel, HandBatch, HandModel, HandRig, HandTrack, Side, NUM_BETAS};
use duethoi::{Backend, Error, HostTensor};

/// Positions reach ~1.5 m (wrists up to a metre out plus the hand); f32 rounds them to ~1e-7 m
/// per operation, and the two backends order the sums of forward kinematics (3 levels), 135
/// pose correctives and 16 blended matrices differently, so they differ by a few ulps: 2 µm plus
/// 1e-6 relative covers that with margin, while a wrong index or sign moves points by millimetres.
const ATOL_M: f32 = 2e-6;
const RTOL: f32 = 1e-6;

fn model() -> HandModel {
    HandModel::new(HandRig::new(synthetic_parts(21, true)).unwrap())
}

fn tracks() -> Vec<HandTrack> {
    let betas = |seed: u64| -> [f32; NUM_BETAS] {
        std::array::from_fn(|k| duethoi::rng::normal(seed, 0, k as u64) * 1.5)
    };
    vec![
        HandTrack { side: Side::Left, betas: betas(1) },
        HandTrack { side: Side::Right, betas: betas(2) },
        HandTrack { side: Side::Left, betas: [0.0; NUM_BETAS] },
    ]
}

/// Raw rot6d numbers with two degenerate joints: all zeros (an absent hand's slot) and two
/// exactly parallel columns, which both backends decode through the same fallbacks.
fn batch(frames: usize, seed: u64) -> HandBatch {
    let hands = tracks().len();
    let mut pose = rand_tensor(&[frames, hands, 96], seed, 1.0);
    if frames > 0 {
        let data = pose.data_mut();
        data[6..12].fill(0.0);
        data[12..18].copy_from_slice(&[0.0, 0.0, 2.0, 0.0, 0.0, -3.0]);
    }
    let mut wrist = rand_tensor(&[frames, hands, 3], seed + 1, 1.0);
    wrist.data_mut().chunks_mut(3).for_each(|w| w[1] += 0.5);
    HandBatch::new(tracks(), pose, wrist).unwrap()
}

#[test]
fn gpu_hand_forward_matches_cpu_for_both_sides() {
    let Some(gpu) = gpu() else { return };
    let model = model();
    let device_model = GpuHandModel::new(gpu, &model).unwrap();
    for (frames, seed) in [(1, 10), (7, 20), (30, 30)] {
        let batch = batch(frames, seed);
        let want = model.forward(&batch).unwrap();
        let got = device_model.forward_batch(&batch).unwrap();
        assert_close(&format!("{frames} frames: vertices"), &got.vertices_m, &want.vertices_m, ATOL_M, RTOL);
        assert_close(&format!("{frames} frames: joints"), &got.joints_m, &want.joints_m, ATOL_M, RTOL);
    }
}

#[test]
fn gpu_hand_shapes_stay_on_the_device_across_forwards() {
    let Some(gpu) = gpu() else { return };
    let model = model();
    let device_model = GpuHandModel::new(gpu, &model).unwrap();
    let shapes = device_model.shapes(&tracks()).unwrap();
    assert_eq!(shapes.tracks(), tracks().as_slice());
    for seed in [40, 50] {
        let batch = batch(4, seed);
        let pose = gpu.upload(batch.pose_rot6d()).unwrap();
        // A pose that is itself a device op's output, as a model's would be.
        let pose = gpu.add(&pose, &gpu.upload(&HostTensor::zeros(&[96])).unwrap()).unwrap();
        let wrist = gpu.upload(batch.wrist_m()).unwrap();
        let out = device_model.forward(&shapes, &pose, &wrist).unwrap();
        assert_eq!(out.vertices_m.shape(), [4, 3, VERTICES, 3]);
        let want = model.forward(&batch).unwrap();
        assert_close("vertices", &gpu.to_host(&out.vertices_m).unwrap(), &want.vertices_m, ATOL_M, RTOL);
        assert_close("joints", &gpu.to_host(&out.joints_m).unwrap(), &want.joints_m, ATOL_M, RTOL);
    }
    // No frames: empty outputs, no dispatch.
    let empty = device_model.forward_batch(&batch(0, 60)).unwrap();
    assert_eq!(empty.joints_m.shape(), [0, 3, 21, 3]);
}

#[test]
fn gpu_hand_forward_refuses_mismatched_inputs() {
    let Some(gpu) = gpu() else { return };
    let device_model = GpuHandModel::new(gpu, &model()).unwrap();
    let shapes = device_model.shapes(&tracks()).unwrap();
    let pose = gpu.upload(&HostTensor::zeros(&[2, 3, 96])).unwrap();
    let wrist = gpu.upload(&HostTensor::zeros(&[2, 3, 3])).unwrap();
    let two_hands = gpu.upload(&HostTensor::zeros(&[2, 2, 96])).unwrap();
    let err = device_model.forward(&shapes, &two_hands, &wrist).unwrap_err();
    assert!(matches!(err, Error::Shape { .. }) && err.to_string().contains("pose_rot6d"), "{err}");
    let flat_wrist = gpu.upload(&HostTensor::zeros(&[6, 3])).unwrap();
    assert!(matches!(device_model.forward(&shapes, &pose, &flat_wrist), Err(Error::Shape { .. })));
    assert!(device_model.shapes(&[]).is_err());
    let nan = HandTrack { side: Side::Right, betas: [f32::NAN; NUM_BETAS] };
    assert!(device_model.shapes(&[nan]).is_err());

    // Shapes made for another rig (another vertex count) are refused.
    let mut smaller = synthetic_parts(3, true);
    let keep = smaller.v_template.len() - 23;
    smaller.v_template.truncate(keep);
    smaller.shapedirs.truncate(keep * 30);
    smaller.posedirs.truncate(keep * 405);
    smaller.weights.truncate(keep * 16);
    smaller.j_regressor = smaller.j_regressor.chunks(VERTICES).flat_map(|row| row[..keep].to_vec()).collect();
    smaller.faces.retain(|f| f.iter().all(|&i| (i as usize) < keep));
    smaller.tip_vertex_ids[4] = 0;
    let other = GpuHandModel::new(gpu, &HandModel::new(HandRig::new(smaller).unwrap())).unwrap();
    let other_shapes = other.shapes(&tracks()).unwrap();
    let err = device_model.forward(&other_shapes, &pose, &wrist).unwrap_err();
    assert!(err.to_string().contains("vertices"), "{err}");
}
