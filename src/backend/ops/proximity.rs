//! Proximity as a backend op ([`ProximityOps`]): the ProxiRefine cue of a batch of joints
//! against posed objects, one object (or one pose of it) per batch element. The CPU runs
//! [`crate::geometry::proximity::ProximityScene`] (BVH queries, exact) per object; the GPU
//! brute-forces the nearest triangle in `shaders/proximity.wgsl` over an uploaded triangle soup,
//! recorded like every other op, so it runs inside a sampling loop without read-back. Both also
//! stay available on their own: [`ProximityScene`] for the data generator and the metrics,
//! [`GpuBackend::nearest_surface`] and [`GpuBackend::proxi_cue`] for hosts that want the
//! nearest points.

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use crate::backend::cases::{OpCall, OpCase, TableBackend};
use crate::backend::cpu::{CpuBackend, CpuTensor};
use crate::backend::gpu::{
    grid_1d, u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, MAX_GROUPS_PER_AXIS,
};
use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::geometry::proximity::{points_lead_shape, ProxiCueParams, ProximityScene, JOINT_CUE_WIDTH};
use crate::geometry::TriMesh;
use crate::object::{ArticulatedObject, Joint, ObjectState, PartId};
use crate::tensor::{numel, HostTensor};
use glam::Vec3;

/// The ProxiRefine cue of joints against posed objects, on a backend.
pub trait ProximityOps: Backend {
    /// Posed objects resident on the backend, one per batch element.
    type Soups;

    /// Takes posed objects, each its part meshes in the world frame, metres (index = part id);
    /// all must have the same number of triangles (one object posed per frame does).
    fn upload_soups(&self, objects: &[&[TriMesh]]) -> Result<Self::Soups>;

    /// The cue of `joints_m: [batch, .., 3]` (world frame, metres; element `b` against object
    /// `b`, or `[.., 3]` against a single object): `[.., JOINT_CUE_WIDTH]` per joint
    /// `[joint − nearest (3), d, exp(−η d)]`, and the mask `[..]`, 1 where `d < mask_below_m`.
    fn proximity_cue(
        &self,
        soups: &Self::Soups,
        joints_m: &Self::Tensor,
        params: &ProxiCueParams,
    ) -> Result<(Self::Tensor, Self::Tensor)>;

    /// `object`'s points `points: [n, 4]` (x, y, z in the object frame, metres, then the part:
    /// 0 base, 1 moving) posed by each frame's DualFormer object slot `slots: [frames, 10]`
    /// `[α, β, γ]`, read as [`ArticulatedObject::state_from_slot`] reads it: `[frames, n, 3]`,
    /// world frame, as [`ArticulatedObject::part_transform`] poses them, up to f32 rounding; without
    /// the translation α where `translate` is false (the object rotated and articulated about
    /// its origin). Fails on other shapes; on the CPU also on a part that is not 0 or 1 and on
    /// a non-finite slot, naming its frame.
    fn pose_points(
        &self,
        object: &ArticulatedObject,
        slots: &Self::Tensor,
        points: &Self::Tensor,
        translate: bool,
    ) -> Result<Self::Tensor>;

    /// The object states `[frames, 10]` `[α, β, γ]` that DualFormer's object slots `slots:
    /// [frames, 10]` stand for ([`ArticulatedObject::state_from_slot`] then
    /// [`crate::object::ObjectState::to_array`]): β made the first two columns of a rotation by
    /// Gram–Schmidt, γ clamped to `object`'s joint range. Fails on another shape; on the CPU also
    /// on a non-finite slot, naming its frame.
    fn object_states(&self, object: &ArticulatedObject, slots: &Self::Tensor) -> Result<Self::Tensor>;

    /// `object`'s part meshes posed by each frame's object slot `slots: [frames, 10]` (as
    /// [`Self::pose_points`] poses points, translated): one soup per frame for
    /// [`Self::proximity_cue`], as [`Self::upload_soups`] of
    /// [`ArticulatedObject::posed_meshes`] at [`ArticulatedObject::state_from_slot`] gives them,
    /// up to f32 rounding. Nothing is read back. Fails on another shape; on the CPU also on a
    /// non-finite slot, naming its frame.
    fn pose_soups(&self, object: &ArticulatedObject, slots: &Self::Tensor) -> Result<Self::Soups>;
}

/// The shape rule of `object_states` and `pose_soups`: `slots: [frames, 10]`; frames.
fn check_slots(what: &'static str, slots: &[usize]) -> Result<usize> {
    match *slots {
        [frames, 10] => Ok(frames),
        _ => Err(Error::shape(what, format!("slots must be [frames, 10], got {slots:?}"))),
    }
}

/// The shape rule of `pose_points`: `slots: [frames, 10]`, `points: [n, 4]`; (frames, n).
fn check_pose_points(slots: &[usize], points: &[usize]) -> Result<(usize, usize)> {
    match (slots, points) {
        (&[frames, 10], &[n, 4]) => Ok((frames, n)),
        _ => Err(Error::shape(
            "pose_points",
            format!("slots must be [frames, 10] and points [n, 4], got {slots:?} and {points:?}"),
        )),
    }
}

// ---------------------------------------------------------------------------------------------
// CPU

impl ProximityOps for CpuBackend {
    type Soups = Vec<ProximityScene>;

    fn upload_soups(&self, objects: &[&[TriMesh]]) -> Result<Vec<ProximityScene>> {
        if objects.is_empty() {
            return Err(Error::invalid("upload_soups", "no objects given"));
        }
        let triangles = |parts: &[TriMesh]| parts.iter().map(|m| m.faces.len()).sum::<usize>();
        let first = triangles(objects[0]);
        if let Some(o) = objects.iter().position(|parts| triangles(parts) != first) {
            return Err(Error::invalid(
                "upload_soups",
                format!("object {o} has {} triangles but object 0 has {first}", triangles(objects[o])),
            ));
        }
        objects.par_iter().map(|parts| ProximityScene::new(parts)).collect()
    }

    fn proximity_cue(
        &self,
        soups: &Vec<ProximityScene>,
        joints_m: &CpuTensor,
        params: &ProxiCueParams,
    ) -> Result<(CpuTensor, CpuTensor)> {
        let shape = joints_m.shape();
        let lead = points_lead_shape("proximity_cue", shape)?;
        let batch = soups.len();
        if batch > 1 && lead.first() != Some(&batch) {
            return Err(Error::shape(
                "proximity_cue",
                format!("{batch} objects need joints [{batch}, .., 3], got {shape:?}"),
            ));
        }
        let per_object = numel(shape) / batch.max(1);
        let sub_shape: Vec<usize> = if batch > 1 { shape[1..].to_vec() } else { shape.to_vec() };
        let cues: Vec<_> = soups
            .par_iter()
            .zip(joints_m.data().par_chunks(per_object.max(1)))
            .map(|(scene, joints)| scene.proxi_cue(&HostTensor::new(&sub_shape, joints.to_vec())?, params))
            .collect::<Result<_>>()?;
        let gather = |part: fn(&crate::geometry::proximity::ProxiCue) -> &HostTensor, width: &[usize]| {
            let data: Vec<f32> = cues.iter().flat_map(|c| part(c).data().iter().copied()).collect();
            self.upload(&HostTensor::new(&[lead, width].concat(), data)?)
        };
        Ok((gather(|c| &c.cue, &[JOINT_CUE_WIDTH])?, gather(|c| &c.mask, &[])?))
    }

    fn pose_points(
        &self,
        object: &ArticulatedObject,
        slots: &CpuTensor,
        points: &CpuTensor,
        translate: bool,
    ) -> Result<CpuTensor> {
        let (frames, n) = check_pose_points(slots.shape(), points.shape())?;
        let points: Vec<(Vec3, usize)> = points
            .data()
            .chunks_exact(4)
            .map(|q| match q[3] {
                0.0 => Ok((Vec3::from_slice(q), 0)),
                1.0 => Ok((Vec3::from_slice(q), 1)),
                part => Err(Error::invalid(
                    "pose_points",
                    format!("part {part}: parts are 0 (base) and 1 (moving)"),
                )),
            })
            .collect::<Result<_>>()?;
        let mut out = Vec::with_capacity(frames * n * 3);
        for mut state in host_states("pose_points", object, slots)? {
            if !translate {
                state.translation = Vec3::ZERO;
            }
            let transforms = PartId::ALL.map(|id| object.part_transform(id, &state));
            for &(p, part) in &points {
                out.extend(transforms[part].transform_point3(p).to_array());
            }
        }
        self.upload(&HostTensor::new(&[frames, n, 3], out)?)
    }

    fn object_states(&self, object: &ArticulatedObject, slots: &CpuTensor) -> Result<CpuTensor> {
        let frames = check_slots("object_states", slots.shape())?;
        let states = host_states("object_states", object, slots)?;
        let data: Vec<f32> = states.iter().flat_map(|s| s.to_array()).collect();
        self.upload(&HostTensor::new(&[frames, 10], data)?)
    }

    fn pose_soups(&self, object: &ArticulatedObject, slots: &CpuTensor) -> Result<Vec<ProximityScene>> {
        check_slots("pose_soups", slots.shape())?;
        host_states("pose_soups", object, slots)?
            .par_iter()
            .map(|state| {
                let parts: Vec<TriMesh> =
                    object.posed_meshes(state).into_iter().map(|(_, mesh)| mesh).collect();
                ProximityScene::new(&parts)
            })
            .collect()
    }
}

/// The object state of each frame's slot `slots: [frames, 10]` on the CPU; fails on a
/// non-finite slot, naming its frame.
fn host_states(
    what: &'static str,
    object: &ArticulatedObject,
    slots: &CpuTensor,
) -> Result<Vec<ObjectState>> {
    slots
        .data()
        .chunks_exact(10)
        .enumerate()
        .map(|(frame, o)| match o.iter().find(|v| !v.is_finite()) {
            Some(v) => Err(Error::invalid(what, format!("the object slot of frame {frame} holds {v}"))),
            None => Ok(object.state_from_slot(o.try_into().expect("ten numbers a slot"))),
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// GPU

/// Numbers per triangle in a soup: `(a, part id), (b, face id), (c, 0)`, three `vec4`s.
pub const SOUP_TRIANGLE_WIDTH: usize = 12;

/// Part ids, face ids and triangle counts travel as `f32` and must stay exact integers.
const MAX_EXACT_ID: usize = 1 << 24;

/// Query points per workgroup of `nearest_triangle` and `proxi_cue` (`WG` in the shader).
const POINTS_PER_GROUP: u32 = 64;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NearestParams {
    points: u32,
    triangles: u32,
    soup_stride: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PoseParams {
    frames: u32,
    n: u32,
    translate: u32,
    kind: u32,
    axis: [f32; 4],
    pivot: [f32; 4],
    range: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CueParams {
    n: u32,
    eta: f32,
    threshold: f32,
    _pad: u32,
}

/// Posed objects' triangle soups on the GPU: a tensor `[batch, triangles, SOUP_TRIANGLE_WIDTH]`
/// in metres, world frame, one soup per batch element (one object, or one pose per frame).
#[derive(Clone, Debug)]
pub struct GpuTriangles {
    soup: GpuTensor,
}

impl GpuTriangles {
    /// Number of soups.
    pub fn batch(&self) -> usize {
        self.soup.shape()[0]
    }

    /// Triangles per soup.
    pub fn triangle_count(&self) -> usize {
        self.soup.shape()[1]
    }

    /// The soup tensor `[batch, triangles, SOUP_TRIANGLE_WIDTH]`.
    pub fn tensor(&self) -> &GpuTensor {
        &self.soup
    }
}

/// Nearest surface points of a batch of query points `[.., 3]`, on the GPU.
#[derive(Clone, Debug)]
pub struct GpuNearest {
    /// `[.., 3]`: the nearest surface point, metres, world frame.
    pub point: GpuTensor,
    /// `[..]`: unsigned distance to it, metres.
    pub distance: GpuTensor,
    /// `[.., 2]`: part id and face id (into that part's `TriMesh::faces`) of the triangle it lies
    /// on, as exact integers in `f32`; equally near triangles resolve to the lowest index.
    pub part_face: GpuTensor,
}

/// The ProxiRefine cue of a batch of joints `[.., 3]`, on the GPU.
#[derive(Clone, Debug)]
pub struct GpuProxiCue {
    /// `[.., JOINT_CUE_WIDTH]`: per joint `[joint − nearest (3), d, exp(−η d)]`, metres.
    pub cue: GpuTensor,
    /// `[..]`: 1 where `d < mask_below_m`, else 0.
    pub mask: GpuTensor,
    /// The nearest surface points the cue was built from.
    pub nearest: GpuNearest,
}

/// The soup tensor `[objects.len(), triangles, SOUP_TRIANGLE_WIDTH]` of posed objects, each
/// given as its part meshes (world frame, metres; index = part id). All objects must have the
/// same number of triangles.
fn pack_soups(objects: &[&[TriMesh]]) -> Result<HostTensor> {
    let bad = |message: String| Error::invalid("upload_triangles", message);
    let Some(first) = objects.first() else {
        return Err(bad("no objects given".into()));
    };
    let triangles: usize = first.iter().map(|m| m.faces.len()).sum();
    let mut data = Vec::with_capacity(objects.len() * triangles * SOUP_TRIANGLE_WIDTH);
    for (o, parts) in objects.iter().enumerate() {
        if parts.is_empty() {
            return Err(bad(format!("object {o} has no parts")));
        }
        let count: usize = parts.iter().map(|m| m.faces.len()).sum();
        if count != triangles {
            return Err(bad(format!("object {o} has {count} triangles but object 0 has {triangles}")));
        }
        if count >= MAX_EXACT_ID || parts.len() >= MAX_EXACT_ID {
            return Err(bad(format!(
                "object {o}: ids of {count} triangles in {} parts exceed 2^24",
                parts.len()
            )));
        }
        for (p, part) in parts.iter().enumerate() {
            part.validate(&format!("object {o} part {p}"))?;
            for (f, face) in part.faces.iter().enumerate() {
                let [a, b, c] = face.map(|v| part.positions[v as usize]);
                data.extend_from_slice(&[
                    a.x, a.y, a.z, p as f32, b.x, b.y, b.z, f as f32, c.x, c.y, c.z, 0.0,
                ]);
            }
        }
    }
    HostTensor::new(&[objects.len(), triangles, SOUP_TRIANGLE_WIDTH], data)
}

impl GpuBackend {
    /// Uploads posed objects' triangle soups, one per batch element. Each object is its part
    /// meshes in the world frame, metres (index = part id); all must have the same number of
    /// triangles (one object posed per frame does). Build once per posed object or frame batch.
    pub fn upload_triangles(&self, objects: &[&[TriMesh]]) -> Result<GpuTriangles> {
        Ok(GpuTriangles { soup: self.upload_host(&pack_soups(objects)?)? })
    }

    /// The nearest surface point of each query point, by brute force over the soup's triangles.
    /// `points_m` is `[.., 3]` (world frame, metres) for a single soup, or `[batch, .., 3]`
    /// against a soup batch of the same size (element `b`'s points query soup `b`). Recorded,
    /// not waited for. The device does not check the points: a non-finite point gives undefined
    /// results (check on the host before upload where that can happen).
    pub fn nearest_surface(&self, triangles: &GpuTriangles, points_m: &GpuTensor) -> Result<GpuNearest> {
        let shape = points_m.shape();
        let lead = points_lead_shape("nearest_surface", shape)?;
        let batch = triangles.batch();
        if batch > 1 && lead.first() != Some(&batch) {
            return Err(Error::shape(
                "nearest_surface",
                format!("{batch} soups need points [{batch}, .., 3], got {shape:?}"),
            ));
        }
        let total = numel(lead);
        let per_batch = total / batch.max(1);
        u32_of("query points", 3 * total)?;
        let tris = triangles.triangle_count();
        u32_of("soup size", 3 * tris * batch)?;
        let params = NearestParams {
            points: per_batch as u32,
            triangles: u32_of("triangles", tris)?,
            soup_stride: if batch > 1 { 3 * tris as u32 } else { 0 },
            _pad: 0,
        };
        let with_last = |w: usize| [lead, &[w]].concat();
        let out = GpuNearest {
            point: self.empty(shape)?,
            distance: self.empty(lead)?,
            part_face: self.empty(&with_last(2))?,
        };
        let [x, y, _] = grid_1d(per_batch, POINTS_PER_GROUP)?;
        let z = if per_batch == 0 { 0 } else { batch };
        if z > MAX_GROUPS_PER_AXIS as usize {
            return Err(Error::invalid(
                "nearest_surface",
                format!("{batch} soups exceed the dispatch limit"),
            ));
        }
        self.launch(&Launch {
            kernel: Kernel::Proximity,
            entry: "nearest_triangle",
            constants: &[],
            bindings: &[points_m, &triangles.soup, &out.point, &out.distance, &out.part_face],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Groups { groups: [x, y, z as u32], per_group: Some(POINTS_PER_GROUP) },
        })?;
        Ok(out)
    }

    /// The ProxiRefine cue of `joints_m` (`[.., 3]` or `[batch, .., 3]`, world frame, metres;
    /// see [`Self::nearest_surface`]): `cue [.., JOINT_CUE_WIDTH]`, `mask [..]` and the nearest points,
    /// all left on the device. Fails on invalid `params` or shapes.
    pub fn proxi_cue(
        &self,
        triangles: &GpuTriangles,
        joints_m: &GpuTensor,
        params: &ProxiCueParams,
    ) -> Result<GpuProxiCue> {
        params.check()?;
        let nearest = self.nearest_surface(triangles, joints_m)?;
        let lead = nearest.distance.shape().to_vec();
        let n = numel(&lead);
        let cue = self.empty(&[lead.as_slice(), &[JOINT_CUE_WIDTH]].concat())?;
        let mask = self.empty(&lead)?;
        u32_of("joints", n * JOINT_CUE_WIDTH)?;
        let uniform =
            CueParams { n: n as u32, eta: params.eta_per_m, threshold: params.mask_below_m, _pad: 0 };
        self.launch(&Launch {
            kernel: Kernel::Proximity,
            entry: "proxi_cue",
            constants: &[],
            bindings: &[joints_m, &nearest.point, &nearest.distance, &cue, &mask],
            params: bytemuck::bytes_of(&uniform),
            grid: Grid::Threads { threads: n, per_group: POINTS_PER_GROUP },
        })?;
        Ok(GpuProxiCue { cue, mask, nearest })
    }
}

impl ProximityOps for GpuBackend {
    type Soups = GpuTriangles;

    fn upload_soups(&self, objects: &[&[TriMesh]]) -> Result<GpuTriangles> {
        self.upload_triangles(objects)
    }

    fn proximity_cue(
        &self,
        soups: &GpuTriangles,
        joints_m: &GpuTensor,
        params: &ProxiCueParams,
    ) -> Result<(GpuTensor, GpuTensor)> {
        let cue = self.proxi_cue(soups, joints_m, params)?;
        Ok((cue.cue, cue.mask))
    }

    fn pose_points(
        &self,
        object: &ArticulatedObject,
        slots: &GpuTensor,
        points: &GpuTensor,
        translate: bool,
    ) -> Result<GpuTensor> {
        let (frames, n) = check_pose_points(slots.shape(), points.shape())?;
        u32_of("posed points", 3 * frames * n)?;
        let params = pose_params(object, frames, n, translate);
        let out = self.empty(&[frames, n, 3])?;
        self.launch(&Launch {
            kernel: Kernel::Proximity,
            entry: "pose_points",
            constants: &[],
            bindings: &[slots, points, &out],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: frames * n, per_group: crate::backend::gpu::THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn object_states(&self, object: &ArticulatedObject, slots: &GpuTensor) -> Result<GpuTensor> {
        let frames = check_slots("object_states", slots.shape())?;
        u32_of("object states", 10 * frames)?;
        let params = pose_params(object, frames, 0, true);
        let out = self.empty(&[frames, 10])?;
        self.launch(&Launch {
            kernel: Kernel::Proximity,
            entry: "object_states",
            constants: &[],
            bindings: &[slots, &out],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: frames, per_group: crate::backend::gpu::THREADS_PER_GROUP },
        })?;
        Ok(out)
    }

    fn pose_soups(&self, object: &ArticulatedObject, slots: &GpuTensor) -> Result<GpuTriangles> {
        let frames = check_slots("pose_soups", slots.shape())?;
        // The rest soup (articulation 0, object frame), posed per frame on the device.
        let rest: Vec<TriMesh> = object.parts().map(|(_, part)| part.mesh().clone()).collect();
        let rest = self.upload_host(&pack_soups(&[&rest])?)?;
        let triangles = rest.shape()[1];
        u32_of("posed soups", SOUP_TRIANGLE_WIDTH * frames * triangles)?;
        let params = pose_params(object, frames, triangles, true);
        let soup = self.empty(&[frames, triangles, SOUP_TRIANGLE_WIDTH])?;
        self.launch(&Launch {
            kernel: Kernel::Proximity,
            entry: "pose_soup",
            constants: &[],
            bindings: &[slots, &rest, &soup],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads {
                threads: frames * triangles,
                per_group: crate::backend::gpu::THREADS_PER_GROUP,
            },
        })?;
        Ok(GpuTriangles { soup })
    }
}

/// The uniform of `pose_points`, `pose_soup` and `object_states`: `frames` slots, `n` points or
/// triangles, and `object`'s joint.
fn pose_params(object: &ArticulatedObject, frames: usize, n: usize, translate: bool) -> PoseParams {
    let range = object.joint_range();
    let (kind, axis, pivot) = match *object.joint() {
        Joint::Rigid => (0, Vec3::ZERO, Vec3::ZERO),
        Joint::Revolute { axis, pivot, .. } => (1, axis, pivot),
        Joint::Prismatic { axis, .. } => (2, axis, Vec3::ZERO),
    };
    PoseParams {
        frames: frames as u32,
        n: n as u32,
        translate: u32::from(translate),
        kind,
        axis: axis.extend(0.0).to_array(),
        pivot: pivot.extend(0.0).to_array(),
        range: [range.min, range.max, 0.0, 0.0],
    }
}

// ---------------------------------------------------------------------------------------------
// Cases

/// The cue of `x[0]` against a box posed at `frames` places (its soups uploaded in the call).
struct CueCall {
    frames: usize,
}

/// An 8 × 6 × 4 cm box moved `frame` cm along x.
fn posed_box(frame: usize) -> Result<TriMesh> {
    let shift = glam::Affine3A::from_translation(glam::Vec3::X * (0.01 * frame as f32));
    Ok(crate::geometry::shapes::cuboid(glam::Vec3::new(0.08, 0.06, 0.04))?.transformed(&shift))
}

impl OpCall for CueCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let meshes: Vec<[TriMesh; 1]> =
            (0..self.frames).map(|f| Ok([posed_box(f)?])).collect::<Result<_>>()?;
        let objects: Vec<&[TriMesh]> = meshes.iter().map(|m| &m[..]).collect();
        let soups = b.upload_soups(&objects)?;
        let (cue, mask) = b.proximity_cue(&soups, &x[0], &ProxiCueParams::default())?;
        Ok(vec![cue, mask])
    }
}

/// `pose_points` of the built-in `object` on slots `x[0]` and points `x[1]`.
struct PoseCall {
    object: ArticulatedObject,
    translate: bool,
}

impl OpCall for PoseCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.pose_points(&self.object, &x[0], &x[1], self.translate)?])
    }
}

/// `object_states` of the built-in `object` on slots `x[0]`.
struct StatesCall {
    object: ArticulatedObject,
}

impl OpCall for StatesCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.object_states(&self.object, &x[0])?])
    }
}

/// The cue of joints `x[1]: [frames, j, 3]` against the built-in `object` posed per frame by
/// `pose_soups` on slots `x[0]`.
struct PosedCueCall {
    object: ArticulatedObject,
}

impl OpCall for PosedCueCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let soups = b.pose_soups(&self.object, &x[0])?;
        let (cue, mask) = b.proximity_cue(&soups, &x[1], &ProxiCueParams::default())?;
        Ok(vec![cue, mask])
    }
}

/// Object slots over `frames` frames (α up to 0.5 m, β any non-degenerate pair, γ up to ±3,
/// beyond most joints' ranges so that the clamp shows) and `n` points of both parts.
fn pose_inputs(frames: usize, n: usize, seed: u64) -> Vec<HostTensor> {
    let mut slots = crate::backend::cases::random(&[frames, 10], seed, 1.0);
    for o in slots.data_mut().chunks_exact_mut(10) {
        o[..3].iter_mut().for_each(|v| *v *= 0.5);
        o[3] += 1.5;
        o[7] += 1.5;
        o[9] *= 3.0;
    }
    let mut points = crate::backend::cases::random(&[n, 4], seed + 1, 0.3);
    for (i, q) in points.data_mut().chunks_exact_mut(4).enumerate() {
        q[3] = (i % 2) as f32;
    }
    vec![slots, points]
}

pub(crate) fn cases() -> Vec<OpCase> {
    let mut cases: Vec<OpCase> = Vec::new();
    // A revolute, a prismatic and a rigid joint, translated and not. The GPU's sin and cos and
    // the order of the joint's and the object's products round differently; positions are
    // within 1 m.
    for (i, (name, translate, frames, n)) in
        [("laptop", true, 64, 128), ("laptop", false, 3, 5), ("drawer", true, 7, 33), ("cube", true, 2, 9)]
            .into_iter()
            .enumerate()
    {
        let object = crate::object::library::builtin(name).expect("a built-in object");
        cases.push(
            OpCase::new(
                "proximity",
                format!("pose_points {name} {frames} frames x {n} points translate={translate}"),
                pose_inputs(frames, n, 900 + i as u64),
                PoseCall { object, translate },
            )
            .tolerance(2e-6, 1e-5),
        );
    }

    // The states of the same slots: Gram–Schmidt rounds differently on the GPU (its
    // reciprocal square root), to an ulp or two of unit columns.
    for (i, (name, frames)) in [("laptop", 64), ("drawer", 7), ("cube", 2)].into_iter().enumerate() {
        let object = crate::object::library::builtin(name).expect("a built-in object");
        let mut inputs = pose_inputs(frames, 1, 940 + i as u64);
        inputs.truncate(1);
        cases.push(
            OpCase::new(
                "proximity",
                format!("object_states {name} {frames} frames"),
                inputs,
                StatesCall { object },
            )
            .tolerance(1e-6, 1e-6),
        );
    }

    // The cue against the object posed on the device: joints within 25 cm of each frame's
    // object origin, so some are inside, some on the mask's edge and most beyond it. The
    // nearest points agree as in the cue cases below, from soups posed to the rounding of
    // `pose_points`.
    for (i, (name, frames, j)) in
        [("laptop", 5, 42), ("drawer", 3, 21), ("cube", 2, 7)].into_iter().enumerate()
    {
        let object = crate::object::library::builtin(name).expect("a built-in object");
        let seed = 960 + i as u64;
        let mut inputs = pose_inputs(frames, 1, seed);
        inputs.truncate(1);
        let offsets = crate::backend::cases::random(&[frames, j, 3], seed + 2, 0.25);
        let joints: Vec<f32> = offsets
            .data()
            .chunks_exact(3 * j)
            .zip(inputs[0].data().chunks_exact(10))
            .flat_map(|(frame, o)| frame.chunks_exact(3).flat_map(move |d| [0, 1, 2].map(|k| o[k] + d[k])))
            .collect();
        inputs.push(HostTensor::new(&[frames, j, 3], joints).expect("shape and data agree"));
        cases.push(
            OpCase::new(
                "proximity",
                format!("pose_soups {name} {frames} frames, cue of {j} joints"),
                inputs,
                PosedCueCall { object },
            )
            .tolerance(1e-4, 1e-5),
        );
    }

    // Joints 5.5–8 cm from each frame's box centre: outside the box (half-diagonal 5.4 cm), where
    // the nearest point of a convex object is unique (an inside point can be equally near two
    // faces, and either answer is right), some within the 2 cm mask. The nearest point and its
    // distance agree to a few ulps of the coordinates (5e-7 m + 4e-7·|p|, docs/engine.md); the
    // weight exp(−η d) moves η = 100 times as much.
    [(1usize, 2usize), (5, 2), (64, 1), (64, 2)]
        .into_iter()
        .map(|(frames, hands)| {
            let seed = 77 + frames as u64 + hands as u64;
            let direction = crate::backend::cases::random(&[frames, hands, 21, 3], seed, 1.0);
            let radius = crate::backend::cases::random(&[frames, hands, 21], seed + 1, 1.0);
            let mut joints = Vec::with_capacity(direction.numel());
            for (i, (d, r)) in direction.data().chunks_exact(3).zip(radius.data()).enumerate() {
                let frame = i / (hands * 21);
                let d = glam::Vec3::from_slice(d).normalize_or(glam::Vec3::Y);
                let p = glam::Vec3::X * (0.01 * frame as f32) + d * (0.0675 + 0.0125 * r);
                joints.extend(p.to_array());
            }
            let joints = HostTensor::new(&[frames, hands, 21, 3], joints).expect("shape and data agree");
            OpCase::new(
                "proximity",
                format!("proximity_cue {frames} frames x {hands} hands"),
                vec![joints],
                CueCall { frames },
            )
            .tolerance(1e-4, 1e-5)
        })
        .for_each(|case| cases.push(case));
    cases
}
