//! The hand forward as a backend op ([`HandOps`]): poses and wrists of frames × hands, already
//! on the backend (a model's output), to their joints and skinned vertices there. The CPU runs
//! [`HandModel::forward`] (`hand/forward.rs`); the GPU runs the skinning kernels of
//! `shaders/skinning.wgsl` through [`GpuHandModel`] (`hand/gpu.rs`, whose host code packs their
//! parameters and launches them), with nothing read back.

use super::forward::{HandBatch, HandTrack};
use super::gpu::GpuHandModel;
use super::rig::HandModel;
use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::{map_rows, CpuBackend, CpuTensor};
use crate::backend::gpu::{u32_of, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::backend::gpu::{GpuBackend, GpuTensor};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::geometry::rotation::{matrix_to_rot6d, rot6d_to_matrix};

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

    /// `rot6d: [.., 6k]` (k rotations a row, 6 numbers each) with every rotation's two columns
    /// replaced by those of its Gram–Schmidt decode ([`rot6d_to_matrix`], the decode of
    /// [`HandPose::from_rot6d`](super::HandPose::from_rot6d) and of the hand forward): a model's
    /// raw pose output made proper rotations where it lies. Fails on a last axis that is not a
    /// multiple of 6.
    fn orthonormalize_rot6d(&self, rot6d: &Self::Tensor) -> Result<Self::Tensor>;
}

/// The shape rule of `orthonormalize_rot6d`: the number of rotations of `shape`.
fn rot6d_rotations(shape: &[usize]) -> Result<usize> {
    match shape.last() {
        Some(&w) if w % 6 == 0 => Ok(crate::tensor::numel(shape) / 6),
        _ => Err(Error::shape(
            "orthonormalize_rot6d",
            format!("rot6d must be [.., 6k] (6 numbers a rotation), got {shape:?}"),
        )),
    }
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

    fn orthonormalize_rot6d(&self, rot6d: &CpuTensor) -> Result<CpuTensor> {
        rot6d_rotations(rot6d.shape())?;
        Ok(map_rows(rot6d, 6, |_, x, out| {
            for (r, o) in x.chunks_exact(6).zip(out.chunks_exact_mut(6)) {
                o.copy_from_slice(&matrix_to_rot6d(rot6d_to_matrix(r.try_into().expect("six numbers"))));
            }
        }))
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

    fn orthonormalize_rot6d(&self, rot6d: &GpuTensor) -> Result<GpuTensor> {
        #[repr(C)]
        #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
        struct OrthoParams {
            rotations: u32,
            _pad: [u32; 3],
        }
        let rotations = rot6d_rotations(rot6d.shape())?;
        let out = self.empty(rot6d.shape())?;
        let params = OrthoParams { rotations: u32_of("rotations", rotations)?, _pad: [0; 3] };
        self.launch(&Launch {
            kernel: Kernel::Skinning,
            entry: "rot6d_orthonormalize",
            constants: &[],
            bindings: &[rot6d, &out],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: rotations, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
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

/// `orthonormalize_rot6d` of `x[0]`.
struct OrthonormalizeCall;

impl OpCall for OrthonormalizeCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.orthonormalize_rot6d(&x[0])?])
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
    for (i, shape) in
        [vec![1usize, 6], vec![64, 2, super::POSE_ROT6D_LEN], vec![3, 12]].into_iter().enumerate()
    {
        let mut x = random(&shape, 700 + i as u64, 2.0);
        if x.numel() >= 12 {
            // A zero first column (→ x̂) and a second column parallel to the first (→ the
            // orthonormal fallback, exactly so): the decode's two degenerate cases.
            x.data_mut()[..6].copy_from_slice(&[0.0, 0.0, 0.0, 0.3, -0.2, 0.9]);
            x.data_mut()[6..12].copy_from_slice(&[0.0, 0.0, 2.0, 0.0, 0.0, -3.0]);
        }
        // Unit columns: a few roundings of a normalisation and a projection.
        let n = x.numel();
        cases.push(
            OpCase::new("hand", format!("orthonormalize_rot6d {shape:?}"), vec![x], OrthonormalizeCall)
                .tolerance(1e-6, 1e-6)
                .memory_bound(n),
        );
    }
    cases
}
