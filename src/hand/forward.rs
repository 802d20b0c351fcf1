//! The CPU forward of the hand: shape blend, joint regression, pose correctives, forward
//! kinematics, linear blend skinning and fingertips — for one hand ([`HandRig::forward`]) or a
//! batch of frames × hands ([`HandModel::forward`]).
//!
//! For a rig with template `T̄`, shape dirs `S`, pose dirs `D`, regressor `J` and weights `W`:
//! 1. shape blend `v_s = T̄ + S β`, joints `J(β) = J v_s` ([`HandRig::shaped`], once per β);
//! 2. pose correctives `v_p = v_s + D f(R)` with `f = (R_j − I)` row-major for joints 1..15;
//! 3. forward kinematics `G_0 = [R_0 | J_0]`, `G_j = G_parent(j) · [R_j | J_j − J_parent(j)]`;
//! 4. linear blend skinning `v = (Σ_j W_vj A_j) [v_p; 1]` with `A_j = [R^G_j | t^G_j − R^G_j J_j]`
//!    (the world transform `G_j` relative to the joint's rest position), the blended matrix
//!    formed first, as smplx does;
//! 5. placement: everything moves by `T − J_0(β)`, so joint 0 lands on `T`;
//! 6. fingertips: joints 16..20 are the skinned tip vertices.
//!
//! `shaders/skinning.wgsl` computes steps 2–6 in the same order, so the backends agree to f32
//! rounding.

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::rig::{HandModel, HandRig, HandRigParts, Side};
use super::{parent, NUM_BETAS, NUM_JOINTS, NUM_OUTPUT_JOINTS, NUM_POSE_FEATURES, POSE_ROT6D_LEN};
use crate::error::{Error, Result};
use crate::geometry::mirror::{mirror_matrix, mirror_point};
use crate::geometry::rotation::{axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix};
use crate::tensor::HostTensor;

/// How far `RᵀR` may be from `I` (max element) and `det R` from 1 for a matrix
/// [`HandPose::from_matrices`] accepts as a rotation: f32 pipelines drift by ~1e-6; 1e-4 lets
/// that through and refuses scaled or sheared matrices.
const ROTATION_TOLERANCE: f32 = 1e-4;

/// A hand pose `P`: 16 joint rotations, each relative to its parent joint's frame (joint 0, the
/// global orient, relative to the world). Always proper rotations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandPose {
    rotations: [Mat3; NUM_JOINTS],
}

impl HandPose {
    /// The same pose with global orientation `rotation` (a rotation matrix; unchecked).
    pub fn with_global(&self, rotation: Mat3) -> Self {
        let mut rotations = self.rotations;
        rotations[0] = rotation;
        Self { rotations }
    }

    /// The rest pose: every rotation the identity.
    pub fn identity() -> Self {
        Self { rotations: [Mat3::IDENTITY; NUM_JOINTS] }
    }

    /// A pose from 96 rot6d numbers (16 joints × `[c0.x c0.y c0.z c1.x c1.y c1.z]`, joint 0 first),
    /// decoded by Gram–Schmidt. Fails on another length or a non-finite value.
    pub fn from_rot6d(rot6d: &[f32]) -> Result<Self> {
        let what = "hand pose (rot6d)";
        if rot6d.len() != POSE_ROT6D_LEN {
            return Err(Error::invalid(what, format!("{} numbers given; 16 joints × 6 = 96", rot6d.len())));
        }
        check_finite(what, rot6d)?;
        Ok(Self { rotations: decode_rot6d(rot6d) })
    }

    /// A pose from 16 rotation matrices, joint 0 first. Fails if one is not a rotation (within
    /// 1e-4: orthonormal columns, determinant +1) or not finite.
    pub fn from_matrices(rotations: [Mat3; NUM_JOINTS]) -> Result<Self> {
        for (j, r) in rotations.iter().enumerate() {
            let ortho = (r.transpose() * *r - Mat3::IDENTITY)
                .to_cols_array()
                .iter()
                .fold(0.0f32, |m, x| m.max(x.abs()));
            let det = r.determinant();
            if !(ortho <= ROTATION_TOLERANCE && (det - 1.0).abs() <= ROTATION_TOLERANCE) {
                return Err(Error::invalid(
                    "hand pose (matrices)",
                    format!("joint {j} is not a rotation (|RᵀR − I| = {ortho}, det = {det}): {r}"),
                ));
            }
        }
        Ok(Self { rotations })
    }

    /// A pose from 16 axis-angle vectors (axis · angle, radians), joint 0 first, as MANO's
    /// `global_orient` followed by `hand_pose`. Fails on a non-finite value.
    pub fn from_axis_angle(axis_angle: &[Vec3; NUM_JOINTS]) -> Result<Self> {
        let flat: Vec<f32> = axis_angle.iter().flat_map(|a| a.to_array()).collect();
        check_finite("hand pose (axis-angle)", &flat)?;
        Ok(Self { rotations: axis_angle.map(axis_angle_to_matrix) })
    }

    /// A pose from a JSON file holding 16 `[x, y, z]` axis-angle triples (radians, joint 0 first,
    /// MANO order); `what` names the file's option in the errors.
    pub fn read_axis_angle_json(what: &'static str, path: &std::path::Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        let triples: Vec<[f32; 3]> = serde_json::from_str(&text).map_err(|e| Error::InvalidArgument {
            what,
            message: format!(
                "{}: expected a JSON array of 16 [x, y, z] axis-angle triples: {e}",
                path.display()
            ),
        })?;
        let triples: [[f32; 3]; NUM_JOINTS] =
            triples.try_into().map_err(|t: Vec<[f32; 3]>| Error::InvalidArgument {
                what,
                message: format!(
                    "{}: {} rotations, the hand has {NUM_JOINTS} joints",
                    path.display(),
                    t.len()
                ),
            })?;
        Self::from_axis_angle(&triples.map(Vec3::from))
    }

    /// The 16 rotations, joint 0 first.
    pub fn rotations(&self) -> &[Mat3; NUM_JOINTS] {
        &self.rotations
    }

    /// The pose as 96 rot6d numbers, joint 0 first.
    pub fn to_rot6d(&self) -> [f32; POSE_ROT6D_LEN] {
        let mut out = [0.0; POSE_ROT6D_LEN];
        for (chunk, r) in out.chunks_exact_mut(6).zip(&self.rotations) {
            chunk.copy_from_slice(&matrix_to_rot6d(*r));
        }
        out
    }

    /// The mirror image of the pose (every rotation `R → M R M`, DESIGN.md §3): the pose of the
    /// other hand that mirrors this one.
    pub fn mirrored(&self) -> Self {
        Self { rotations: self.rotations.map(mirror_matrix) }
    }
}

/// A rig's mesh and joints for one β at rest: the result of the shape blend and the joint
/// regression, computed once per β and reused for every frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ShapedHand {
    vertices_m: Vec<Vec3>,
    rest_joints_m: [Vec3; NUM_JOINTS],
}

impl ShapedHand {
    /// `[V]` vertices at rest, `T̄ + S β` (metres, the rig's frame).
    pub fn vertices_m(&self) -> &[Vec3] {
        &self.vertices_m
    }

    /// The 16 joints at rest, `J v_s` (metres, the rig's frame).
    pub fn rest_joints_m(&self) -> &[Vec3; NUM_JOINTS] {
        &self.rest_joints_m
    }
}

/// One posed hand in world space (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct PosedHand {
    /// `[V]` skinned vertices.
    pub vertices_m: Vec<Vec3>,
    /// The 16 joints, then the fingertips (index, middle, pinky, ring, thumb).
    pub joints_m: [Vec3; NUM_OUTPUT_JOINTS],
}

/// One hand of a batch: which hand it is and its shape, fixed over the frames.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandTrack {
    /// Left hands run through the right rig, mirrored.
    pub side: Side,
    /// Shape coefficients β (default zeros).
    pub betas: [f32; NUM_BETAS],
}

/// Hand states for `frames × hands`: the hands are the columns ([`HandTrack`]s), frame-major.
#[derive(Clone, Debug, PartialEq)]
pub struct HandBatch {
    tracks: Vec<HandTrack>,
    pose_rot6d: HostTensor,
    wrist_m: HostTensor,
}

impl HandBatch {
    /// A batch from its hands and their per-frame states: `pose_rot6d: [frames, hands, 96]` (rot6d
    /// pose `P`, global orient first) and `wrist_m: [frames, hands, 3]` (`T`, the wrist joint's
    /// world position in metres). Fails with [`Error::Shape`] on shapes that disagree with each
    /// other or with `tracks`, and with [`Error::InvalidArgument`] on no hands or a non-finite
    /// value (naming frame and hand).
    pub fn new(tracks: Vec<HandTrack>, pose_rot6d: HostTensor, wrist_m: HostTensor) -> Result<Self> {
        let hands = tracks.len();
        if hands == 0 {
            return Err(Error::invalid("hand batch", "no hands"));
        }
        let frames = pose_rot6d.shape().first().copied().unwrap_or(0);
        for (name, t, width) in [("pose_rot6d", &pose_rot6d, POSE_ROT6D_LEN), ("wrist_m", &wrist_m, 3)] {
            if t.shape() != [frames, hands, width] {
                return Err(Error::shape(
                    "hand batch",
                    format!(
                        "{name} must be [frames = {frames}, hands = {hands}, {width}], got {:?}",
                        t.shape()
                    ),
                ));
            }
        }
        for (h, track) in tracks.iter().enumerate() {
            if let Some(k) = track.betas.iter().position(|b| !b.is_finite()) {
                return Err(Error::invalid("hand batch", format!("hand {h}: β_{k} is {}", track.betas[k])));
            }
        }
        for (name, t) in [("pose_rot6d", &pose_rot6d), ("wrist_m", &wrist_m)] {
            let width = t.shape()[2];
            if let Some(i) = t.data().iter().position(|x| !x.is_finite()) {
                let (instance, k) = (i / width, i % width);
                return Err(Error::invalid(
                    "hand batch",
                    format!(
                        "{name}[frame {}, hand {}, {k}] is {}",
                        instance / hands,
                        instance % hands,
                        t.data()[i]
                    ),
                ));
            }
        }
        Ok(Self { tracks, pose_rot6d, wrist_m })
    }

    /// The hands (columns).
    pub fn tracks(&self) -> &[HandTrack] {
        &self.tracks
    }

    /// The number of frames.
    pub fn frames(&self) -> usize {
        self.pose_rot6d.shape()[0]
    }

    /// `[frames, hands, 96]` rot6d poses.
    pub fn pose_rot6d(&self) -> &HostTensor {
        &self.pose_rot6d
    }

    /// `[frames, hands, 3]` wrist positions (metres).
    pub fn wrist_m(&self) -> &HostTensor {
        &self.wrist_m
    }
}

/// The forward's result for a batch, world space (metres).
#[derive(Clone, Debug, PartialEq)]
pub struct HandOutput {
    /// `[frames, hands, V, 3]` skinned vertices. A hand's faces are those of
    /// [`HandModel::rig`] for its side.
    pub vertices_m: HostTensor,
    /// `[frames, hands, 21, 3]`: 16 joints, then fingertips (index, middle, pinky, ring, thumb).
    pub joints_m: HostTensor,
}

impl HandRig {
    /// The shape blend and joint regression for `betas` (see [`ShapedHand`]). Fails on a
    /// non-finite β.
    pub fn shaped(&self, betas: &[f32; NUM_BETAS]) -> Result<ShapedHand> {
        check_finite("betas", betas)?;
        let p = self.parts();
        let v_count = self.vertex_count();
        let vertices_m: Vec<Vec3> = p
            .v_template
            .iter()
            .zip(p.shapedirs.chunks_exact(3 * NUM_BETAS))
            .map(|(&rest, dirs)| {
                let offset = |c: usize| {
                    dirs[c * NUM_BETAS..(c + 1) * NUM_BETAS].iter().zip(betas).map(|(d, b)| d * b).sum()
                };
                rest + Vec3::new(offset(0), offset(1), offset(2))
            })
            .collect();
        let rest_joints_m = std::array::from_fn(|j| {
            let row = &p.j_regressor[j * v_count..(j + 1) * v_count];
            row.iter().zip(&vertices_m).fold(Vec3::ZERO, |acc, (&w, &x)| acc + w * x)
        });
        Ok(ShapedHand { vertices_m, rest_joints_m })
    }

    /// Poses `shaped` (from [`HandRig::shaped`] of this rig) with `pose` and places its wrist joint
    /// at `wrist_m` (world, metres), using this rig's own arrays: a left rig skins a left hand
    /// directly. Fails on a `shaped` of another rig's size or a non-finite wrist.
    pub fn pose(&self, shaped: &ShapedHand, pose: &HandPose, wrist_m: Vec3) -> Result<PosedHand> {
        if shaped.vertices_m.len() != self.vertex_count() {
            return Err(Error::invalid(
                "shaped hand",
                format!("has {} vertices but the rig has {}", shaped.vertices_m.len(), self.vertex_count()),
            ));
        }
        check_finite("wrist position", &wrist_m.to_array())?;
        let mut vertices = vec![0.0; 3 * self.vertex_count()];
        let mut joints = [0.0; 3 * NUM_OUTPUT_JOINTS];
        self.pose_into(shaped, &pose.rotations, wrist_m, 1.0, &mut vertices, &mut joints);
        Ok(PosedHand {
            vertices_m: vertices.chunks_exact(3).map(Vec3::from_slice).collect(),
            joints_m: std::array::from_fn(|j| Vec3::from_slice(&joints[3 * j..3 * j + 3])),
        })
    }

    /// The 21 posed joints (world, metres) of [`HandRig::pose`] without the other vertices: the
    /// 16 from the kinematic chain and the five fingertip vertices. Same contract as
    /// [`HandRig::pose_vertices`].
    pub fn pose_joints(
        &self,
        shaped: &ShapedHand,
        pose: &HandPose,
        wrist_m: Vec3,
    ) -> [Vec3; NUM_OUTPUT_JOINTS] {
        let p = self.parts();
        let record = SkinningRecord::new(&shaped.rest_joints_m, &pose.rotations, wrist_m);
        std::array::from_fn(|j| match j.checked_sub(NUM_JOINTS) {
            None => record.joints[j] + record.offset,
            Some(k) => record.skin_vertex(self, shaped, p.tip_vertex_ids[k] as usize),
        })
    }

    /// The posed positions (world, metres) of the vertices `ids` only, as [`HandRig::pose`] would
    /// place them, written into `out` (cleared first): the cheap forward for contact searches that
    /// test a few vertices many times. `shaped` must come from this rig and every id must be below
    /// [`HandRig::vertex_count`]; both are checked by debug assertions only, since callers derive
    /// the ids from the rig itself.
    pub fn pose_vertices(
        &self,
        shaped: &ShapedHand,
        pose: &HandPose,
        wrist_m: Vec3,
        ids: &[u32],
        out: &mut Vec<Vec3>,
    ) {
        debug_assert_eq!(shaped.vertices_m.len(), self.vertex_count());
        let record = SkinningRecord::new(&shaped.rest_joints_m, &pose.rotations, wrist_m);
        out.clear();
        out.extend(ids.iter().map(|&v| record.skin_vertex(self, shaped, v as usize)));
    }

    /// [`HandRig::shaped`] then [`HandRig::pose`]: one hand with shape `betas`, `pose`, and its
    /// wrist joint at `wrist_m` (world, metres).
    pub fn forward(&self, betas: &[f32; NUM_BETAS], pose: &HandPose, wrist_m: Vec3) -> Result<PosedHand> {
        self.pose(&self.shaped(betas)?, pose, wrist_m)
    }

    /// Steps 2–6 for one hand into `vertices: [V·3]` and `joints: [21·3]`. `wrist` is in this
    /// rig's space; `x_sign` (±1) multiplies the output's x, mirroring a left hand run through the
    /// right rig back to world space.
    fn pose_into(
        &self,
        shaped: &ShapedHand,
        rotations: &[Mat3; NUM_JOINTS],
        wrist: Vec3,
        x_sign: f32,
        vertices: &mut [f32],
        joints: &mut [f32],
    ) {
        let p = self.parts();
        let record = SkinningRecord::new(&shaped.rest_joints_m, rotations, wrist);
        let out = |q: Vec3| [q.x * x_sign, q.y, q.z];
        for (j, world) in record.joints.iter().enumerate() {
            joints[3 * j..3 * j + 3].copy_from_slice(&out(*world + record.offset));
        }
        for (v, dst) in vertices.chunks_exact_mut(3).enumerate() {
            dst.copy_from_slice(&out(record.skin_vertex(self, shaped, v)));
        }
        for (k, &tip) in p.tip_vertex_ids.iter().enumerate() {
            let (dst, src) = (3 * (NUM_JOINTS + k), 3 * tip as usize);
            joints[dst..dst + 3].copy_from_slice(&vertices[src..src + 3]);
        }
    }
}

impl HandModel {
    /// The forward for a batch of frames × hands, in the canonical right-hand space: a left
    /// hand's pose and wrist are mirrored, run through [`HandModel::right`] with its β, and the
    /// outputs mirrored back. Runs over rayon's threads.
    pub fn forward(&self, batch: &HandBatch) -> Result<HandOutput> {
        let rig = self.right();
        let shaped = batch.tracks.iter().map(|t| rig.shaped(&t.betas)).collect::<Result<Vec<_>>>()?;
        let (frames, hands, v_count) = (batch.frames(), batch.tracks.len(), rig.vertex_count());
        let mut vertices = vec![0.0; frames * hands * v_count * 3];
        let mut joints = vec![0.0; frames * hands * NUM_OUTPUT_JOINTS * 3];
        let poses = batch.pose_rot6d.data().par_chunks_exact(POSE_ROT6D_LEN);
        let wrists = batch.wrist_m.data().par_chunks_exact(3);
        vertices
            .par_chunks_exact_mut(v_count * 3)
            .zip(joints.par_chunks_exact_mut(NUM_OUTPUT_JOINTS * 3))
            .zip(poses.zip(wrists))
            .enumerate()
            .for_each(|(i, ((v_out, j_out), (pose, wrist)))| {
                let h = i % hands;
                let mut rotations = decode_rot6d(pose);
                let mut wrist = Vec3::from_slice(wrist);
                let x_sign = match batch.tracks[h].side {
                    Side::Right => 1.0,
                    Side::Left => {
                        rotations = rotations.map(mirror_matrix);
                        wrist = mirror_point(wrist);
                        -1.0
                    }
                };
                rig.pose_into(&shaped[h], &rotations, wrist, x_sign, v_out, j_out);
            });
        Ok(HandOutput {
            vertices_m: HostTensor::new(&[frames, hands, v_count, 3], vertices)?,
            joints_m: HostTensor::new(&[frames, hands, NUM_OUTPUT_JOINTS, 3], joints)?,
        })
    }
}

/// What forward kinematics gives one hand: the skinning matrices `A_j`, the pose-corrective
/// features, the posed joints and the placement offset `T − J_0` (all in the rig's space).
struct SkinningRecord {
    /// `A_j = [R^G_j | t^G_j − R^G_j J_j]`.
    transforms: [(Mat3, Vec3); NUM_JOINTS],
    features: [f32; NUM_POSE_FEATURES],
    /// `t^G_j`, the posed joints before placement.
    joints: [Vec3; NUM_JOINTS],
    offset: Vec3,
}

impl SkinningRecord {
    fn new(rest_joints: &[Vec3; NUM_JOINTS], rotations: &[Mat3; NUM_JOINTS], wrist: Vec3) -> Self {
        let mut global = [(Mat3::IDENTITY, Vec3::ZERO); NUM_JOINTS];
        global[0] = (rotations[0], rest_joints[0]);
        // MANO's joint order lists every parent before its children.
        for j in 1..NUM_JOINTS {
            let (parent_r, parent_t) = global[parent(j)];
            global[j] =
                (parent_r * rotations[j], parent_r * (rest_joints[j] - rest_joints[parent(j)]) + parent_t);
        }
        let mut features = [0.0; NUM_POSE_FEATURES];
        for (j, r) in rotations.iter().enumerate().skip(1) {
            for (k, f) in features[9 * (j - 1)..9 * j].iter_mut().enumerate() {
                let (row, col) = (k / 3, k % 3);
                *f = r.col(col)[row] - if row == col { 1.0 } else { 0.0 };
            }
        }
        Self {
            transforms: std::array::from_fn(|j| (global[j].0, global[j].1 - global[j].0 * rest_joints[j])),
            features,
            joints: global.map(|(_, t)| t),
            offset: wrist - rest_joints[0],
        }
    }

    /// Vertex `v` of `rig` in the shape `shaped`, skinned and placed (rig space).
    fn skin_vertex(&self, rig: &HandRig, shaped: &ShapedHand, v: usize) -> Vec3 {
        let (parts, terms) = (rig.parts(), rig.terms());
        let dirs = &parts.posedirs[v * 3 * NUM_POSE_FEATURES..(v + 1) * 3 * NUM_POSE_FEATURES];
        let blocks = terms.blocks(v);
        // Each coordinate's corrective is a dot product over the features. Where a vertex
        // depends on only a few joints (most vertices of the procedural rig: none), only their
        // blocks are read; a dense vertex (a MANO rig) sums all of them in eight independent
        // lanes so the compiler vectorises it.
        let corrective = |c: usize| {
            let dirs = &dirs[c * NUM_POSE_FEATURES..(c + 1) * NUM_POSE_FEATURES];
            if blocks.len() == NUM_JOINTS - 1 {
                dot(dirs, &self.features)
            } else {
                blocks
                    .iter()
                    .map(|&b| {
                        let k = 9 * b as usize;
                        dot(&dirs[k..k + 9], &self.features[k..k + 9])
                    })
                    .sum()
            }
        };
        let posed = shaped.vertices_m[v] + Vec3::new(corrective(0), corrective(1), corrective(2));
        let (mut r, mut t) = (Mat3::ZERO, Vec3::ZERO);
        for &(j, wj) in terms.weights(v) {
            let (rj, tj) = &self.transforms[j as usize];
            r += *rj * wj;
            t += *tj * wj;
        }
        r * posed + t + self.offset
    }
}

/// Per vertex of a rig, the terms its skinning reads: the joints (0 for joint 1) whose
/// 9-feature pose-corrective block is not all zeros, and the joints with a nonzero skin weight.
/// Skipping the zeros changes nothing but the time (the procedural rig's vertices read 0.3
/// corrective blocks and 1.3 weights on average, of 15 and 16).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SkinTerms {
    block_start: Vec<u32>,
    blocks: Vec<u8>,
    weight_start: Vec<u32>,
    weights: Vec<(u8, f32)>,
}

impl SkinTerms {
    pub(crate) fn of(parts: &HandRigParts) -> Self {
        let mut terms = SkinTerms {
            block_start: vec![0],
            blocks: Vec::new(),
            weight_start: vec![0],
            weights: Vec::new(),
        };
        let dirs = parts.posedirs.chunks_exact(3 * NUM_POSE_FEATURES);
        for (dirs, w) in dirs.zip(parts.weights.chunks_exact(NUM_JOINTS)) {
            for b in 0..NUM_JOINTS - 1 {
                let used = (0..3).any(|c| {
                    let k = c * NUM_POSE_FEATURES + 9 * b;
                    dirs[k..k + 9].iter().any(|&x| x != 0.0)
                });
                if used {
                    terms.blocks.push(b as u8);
                }
            }
            terms.block_start.push(terms.blocks.len() as u32);
            terms.weights.extend(w.iter().enumerate().filter(|(_, &x)| x != 0.0).map(|(j, &x)| (j as u8, x)));
            terms.weight_start.push(terms.weights.len() as u32);
        }
        terms
    }

    fn blocks(&self, v: usize) -> &[u8] {
        &self.blocks[self.block_start[v] as usize..self.block_start[v + 1] as usize]
    }

    fn weights(&self, v: usize) -> &[(u8, f32)] {
        &self.weights[self.weight_start[v] as usize..self.weight_start[v + 1] as usize]
    }
}

/// `a · b` summed in eight lanes, then the lanes pairwise.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (a8, b8) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = a8.remainder().iter().zip(b8.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in a8.zip(b8) {
        for l in 0..8 {
            lanes[l] += x[l] * y[l];
        }
    }
    let quads = [lanes[0] + lanes[4], lanes[1] + lanes[5], lanes[2] + lanes[6], lanes[3] + lanes[7]];
    (quads[0] + quads[2]) + (quads[1] + quads[3]) + tail
}

/// Gram–Schmidt decode of 16 rot6d rotations (`rot6d: [96]`).
fn decode_rot6d(rot6d: &[f32]) -> [Mat3; NUM_JOINTS] {
    std::array::from_fn(|j| {
        let six: [f32; 6] = rot6d[6 * j..6 * j + 6].try_into().expect("96 numbers hold 16 rotations");
        rot6d_to_matrix(six)
    })
}

fn check_finite(what: &'static str, values: &[f32]) -> Result<()> {
    match values.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(Error::invalid(what, format!("element {i} is {}", values[i]))),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Skinning through the per-vertex terms equals the formula over every feature and every
    /// weight, for the procedural rig (sparse) and for one whose pose dirs are dense in some
    /// vertices and absent in others (as a MANO rig's are dense everywhere).
    #[test]
    fn skinning_through_the_sparse_terms_equals_the_dense_formula() {
        let sparse = crate::hand::procedural::procedural_right_rig().unwrap();
        let mut parts = sparse.parts().clone();
        let width = 3 * NUM_POSE_FEATURES;
        for (v, dirs) in parts.posedirs.chunks_exact_mut(width).enumerate() {
            for (k, d) in dirs.iter_mut().enumerate() {
                *d = match v % 3 {
                    0 => 0.01 * (crate::rng::uniform(11, v as u64, k as u64) - 0.5),
                    1 => 0.0,
                    // One joint's block only, in one coordinate.
                    _ if k / 9 == (v / 3) % 15 && k < NUM_POSE_FEATURES => 0.02,
                    _ => 0.0,
                };
            }
        }
        let dense = HandRig::new(parts).unwrap();
        let rotations: [Mat3; NUM_JOINTS] = std::array::from_fn(|j| {
            Mat3::from_axis_angle(Vec3::new(0.3, 1.0, -0.2 * j as f32).normalize(), 0.1 + 0.07 * j as f32)
        });
        let wrist = Vec3::new(0.1, -0.2, 0.3);
        for rig in [&sparse, &dense] {
            let shaped = rig.shaped(&[0.5; NUM_BETAS]).unwrap();
            let record = SkinningRecord::new(&shaped.rest_joints_m, &rotations, wrist);
            let p = rig.parts();
            for v in 0..rig.vertex_count() {
                let dirs = &p.posedirs[v * width..(v + 1) * width];
                let corrective = |c: usize| -> f32 {
                    (0..NUM_POSE_FEATURES).map(|k| dirs[c * NUM_POSE_FEATURES + k] * record.features[k]).sum()
                };
                let posed = shaped.vertices_m[v] + Vec3::new(corrective(0), corrective(1), corrective(2));
                let (mut r, mut t) = (Mat3::ZERO, Vec3::ZERO);
                for j in 0..NUM_JOINTS {
                    r += record.transforms[j].0 * p.weights[v * NUM_JOINTS + j];
                    t += record.transforms[j].1 * p.weights[v * NUM_JOINTS + j];
                }
                let expected = r * posed + t + record.offset;
                let got = record.skin_vertex(rig, &shaped, v);
                assert!(got.distance(expected) < 1e-6, "vertex {v}: {got} against {expected}");
            }
        }
    }

    #[test]
    fn pose_features_are_r_minus_identity_row_major() {
        let mut rotations = [Mat3::IDENTITY; NUM_JOINTS];
        rotations[2] =
            Mat3::from_cols(Vec3::new(1.0, 2.0, 3.0), Vec3::new(4.0, 5.0, 6.0), Vec3::new(7.0, 8.0, 9.0));
        let record = SkinningRecord::new(&[Vec3::ZERO; NUM_JOINTS], &rotations, Vec3::ZERO);
        // Joint 2's block is features 9..18: rows of R − I, i.e. [[0, 4, 7], [2, 4, 8], [3, 6, 8]].
        assert_eq!(&record.features[9..18], &[0.0, 4.0, 7.0, 2.0, 4.0, 8.0, 3.0, 6.0, 8.0]);
        assert!(record.features[..9].iter().chain(&record.features[18..]).all(|&f| f == 0.0));
    }
}
