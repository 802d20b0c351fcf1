//! The hand forward as a backend op ([`HandOps`]): poses and wrists of frames × hands, already
//! on the backend (a model's output), to their joints and skinned vertices there. The CPU runs
//! [`HandModel::forward`] (`hand/forward.rs`); the GPU runs the skinning kernels of
//! `shaders/skinning.wgsl` through [`GpuHandModel`] (`hand/gpu.rs`, whose host code packs their
//! parameters and launches them), with nothing read back.

use super::forward::{HandBatch, HandTrack};
use super::gpu::GpuHandModel;
use super::rig::HandModel;
use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::{CpuBackend, CpuTensor};
use crate::backend::gpu::{GpuBackend, GpuTensor};
use crate::backend::Backend;
use crate::error::Result;

/// The hand forward's outputs on a backend (world space, metres).
#[derive(Clone, Debug)]
pub struct HandTensors<T> {
    /// `[frames, hands, 21, 3]`: 16 joints, then fingertips (index, middle, pinky, ring, thumb).
    pub joints_m: T,
    /// `[frames, hands, V, 3]` skinned vertices, for a renderer.
    pub vertices_m: T,
}

/// The hand forward on a backend.
pub trait HandOps: Backend {
    /// A hand rig resident on the backend.
    type HandRig: Send + Sync;

    /// Takes `model`'s rig once; every forward reuses it.
    fn upload_hand_rig(&self, model: &HandModel) -> Result<Self::HandRig>;

    /// The forward of `pose_rot6d: [frames, hands, 96]` and `wrist_m: [frames, hands, 3]` for the
    /// hands `tracks` (the columns, in order): the same as [`HandModel::forward`] up to f32
    /// rounding. Fails on shapes that disagree with `tracks`, and on the CPU on a non-finite
    /// input (the GPU does not check values: a non-finite input gives non-finite outputs for that
    /// hand and frame only).
    fn hand_forward(
        &self,
        rig: &Self::HandRig,
        tracks: &[HandTrack],
        pose_rot6d: &Self::Tensor,
        wrist_m: &Self::Tensor,
    ) -> Result<HandTensors<Self::Tensor>>;
}

impl HandOps for CpuBackend {
    type HandRig = HandModel;

    fn upload_hand_rig(&self, model: &HandModel) -> Result<HandModel> {
        Ok(model.clone())
    }

    fn hand_forward(
        &self,
        rig: &HandModel,
        tracks: &[HandTrack],
        pose_rot6d: &CpuTensor,
        wrist_m: &CpuTensor,
    ) -> Result<HandTensors<CpuTensor>> {
        let batch = HandBatch::new(tracks.to_vec(), self.to_host(pose_rot6d)?, self.to_host(wrist_m)?)?;
        let out = rig.forward(&batch)?;
        Ok(HandTensors { joints_m: self.upload(&out.joints_m)?, vertices_m: self.upload(&out.vertices_m)? })
    }
}

impl HandOps for GpuBackend {
    type HandRig = GpuHandModel;

    fn upload_hand_rig(&self, model: &HandModel) -> Result<GpuHandModel> {
        GpuHandModel::new(self, model)
    }

    fn hand_forward(
        &self,
        rig: &GpuHandModel,
        tracks: &[HandTrack],
        pose_rot6d: &GpuTensor,
        wrist_m: &GpuTensor,
    ) -> Result<HandTensors<GpuTensor>> {
        let shapes = rig.shapes(tracks)?;
        let out = rig.forward(&shapes, pose_rot6d, wrist_m)?;
        Ok(HandTensors { joints_m: out.joints_m, vertices_m: out.vertices_m })
    }
}

// ---------------------------------------------------------------------------------------------
// Cases

/// The forward of the procedural rig for `tracks` on poses `x[0]` and wrists `x[1]`.
struct ForwardCall {
    model: HandModel,
    tracks: Vec<HandTrack>,
}

impl OpCall for ForwardCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let rig = b.upload_hand_rig(&self.model)?;
        let out = b.hand_forward(&rig, &self.tracks, &x[0], &x[1])?;
        Ok(vec![out.joints_m, out.vertices_m])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    use super::rig::Side;
    let model = HandModel::new(super::procedural::procedural_right_rig().expect("the procedural rig builds"));
    let mut betas = [0.0; super::NUM_BETAS];
    betas[0] = 1.5;
    betas[3] = -0.7;
    let both = vec![
        HandTrack { side: Side::Left, betas },
        HandTrack { side: Side::Right, betas: [0.0; super::NUM_BETAS] },
    ];
    let right = vec![HandTrack { side: Side::Right, betas }];
    let mut cases = Vec::new();
    for (frames, tracks) in [(3usize, both.clone()), (1, right), (64, both)] {
        let hands = tracks.len();
        // Poses near the identity rot6d (columns (1,0,0), (0,1,0)) plus noise: valid rotations
        // of every joint, fingers bent either way.
        let mut pose = random(&[frames, hands, super::POSE_ROT6D_LEN], 500 + frames as u64, 0.4);
        for (i, v) in pose.data_mut().iter_mut().enumerate() {
            if i % 6 == 0 || i % 6 == 4 {
                *v += 1.0;
            }
        }
        let wrist = random(&[frames, hands, 3], 600 + frames as u64, 0.3);
        // FK, 135 correctives and 16 blended matrices summed in another order; positions up to
        // ~1.5 m (docs/engine.md).
        cases.push(
            OpCase::new(
                "hand",
                format!("hand_forward {frames} frames x {hands} hands"),
                vec![pose, wrist],
                ForwardCall { model: model.clone(), tracks },
            )
            .tolerance(2e-6, 1e-6),
        );
    }
    cases
}
