//! Surface points of an object at rest, the input of the object encoder (DESIGN.md §5).

use glam::Vec3;

use super::{ArticulatedObject, PartId};
use crate::rng;

/// The number of surface points the model takes (M in DESIGN.md §5).
pub const DEFAULT_SAMPLE_COUNT: usize = 1024;

/// The RNG stream surface sampling draws from: a stream of its own, so that sampling with a seed
/// does not reuse the numbers that the diffusion sampler (whose streams are step numbers) draws
/// with it.
pub const SURFACE_SAMPLE_STREAM: u64 = 0x5355_5246; // "SURF"

/// Points on an object's surface, one entry per point in each vector.
#[derive(Clone, Debug, PartialEq)]
pub struct SurfaceSamples {
    /// Positions in the object frame at articulation 0, metres.
    pub points: Vec<Vec3>,
    /// Unit outward normals of the faces the points lie on.
    pub normals: Vec<Vec3>,
    /// The part each point lies on.
    pub part_ids: Vec<PartId>,
}

/// The seed of an object's surface points as the engine and the data generator sample them:
/// fixed, so an object always gives the model the same M points (DESIGN.md §5: deterministic),
/// whatever the request's seed.
pub const SURFACE_POINTS_SEED: u64 = 0;
impl ArticulatedObject {
    /// `count` points on the surface of the object at rest (object frame, articulation 0),
    /// distributed by area over all triangles of all parts, with their part ids.
    ///
    /// Deterministic: the same object, count and seed give the same points on every machine.
    /// Point `i` draws `rng::uniform(seed, SURFACE_SAMPLE_STREAM, 3i + k)` for `k = 0, 1, 2`.
    /// The first picks the triangle by stratified sampling of the cumulative area: point `i` takes
    /// the area position `(i + u₀)/count` of the total, so a part with a fraction `f` of the
    /// area gets `f·count` points up to rounding (within one). The other two place the point
    /// uniformly in the triangle. Points come in part order (base first).
    pub fn sample_surface(&self, count: usize, seed: u64) -> SurfaceSamples {
        let triangles: Vec<(PartId, [Vec3; 3])> = self
            .parts()
            .flat_map(|(id, part)| {
                let mesh = part.mesh();
                (0..mesh.faces.len()).map(move |f| (id, mesh.triangle(f)))
            })
            .collect();
        let mut cumulative = Vec::with_capacity(triangles.len());
        let mut total = 0.0f64;
        for (_, [a, b, c]) in &triangles {
            total += f64::from(0.5 * (*b - *a).cross(*c - *a).length());
            cumulative.push(total);
        }
        let mut samples = SurfaceSamples {
            points: Vec::with_capacity(count),
            normals: Vec::with_capacity(count),
            part_ids: Vec::with_capacity(count),
        };
        let draw = |i: usize, k: u64| rng::uniform(seed, SURFACE_SAMPLE_STREAM, 3 * i as u64 + k);
        for i in 0..count {
            let target = (i as f64 + f64::from(draw(i, 0))) / count as f64 * total;
            let t = cumulative.partition_point(|&c| c <= target).min(triangles.len() - 1);
            let (id, [a, b, c]) = triangles[t];
            // Uniform in the triangle: barycentric (1 − √u, √u(1 − v), √u·v).
            let (su, v) = (draw(i, 1).sqrt(), draw(i, 2));
            samples.points.push(a * (1.0 - su) + b * (su * (1.0 - v)) + c * (su * v));
            samples.normals.push((b - a).cross(c - a).normalize_or_zero());
            samples.part_ids.push(id);
        }
        samples
    }
}
