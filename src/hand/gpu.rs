//! The hand forward on the GPU (`shaders/skinning.wgsl`): forward kinematics, pose correctives,
//! linear blend skinning and fingertips over frames × hands, in the canonical right-hand space
//! like [`HandModel::forward`].
//!
//! The split: β is fixed per hand for a whole request, so the shape blend (`V·3·10` multiply-adds)
//! and the joint regression (`16·V·3`) run once per hand on the CPU ([`GpuHandModel::shapes`]) and
//! are uploaded; the per-frame work (about `V·600` multiply-adds per hand and frame) runs on the
//! device, reading poses and wrists that may already live there (a model's output), with nothing
//! read back until asked.

use bytemuck::{Pod, Zeroable};

use super::forward::{HandBatch, HandOutput, HandTrack};
use super::rig::{HandModel, Side};
use super::{NUM_JOINTS, NUM_OUTPUT_JOINTS, NUM_POSE_FEATURES, NUM_TIPS, POSE_ROT6D_LEN};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, MAX_GROUPS_PER_AXIS};
use crate::error::{Error, Result};
use crate::tensor::HostTensor;

/// Floats per instance in the skinning record (`RECORD` in the shader): 16 3×4 matrices, 135
/// pose features, the placement offset and the x sign.
const RECORD_LEN: usize = 12 * NUM_JOINTS + NUM_POSE_FEATURES + 4;
/// Floats per hand column (`COLUMN` in the shader): 16 rest joints, the x sign, 3 unused.
const COLUMN_LEN: usize = 3 * NUM_JOINTS + 4;
/// Threads per workgroup of every skinning kernel (`WG` in the shader).
const WORKGROUP: u32 = 64;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FkParams {
    instances: u32,
    hands: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SkinParams {
    instances: u32,
    hands: u32,
    vertices: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TipParams {
    instances: u32,
    vertices: u32,
    tip_4: u32,
    _pad: u32,
    tips_0123: [u32; 4],
}

/// A [`HandModel`]'s right rig uploaded once to a [`GpuBackend`]: pose correctives and skin
/// weights (transposed to `[135, V, 3]` and `[16, V]` so neighbouring threads read neighbouring
/// memory). Left hands run through it mirrored.
pub struct GpuHandModel {
    gpu: GpuBackend,
    model: HandModel,
    posedirs_t: GpuTensor,
    weights_t: GpuTensor,
}

/// The shaped hands of a batch's tracks, resident on the device: `[hands, V, 3]` shaped vertices
/// and `[hands, 52]` columns (rest joints `J(β)`, x sign), for [`GpuHandModel::forward`].
pub struct GpuHandShapes {
    tracks: Vec<HandTrack>,
    vertex_count: usize,
    shaped: GpuTensor,
    columns: GpuTensor,
}

impl GpuHandShapes {
    /// The hands these shapes are for, in column order.
    pub fn tracks(&self) -> &[HandTrack] {
        &self.tracks
    }
}

/// The GPU forward's result, resident on the device (world space, metres).
#[derive(Clone, Debug)]
pub struct GpuHandOutput {
    /// `[frames, hands, V, 3]` skinned vertices.
    pub vertices_m: GpuTensor,
    /// `[frames, hands, 21, 3]`: 16 joints, then fingertips (index, middle, pinky, ring, thumb).
    pub joints_m: GpuTensor,
}

impl std::fmt::Debug for GpuHandModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuHandModel")
            .field("rig", &self.model.right().parts().name)
            .field("vertices", &self.model.right().vertex_count())
            .finish_non_exhaustive()
    }
}

impl GpuHandModel {
    /// Uploads `model`'s right rig to `gpu` (once; every forward reuses it).
    pub fn new(gpu: &GpuBackend, model: &HandModel) -> Result<Self> {
        let rig = model.right();
        let p = rig.parts();
        let v = rig.vertex_count();
        u32_of("hand rig vertices", v * 3 * NUM_POSE_FEATURES)?;
        // [V, 3, 135] → [135, V, 3] and [V, 16] → [16, V].
        let mut posedirs_t = vec![0.0; v * 3 * NUM_POSE_FEATURES];
        for (row, dirs) in p.posedirs.chunks_exact(NUM_POSE_FEATURES).enumerate() {
            for (k, &d) in dirs.iter().enumerate() {
                posedirs_t[k * v * 3 + row] = d;
            }
        }
        let mut weights_t = vec![0.0; v * NUM_JOINTS];
        for (vertex, w) in p.weights.chunks_exact(NUM_JOINTS).enumerate() {
            for (j, &x) in w.iter().enumerate() {
                weights_t[j * v + vertex] = x;
            }
        }
        Ok(Self {
            gpu: gpu.clone(),
            model: model.clone(),
            posedirs_t: gpu.upload_host(&HostTensor::new(&[NUM_POSE_FEATURES, v, 3], posedirs_t)?)?,
            weights_t: gpu.upload_host(&HostTensor::new(&[NUM_JOINTS, v], weights_t)?)?,
        })
    }

    /// The model this was uploaded from.
    pub fn model(&self) -> &HandModel {
        &self.model
    }

    /// The shape blend and joint regression of every track, on the CPU through the right rig,
    /// uploaded for [`GpuHandModel::forward`]. Fails on no tracks or a non-finite β.
    pub fn shapes(&self, tracks: &[HandTrack]) -> Result<GpuHandShapes> {
        if tracks.is_empty() {
            return Err(Error::invalid("hand shapes", "no hands"));
        }
        let rig = self.model.right();
        let v = rig.vertex_count();
        let mut shaped = Vec::with_capacity(tracks.len() * v * 3);
        let mut columns = Vec::with_capacity(tracks.len() * COLUMN_LEN);
        for track in tracks {
            let hand = rig.shaped(&track.betas)?;
            shaped.extend(hand.vertices_m().iter().flat_map(|x| x.to_array()));
            columns.extend(hand.rest_joints_m().iter().flat_map(|x| x.to_array()));
            let x_sign = match track.side {
                Side::Right => 1.0,
                Side::Left => -1.0,
            };
            columns.extend([x_sign, 0.0, 0.0, 0.0]);
        }
        let hands = tracks.len();
        Ok(GpuHandShapes {
            tracks: tracks.to_vec(),
            vertex_count: v,
            shaped: self.gpu.upload_host(&HostTensor::new(&[hands, v, 3], shaped)?)?,
            columns: self.gpu.upload_host(&HostTensor::new(&[hands, COLUMN_LEN], columns)?)?,
        })
    }

    /// Records the forward of `pose_rot6d: [frames, hands, 96]` and `wrist_m: [frames, hands, 3]`
    /// (device tensors; `hands` = the tracks of `shapes`, in order) and returns the device
    /// outputs. Nothing is read back or waited for. Values are not checked on the device: a
    /// non-finite input gives non-finite outputs for that hand and frame only.
    pub fn forward(
        &self,
        shapes: &GpuHandShapes,
        pose_rot6d: &GpuTensor,
        wrist_m: &GpuTensor,
    ) -> Result<GpuHandOutput> {
        let v = self.model.right().vertex_count();
        if shapes.vertex_count != v {
            return Err(Error::invalid(
                "hand shapes",
                format!("made for a rig of {} vertices; this model has {v}", shapes.vertex_count),
            ));
        }
        let hands = shapes.tracks.len();
        let frames = pose_rot6d.shape().first().copied().unwrap_or(0);
        for (name, t, width) in [("pose_rot6d", pose_rot6d, POSE_ROT6D_LEN), ("wrist_m", wrist_m, 3)] {
            if t.shape() != [frames, hands, width] {
                return Err(Error::shape(
                    "gpu hand forward",
                    format!(
                        "{name} must be [frames = {frames}, hands = {hands}, {width}], got {:?}",
                        t.shape()
                    ),
                ));
            }
        }
        let n = frames * hands;
        let instances = u32_of("hand instances", n)?;
        u32_of("hand forward output", n * v * 3)?;
        u32_of("hand forward records", n * RECORD_LEN)?;
        let gpu = &self.gpu;
        let records = gpu.empty(&[n, RECORD_LEN])?;
        let vertices = gpu.empty(&[frames, hands, v, 3])?;
        let joints = gpu.empty(&[frames, hands, NUM_OUTPUT_JOINTS, 3])?;
        let hands_u32 = u32_of("hands", hands)?;
        let v_u32 = u32_of("hand rig vertices", v)?;

        let fk = FkParams { instances, hands: hands_u32, _pad: [0; 2] };
        gpu.launch(&Launch {
            kernel: Kernel::Skinning,
            entry: "hand_fk",
            constants: &[],
            bindings: &[pose_rot6d, wrist_m, &shapes.columns, &records, &joints],
            params: bytemuck::bytes_of(&fk),
            grid: Grid::Threads { threads: n, per_group: WORKGROUP },
        })?;

        let skin = SkinParams { instances, hands: hands_u32, vertices: v_u32, _pad: 0 };
        gpu.launch(&Launch {
            kernel: Kernel::Skinning,
            entry: "hand_skin",
            constants: &[],
            bindings: &[&shapes.shaped, &self.posedirs_t, &self.weights_t, &records, &vertices],
            params: bytemuck::bytes_of(&skin),
            grid: Grid::Groups { groups: skin_grid(n, v)?, per_group: Some(WORKGROUP) },
        })?;

        let tip = self.model.right().tip_vertex_ids();
        let tips = TipParams {
            instances,
            vertices: v_u32,
            tip_4: tip[4],
            _pad: 0,
            tips_0123: [tip[0], tip[1], tip[2], tip[3]],
        };
        gpu.launch(&Launch {
            kernel: Kernel::Skinning,
            entry: "hand_tips",
            constants: &[],
            bindings: &[&vertices, &joints],
            params: bytemuck::bytes_of(&tips),
            grid: Grid::Threads { threads: n * NUM_TIPS, per_group: WORKGROUP },
        })?;
        Ok(GpuHandOutput { vertices_m: vertices, joints_m: joints })
    }

    /// The whole round trip for a host batch: shapes, upload, [`GpuHandModel::forward`], read-back.
    /// The same result as [`HandModel::forward`] up to f32 rounding.
    pub fn forward_batch(&self, batch: &HandBatch) -> Result<HandOutput> {
        let shapes = self.shapes(batch.tracks())?;
        let pose = self.gpu.upload_host(batch.pose_rot6d())?;
        let wrist = self.gpu.upload_host(batch.wrist_m())?;
        let out = self.forward(&shapes, &pose, &wrist)?;
        Ok(HandOutput {
            vertices_m: self.gpu.download(&out.vertices_m)?,
            joints_m: self.gpu.download(&out.joints_m)?,
        })
    }
}
/// `hand_skin`'s grid: vertices in groups of 64 on x, instances folded onto (y, z).
fn skin_grid(instances: usize, vertices: usize) -> Result<[u32; 3]> {
    let max = MAX_GROUPS_PER_AXIS as usize;
    let x = vertices.div_ceil(WORKGROUP as usize);
    let y = instances.min(max);
    let z = if y == 0 { 0 } else { instances.div_ceil(y) };
    if x > max || z > max {
        return Err(Error::invalid(
            "gpu hand forward",
            format!("{instances} hands × {vertices} vertices exceed the dispatch limit"),
        ));
    }
    Ok([x as u32, y as u32, z as u32])
}
