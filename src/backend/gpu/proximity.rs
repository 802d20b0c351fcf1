//! Proximity on the GPU (`shaders/proximity.wgsl`): the nearest point of a posed object's
//! triangle soup to a batch of query points, and the ProxiRefine cue built from it. Both are
//! recorded like every other op, so they run inside a sampling loop without read-back; the CPU
//! reference is [`crate::geometry::proximity::ProximityScene`].

use bytemuck::{Pod, Zeroable};

use super::{grid_1d, u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, MAX_GROUPS_PER_AXIS};
use crate::error::{Error, Result};
use crate::geometry::proximity::{points_lead_shape, ProxiCueParams, JOINT_CUE_WIDTH};
use crate::geometry::TriMesh;
use crate::tensor::{numel, HostTensor};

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
            bindings: &[
                points_m.buffer(),
                triangles.soup.buffer(),
                out.point.buffer(),
                out.distance.buffer(),
                out.part_face.buffer(),
            ],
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
            bindings: &[
                joints_m.buffer(),
                nearest.point.buffer(),
                nearest.distance.buffer(),
                cue.buffer(),
                mask.buffer(),
            ],
            params: bytemuck::bytes_of(&uniform),
            grid: Grid::Threads { threads: n, per_group: POINTS_PER_GROUP },
        })?;
        Ok(GpuProxiCue { cue, mask, nearest })
    }
}
