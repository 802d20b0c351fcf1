//! An object prepared for the generator: its parts as proximity scenes in their own frames (built
//! once, queried through the part transforms of any state), the table, and the surface samples
//! the grasp search and the labels use.

use glam::{Affine3A, Vec3};

use crate::error::{Error, Result};
use crate::geometry::proximity::ProximityScene;
use crate::object::SURFACE_POINTS_SEED;
use crate::object::{ArticulatedObject, ObjectState, PartId, SurfaceSamples};

/// Surface samples the grasp search draws its targets from.
const SITE_SAMPLES: usize = 2048;
/// Their seed (any fixed value; not the label points' seed, so sites and labels differ).
const SITE_SEED: u64 = 0x5349_5445; // "SITE"

/// One part: its proximity scene in the part's own frame (the object frame at articulation 0).
pub(crate) struct ScenePart {
    pub id: PartId,
    pub scene: ProximityScene,
    /// Bounds in the part's frame.
    pub lo: Vec3,
    pub hi: Vec3,
}

/// An object with everything the generator asks of it.
pub(crate) struct SynthObject {
    pub object: ArticulatedObject,
    /// Where it came from: a built-in name, or the path of a user spec.
    pub source: String,
    pub parts: Vec<ScenePart>,
    /// Candidate grasp sites (object frame at articulation 0, with normals and part ids).
    pub sites: SurfaceSamples,
    /// The label points: M surface points at rest, as the pipeline samples them.
    pub points: SurfaceSamples,
    /// Every third mesh vertex of each part (part frame), for the check that the object stays
    /// above the table.
    pub hull: Vec<(PartId, Vec<Vec3>)>,
}

impl SynthObject {
    pub fn new(object: ArticulatedObject, source: String, label_points: usize) -> Result<Self> {
        let mut parts = Vec::new();
        for (id, part) in object.parts() {
            // One scene entry per shell: shells of a part may touch (the walls of a box), and each
            // must stay a closed solid of its own for the inside test.
            let scene = ProximityScene::new(part.shells())?;
            scene.check_solid().map_err(|e| {
                Error::invalid("synth", format!("object '{}', {} part: {e}", object.name(), id.name()))
            })?;
            let (lo, hi) = part.mesh().bounds();
            parts.push(ScenePart { id, scene, lo, hi });
        }
        let sites = object.sample_surface(SITE_SAMPLES, SITE_SEED);
        let points = object.sample_surface(label_points, SURFACE_POINTS_SEED);
        let hull = object
            .parts()
            .map(|(id, part)| (id, part.mesh().positions.iter().step_by(3).copied().collect()))
            .collect();
        Ok(Self { object, source, parts, sites, points, hull })
    }

    pub fn name(&self) -> &str {
        self.object.name()
    }

    pub fn articulated(&self) -> bool {
        self.object.part(PartId::Moving).is_some()
    }

    /// The obstacles of the object at `state`, with or without the table top (`y = 0`).
    pub fn posed(&self, state: &ObjectState, table: bool) -> Posed<'_> {
        let from_part: Vec<Affine3A> =
            self.parts.iter().map(|p| self.object.part_transform(p.id, state)).collect();
        let to_part = from_part.iter().map(Affine3A::inverse).collect();
        Posed { object: self, to_part, from_part, table, only: None }
    }
}

/// An object's parts at one state, for depth and distance queries of world points.
pub(crate) struct Posed<'o> {
    object: &'o SynthObject,
    /// World → part frame, per part.
    to_part: Vec<Affine3A>,
    /// Part frame → world, per part.
    from_part: Vec<Affine3A>,
    table: bool,
    /// Restrict the queries to one part.
    only: Option<PartId>,
}

impl Posed<'_> {
    /// The same state with only part `id` (the others ignored, the table kept).
    pub fn only(mut self, id: PartId) -> Self {
        self.only = Some(id);
        self
    }

    /// The same state without part `id`.
    pub fn without(self, id: PartId) -> Self {
        let other = self.object.parts.iter().map(|p| p.id).find(|&p| p != id);
        match other {
            Some(other) => self.only(other),
            None => {
                let mut s = self;
                s.to_part.clear();
                s.from_part.clear();
                s
            }
        }
    }

    /// The queried parts with their world → part transforms, each with its index in the
    /// object's part order.
    fn indexed_parts(&self) -> impl Iterator<Item = (usize, (&ScenePart, &Affine3A))> {
        self.object
            .parts
            .iter()
            .zip(&self.to_part)
            .enumerate()
            .filter(move |(_, (p, _))| self.only.is_none_or(|o| o == p.id))
    }

    fn parts(&self) -> impl Iterator<Item = (&ScenePart, &Affine3A)> {
        self.indexed_parts().map(|(_, part)| part)
    }

    /// How deep the world point `p` lies inside the object or below the table, metres (0 outside).
    pub fn depth(&self, p: Vec3) -> f32 {
        let table = if self.table { (-p.y).max(0.0) } else { 0.0 };
        self.parts().fold(table, |deepest, (part, to_part)| {
            let q = to_part.transform_point3(p);
            if q.cmplt(part.lo).any() || q.cmpgt(part.hi).any() {
                deepest
            } else {
                deepest.max(part.scene.depth_unchecked(q))
            }
        })
    }

    /// The deepest of `points`.
    pub fn max_depth(&self, points: &[Vec3]) -> f32 {
        points.iter().fold(0.0, |d, &p| d.max(self.depth(p)))
    }

    /// Whether some point of `points` lies deeper than `limit`: [`Self::max_depth`] `> limit`,
    /// stopping at the first such point.
    pub fn any_deeper(&self, points: &[Vec3], limit: f32) -> bool {
        points.iter().any(|&p| self.depth(p) > limit)
    }

    /// Whether the hand is deeper than `limit`: [`Self::hand_depth`] `> limit`, stopping at the
    /// first vertex or pair that shows it.
    pub fn hand_deeper(&self, vertices: &[Vec3], across: &[[u32; 2]], limit: f32) -> bool {
        self.any_deeper(vertices, limit)
            || across.iter().any(|&[a, b]| {
                let (a, b) = (vertices[a as usize], vertices[b as usize]);
                let inside = self.depth(0.5 * (a + b));
                inside > 0.0 && inside + 0.5 * a.distance(b) > limit
            })
    }

    /// How deep a hand whose posed vertices are `vertices` is in the object or the table, for
    /// the hand as a solid: the deepest vertex, or, where the midpoint of a pair of vertices
    /// facing each other across the hand (`across`) is inside, that midpoint's depth plus half
    /// the hand's thickness there. A vertex's own depth is at most half the thickness of a thin
    /// part (3.5 mm in a 7 mm lid) even when a finger passes right through it; the midpoints
    /// see the part between the two skins.
    pub fn hand_depth(&self, vertices: &[Vec3], across: &[[u32; 2]]) -> f32 {
        across.iter().fold(self.max_depth(vertices), |deepest, &[a, b]| {
            let (a, b) = (vertices[a as usize], vertices[b as usize]);
            let inside = self.depth(0.5 * (a + b));
            if inside > 0.0 {
                deepest.max(inside + 0.5 * a.distance(b))
            } else {
                deepest
            }
        })
    }

    /// Whether some point of `points` is within `within` (metres) of the object's surface (or
    /// inside it).
    pub fn touches(&self, points: &[Vec3], within: f32) -> bool {
        points.iter().any(|&p| self.distance_within(p, within).is_some())
    }

    /// The distance from `p` to the object's surface when it is within `max` (0 inside).
    pub fn distance_within(&self, p: Vec3, max: f32) -> Option<f32> {
        self.nearest_part_within(p, max).map(|(_, d)| d)
    }

    /// The part (its index in the object's part order, base first) whose surface is nearest to
    /// `p`, with that distance (0 inside), when it is within `max`.
    pub fn nearest_part_within(&self, p: Vec3, max: f32) -> Option<(usize, f32)> {
        self.indexed_parts()
            .filter_map(|(index, (part, to_part))| {
                let q = to_part.transform_point3(p);
                if q.cmplt(part.lo - max).any() || q.cmpgt(part.hi + max).any() {
                    return None;
                }
                if part.scene.depth_unchecked(q) > 0.0 {
                    return Some((index, 0.0));
                }
                part.scene.distance_within(q, max).map(|d| (index, d))
            })
            .reduce(|a, b| if b.1 < a.1 { b } else { a })
    }

    /// Where the world point `p` leaves the object when it is inside: the nearest surface point
    /// (world) of the part it lies deepest in, with that depth (metres); `None` outside. The
    /// table does not count.
    pub fn exit(&self, p: Vec3) -> Option<(Vec3, f32)> {
        self.indexed_parts()
            .filter_map(|(index, (part, to_part))| {
                let q = to_part.transform_point3(p);
                if q.cmplt(part.lo).any() || q.cmpgt(part.hi).any() {
                    return None;
                }
                let depth = part.scene.depth_unchecked(q);
                if depth <= 0.0 {
                    return None;
                }
                let s = part.scene.nearest_point_within(q, depth + 1e-3)?;
                Some((self.from_part[index].transform_point3(s), depth))
            })
            .reduce(|a, b| if b.1 > a.1 { b } else { a })
    }

    /// The nearest surface point (world) to the world point `p`, with its distance, when it is
    /// within `max` (metres); the distance is 0 for a point inside.
    pub fn nearest_point_within(&self, p: Vec3, max: f32) -> Option<(Vec3, f32)> {
        self.nearest_of([p], max).map(|(_, s, d)| (s, d))
    }

    /// Of `points`, the first whose [`Self::nearest_point_within`] distance (within `max`) is the
    /// least: its index, its nearest surface point (world) and that distance (0 inside). The
    /// same as reducing [`Self::nearest_point_within`] over the points, keeping the first of
    /// equal distances, but each query after the first hit searches only within the least
    /// distance found so far, and none runs once a point inside is found.
    pub fn nearest_of(&self, points: impl IntoIterator<Item = Vec3>, max: f32) -> Option<(usize, Vec3, f32)> {
        let mut best: Option<(usize, Vec3, f32)> = None;
        for (i, p) in points.into_iter().enumerate() {
            // A later point must come strictly nearer to replace the best; nothing is nearer
            // than inside.
            let bound = match best {
                Some((_, _, 0.0)) => break,
                Some((_, _, d)) => d.min(max),
                None => max,
            };
            let mut point: Option<(Vec3, f32)> = None;
            for (index, (part, to_part)) in self.indexed_parts() {
                let q = to_part.transform_point3(p);
                // The part's bounds hold its surface, so a point beyond them by more than the
                // bound is outside the part and farther than the bound from its surface.
                if q.cmplt(part.lo - bound).any() || q.cmpgt(part.hi + bound).any() {
                    continue;
                }
                // Inside: distance 0 whatever the bound, with the surface point within `max`.
                let found = if part.scene.depth_unchecked(q) > 0.0 {
                    part.scene.nearest_point_within(q, max).map(|s| (s, 0.0))
                } else {
                    part.scene.nearest_point_within(q, bound).map(|s| (s, q.distance(s)))
                };
                if let Some((s, d)) = found {
                    if point.is_none_or(|(_, pd)| d < pd) {
                        point = Some((self.from_part[index].transform_point3(s), d));
                    }
                }
            }
            if let Some((s, d)) = point {
                if best.is_none_or(|(_, _, bd)| d < bd) {
                    best = Some((i, s, d));
                }
            }
        }
        best
    }

    /// Every part's transform (part frame → world), in the object's part order.
    pub fn part_transforms(&self) -> &[Affine3A] {
        &self.from_part
    }

    /// The world point `p` in the frame of part `index` (the object's part order, base first).
    pub fn in_part_frame(&self, index: usize, p: Vec3) -> Vec3 {
        self.to_part[index].transform_point3(p)
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::SynthObject;
    use crate::hand::HandModel;
    use crate::object::{library, ArticulatedObject, Joint};
    use crate::synth::kinematics::HandKinematics;

    /// Fingers pushed flat through the edge of a 7 mm plate: every skin vertex is within 3.5 mm
    /// of a face, so the deepest vertex reads at most half the plate, though the fingers pass
    /// right through it; the hand as a solid reads the fingers' half thickness more.
    #[test]
    fn fingers_through_a_thin_plate_read_deeper_than_half_its_thickness() {
        let model = HandModel::load(crate::weights::hand_rig_path(None, None)).unwrap();
        let kin = HandKinematics::new(model.right()).unwrap();
        let thickness = 0.007;
        let plate = crate::geometry::shapes::cuboid(Vec3::new(0.3, thickness, 0.3)).unwrap();
        let info = library::builtin("cube").unwrap().info().clone();
        let object = ArticulatedObject::new(info, &plate, None, Joint::Rigid).unwrap();
        let object = SynthObject::new(object, "test".into(), 64).unwrap();
        let state = object.object.canonical_state(0.0);
        let (_, hi) = object.object.bounds(0.0);

        let rotation = kin.orientation(Vec3::NEG_Z, Vec3::NEG_Y);
        let pose = kin.pose(rotation, &crate::synth::kinematics::Flex::ZERO);
        let at_origin = kin.rig.pose(&kin.shaped, &pose, Vec3::ZERO).unwrap();
        // The middle finger's middle joint at the plate's mid-height, its tip 3 cm in from the
        // plate's front edge.
        let (pip, tip) = (at_origin.joints_m[5], at_origin.joints_m[17]);
        let wrist = Vec3::new(-pip.x, 0.5 * thickness - pip.y, hi.z - 0.03 - tip.z);
        let mut vertices = Vec::new();
        kin.vertices(&pose, wrist, &kin.all, &mut vertices);
        let posed = object.posed(&state, false);
        let vertex_depth = posed.max_depth(&vertices);
        let hand_depth = posed.hand_depth(&vertices, &kin.across);
        assert!(vertex_depth <= 0.5 * thickness + 1e-4, "vertex depth {vertex_depth}");
        assert!(hand_depth > 0.006, "the fingers through the plate read {hand_depth} m");
        // A hand resting on the plate reads no deeper than its vertices.
        let resting =
            Vec3::new(0.0, hi.y - at_origin.vertices_m.iter().map(|v| v.y).fold(f32::MAX, f32::min), 0.0);
        kin.vertices(&pose, resting, &kin.all, &mut vertices);
        assert_eq!(posed.hand_depth(&vertices, &kin.across), posed.max_depth(&vertices));
    }

    /// One point's nearest surface point within `max` by the plain reduction over the parts
    /// (each part searched within `max`; 0 inside), the reference for `nearest_of`.
    fn plain_nearest(posed: &super::Posed<'_>, p: Vec3, max: f32) -> Option<(Vec3, f32)> {
        posed
            .indexed_parts()
            .filter_map(|(index, (part, to_part))| {
                let q = to_part.transform_point3(p);
                let s = part.scene.nearest_point_within(q, max)?;
                let distance = if part.scene.depth_unchecked(q) > 0.0 { 0.0 } else { q.distance(s) };
                Some((posed.from_part[index].transform_point3(s), distance))
            })
            .reduce(|a, b| if b.1 < a.1 { b } else { a })
    }

    /// `nearest_of` (and `nearest_point_within`, which is `nearest_of` of one point) gives what
    /// the plain reduction over the parts and points gives (the first of the least distance):
    /// over clouds outside, touching and inside the laptop's two parts,
    /// opened and turned, with bounds from 1 mm to 1 m, for the whole object and one part.
    #[test]
    fn the_nearest_of_many_points_is_the_least_of_their_nearest_points() {
        use crate::object::{ObjectState, PartId};
        let laptop = library::builtin("laptop").unwrap();
        let object = SynthObject::new(laptop, "test".into(), 64).unwrap();
        let rest = object.object.canonical_state(1.2);
        let state = ObjectState::new(
            rest.translation + Vec3::new(0.05, 0.0, -0.02),
            glam::Mat3::from_rotation_y(0.4),
            1.2,
        );
        let (lo, hi) = object.object.bounds(1.2);
        let (centre, size) = (state.translation + 0.5 * (lo + hi), hi - lo);
        let mut draws = 0u64;
        let mut uniform = || {
            draws += 1;
            crate::rng::uniform(11, 0, draws)
        };
        let (mut inside, mut near, mut none) = (0, 0, 0);
        for (cloud, spread) in (0..60).map(|c| (c, [0.1f32, 0.6, 1.1, 3.0][c % 4])) {
            // 40 points around a point of the object's box, `spread` times its size across.
            let anchor = centre + (Vec3::new(uniform(), uniform(), uniform()) - 0.5) * size;
            let points: Vec<Vec3> = (0..40)
                .map(|_| anchor + (Vec3::new(uniform(), uniform(), uniform()) - 0.5) * size * spread)
                .collect();
            for max in [0.001, 0.01, 0.05, 1.0] {
                for posed in [object.posed(&state, false), object.posed(&state, false).only(PartId::Moving)] {
                    let want = points
                        .iter()
                        .enumerate()
                        .filter_map(|(i, &p)| plain_nearest(&posed, p, max).map(|(s, d)| (i, s, d)))
                        .reduce(|a, b| if b.2 < a.2 { b } else { a });
                    let got = posed.nearest_of(points.iter().copied(), max);
                    assert_eq!(got, want, "cloud {cloud}, max {max}");
                    assert_eq!(
                        posed.nearest_point_within(points[0], max),
                        plain_nearest(&posed, points[0], max),
                        "cloud {cloud}, max {max}: one point"
                    );
                    match want {
                        Some((_, _, 0.0)) => inside += 1,
                        Some(_) => near += 1,
                        None => none += 1,
                    }
                }
            }
        }
        // Clouds with a point inside, with only points outside within the bound, and with none
        // within it all occurred.
        assert!(inside > 20 && near > 20 && none > 20, "inside {inside}, near {near}, none {none}");
    }
}
