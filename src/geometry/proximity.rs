//! Proximity between query points (hand joints, hand vertices) and a posed object: the nearest
//! surface point with its distance, part and face, the inside test and the signed distance
//! (penetration depth), and the ProxiRefine cue built from the nearest points (DESIGN.md §5).
//!
//! The object arrives as world-space part meshes in metres (`&[TriMesh]`, the index is the part
//! id). [`ProximityScene`] is built once per posed object on parry3d's BVH and answers batches of
//! points on the CPU. The GPU twin of [`ProximityScene::nearest`] and [`ProximityScene::proxi_cue`]
//! is [`crate::GpuBackend::nearest_surface`] and [`crate::GpuBackend::proxi_cue`]
//! (`shaders/proximity.wgsl`), which keep their results on the device for the sampling loop.
//!
//! A part may consist of several closed shells that overlap; a point is inside the part if it is
//! inside any of them. The scene welds vertices at equal positions and splits every part into
//! shells (faces connected through shared edges), so the inside test of each shell runs on its
//! own closed, consistently oriented mesh (angle-weighted pseudo-normals, Bærentzen & Aanæs 2005).

use std::collections::HashMap;

use glam::{Affine3A, Vec3};
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags, Triangle};
use rayon::prelude::*;

use super::TriMesh;
use crate::error::{Error, Result};
use crate::tensor::HostTensor;

/// Numbers per joint in the ProxiRefine cue: `[joint − nearest (3), d, exp(−η d)]`.
pub const JOINT_CUE_WIDTH: usize = 5;

/// Query points per rayon task: a BVH query takes a microsecond or two, so smaller tasks would be
/// dominated by scheduling.
const POINTS_PER_TASK: usize = 256;

/// A shell's volume below this times its bounding-box diagonal cubed counts as zero: the float
/// noise of a flat closed shell is ~1e-9 of it (the tests' tilted, squashed tetrahedron), a
/// 1 mm-thick 10 cm square plate ~4e-3.
const ZERO_VOLUME: f32 = 1e-5;

/// The nearest point of an object's surface to one query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// The nearest surface point, world frame, metres.
    pub point: Vec3,
    /// Unsigned distance from the query point to `point`, metres.
    pub distance: f32,
    /// The part the point lies on (index into the scene's part list).
    pub part: u32,
    /// The face the point lies on, an index into that part's `TriMesh::faces`. Where several
    /// faces are equally near (a shared edge or vertex), any of them.
    pub face: u32,
}

/// The two constants of the ProxiRefine cue.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProxiCueParams {
    /// Decay rate η of the proximity weight `exp(−η d)`, per metre (DESIGN.md: 100 m⁻¹).
    pub eta_per_m: f32,
    /// A joint is in the proximity mask when its distance `d` is below this, metres (2 cm).
    pub mask_below_m: f32,
}

impl Default for ProxiCueParams {
    fn default() -> Self {
        Self { eta_per_m: 100.0, mask_below_m: 0.02 }
    }
}

impl ProxiCueParams {
    /// Fails unless both constants are finite and not negative.
    pub fn check(&self) -> Result<()> {
        for (name, v) in [("eta_per_m", self.eta_per_m), ("mask_below_m", self.mask_below_m)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(
                    "ProxiCueParams",
                    format!("{name} must be finite and >= 0, got {v}"),
                ));
            }
        }
        Ok(())
    }

    /// The cue row `[joint − nearest (3), d, exp(−η d)]` of one joint and whether it is in the
    /// mask (`d < mask_below_m`). Positions in metres, world frame; `distance_m = |joint − nearest|`.
    pub fn cue(&self, joint: Vec3, nearest: Vec3, distance_m: f32) -> ([f32; JOINT_CUE_WIDTH], bool) {
        let offset = joint - nearest;
        let row = [offset.x, offset.y, offset.z, distance_m, (-self.eta_per_m * distance_m).exp()];
        (row, distance_m < self.mask_below_m)
    }
}

/// The ProxiRefine cue of a batch of joints.
#[derive(Clone, Debug, PartialEq)]
pub struct ProxiCue {
    /// `[.., JOINT_CUE_WIDTH]`: per joint `[joint − nearest (3), d, exp(−η d)]`, metres.
    pub cue: HostTensor,
    /// `[..]`: 1 where `d < mask_below_m`, else 0.
    pub mask: HostTensor,
    /// The nearest surface point of each joint, in the joints' row-major order (the contact
    /// targets of ProxiRefine's loss).
    pub nearest: Vec<SurfacePoint>,
}

/// The reach of the bounded first search of [`Shell::depth`] (metres).
const NEAR_SURFACE_M: f32 = 0.01;

/// One closed shell of a part, as its own oriented mesh for the inside test.
#[derive(Debug)]
struct Shell {
    part: u32,
    mesh: ParryMesh,
    lo: Vec3,
    hi: Vec3,
}

impl Shell {
    /// The depth of `p` below this shell's surface (0 on it), or `None` outside.
    fn depth(&self, p: Vec3) -> Option<f32> {
        if !(p.cmpge(self.lo).all() && p.cmple(self.hi).all()) {
            return None;
        }
        // Most queried points lie near the surface: a search bounded to a short distance prunes
        // the BVH hard, and only points farther out than that need the unbounded search.
        let (proj, _) = self
            .mesh
            .project_local_point_and_get_location_with_max_dist(p, false, NEAR_SURFACE_M)
            .unwrap_or_else(|| self.mesh.project_local_point_and_get_location(p, false));
        proj.is_inside.then(|| (p - proj.point).length())
    }
}

/// A posed object prepared for proximity queries: world-space part meshes in metres, built once
/// per pose (a BVH over all triangles for the nearest point, and one oriented mesh per closed
/// shell for the inside test).
#[derive(Debug)]
pub struct ProximityScene {
    surface: ParryMesh,
    /// `part_first_face[p]` is the index of part `p`'s first triangle in `surface`; one entry
    /// more than there are parts.
    part_first_face: Vec<u32>,
    shells: Vec<Shell>,
    /// Why the inside test is undefined for this object (an open or inward-facing shell).
    not_solid: Option<String>,
}

impl ProximityScene {
    /// Prepares `parts` (world frame, metres; index = part id) for queries. Fails on an empty
    /// part list or an invalid mesh (see [`TriMesh::validate`]). Open or inward-facing shells
    /// are accepted here; nearest-point queries work on any mesh, while [`Self::signed_distance`]
    /// and [`Self::containing_part`] then fail with the reason.
    pub fn new(parts: &[TriMesh]) -> Result<Self> {
        if parts.is_empty() {
            return Err(Error::invalid("ProximityScene", "the object has no parts"));
        }
        for (p, part) in parts.iter().enumerate() {
            part.validate(&format!("part {p}"))?;
        }
        let total = |count: fn(&TriMesh) -> usize, what: &str| {
            u32::try_from(parts.iter().map(count).sum::<usize>()).map_err(|_| {
                Error::invalid("ProximityScene", format!("the object has more than 2^32 {what}"))
            })
        };
        total(|m| m.positions.len(), "vertices")?;
        total(|m| m.faces.len(), "faces")?;
        let mut vertices = Vec::new();
        let mut indices = Vec::new();
        let mut part_first_face = vec![0u32];
        let mut shells = Vec::new();
        let mut not_solid = None;
        for (p, part) in parts.iter().enumerate() {
            let offset = vertices.len() as u32;
            vertices.extend_from_slice(&part.positions);
            indices.extend(part.faces.iter().map(|f| f.map(|v| v + offset)));
            part_first_face.push(indices.len() as u32);
            for faces in split_shells(part) {
                match solid_shell(p as u32, part, &faces) {
                    Ok(Some(shell)) => shells.push(shell),
                    Ok(None) => {}
                    Err(why) => {
                        not_solid.get_or_insert(format!("part {p}: {why}"));
                    }
                }
            }
        }
        let surface = ParryMesh::new(vertices, indices)
            .map_err(|e| Error::invalid("ProximityScene", format!("building the BVH failed: {e:?}")))?;
        Ok(Self { surface, part_first_face, shells, not_solid })
    }

    /// Number of parts.
    pub fn part_count(&self) -> usize {
        self.part_first_face.len() - 1
    }

    /// Number of triangles over all parts.
    pub fn triangle_count(&self) -> usize {
        *self.part_first_face.last().expect("one entry per part plus one") as usize
    }

    /// Whether every shell is closed and faces outward, i.e. whether the inside test and the
    /// signed distance are defined. The error says which part and edge break it.
    pub fn check_solid(&self) -> Result<()> {
        match &self.not_solid {
            None => Ok(()),
            Some(why) => Err(Error::invalid(
                "ProximityScene",
                format!("the inside test needs closed, outward-facing shells: {why}"),
            )),
        }
    }

    /// The nearest surface point of each of `points_m` (world frame, metres), over the triangles
    /// of all parts. Fails on a non-finite point, naming its index.
    pub fn nearest(&self, points_m: &[Vec3]) -> Result<Vec<SurfacePoint>> {
        check_points(points_m)?;
        points_m
            .par_iter()
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .map(|(i, &p)| self.nearest_one(i, p))
            .collect()
    }

    /// For each of `points_m` (world frame, metres), the lowest part id whose solid contains it
    /// (points on the surface count as inside), or `None`. Fails on a non-finite point, or if a
    /// shell is open or faces inward ([`Self::check_solid`]).
    pub fn containing_part(&self, points_m: &[Vec3]) -> Result<Vec<Option<u32>>> {
        self.check_solid()?;
        check_points(points_m)?;
        Ok(points_m
            .par_iter()
            .with_min_len(POINTS_PER_TASK)
            .map(|&p| self.shells.iter().find(|s| s.depth(p).is_some()).map(|s| s.part))
            .collect())
    }

    /// Signed distance of each of `points_m` (world frame, metres) to the object, in metres:
    /// positive outside (the distance to the nearest surface point), negative inside (minus the
    /// penetration depth). Shells combine as a union by the rule `min` over shells: exact outside
    /// and for a point inside one shell; inside several overlapping shells it is minus the
    /// largest of their depths, which can understate the depth below the union's surface. Fails
    /// like [`Self::containing_part`].
    pub fn signed_distance(&self, points_m: &[Vec3]) -> Result<Vec<f32>> {
        self.check_solid()?;
        check_points(points_m)?;
        points_m
            .par_iter()
            .with_min_len(POINTS_PER_TASK)
            .enumerate()
            .map(|(i, &p)| {
                let depth = self.shells.iter().filter_map(|s| s.depth(p)).reduce(f32::max);
                match depth {
                    Some(depth) => Ok(-depth),
                    None => Ok(self.nearest_one(i, p)?.distance),
                }
            })
            .collect()
    }

    /// How deep `point_m` (world frame, metres) lies inside the object: the largest depth below
    /// the surface of a shell that contains it, 0 outside (points on the surface count as depth 0).
    /// The cheap half of [`Self::signed_distance`] for penetration checks: a point outside every
    /// shell's bounding box costs a few comparisons. Fails like [`Self::containing_part`].
    pub fn depth(&self, point_m: Vec3) -> Result<f32> {
        self.check_solid()?;
        check_points(&[point_m])?;
        Ok(self.depth_unchecked(point_m))
    }

    /// [`Self::depth`] for a solid scene and a finite point, which the caller has checked.
    pub(crate) fn depth_unchecked(&self, point_m: Vec3) -> f32 {
        self.shells.iter().filter_map(|s| s.depth(point_m)).fold(0.0, f32::max)
    }

    /// The distance from `point_m` (world frame, metres, finite) to the nearest surface point,
    /// or `None` when it is farther than `max_m`.
    pub(crate) fn distance_within(&self, point_m: Vec3, max_m: f32) -> Option<f32> {
        self.surface
            .project_local_point_and_get_location_with_max_dist(point_m, false, max_m)
            .map(|(proj, _)| (point_m - proj.point).length())
    }

    /// The nearest surface point to `point_m` (world frame, metres, finite), or `None` when it
    /// is farther than `max_m`.
    pub(crate) fn nearest_point_within(&self, point_m: Vec3, max_m: f32) -> Option<Vec3> {
        self.surface
            .project_local_point_and_get_location_with_max_dist(point_m, false, max_m)
            .map(|(proj, _)| proj.point)
    }

    /// The ProxiRefine cue of `joints_m: [.., 3]` (world frame, metres): `cue [.., JOINT_CUE_WIDTH]`,
    /// `mask [..]` and the nearest points. Fails on a shape whose last axis is not 3, invalid
    /// `params` or a non-finite joint.
    pub fn proxi_cue(&self, joints_m: &HostTensor, params: &ProxiCueParams) -> Result<ProxiCue> {
        params.check()?;
        let lead = points_lead_shape("proxi_cue", joints_m.shape())?;
        let joints: Vec<Vec3> = joints_m.data().chunks_exact(3).map(Vec3::from_slice).collect();
        let nearest = self.nearest(&joints)?;
        let mut cue = Vec::with_capacity(joints.len() * JOINT_CUE_WIDTH);
        let mut mask = Vec::with_capacity(joints.len());
        for (&joint, s) in joints.iter().zip(&nearest) {
            let (row, near) = params.cue(joint, s.point, s.distance);
            cue.extend_from_slice(&row);
            mask.push(if near { 1.0 } else { 0.0 });
        }
        let mut cue_shape = lead.to_vec();
        cue_shape.push(JOINT_CUE_WIDTH);
        Ok(ProxiCue { cue: HostTensor::new(&cue_shape, cue)?, mask: HostTensor::new(lead, mask)?, nearest })
    }

    fn nearest_one(&self, i: usize, p: Vec3) -> Result<SurfacePoint> {
        let (proj, (triangle, _)) = self
            .surface
            .project_local_point_and_get_location_with_max_dist(p, false, f32::MAX)
            .ok_or_else(|| {
                Error::invalid(
                    "proximity query",
                    format!("point {i} at {p:?} is too far out to measure in f32"),
                )
            })?;
        let part = self.part_first_face.partition_point(|&first| first <= triangle) - 1;
        Ok(SurfacePoint {
            point: proj.point,
            distance: (p - proj.point).length(),
            part: part as u32,
            face: triangle - self.part_first_face[part],
        })
    }
}

/// The leading shape of a `[.., 3]` batch of points, or a shape error naming `op`.
pub(crate) fn points_lead_shape<'a>(op: &'static str, shape: &'a [usize]) -> Result<&'a [usize]> {
    match shape.split_last() {
        Some((3, lead)) => Ok(lead),
        _ => Err(Error::shape(op, format!("points must be [.., 3], got {shape:?}"))),
    }
}

fn check_points(points: &[Vec3]) -> Result<()> {
    match points.iter().position(|p| !p.is_finite()) {
        Some(i) => {
            Err(Error::invalid("proximity query", format!("point {i} is not finite: {:?}", points[i])))
        }
        None => Ok(()),
    }
}

/// The faces of `part` grouped into shells: connected through shared edges once vertices at
/// equal positions are welded. Each shell is its faces re-indexed onto welded vertices, which
/// are indices into `part.positions` (the first vertex at each position). Faces that collapse
/// under welding (two corners at one position) have no area and belong to no shell.
fn split_shells(part: &TriMesh) -> Vec<Vec<[u32; 3]>> {
    // -0.0 + 0.0 is +0.0, so both zeros weld.
    let key = |p: Vec3| (p + Vec3::ZERO).to_array().map(f32::to_bits);
    let mut first_at: HashMap<[u32; 3], u32> = HashMap::new();
    let weld: Vec<u32> = part
        .positions
        .iter()
        .enumerate()
        .map(|(i, &p)| *first_at.entry(key(p)).or_insert(i as u32))
        .collect();
    let faces: Vec<[u32; 3]> = part
        .faces
        .iter()
        .map(|f| f.map(|v| weld[v as usize]))
        .filter(|f| f[0] != f[1] && f[1] != f[2] && f[0] != f[2])
        .collect();
    let mut root: Vec<usize> = (0..faces.len()).collect();
    fn find(root: &mut [usize], mut f: usize) -> usize {
        while root[f] != f {
            root[f] = root[root[f]];
            f = root[f];
        }
        f
    }
    let mut edge_face: HashMap<(u32, u32), usize> = HashMap::new();
    for (f, face) in faces.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (face[k], face[(k + 1) % 3]);
            let other = *edge_face.entry((a.min(b), a.max(b))).or_insert(f);
            let (ra, rb) = (find(&mut root, f), find(&mut root, other));
            root[ra.max(rb)] = ra.min(rb);
        }
    }
    let mut shells: Vec<Vec<[u32; 3]>> = Vec::new();
    let mut shell_of_root: HashMap<usize, usize> = HashMap::new();
    for (f, &face) in faces.iter().enumerate() {
        let r = find(&mut root, f);
        let s = *shell_of_root.entry(r).or_insert_with(|| {
            shells.push(Vec::new());
            shells.len() - 1
        });
        shells[s].push(face);
    }
    shells
}

/// The inside-test mesh of one shell of `part`; `None` for a shell without area, an error (the
/// reason) for one that is open or faces inward.
fn solid_shell(
    part_id: u32,
    part: &TriMesh,
    faces: &[[u32; 3]],
) -> std::result::Result<Option<Shell>, String> {
    let mut compact: HashMap<u32, u32> = HashMap::new();
    let mut positions = Vec::new();
    let faces: Vec<[u32; 3]> = faces
        .iter()
        .map(|f| {
            f.map(|v| {
                *compact.entry(v).or_insert_with(|| {
                    positions.push(part.positions[v as usize]);
                    positions.len() as u32 - 1
                })
            })
        })
        .collect();
    let shell = TriMesh { positions, faces };
    if let Err((a, b)) = shell.check_watertight() {
        let (pa, pb) = (shell.positions[a as usize], shell.positions[b as usize]);
        return Err(format!(
            "a shell is not closed: the edge {pa} -> {pb} is not matched by exactly one opposite edge"
        ));
    }
    // A closed shell of (numerically) zero volume, such as a flat polygon covered twice, encloses
    // nothing. The volume is summed about the shell's centre: far from the origin, summing about
    // the origin would cancel terms much larger than the volume.
    let (lo, hi) = shell.bounds();
    let volume = shell.transformed(&Affine3A::from_translation(-(lo + hi) / 2.0)).signed_volume();
    if volume.abs() <= ZERO_VOLUME * (hi - lo).length().powi(3) {
        return Ok(None);
    }
    if volume < 0.0 {
        return Err(format!("a shell with {} faces winds inward (negative volume)", shell.faces.len()));
    }
    // Zero-area faces have no normal; their points lie on their neighbours' edges, and parry
    // would read a point projecting onto one as inside.
    let faces: Vec<[u32; 3]> = shell
        .faces
        .iter()
        .copied()
        .filter(|f| {
            let [a, b, c] = f.map(|v| shell.positions[v as usize]);
            Triangle::new(a, b, c).normal().is_some()
        })
        .collect();
    let mesh = ParryMesh::with_flags(shell.positions, faces, TriMeshFlags::ORIENTED)
        .map_err(|e| format!("building the shell's BVH failed: {e:?}"))?;
    Ok(Some(Shell { part: part_id, mesh, lo, hi }))
}
