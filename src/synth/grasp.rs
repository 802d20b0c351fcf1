//! Grasps found by search: put the open hand's palm over a surface point, move it in along the
//! surface normal until it meets the object, then close each finger until its segments meet the
//! surface (a segment that touches stops its joint and those before it; the joints after it keep
//! closing, so fingers wrap). Kept grasps penetrate the object and the table by at most
//! [`MAX_GRASP_DEPTH_M`], touch it with several segments, point the forearm towards the person,
//! and stay clear of the other part over the whole joint range.

use glam::{Affine3A, Mat3, Vec3};

use super::kinematics::{Flex, HandKinematics, THUMB};
use super::scene::{Posed, SynthObject};
use crate::hand::Side;
use crate::object::{Joint, ObjectState, PartId};
use crate::rng;

/// The deepest any vertex of a kept grasp may lie inside the object or the table (metres):
/// below the hold limit of a sequence, which articulation and another hand shape must not
/// push it past.
pub const MAX_GRASP_DEPTH_M: f32 = 0.0015;
/// A finger segment stops closing once it is this deep in the surface (metres): a touch.
const TOUCH_DEPTH_M: f32 = 0.0005;
/// A palm vertex this close to the surface counts as palm contact (metres).
const PALM_CONTACT_M: f32 = 0.002;
/// Steps over a joint's full flexion range while closing.
const CLOSE_STEPS: f32 = 32.0;
/// Bisection steps when a segment goes in.
const BISECT_STEPS: usize = 6;
/// The approach starts this far out along the normal and gives up this far in (metres).
const APPROACH_FROM_M: f32 = 0.05;
const APPROACH_TO_M: f32 = -0.03;
const APPROACH_STEP_M: f32 = 0.004;
/// Articulations sampled over the joint range when checking a grasp against the other part.
const RANGE_SAMPLES: usize = 13;

/// What a hand does with an object.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// Holds the moving part and moves it.
    Actuate,
    /// Holds the base of an articulated object steady.
    Steady,
    /// Holds a rigid object.
    Hold,
    /// Presses the palm on a top or side face to push, slide, turn or roll an object along
    /// the table without lifting it (any part; an articulated object stays closed).
    Press,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Actuate => "actuate",
            Role::Steady => "steady",
            Role::Hold => "hold",
            Role::Press => "press",
        }
    }

    /// The part the role's grasps are on; `None` for any part (a press on a closed lid moves
    /// the whole object as well as one on its base).
    fn part(self) -> Option<PartId> {
        match self {
            Role::Actuate => Some(PartId::Moving),
            Role::Steady | Role::Hold => Some(PartId::Base),
            Role::Press => None,
        }
    }

    /// Whether the role's grasps are found and used with the joint closed, whatever its range.
    fn closed_only(self) -> bool {
        matches!(self, Role::Hold | Role::Press)
    }
}

/// A grasp, in the frame of the part it holds (the part's mesh coordinates).
#[derive(Clone, Debug)]
pub struct Grasp {
    pub side: Side,
    pub role: Role,
    pub part: PartId,
    /// The hand's global orientation and wrist position in the part frame.
    pub rotation: Mat3,
    pub wrist: Vec3,
    /// Finger flexion of the closed grasp.
    pub flex: Flex,
    /// The outward surface normal at the grasped point (part frame): the hand comes in against
    /// it and leaves along it.
    pub normal: Vec3,
    /// The grasped point (part frame).
    pub point: Vec3,
    /// The direction the fingers point along the surface (part frame): with `point` and
    /// `normal` it fixes the hand's placement, so a grasp can be fitted again for another hand
    /// shape ([`refit`]).
    pub fingers: Vec3,
    /// The articulation the grasp was searched at (the object canonical otherwise).
    pub searched_at: f32,
    /// Finger segments touching the surface, and whether the palm does.
    pub touching_segments: usize,
    pub palm_contact: bool,
    /// Thumb and at least two finger segments touch: the grasp holds the object on its own.
    pub opposed: bool,
    /// The deepest vertex below the object or table surface at the grasp (metres).
    pub depth_m: f32,
    /// The grasp stays clear of the rest of the object for articulations from `clear_from` to
    /// `clear_until` (an interval around `searched_at`; the whole range for a rigid hold).
    pub clear_from: f32,
    pub clear_until: f32,
}

impl Grasp {
    /// Whether the grasp stays clear while the articulation moves between `a` and `b`.
    pub fn clear_between(&self, a: f32, b: f32) -> bool {
        self.clear_from <= a.min(b) && a.max(b) <= self.clear_until
    }

    /// The wrist and orientation in the world for a part placed by `part_to_world`.
    pub fn placed(&self, part_to_world: &Affine3A) -> (Vec3, Mat3) {
        (part_to_world.transform_point3(self.wrist), Mat3::from(part_to_world.matrix3) * self.rotation)
    }
}

/// The person's shoulder on `side`, relative to the object's centre, for a person standing in
/// front (+Z) of it, turned by `yaw` about +Y.
pub(crate) fn shoulder(side: Side, yaw: f32) -> Vec3 {
    let x = if side == Side::Right { 0.19 } else { -0.19 };
    Mat3::from_rotation_y(yaw) * Vec3::new(x, 0.38, 0.5)
}

/// How well the forearm of a hand at `wrist` with fingers along `fingers` points back to the
/// shoulder (cosine of the angle between the forearm and the wrist-to-shoulder direction).
pub(crate) fn forearm_alignment(fingers: Vec3, wrist: Vec3, shoulder: Vec3) -> f32 {
    (-fingers).dot((shoulder - wrist).normalize_or_zero())
}

/// Why candidates of a search were turned down, for the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SearchStats {
    pub tried: usize,
    pub no_site: usize,
    pub awkward: usize,
    pub no_touch: usize,
    pub too_deep: usize,
    pub loose: usize,
    pub blocked: usize,
    pub self_collision: usize,
}

/// Why a candidate grasp was turned down.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Reject {
    NoTouch,
    TooDeep,
    Loose,
    Blocked,
    /// Two fingers of the closed hand pass into each other.
    SelfCollision,
}

/// Searches up to `tries` candidates for at most `want` grasps of `role` by the hand `kin`,
/// deterministically from `seed`. The object sits in its canonical state, closed for a rigid
/// hold; a hand on an articulated object is searched with the joint closed for half of the
/// candidates and opened 40–90 % of its range for the others, so that parts a closed lid covers
/// (a laptop's palm rest) and grasps for closing (a lid grasped where it stands open) are found.
pub(crate) fn search(
    object: &SynthObject,
    kin: &HandKinematics<'_>,
    role: Role,
    seed: u64,
    want: usize,
    tries: usize,
) -> (Vec<Grasp>, SearchStats) {
    let mut stats = SearchStats::default();
    let range = object.object.joint_range();
    let lever = Lever::of(object, PartId::Moving);
    let stream = u64::from(role as u8) << 1 | u64::from(kin.side == Side::Right);
    let mut found = Vec::new();
    for candidate in 0..tries as u64 {
        if found.len() == want {
            break;
        }
        stats.tried += 1;
        let draw = |k: u64| rng::uniform(seed, stream, candidate * 16 + k);
        let gamma = if role.closed_only() || draw(5) < 0.5 {
            range.min
        } else {
            range.min + range.span() * (0.4 + 0.5 * draw(6))
        };
        let state = object.object.canonical_state(gamma);
        let Some((site, part)) = pick_site(object, role.part(), &lever, &state, &draw) else {
            stats.no_site += 1;
            continue;
        };
        let part_to_world = object.object.part_transform(part, &state);
        let (point_local, normal_local) = (object.sites.points[site], object.sites.normals[site]);
        let point = part_to_world.transform_point3(point_local);
        let normal = part_to_world.transform_vector3(normal_local).normalize();
        // Fingers in the tangent plane, pointing away from the shoulder give or take 70°, so
        // the forearm comes from the person.
        let from_shoulder = point - shoulder(kin.side, 0.0);
        let Some(away) = (from_shoulder - normal * from_shoulder.dot(normal)).try_normalize() else {
            stats.awkward += 1;
            continue;
        };
        let turn = (draw(3) * 2.0 - 1.0) * 70f32.to_radians();
        let fingers = glam::Quat::from_axis_angle(normal, turn) * away;
        if forearm_alignment(fingers, point, shoulder(kin.side, 0.0)) < 0.25 {
            stats.awkward += 1;
            continue;
        }
        let fingers_local = part_to_world.inverse().transform_vector3(fingers);
        match fit(object, kin, role, part, point_local, normal_local, fingers_local, gamma) {
            Ok(grasp) => found.push(grasp),
            Err(Reject::NoTouch) => stats.no_touch += 1,
            Err(Reject::TooDeep) => stats.too_deep += 1,
            Err(Reject::Loose) => stats.loose += 1,
            Err(Reject::Blocked) => stats.blocked += 1,
            Err(Reject::SelfCollision) => stats.self_collision += 1,
        }
    }
    (found, stats)
}

/// `grasp` fitted again for the hand `kin` (another hand shape): the same site, normal and
/// finger direction, approached and closed anew, under the same acceptance rules.
pub(crate) fn refit(object: &SynthObject, kin: &HandKinematics<'_>, grasp: &Grasp) -> Result<Grasp, Reject> {
    fit(object, kin, grasp.role, grasp.part, grasp.point, grasp.normal, grasp.fingers, grasp.searched_at)
}

/// The grasp of `role` on `part` whose palm comes in along `-normal` onto `point` with the
/// fingers along `fingers` (all in the part's frame) with the object canonical at articulation
/// `gamma`: the approach, the closing fingers and the acceptance checks.
#[allow(clippy::too_many_arguments)]
fn fit(
    object: &SynthObject,
    kin: &HandKinematics<'_>,
    role: Role,
    part: PartId,
    point_local: Vec3,
    normal_local: Vec3,
    fingers_local: Vec3,
    gamma: f32,
) -> Result<Grasp, Reject> {
    let state = object.object.canonical_state(gamma);
    let part_to_world = object.object.part_transform(part, &state);
    let point = part_to_world.transform_point3(point_local);
    let normal = part_to_world.transform_vector3(normal_local).normalize();
    let fingers = part_to_world.transform_vector3(fingers_local).normalize();
    let rotation = kin.orientation(fingers, -normal);
    let posed = object.posed(&state, true);
    let wrist = approach(kin, &posed, rotation, point, normal).ok_or(Reject::NoTouch)?;
    let mut flex: Flex = [[0.0; 3]; 5];
    let mut touching: [[bool; 3]; 5] = std::array::from_fn(|_| [false; 3]);
    for (d, t) in touching.iter_mut().enumerate() {
        *t = close_digit(kin, &posed, rotation, wrist, &mut flex, d);
    }
    let pose = kin.pose(rotation, &flex);
    if kin.fingers_collide(&pose) {
        return Err(Reject::SelfCollision);
    }
    let mut vertices = Vec::new();
    kin.vertices(&pose, wrist, &kin.all, &mut vertices);
    let depth = posed.hand_depth(&vertices, &kin.across);
    if depth > MAX_GRASP_DEPTH_M {
        return Err(Reject::TooDeep);
    }
    // Contact counts with the grasped part only: a finger resting on the table or on the
    // other part holds nothing.
    let object_only = object.posed(&state, false).only(part);
    kin.vertices(&pose, wrist, &kin.palm, &mut vertices);
    let palm_contact = object_only.touches(&vertices, PALM_CONTACT_M);
    for (d, digit) in touching.iter_mut().enumerate() {
        for (k, t) in digit.iter_mut().enumerate() {
            if *t {
                kin.vertices(&pose, wrist, &kin.segments[d][k], &mut vertices);
                *t = object_only.touches(&vertices, PALM_CONTACT_M);
            }
        }
    }
    let touching_segments = touching.iter().flatten().filter(|&&t| t).count();
    let fingers_touching = touching[..THUMB].iter().flatten().filter(|&&t| t).count();
    let opposed = touching[THUMB].iter().any(|&t| t) && fingers_touching >= 2;
    let holds = match role {
        Role::Steady => palm_contact || touching_segments >= 4,
        // A lid without a handle is pinched at its edge: the thumb against two finger segments.
        Role::Actuate => opposed || (touching_segments >= 4 && palm_contact),
        // A hold either opposes thumb and fingers, or presses the palm on a side face (for
        // two hands squeezing an object between them).
        Role::Hold => opposed || (palm_contact && normal.y.abs() < 0.5),
        // A press is the palm flat on a face that looks up or sideways, with fingers on it too
        // for a top face (a hand sliding a phone lies on it), or three fingertips on a top face
        // (a thin object the palm cannot reach past the fingers).
        Role::Press => {
            let fingertips = touching[..THUMB].iter().filter(|digit| digit[2]).count();
            (palm_contact && (normal.y.abs() < 0.5 || (normal.y > 0.7 && touching_segments >= 2)))
                || (normal.y > 0.7 && fingertips >= 3)
        }
    };
    if !holds {
        return Err(Reject::Loose);
    }
    let range = object.object.joint_range();
    let (clear_from, clear_until) = match role {
        Role::Hold | Role::Press => (range.min, range.max),
        Role::Actuate | Role::Steady => {
            clear_over_range(object, kin, part, &part_to_world, &pose, wrist, gamma)
        }
    };
    if clear_until - clear_from < 0.4 * range.span() {
        return Err(Reject::Blocked);
    }
    let to_part = part_to_world.inverse();
    Ok(Grasp {
        side: kin.side,
        role,
        part,
        rotation: Mat3::from(to_part.matrix3) * rotation,
        wrist: to_part.transform_point3(wrist),
        flex,
        normal: normal_local,
        point: point_local,
        fingers: fingers_local,
        searched_at: gamma,
        touching_segments,
        palm_contact,
        opposed,
        depth_m: depth,
        clear_from,
        clear_until,
    })
}

/// How far a point of a part is from where the joint holds it: the distance from the hinge axis
/// (revolute) or how far along the slide it is (prismatic), with the part's largest value.
struct Lever {
    joint: Joint,
    max: f32,
}

impl Lever {
    fn of(object: &SynthObject, part: PartId) -> Self {
        let joint = *object.object.joint();
        let mut lever = Lever { joint, max: 0.0 };
        lever.max = (0..object.sites.points.len())
            .filter(|&i| object.sites.part_ids[i] == part)
            .map(|i| lever.at(object.sites.points[i]))
            .fold(f32::NEG_INFINITY, f32::max);
        lever
    }

    fn at(&self, p: Vec3) -> f32 {
        match self.joint {
            Joint::Revolute { axis, pivot, .. } => {
                let r = p - pivot;
                (r - axis * r.dot(axis)).length()
            }
            Joint::Prismatic { axis, .. } => p.dot(axis),
            Joint::Rigid => 0.0,
        }
    }

    /// Whether `p` is far enough out to move the part by: the outer quarter of the lever of a hinge,
    /// the front 4 cm of a slide.
    fn good(&self, p: Vec3) -> bool {
        match self.joint {
            Joint::Revolute { .. } => self.at(p) >= 0.75 * self.max,
            Joint::Prismatic { .. } => self.at(p) >= self.max - 0.04,
            Joint::Rigid => true,
        }
    }
}

/// A site on `part` (any part for `None`) a hand can reach from above or the side (not from
/// below the table) with the object at `state`, on the part's lever for the moving part, with
/// the part it is on; `None` after a few misses.
fn pick_site(
    object: &SynthObject,
    part: Option<PartId>,
    lever: &Lever,
    state: &ObjectState,
    draw: &dyn Fn(u64) -> f32,
) -> Option<(usize, PartId)> {
    let sites = &object.sites;
    (0..3).find_map(|k| {
        let i = ((draw(k) * sites.points.len() as f32) as usize).min(sites.points.len() - 1);
        let on = sites.part_ids[i];
        let part_to_world = object.object.part_transform(on, state);
        let ok = part.is_none_or(|p| p == on)
            && part_to_world.transform_vector3(sites.normals[i]).y > -0.2
            && (part != Some(PartId::Moving) || lever.good(sites.points[i]));
        ok.then_some((i, on))
    })
}

/// The wrist position where the open hand, coming in along `-normal` towards `point`, first
/// touches: the last clear position before the coarse vertices go deeper than a touch. `None`
/// when the hand starts inside or meets nothing.
fn approach(
    kin: &HandKinematics<'_>,
    posed: &Posed<'_>,
    rotation: Mat3,
    point: Vec3,
    normal: Vec3,
) -> Option<Vec3> {
    // The pose is fixed while the hand moves in: skinned once, then only moved.
    let pose = kin.pose(rotation, &[[0.0; 3]; 5]);
    let mut at_origin = Vec::new();
    kin.vertices(&pose, Vec3::ZERO, &kin.coarse, &mut at_origin);
    let mut vertices = Vec::with_capacity(at_origin.len());
    let mut inside = |offset: f32| {
        let wrist = kin.wrist_for_palm_at(rotation, point + normal * offset);
        vertices.clear();
        vertices.extend(at_origin.iter().map(|&v| v + wrist));
        posed.any_deeper(&vertices, TOUCH_DEPTH_M)
    };
    if inside(APPROACH_FROM_M) {
        return None;
    }
    let mut clear = APPROACH_FROM_M;
    let mut offset = APPROACH_FROM_M - APPROACH_STEP_M;
    while offset >= APPROACH_TO_M {
        if inside(offset) {
            let mut blocked = offset;
            for _ in 0..BISECT_STEPS {
                let mid = 0.5 * (clear + blocked);
                if inside(mid) {
                    blocked = mid;
                } else {
                    clear = mid;
                }
            }
            return Some(kin.wrist_for_palm_at(rotation, point + normal * clear));
        }
        clear = offset;
        offset -= APPROACH_STEP_M;
    }
    None
}

/// Closes digit `d` of the hand at (`rotation`, `wrist`) from `flex[d]` until its segments meet
/// the obstacles or its joints reach their limits; returns which segments touch.
fn close_digit(
    kin: &HandKinematics<'_>,
    posed: &Posed<'_>,
    rotation: Mat3,
    wrist: Vec3,
    flex: &mut Flex,
    d: usize,
) -> [bool; 3] {
    let digit = &kin.digits[d];
    let mut frozen = [false; 3];
    let mut touching = [false; 3];
    let mut vertices = Vec::new();
    // Which segments of digit `d` go in at flexion `angles`, into the obstacles or into another
    // finger (a thumb closing over a small object stops on the curled index finger); segments
    // before the first joint that moves stay where they were (clear) and are not measured.
    let mut went_in = |flex: &Flex, angles: [f32; 3], first_moving: usize| -> [bool; 3] {
        let mut trial = *flex;
        trial[d] = angles;
        let pose = kin.pose(rotation, &trial);
        let joints = kin.rig.pose_joints(&kin.shaped, &pose, wrist);
        std::array::from_fn(|k| {
            if k < first_moving {
                return false;
            }
            if kin.capsules.segment_collides(&joints, d, k) {
                return true;
            }
            kin.vertices(&pose, wrist, &kin.segments[d][k], &mut vertices);
            posed.any_deeper(&vertices, TOUCH_DEPTH_M)
        })
    };
    loop {
        let current = flex[d];
        let active: Vec<usize> = (0..3).filter(|&k| !frozen[k] && current[k] < digit.max[k]).collect();
        if active.is_empty() {
            break;
        }
        let at = |s: f32| -> [f32; 3] {
            std::array::from_fn(|k| {
                if active.contains(&k) {
                    (current[k] + s * digit.max[k] / CLOSE_STEPS).min(digit.max[k])
                } else {
                    current[k]
                }
            })
        };
        let first_moving = active[0];
        let step = went_in(flex, at(1.0), first_moving);
        if !step.contains(&true) {
            flex[d] = at(1.0);
            continue;
        }
        let (mut lo, mut hi, mut hit) = (0.0f32, 1.0f32, step);
        for _ in 0..BISECT_STEPS {
            let mid = 0.5 * (lo + hi);
            let inside = went_in(flex, at(mid), first_moving);
            if !inside.contains(&true) {
                lo = mid;
            } else {
                hi = mid;
                hit = inside;
            }
        }
        flex[d] = at(lo);
        let first = (0..3).find(|&k| hit[k]).expect("a segment went in");
        for (k, t) in touching.iter_mut().enumerate() {
            *t |= hit[k];
        }
        for f in frozen.iter_mut().take(first + 1) {
            *f = true;
        }
    }
    touching
}

/// The articulations around `gamma` (where the grasp was found) over which it stays clear of
/// everything but the part it holds: a hand on the moving part moves with it past the base and
/// over the table; a hand on the base must leave room for the moving part's sweep. Returns the
/// lowest and highest sampled articulations such that every sample between them is clear.
fn clear_over_range(
    object: &SynthObject,
    kin: &HandKinematics<'_>,
    part: PartId,
    part_to_world: &Affine3A,
    pose: &crate::hand::HandPose,
    wrist: Vec3,
    gamma: f32,
) -> (f32, f32) {
    let range = object.object.joint_range();
    // A rigid object has no range to step over (a zero step would never end).
    if range.span() <= 0.0 {
        return (range.min, range.max);
    }
    let mut vertices = Vec::new();
    kin.vertices(pose, wrist, &kin.all, &mut vertices);
    let to_part = part_to_world.inverse();
    let local: Vec<Vec3> = vertices.iter().map(|&v| to_part.transform_point3(v)).collect();
    let clear = |g: f32| {
        let state: ObjectState = object.object.canonical_state(g);
        let to_world = object.object.part_transform(part, &state);
        let posed = object.posed(&state, true).without(part);
        local.iter().all(|&v| posed.depth(to_world.transform_point3(v)) <= MAX_GRASP_DEPTH_M)
    };
    let step = range.span() / (RANGE_SAMPLES - 1) as f32;
    let (mut from, mut until) = (gamma, gamma);
    while from - step >= range.min - 1e-6 && clear((from - step).max(range.min)) {
        from = (from - step).max(range.min);
    }
    while until + step <= range.max + 1e-6 && clear((until + step).min(range.max)) {
        until = (until + step).min(range.max);
    }
    (from, until)
}

#[cfg(test)]
mod tests {
    use super::{search, Role};
    use crate::hand::{HandModel, Side};
    use crate::synth::kinematics::HandKinematics;

    /// A hand steadying or actuating a rigid object (no joint range) is searched to the end, its
    /// grasps clear over the whole (empty) range; the range walk once stepped by zero forever.
    #[test]
    fn roles_with_a_joint_range_search_rigid_objects_to_the_end() {
        let model = HandModel::load(crate::weights::hand_rig_path(None, None)).unwrap();
        let objects = crate::synth::dataset::load_objects(&["cube".to_owned()], 256).unwrap();
        let kin = HandKinematics::new(model.rig(Side::Right)).unwrap();
        let (grasps, _) = search(&objects[0], &kin, Role::Steady, 3, 4, 60);
        assert!(!grasps.is_empty(), "no steadying grasp on the cube");
        assert!(grasps.iter().all(|g| g.clear_from == 0.0 && g.clear_until == 0.0));
        // A rigid object has no moving part to actuate.
        let (grasps, stats) = search(&objects[0], &kin, Role::Actuate, 3, 4, 60);
        assert!(grasps.is_empty() && stats.no_site == 60);
    }
}
