//! Grasps found by search: put the open hand's palm over a surface point, move it in along the
//! surface normal until it meets the object, then close each finger until its segments meet the
//! surface (a segment that touches stops its joint and those before it; the joints after it keep
//! closing, so fingers wrap). Kept grasps penetrate the object and the table by at most
//! [`MAX_GRASP_DEPTH_M`], touch it with several segments, point the forearm towards the person,
//! and stay clear of the other part over the whole joint range.

use glam::{Affine3A, Mat3, Vec3};

use super::kinematics::{orthonormal, Flex, HandKinematics, INDEX, THUMB};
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
/// A pinch opens its tips this much wider than the part between them (metres).
const PINCH_CLEARANCE_M: f32 = 0.012;
/// The part's middle sits this far in from a pinch's tips towards the wrist (metres), so the
/// pads take it rather than the tips' ends.
const PINCH_PAD_M: f32 = 0.005;
/// A pinch pass tries this many times the whole-hand pass's candidates: pinches fit rarely
/// (thin parts, small caps), and each candidate is cheap.
const PINCH_TRIES_FACTOR: usize = 4;
/// A pinch's tips need this much room beyond the part on either side (metres).
const PINCH_ROOM_M: f32 = 0.006;
/// A pinch starts coming in with the part's middle this far beyond its tips (metres).
const PINCH_FROM_M: f32 = 0.03;
/// Reach directions a pinch candidate tries about the line through the part.
const PINCH_TURNS: usize = 12;
/// A bank the whole-hand search fills to fewer than this share of its wanted grasps is topped
/// up with pinches (for the roles that can pinch: moving a part, steadying a base, holding an
/// object; not pressing).
const PINCH_WHEN_BELOW: f32 = 0.25;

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

/// How a grasp takes hold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GraspKind {
    /// The whole hand: the palm comes in along the surface normal onto the site and every
    /// finger closes round what it meets.
    Palm,
    /// Thumb against index finger: the thumb's tip on the site (whose outward surface normal,
    /// part frame, is `site_normal`), the index's tip on the far side of the part straight
    /// through it (a cap's rim, a scissor ring, a small part the palm cannot take).
    Pinch { site_normal: Vec3 },
}

/// A grasp, in the frame of the part it holds (the part's mesh coordinates).
#[derive(Clone, Debug)]
pub struct Grasp {
    pub side: Side,
    pub role: Role,
    pub kind: GraspKind,
    pub part: PartId,
    /// The hand's global orientation and wrist position in the part frame.
    pub rotation: Mat3,
    pub wrist: Vec3,
    /// Finger flexion of the closed grasp.
    pub flex: Flex,
    /// The finger pose the hand comes in with and leaves through: flat for a whole-hand grasp,
    /// the open pinch for a pinch.
    pub open: Flex,
    /// The direction the hand comes in against and leaves along (part frame): the outward
    /// surface normal at the grasped point for a whole-hand grasp, from the pinched part towards
    /// the wrist for a pinch.
    pub normal: Vec3,
    /// The grasped point (part frame): the palm's target, or the thumb tip's for a pinch.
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
    /// The forearm would not come from the person.
    Awkward,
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
    // Whole-hand grasps first; a bank they leave short is topped up with pinches, their
    // candidates drawn from streams of their own so the whole-hand bank stays as it was (the
    // pinch shape is only worked out for such a bank).
    let pinches = matches!(role, Role::Actuate | Role::Steady | Role::Hold);
    for pinch in [false, true] {
        if pinch
            && (!pinches || found.len() as f32 >= PINCH_WHEN_BELOW * want as f32 || kin.pinch().is_none())
        {
            break;
        }
        let stream = if pinch { stream | 1 << 8 } else { stream };
        let tries = if pinch { PINCH_TRIES_FACTOR * tries } else { tries };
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
            let site = if pinch {
                pick_pinch_site(object, role.part(), &lever, &state, &draw)
            } else {
                pick_site(object, role.part(), &lever, &state, &draw)
            };
            let Some((site, part)) = site else {
                stats.no_site += 1;
                continue;
            };
            let part_to_world = object.object.part_transform(part, &state);
            let (point_local, normal_local) = (object.sites.points[site], object.sites.normals[site]);
            let point = part_to_world.transform_point3(point_local);
            let normal = part_to_world.transform_vector3(normal_local).normalize();
            // Fingers in the tangent plane (a pinch: square to the line through the part),
            // pointing away from the shoulder give or take 70°, so the forearm comes from the
            // person.
            let from_shoulder = point - shoulder(kin.side, 0.0);
            let Some(away) = (from_shoulder - normal * from_shoulder.dot(normal)).try_normalize() else {
                stats.awkward += 1;
                continue;
            };
            let turn = (draw(3) * 2.0 - 1.0) * 70f32.to_radians();
            let kind = if pinch { GraspKind::Pinch { site_normal: normal_local } } else { GraspKind::Palm };
            // A pinch tries reach directions about the line through the part 30° apart,
            // from above first (a flat thing on the table is picked up from above, a rim taken
            // from beyond its edge), until one fits.
            let turns: Vec<Vec3> = if pinch {
                let mut turns: Vec<Vec3> = (0..PINCH_TURNS)
                    .map(|k| {
                        let turn = turn + k as f32 * std::f32::consts::TAU / PINCH_TURNS as f32;
                        glam::Quat::from_axis_angle(normal, turn) * away
                    })
                    .collect();
                turns.sort_by(|a, b| a.y.total_cmp(&b.y));
                turns
            } else {
                vec![glam::Quat::from_axis_angle(normal, turn) * away]
            };
            let mut outcome = Err(Reject::Awkward);
            for fingers in turns {
                if forearm_alignment(fingers, point, shoulder(kin.side, 0.0)) < 0.25 {
                    continue;
                }
                let fingers_local = part_to_world.inverse().transform_vector3(fingers);
                let fitted =
                    fit(object, kin, role, kind, part, point_local, normal_local, fingers_local, gamma);
                // The first direction's reason stands for the candidate.
                if fitted.is_ok() || matches!(outcome, Err(Reject::Awkward)) {
                    outcome = fitted;
                }
                if outcome.is_ok() {
                    break;
                }
            }
            match outcome {
                Ok(grasp) => found.push(grasp),
                Err(Reject::Awkward) => stats.awkward += 1,
                Err(Reject::NoTouch) => stats.no_touch += 1,
                Err(Reject::TooDeep) => stats.too_deep += 1,
                Err(Reject::Loose) => stats.loose += 1,
                Err(Reject::Blocked) => stats.blocked += 1,
                Err(Reject::SelfCollision) => stats.self_collision += 1,
            }
        }
    }
    (found, stats)
}

/// `grasp` fitted again for the hand `kin` (another hand shape): the same site, normal and
/// finger direction, approached and closed anew, under the same acceptance rules.
pub(crate) fn refit(object: &SynthObject, kin: &HandKinematics<'_>, grasp: &Grasp) -> Result<Grasp, Reject> {
    fit(
        object,
        kin,
        grasp.role,
        grasp.kind,
        grasp.part,
        grasp.point,
        grasp.normal,
        grasp.fingers,
        grasp.searched_at,
    )
}

/// A hand placed on the object and closed, before the acceptance checks.
struct Placed {
    rotation: Mat3,
    wrist: Vec3,
    flex: Flex,
    /// The finger pose it comes in with and leaves through.
    open: Flex,
    /// Which segments met something while closing.
    touching: [[bool; 3]; 5],
    /// The direction it comes in against and leaves along (world).
    normal: Vec3,
}

/// The grasp of `role` and `kind` on `part` at `point` (all in the part's frame) with the object
/// canonical at articulation `gamma`: for a whole-hand grasp the palm comes in along `-normal`
/// onto `point` with the fingers along `fingers`; for a pinch the thumb's tip goes to `point`
/// and the index's to the far side of the part, the hand reaching along `fingers` (`normal` is
/// then found, not given). Then the closing fingers and the acceptance checks.
#[allow(clippy::too_many_arguments)]
fn fit(
    object: &SynthObject,
    kin: &HandKinematics<'_>,
    role: Role,
    kind: GraspKind,
    part: PartId,
    point_local: Vec3,
    normal_local: Vec3,
    fingers_local: Vec3,
    gamma: f32,
) -> Result<Grasp, Reject> {
    let state = object.object.canonical_state(gamma);
    let part_to_world = object.object.part_transform(part, &state);
    let point = part_to_world.transform_point3(point_local);
    let fingers = part_to_world.transform_vector3(fingers_local).normalize();
    let posed = object.posed(&state, true);
    let Placed { rotation, wrist, flex, open, mut touching, normal } = match kind {
        GraspKind::Palm => {
            let normal = part_to_world.transform_vector3(normal_local).normalize();
            place_palm(kin, &posed, point, normal, fingers)?
        }
        GraspKind::Pinch { site_normal } => {
            place_pinch(object, kin, &posed, part, &part_to_world, point_local, site_normal, fingers)?
        }
    };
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
    let thumb = touching[THUMB].iter().any(|&t| t);
    // A pinch holds with the thumb against the index finger alone.
    let pinched = matches!(kind, GraspKind::Pinch { .. }) && touching[INDEX].iter().any(|&t| t);
    let opposed = thumb && (fingers_touching >= 2 || pinched);
    let holds = match role {
        // A pinch holds by its pinch or not at all.
        _ if matches!(kind, GraspKind::Pinch { .. }) => pinched && thumb,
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
        kind,
        part,
        rotation: Mat3::from(to_part.matrix3) * rotation,
        wrist: to_part.transform_point3(wrist),
        flex,
        open,
        normal: to_part.transform_vector3(normal).normalize(),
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

/// The whole-hand grasp: the open hand's palm comes in along `-normal` onto `point` with the
/// fingers along `fingers` until it touches, then every digit closes.
fn place_palm(
    kin: &HandKinematics<'_>,
    posed: &Posed<'_>,
    point: Vec3,
    normal: Vec3,
    fingers: Vec3,
) -> Result<Placed, Reject> {
    let rotation = kin.orientation(fingers, -normal);
    let wrist = approach(kin, posed, rotation, point, normal).ok_or(Reject::NoTouch)?;
    let mut flex = Flex::ZERO;
    let touching = std::array::from_fn(|d| close_digit(kin, posed, rotation, wrist, &mut flex, d));
    Ok(Placed { rotation, wrist, flex, open: Flex::ZERO, touching, normal })
}

/// The pinch: the part lies across the open thumb and index tips, the thumb's at `point_local`
/// (surface normal `site_normal`, part frame) and the index's at the far side of the part
/// straight through it ([`across_part`]), the hand reaching along `fingers` (world, turned
/// square to that line). The tips' gap opens [`PINCH_CLEARANCE_M`] wider than the part; the
/// thumb and the index then close along the pinch until they touch, and the other fingers
/// close onto whatever they meet. The hand comes in and leaves along the line from the tips to
/// the wrist.
#[allow(clippy::too_many_arguments)]
fn place_pinch(
    object: &SynthObject,
    kin: &HandKinematics<'_>,
    posed: &Posed<'_>,
    part: PartId,
    part_to_world: &Affine3A,
    point_local: Vec3,
    site_normal: Vec3,
    fingers: Vec3,
) -> Result<Placed, Reject> {
    let shape = kin.pinch().ok_or(Reject::NoTouch)?;
    let (far_local, thickness) =
        across_part(object, part, point_local, site_normal).ok_or(Reject::NoTouch)?;
    let (near, far) =
        (part_to_world.transform_point3(point_local), part_to_world.transform_point3(far_local));
    let axis = (far - near).normalize();
    let reach = (fingers - axis * fingers.dot(axis)).try_normalize().ok_or(Reject::NoTouch)?;
    // The gap narrows as the pinch closes: the most closed shape still open wide enough.
    let &(s0, opening) = kin
        .pinch_openings()
        .iter()
        .find(|(_, o)| o.gap >= thickness + PINCH_CLEARANCE_M)
        .ok_or(Reject::NoTouch)?;
    let rest = Mat3::from_cols(opening.axis, opening.to_wrist, opening.axis.cross(opening.to_wrist));
    let world = Mat3::from_cols(axis, -reach, axis.cross(-reach));
    let rotation = orthonormal(world * rest.transpose());
    let mut flex = kin.pinch_flex(&shape, s0);
    let open = flex;
    // The open pinch comes in along the reach, the part's middle between the tips, until the
    // part lies a little way in from the tips (between the pads) or the hand first meets
    // something (the table under a flat part, the base under a cap): the last clear place.
    let mut at_origin = Vec::new();
    kin.vertices(&kin.pose(rotation, &flex), Vec3::ZERO, &kin.coarse, &mut at_origin);
    let middle = 0.5 * (near + far);
    let wrist_at = |inward: f32| middle - rotation * (opening.centre + opening.to_wrist * inward);
    let mut vertices = Vec::with_capacity(at_origin.len());
    let mut inside = |inward: f32| {
        let wrist = wrist_at(inward);
        vertices.clear();
        vertices.extend(at_origin.iter().map(|&v| v + wrist));
        posed.any_deeper(&vertices, TOUCH_DEPTH_M)
    };
    if inside(-PINCH_FROM_M) {
        return Err(Reject::Blocked);
    }
    let inward = std::iter::successors(Some(-PINCH_FROM_M), |&x| {
        (x < PINCH_PAD_M).then(|| (x + APPROACH_STEP_M).min(PINCH_PAD_M))
    });
    let clear = last_clear(inward, &mut inside).unwrap_or(PINCH_PAD_M);
    let wrist = wrist_at(clear);
    let closed = kin.pinch_flex(&shape, 1.0);
    let mut touching = [[false; 3]; 5];
    for d in [THUMB, INDEX] {
        touching[d] = close_along(kin, posed, rotation, wrist, &mut flex, d, closed[d]);
    }
    for d in (0..THUMB).filter(|&d| d != INDEX) {
        touching[d] = close_digit(kin, posed, rotation, wrist, &mut flex, d);
    }
    Ok(Placed { rotation, wrist, flex, open, touching, normal: -reach })
}

/// The point where a line into `part` from its surface point `point` (part frame) against the
/// normal `normal` comes out again, and how far that is: the nearest of the part's surface
/// samples facing the other way (normals within about 45° of opposite) that lies within 4 mm of
/// the line, more than 1 mm along it. `None` where none does.
fn across_part(object: &SynthObject, part: PartId, point: Vec3, normal: Vec3) -> Option<(Vec3, f32)> {
    let sites = &object.sites;
    (0..sites.points.len())
        .filter(|&j| sites.part_ids[j] == part && sites.normals[j].dot(normal) < -0.7)
        .filter_map(|j| {
            let d = point - sites.points[j];
            let along = d.dot(normal);
            let lateral = (d - normal * along).length();
            (along > 0.001 && lateral < 0.004).then_some((sites.points[j], along))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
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

/// A site for a pinch's thumb on `part` (any part for `None`) with the object at `state`: drawn
/// among that part's own samples (a small cap is a small share of the object's surface), with a
/// far side straight through the part ([`across_part`]) and room for a fingertip beyond both
/// sides (not in the table or another part: a blade lying flat is not pinched through its top
/// and bottom), and for the moving part with one of the two tips on the outer half of its
/// lever. `None` after a few misses.
fn pick_pinch_site(
    object: &SynthObject,
    part: Option<PartId>,
    lever: &Lever,
    state: &ObjectState,
    draw: &dyn Fn(u64) -> f32,
) -> Option<(usize, PartId)> {
    let sites = &object.sites;
    let on: Vec<usize> =
        (0..sites.points.len()).filter(|&i| part.is_none_or(|p| p == sites.part_ids[i])).collect();
    if on.is_empty() {
        return None;
    }
    let posed = object.posed(state, true);
    (0..3).find_map(|k| {
        let i = on[((draw(k) * on.len() as f32) as usize).min(on.len() - 1)];
        let part = sites.part_ids[i];
        let (point, normal) = (sites.points[i], sites.normals[i]);
        let (far, _) = across_part(object, part, point, normal)?;
        let to_world = object.object.part_transform(part, state);
        let room = |p: Vec3, out: Vec3| {
            let beyond = to_world.transform_point3(p + out * PINCH_ROOM_M);
            posed.depth(beyond) <= 0.5 * PINCH_ROOM_M
        };
        let outer = |p| lever.at(p) >= 0.5 * lever.max;
        let ok = (part != PartId::Moving || outer(point) || outer(far))
            && room(point, normal)
            && room(far, -normal);
        ok.then_some((i, part))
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
    let pose = kin.pose(rotation, &Flex::ZERO);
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
    let offsets = std::iter::successors(Some(APPROACH_FROM_M), |&x| Some(x - APPROACH_STEP_M))
        .take_while(|&x| x >= APPROACH_TO_M);
    let clear = last_clear(offsets, &mut inside)?;
    Some(kin.wrist_for_palm_at(rotation, point + normal * clear))
}

/// Walks `places` (the first one clear) until `inside` first holds, then bisects between that
/// place and the last clear one ([`BISECT_STEPS`]) and returns the last clear place: where a
/// hand moving in first touches. `None` when every place is clear.
fn last_clear(mut places: impl Iterator<Item = f32>, inside: &mut impl FnMut(f32) -> bool) -> Option<f32> {
    let mut clear = places.next()?;
    for place in places {
        if inside(place) {
            let mut blocked = place;
            for _ in 0..BISECT_STEPS {
                let mid = 0.5 * (clear + blocked);
                if inside(mid) {
                    blocked = mid;
                } else {
                    clear = mid;
                }
            }
            return Some(clear);
        }
        clear = place;
    }
    None
}

/// Which segments of digit `d` go in with its joints at `angles` (the other digits as in
/// `flex`), into the obstacles or into another finger (a thumb closing over a small object stops
/// on the curled index finger); segments before `first_moving` stay where they were (clear) and
/// are not measured.
#[allow(clippy::too_many_arguments)]
fn goes_in(
    kin: &HandKinematics<'_>,
    posed: &Posed<'_>,
    rotation: Mat3,
    wrist: Vec3,
    flex: &Flex,
    d: usize,
    angles: [f32; 3],
    first_moving: usize,
    vertices: &mut Vec<Vec3>,
) -> [bool; 3] {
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
        kin.vertices(&pose, wrist, &kin.segments[d][k], vertices);
        posed.any_deeper(vertices, TOUCH_DEPTH_M)
    })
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
        let mut went_in =
            |angles| goes_in(kin, posed, rotation, wrist, flex, d, angles, first_moving, &mut vertices);
        let step = went_in(at(1.0));
        if !step.contains(&true) {
            flex[d] = at(1.0);
            continue;
        }
        let (lo, hit) = bisect_touch(0.0, 1.0, step, |s| went_in(at(s)));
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

/// Bisects a digit's closing between `lo` (clear) and `hi` (where the segments `hit` went in)
/// ([`BISECT_STEPS`]), `went_in` telling which segments go in at a place; returns the last
/// clear place and the segments that went in just past it.
fn bisect_touch(
    mut lo: f32,
    mut hi: f32,
    mut hit: [bool; 3],
    mut went_in: impl FnMut(f32) -> [bool; 3],
) -> (f32, [bool; 3]) {
    for _ in 0..BISECT_STEPS {
        let mid = 0.5 * (lo + hi);
        let inside = went_in(mid);
        if !inside.contains(&true) {
            lo = mid;
        } else {
            hi = mid;
            hit = inside;
        }
    }
    (lo, hit)
}

/// Closes digit `d` of the hand at (`rotation`, `wrist`) from `flex[d]` straight towards the
/// joint angles `to` (in [`CLOSE_STEPS`] steps, bisected to the touch), stopping the whole digit
/// where a segment first meets the obstacles or another finger: a pinching tip stops on what it
/// pinches. Returns which segments touch (none when it reaches `to`).
fn close_along(
    kin: &HandKinematics<'_>,
    posed: &Posed<'_>,
    rotation: Mat3,
    wrist: Vec3,
    flex: &mut Flex,
    d: usize,
    to: [f32; 3],
) -> [bool; 3] {
    let from = flex[d];
    let at = |s: f32| -> [f32; 3] { std::array::from_fn(|k| from[k] + (to[k] - from[k]) * s) };
    let mut vertices = Vec::new();
    let mut went_in = |s: f32| goes_in(kin, posed, rotation, wrist, flex, d, at(s), 0, &mut vertices);
    let steps = CLOSE_STEPS as usize;
    for k in 1..=steps {
        let (lo_s, hi_s) = ((k - 1) as f32 / CLOSE_STEPS, k as f32 / CLOSE_STEPS);
        let step = went_in(hi_s);
        if !step.contains(&true) {
            continue;
        }
        let (lo, hit) = bisect_touch(lo_s, hi_s, step, &mut went_in);
        flex[d] = at(lo);
        return hit;
    }
    flex[d] = to;
    [false; 3]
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
    use super::{refit, search, GraspKind, Role, MAX_GRASP_DEPTH_M};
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
        assert!(grasps.is_empty() && stats.tried >= 60 && stats.no_site == stats.tried, "{stats:?}");
    }

    /// A 3.6 cm flip cap on a bottle and scissors lying flat, 7 mm high, which no whole-hand
    /// grasp takes (the palm rests on the cap while the fingers close on the bottle; the
    /// fingers cannot get under the scissors), are pinched: thumb against index, touching the
    /// part they hold, no deeper than a kept grasp may be, found again for another hand shape.
    /// A bank the whole hand fills (the bottle's body) has no pinch.
    #[test]
    fn a_small_cap_and_flat_scissors_are_pinched_between_thumb_and_index() {
        let model = HandModel::load(crate::weights::hand_rig_path(None, None)).unwrap();
        let names = ["ketchup".to_owned(), "scissors".to_owned()];
        let objects = crate::synth::dataset::load_objects(&names, 256).unwrap();
        for side in [Side::Left, Side::Right] {
            let kin = HandKinematics::new(model.rig(side)).unwrap();
            let shaped =
                HandKinematics::shaped(model.rig(side), &[1.0, -0.8, 0.4, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
                    .unwrap();
            for (object, role) in
                [(&objects[0], Role::Actuate), (&objects[1], Role::Actuate), (&objects[1], Role::Hold)]
            {
                let (grasps, _) = search(object, &kin, role, 5, 24, 600);
                assert!(grasps.len() >= 6, "{} {role:?} {side:?}: {} grasps", object.name(), grasps.len());
                for g in &grasps {
                    assert!(matches!(g.kind, GraspKind::Pinch { .. }), "{g:?}");
                    assert!(g.opposed && g.depth_m <= MAX_GRASP_DEPTH_M, "{g:?}");
                    assert!(g.open.opposition > 0.0 && g.open != g.flex);
                }
                let refitted = grasps.iter().filter(|g| refit(object, &shaped, g).is_ok()).count();
                assert!(refitted > 0, "no {} {role:?} pinch fits another hand shape", object.name());
            }
            let (grasps, _) = search(&objects[0], &kin, Role::Hold, 5, 24, 600);
            assert_eq!(grasps.len(), 24);
            assert!(grasps.iter().all(|g| g.kind == GraspKind::Palm && g.open == super::Flex::ZERO));
        }
    }
}
