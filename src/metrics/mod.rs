//! Measures of a motion against its object, computed the same way for generated motion and for
//! ground-truth sequences: which frames the object moves in, whether a hand touches it then, how
//! deep hands go into it while touching, how far the articulation travels, and which hands take
//! part. [`Checks`] aggregates them over a set of prompts into the provisional pass/fail checks
//! of the model card (docs/metrics.md gives every definition with its units).
//!
//! Geometry: each part's solid (its closed shells, in the part's own frame) is queried through
//! the frame's part transform, as the synthetic data report measures datasets; each present hand
//! is run through the hand forward with its own β, and its depth inside the object (as a solid)
//! and its vertices' distance to the surface are measured.

pub mod eval;
pub mod paper;

use serde::Serialize;

use glam::{Affine3A, Mat3, Vec3};

use crate::error::{Error, Result};
use crate::geometry::proximity::ProximityScene;
use crate::geometry::TriMesh;
use crate::hand::{HandModel, Side, NUM_OUTPUT_JOINTS};
use crate::object::{ArticulatedObject, Joint, ObjectState};
use crate::pipeline::Motion;
use crate::synth::kinematics::HandKinematics;
use crate::synth::labels::PointGrid;
use crate::synth::scene::{Posed, SynthObject};

/// A hand touches the object in a frame when one of its vertices is this close (metres; 5 mm,
/// the contact threshold of DiffH2O's contact ratio).
pub const CONTACT_M: f32 = 0.005;
/// An object that moves with no hand vertex this close is unsupported (metres).
pub const SUPPORT_M: f32 = 0.01;
/// The object moves between two frames when its frame translates more than this (metres)...
pub const MOVE_TRANSLATION_M: f32 = 0.001;
/// ... or turns more than this (radians, 0.5°) ...
pub const MOVE_ROTATION_RAD: f32 = 0.5 * std::f32::consts::PI / 180.0;
/// ... or its articulation changes by more than this (radians for a hinge; a slide uses
/// [`MOVE_TRANSLATION_M`]).
pub const MOVE_ARTICULATION_RAD: f32 = MOVE_ROTATION_RAD;

/// A frame whose deepest hand goes further into the object than this is penetrating (metres;
/// 1 cm, BimArt's penetration threshold).
pub const PENETRATION_M: f32 = 0.01;
/// A hand vertex in contact in two consecutive frames slides when it moves more than this in the
/// frame of the part it touches (metres; 3 mm, ARCTIC's contact and sliding threshold).
pub const SLIDE_M: f32 = 0.003;
/// A hand vertex this close to the object is in contact for MDev's windows (metres; ARCTIC's
/// `contact_thres`, 3 mm).
pub const MDEV_CONTACT_M: f32 = 0.003;
/// MDev's contact windows last at least this many frames (ARCTIC's `window_thres`, 15: half a
/// second at ARCTIC's 30 fps, 0.75 s at the data's 20 fps).
pub const MDEV_WINDOW_FRAMES: usize = 15;
/// Edge of the voxels the penetration volume counts (metres; 5 mm, as DiffH2O).
pub const VOXEL_M: f32 = 0.005;
/// Object surface points whose contact C-F1 compares: the model's M, drawn as the pipeline
/// draws them.
pub const CONTACT_POINTS: usize = 1024;

/// What one motion measures.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MotionMeasure {
    /// Frames of the motion.
    pub frames: usize,
    /// Frames `i ≥ 1` in which the object moved since frame `i − 1` (rigidly or in its joint).
    pub moving_frames: usize,
    /// Moving frames in which some present hand is within [`CONTACT_M`] of the object (or in it).
    pub moving_in_contact: usize,
    /// Moving frames in which no present hand comes closer than [`SUPPORT_M`] to the object.
    pub moving_unsupported: usize,
    /// For every (frame, hand) in contact: how deep the hand, as a solid, is inside the object,
    /// metres (0 when no part of it is inside).
    pub contact_depths_m: Vec<f32>,
    /// The deepest any hand goes into the object over the motion, metres (0 when none goes in).
    pub max_depth_m: f32,
    /// The articulation's travel `γ_last − γ_first` (radians or metres; 0 for a rigid object).
    pub travel: f32,
    /// Which hands (left, right) take part.
    pub hands: [bool; 2],
    /// Frames in which some present hand, as a solid, is deeper than [`PENETRATION_M`].
    pub penetrating_frames: usize,
    /// Frames that are penetrating or moving unsupported: what Phy counts against.
    pub implausible_frames: usize,
    /// Mean over frames of the deepest present hand's depth as a solid, metres.
    pub mean_depth_m: f32,
    /// Mean over frames of the deepest hand vertex's depth (DiffH2O's depth), metres.
    pub mean_vertex_depth_m: f32,
    /// Mean over frames of the volume inside both a present hand and the object, summed over
    /// the hands, in [`VOXEL_M`] voxels, cubic metres.
    pub mean_volume_m3: f32,
    /// Mean over (frame, present hand) of the fraction of the hand's vertices within
    /// [`CONTACT_M`] of the object (DiffH2O's contact ratio).
    pub vertex_contact_ratio: f32,
    /// (Frame, hand) pairs `(i − 1, i)` in which the hand is in contact in both frames.
    pub contact_pairs: usize,
    /// Of those, the pairs in which the hand's vertices in contact in both frames moved, in
    /// the frame of the part they touch, by at most [`SLIDE_M`] on average.
    pub stable_pairs: usize,
}

/// What a motion's comparisons with other motions need, kept beside its [`MotionMeasure`].
#[derive(Clone, Debug, PartialEq)]
pub struct MotionTrack {
    /// The object state per frame.
    pub states: Vec<ObjectState>,
    /// Per hand (left, right), per frame, the 21 joints (world frame, metres); `None` for an
    /// absent hand.
    pub joints_m: [Option<Vec<[Vec3; NUM_OUTPUT_JOINTS]>>; 2],
    /// Per frame, which of the object's [`CONTACT_POINTS`] surface points lie within the contact
    /// label's radius of a present hand's vertex (in the frame of the point's part).
    pub point_contacts: Vec<Vec<bool>>,
    /// Per frame, each part's transform (part frame → world), in the measurer's part order.
    pub part_transforms: Vec<Vec<Affine3A>>,
    /// Per hand (left, right), per frame, the hand's vertices (world frame, metres): what MDev
    /// reads of a generated motion. Empty once [`MotionTrack::forget_vertices`] has run.
    pub vertices_m: [Option<Vec<Vec<Vec3>>>; 2],
    /// The motion's stable contact windows (MDev's, where this motion is the truth).
    pub windows: Vec<ContactWindow>,
}

/// A stable contact window (ARCTIC's `find_windows`): one hand vertex within [`MDEV_CONTACT_M`]
/// of one part for at least [`MDEV_WINDOW_FRAMES`] consecutive frames, without sliding (its
/// positions in the part's frame over the window are on average at most [`MDEV_CONTACT_M`]
/// apart, pair by pair).
#[derive(Clone, Debug, PartialEq)]
pub struct ContactWindow {
    /// The hand slot (0 left, 1 right).
    pub hand: usize,
    pub vertex: u32,
    /// The part (index in the measurer's part order).
    pub part: usize,
    /// First and last frame, inclusive.
    pub first: usize,
    pub last: usize,
    /// The point of the part the vertex holds: its mean position in the part's frame.
    pub point: Vec3,
}

/// A hand's vertices within [`MDEV_CONTACT_M`] at one frame, by vertex index: (vertex, part,
/// position in the part's frame).
type CloseVertices = Vec<(u32, usize, Vec3)>;

/// The stable contact windows of hand slot `hand` from its close vertices per frame.
pub(crate) fn contact_windows(hand: usize, frames: &[CloseVertices]) -> Vec<ContactWindow> {
    // Per vertex, its open run: part, first frame and positions in the part's frame.
    let mut open: std::collections::BTreeMap<u32, (usize, usize, Vec<Vec3>)> = Default::default();
    let mut windows = Vec::new();
    let close = |vertex: u32, (part, first, points): (usize, usize, Vec<Vec3>), windows: &mut Vec<_>| {
        if points.len() < MDEV_WINDOW_FRAMES {
            return;
        }
        let (mut spread, mut pairs) = (0.0f64, 0usize);
        for (i, a) in points.iter().enumerate() {
            for b in &points[i + 1..] {
                spread += f64::from(a.distance(*b));
                pairs += 1;
            }
        }
        if spread / pairs as f64 > f64::from(MDEV_CONTACT_M) {
            return;
        }
        let point = points.iter().copied().sum::<Vec3>() / points.len() as f32;
        windows.push(ContactWindow { hand, vertex, part, first, last: first + points.len() - 1, point });
    };
    for (i, now) in frames.iter().enumerate() {
        let mut next = std::collections::BTreeMap::new();
        for &(v, part, q) in now {
            let run = match open.remove(&v) {
                Some((p, first, mut points)) if p == part => {
                    points.push(q);
                    (p, first, points)
                }
                Some(ended) => {
                    close(v, ended, &mut windows);
                    (part, i, vec![q])
                }
                None => (part, i, vec![q]),
            };
            next.insert(v, run);
        }
        for (v, ended) in std::mem::replace(&mut open, next) {
            close(v, ended, &mut windows);
        }
    }
    for (v, ended) in open {
        close(v, ended, &mut windows);
    }
    windows.sort_by_key(|w| (w.first, w.vertex));
    windows
}

impl MotionTrack {
    /// The object states and joints of `motion` with the hand `model`, without contacts: what
    /// a nearest-neighbour reference needs.
    pub fn joints_of(motion: &Motion, model: &HandModel) -> Result<Self> {
        let mut joints_m = [None, None];
        for (k, side) in [Side::Left, Side::Right].into_iter().enumerate() {
            if let Some(h) = motion.hand(side) {
                let rig = model.rig(side);
                let shaped = rig.shaped(&h.betas)?;
                joints_m[k] = Some(
                    h.poses
                        .iter()
                        .zip(&h.wrist_m)
                        .map(|(pose, &wrist)| Ok(rig.pose(&shaped, pose, wrist)?.joints_m))
                        .collect::<Result<_>>()?,
                );
            }
        }
        Ok(Self {
            states: motion.object_states.clone(),
            joints_m,
            point_contacts: Vec::new(),
            part_transforms: Vec::new(),
            vertices_m: [None, None],
            windows: Vec::new(),
        })
    }

    /// Drops the hand vertices (kept only until the motion is compared with its truth).
    pub fn forget_vertices(&mut self) {
        self.vertices_m = [None, None];
    }
}

/// A motion measured: its own measures and what comparisons need.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    pub measure: MotionMeasure,
    pub track: MotionTrack,
}

/// Whether the object moved between `a` and `b`.
pub(crate) fn moved(joint: &Joint, a: &ObjectState, b: &ObjectState) -> bool {
    let articulation_step = match joint {
        Joint::Prismatic { .. } => MOVE_TRANSLATION_M,
        _ => MOVE_ARTICULATION_RAD,
    };
    (b.translation - a.translation).length() > MOVE_TRANSLATION_M
        || rotation_angle_rad(a.rotation(), b.rotation()) > MOVE_ROTATION_RAD
        || (b.articulation - a.articulation).abs() > articulation_step
}

/// The angle of the rotation taking `a` to `b` (radians, 0 to π), from the trace of `aᵀ b`.
pub fn rotation_angle_rad(a: Mat3, b: Mat3) -> f32 {
    let turn = (a.transpose() * b).to_cols_array();
    let cos = ((turn[0] + turn[4] + turn[8] - 1.0) * 0.5).clamp(-1.0, 1.0);
    cos.acos()
}

/// Measures motions of one object. Its parts' solids (in their own frames, queried through each
/// frame's part transforms) are built once, and a hand's depth is that of the hand as a solid
/// ([`crate::synth`]'s `hand_depth`, vertex pairs across the hand): the same geometry and depth
/// the synthetic data report measures datasets with.
pub struct Measurer {
    solids: SynthObject,
    /// The contact points, gridded by part, as the dataset's contact labels are marked.
    grid: PointGrid,
}

impl Measurer {
    /// Builds `object`'s solids; fails on an object whose parts are not closed shells.
    pub fn new(object: &ArticulatedObject) -> Result<Self> {
        let solids = SynthObject::new(object.clone(), String::new(), CONTACT_POINTS)?;
        Ok(Self { grid: PointGrid::new(&solids), solids })
    }

    /// The object measured against.
    pub fn object(&self) -> &ArticulatedObject {
        &self.solids.object
    }

    /// Measures `motion` (of this object) with the hand `model`.
    pub fn measure(&self, motion: &Motion, model: &HandModel) -> Result<MotionMeasure> {
        Ok(self.measure_track(motion, model)?.measure)
    }

    /// Measures `motion` (of this object) with the hand `model`, keeping what comparisons need.
    pub fn measure_track(&self, motion: &Motion, model: &HandModel) -> Result<Measured> {
        measure_with(self, motion, model)
    }
}

/// Measures `motion` with `object` (the object it shows) and the hand `model`; to measure several
/// motions of one object, build one [`Measurer`].
pub fn measure_motion(
    motion: &Motion,
    object: &ArticulatedObject,
    model: &HandModel,
) -> Result<MotionMeasure> {
    Measurer::new(object)?.measure(motion, model)
}

/// A hand's vertices in contact at one frame: vertex index, the part it touches (index in the
/// object's part order) and its position in that part's frame.
type ContactVertices = Vec<(u32, usize, Vec3)>;

/// Whether a hand's contact between two frames holds without sliding: the vertices in contact in
/// both move by at most [`SLIDE_M`] on average in the frame of the part they touch now (the
/// previous frame's position taken into that part's frame at the previous frame).
fn contact_holds(
    previous: &ContactVertices,
    previous_posed: &Posed<'_>,
    previous_world: &[Vec3],
    now: &ContactVertices,
) -> bool {
    let mut moved = 0.0;
    let mut common = 0usize;
    for &(v, part, q) in now {
        if previous.binary_search_by_key(&v, |c| c.0).is_ok() {
            moved += previous_posed.in_part_frame(part, previous_world[v as usize]).distance(q);
            common += 1;
        }
    }
    common > 0 && moved / common as f32 <= SLIDE_M
}

/// The volume inside both the posed hand (`vertices` with the rig's `faces`) and the object,
/// counted in [`VOXEL_M`] voxels on a grid anchored at the world origin (cubic metres).
fn penetration_volume_m3(posed: &Posed<'_>, vertices: &[Vec3], faces: &[[u32; 3]]) -> Result<f32> {
    let hand = ProximityScene::new(&[TriMesh::new("posed hand", vertices.to_vec(), faces.to_vec())?])?;
    let (lo, hi) = vertices
        .iter()
        .fold((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    let (first, last) = ((lo / VOXEL_M).floor().as_ivec3(), (hi / VOXEL_M).floor().as_ivec3());
    let mut inside = 0usize;
    for x in first.x..=last.x {
        for y in first.y..=last.y {
            for z in first.z..=last.z {
                let centre = (Vec3::new(x as f32, y as f32, z as f32) + 0.5) * VOXEL_M;
                if posed.depth(centre) > 0.0 && hand.depth(centre)? > 0.0 {
                    inside += 1;
                }
            }
        }
    }
    Ok(inside as f32 * VOXEL_M.powi(3))
}

fn measure_with(measurer: &Measurer, motion: &Motion, model: &HandModel) -> Result<Measured> {
    let solids = &measurer.solids;
    let object = &solids.object;
    let frames = motion.frames();
    if frames == 0 {
        return Err(Error::invalid("motion", "it has no frames"));
    }
    let mut m = MotionMeasure {
        frames,
        travel: motion.object_states[frames - 1].articulation - motion.object_states[0].articulation,
        hands: [motion.left.is_some(), motion.right.is_some()],
        ..Default::default()
    };
    let mut track = MotionTrack {
        states: motion.object_states.clone(),
        joints_m: [None, None],
        point_contacts: Vec::with_capacity(frames),
        part_transforms: Vec::with_capacity(frames),
        vertices_m: [None, None],
        windows: Vec::new(),
    };
    // Per present hand: its slot (0 left, 1 right), track, and the vertex pairs across it for
    // its shape.
    let hands: Vec<_> = [Side::Left, Side::Right]
        .into_iter()
        .enumerate()
        .filter_map(|(k, side)| motion.hand(side).map(|h| (k, side, h)))
        .map(|(k, side, h)| {
            let hand = h.wrist_m.len().min(h.poses.len());
            if hand != frames {
                return Err(Error::invalid(
                    "motion",
                    format!("the {} hand has {hand} frames, the object {frames}", side.name()),
                ));
            }
            let kinematics = HandKinematics::shaped(model.rig(side), &h.betas)?;
            Ok((k, side, h, kinematics.shaped, kinematics.across))
        })
        .collect::<Result<_>>()?;
    for &(k, ..) in &hands {
        track.joints_m[k] = Some(Vec::with_capacity(frames));
        track.vertices_m[k] = Some(Vec::with_capacity(frames));
    }
    // Per hand slot, per frame, the vertices within MDEV_CONTACT_M.
    let mut close: [Vec<CloseVertices>; 2] = [Vec::new(), Vec::new()];
    let (mut depth_sum, mut vertex_depth_sum, mut volume_sum, mut ratio_sum) = (0.0, 0.0, 0.0, 0.0);
    // The previous frame's posed object, hand vertices and contact vertices per hand slot.
    let mut previous: Option<(Posed<'_>, [Option<(Vec<Vec3>, ContactVertices)>; 2])> = None;
    for (i, state) in motion.object_states.iter().enumerate() {
        let posed = solids.posed(state, false);
        track.part_transforms.push(posed.part_transforms().to_vec());
        let mut points = vec![false; solids.points.points.len()];
        let mut now: [Option<(Vec<Vec3>, ContactVertices)>; 2] = [None, None];
        // Per present hand: the distance of its nearest vertex (0 inside; None beyond
        // SUPPORT_M).
        let mut nearest: Vec<Option<f32>> = Vec::with_capacity(hands.len());
        let (mut frame_depth, mut frame_vertex_depth, mut frame_volume) = (0.0f32, 0.0f32, 0.0f32);
        for (k, side, hand, shaped, across) in &hands {
            let rig = model.rig(*side);
            let posed_hand = rig.pose(shaped, &hand.poses[i], hand.wrist_m[i])?;
            let vertices = posed_hand.vertices_m;
            if let Some(joints) = &mut track.joints_m[*k] {
                joints.push(posed_hand.joints_m);
            }
            let depth = posed.hand_depth(&vertices, across);
            m.max_depth_m = m.max_depth_m.max(depth);
            frame_depth = frame_depth.max(depth);
            frame_vertex_depth = frame_vertex_depth.max(posed.max_depth(&vertices));
            if depth > 0.0 {
                frame_volume += penetration_volume_m3(&posed, &vertices, rig.faces())?;
            }
            let mut contacts: ContactVertices = Vec::new();
            let mut close_now: CloseVertices = Vec::new();
            let mut near: Option<f32> = None;
            for (v, &p) in vertices.iter().enumerate() {
                let Some((part, d)) = posed.nearest_part_within(p, SUPPORT_M) else { continue };
                near = Some(near.map_or(d, |n: f32| n.min(d)));
                if d <= CONTACT_M {
                    let q = posed.in_part_frame(part, p);
                    contacts.push((v as u32, part, q));
                    if d <= MDEV_CONTACT_M {
                        close_now.push((v as u32, part, q));
                    }
                }
            }
            close[*k].push(close_now);
            if let Some(all) = &mut track.vertices_m[*k] {
                all.push(vertices.clone());
            }
            ratio_sum += contacts.len() as f32 / vertices.len() as f32;
            if near.is_some_and(|d| d <= CONTACT_M) {
                m.contact_depths_m.push(depth);
                if let Some((previous_posed, before)) = &previous {
                    if let Some((previous_world, previous_contacts)) = &before[*k] {
                        if !previous_contacts.is_empty() {
                            m.contact_pairs += 1;
                            let holds =
                                contact_holds(previous_contacts, previous_posed, previous_world, &contacts);
                            m.stable_pairs += usize::from(holds);
                        }
                    }
                }
            }
            if near.is_some() {
                measurer.grid.mark(solids, state, &vertices, hand.wrist_m[i], &mut points);
            }
            nearest.push(near);
            now[*k] = Some((vertices, contacts));
        }
        depth_sum += frame_depth;
        vertex_depth_sum += frame_vertex_depth;
        volume_sum += frame_volume;
        let penetrating = frame_depth > PENETRATION_M;
        m.penetrating_frames += usize::from(penetrating);
        let mut unsupported = false;
        if i > 0 && moved(object.joint(), &motion.object_states[i - 1], state) {
            m.moving_frames += 1;
            let closest = nearest.iter().flatten().copied().reduce(f32::min);
            m.moving_in_contact += usize::from(closest.is_some_and(|d| d <= CONTACT_M));
            unsupported = closest.is_none();
            m.moving_unsupported += usize::from(unsupported);
        }
        m.implausible_frames += usize::from(penetrating || unsupported);
        track.point_contacts.push(points);
        previous = Some((posed, now));
    }
    for &(k, ..) in &hands {
        track.windows.extend(contact_windows(k, &close[k]));
    }
    let n = frames as f32;
    m.mean_depth_m = depth_sum / n;
    m.mean_vertex_depth_m = vertex_depth_sum / n;
    m.mean_volume_m3 = volume_sum / n;
    m.vertex_contact_ratio = if hands.is_empty() { 0.0 } else { ratio_sum / (n * hands.len() as f32) };
    Ok(Measured { measure: m, track })
}

/// Of the prompts whose ground truth moves the object, at least this fraction must move it in
/// at least half as many frames (without it, a model that never moves anything would pass the
/// contact and support checks).
pub const OBJECT_MOVES_PROMPTS_MIN: f64 = 0.90;
/// The provisional checks' thresholds (the model card's).
pub const CONTACT_WHILE_MOVING_MIN: f64 = 0.90;
/// Hold-phase (in-contact) penetration, 95th percentile, at most this (metres).
pub const CONTACT_DEPTH_P95_MAX_M: f64 = 0.005;
/// A ground-truth articulation travel below this (radians, or metres for a slide, each ×0.1)
/// asks for no articulation, and is not checked.
pub const TRAVEL_ASKED_MIN_RAD: f32 = 0.1;
/// The generated travel must be at least this fraction of the ground truth's, in its direction...
pub const TRAVEL_FRACTION_MIN: f32 = 0.5;
/// ... in at least this fraction of the prompts that ask for articulation.
pub const TRAVEL_PROMPTS_MIN: f64 = 0.90;

/// One prompt of an evaluation: what was generated, its ground truth, and the hands asked for.
#[derive(Clone, Debug, Serialize)]
pub struct Evaluated {
    pub generated: MotionMeasure,
    pub truth: MotionMeasure,
    /// Whether the articulation is prismatic (travel in metres).
    pub prismatic: bool,
}

/// One check: its name, the measured value, the bound, and whether it passes.
#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub name: &'static str,
    pub value: f64,
    pub bound: String,
    pub pass: bool,
}

/// The `q`-quantile (0 ≤ q ≤ 1) of `values` by linear interpolation between order statistics;
/// 0 for no values.
pub fn quantile(values: &[f32], q: f64) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v: Vec<f64> = values.iter().map(|&x| f64::from(x)).collect();
    v.sort_by(f64::total_cmp);
    let at = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (at - lo as f64)
}

/// Whether a generated travel meets the ground truth's: the same direction and at least
/// [`TRAVEL_FRACTION_MIN`] of its size. `None` when the ground truth asks for none.
pub fn travel_met(e: &Evaluated) -> Option<bool> {
    let asked_min = if e.prismatic { TRAVEL_ASKED_MIN_RAD * 0.1 } else { TRAVEL_ASKED_MIN_RAD };
    let truth = e.truth.travel;
    if truth.abs() < asked_min {
        return None;
    }
    Some(e.generated.travel * truth.signum() >= TRAVEL_FRACTION_MIN * truth.abs())
}

/// The provisional checks over `prompts` (generated motion measured, with its ground truth):
/// contact while the object moves, in-contact penetration p95, articulation travel, the hands
/// taking part, and unsupported object motion.
pub fn checks(prompts: &[Evaluated]) -> Vec<Check> {
    let sum = |f: &dyn Fn(&MotionMeasure) -> usize| prompts.iter().map(|e| f(&e.generated)).sum::<usize>();
    let moving = sum(&|m| m.moving_frames);
    let contact = if moving == 0 { 1.0 } else { sum(&|m| m.moving_in_contact) as f64 / moving as f64 };
    let depths: Vec<f32> =
        prompts.iter().flat_map(|e| e.generated.contact_depths_m.iter().copied()).collect();
    let p95 = quantile(&depths, 0.95);
    let travels: Vec<bool> = prompts.iter().filter_map(travel_met).collect();
    let travel = if travels.is_empty() {
        1.0
    } else {
        travels.iter().filter(|&&t| t).count() as f64 / travels.len() as f64
    };
    let hands_wrong = prompts.iter().filter(|e| e.generated.hands != e.truth.hands).count();
    let asked_to_move: Vec<&Evaluated> = prompts.iter().filter(|e| e.truth.moving_frames > 0).collect();
    let moves =
        asked_to_move.iter().filter(|e| 2 * e.generated.moving_frames >= e.truth.moving_frames).count();
    let moves_frac = if asked_to_move.is_empty() { 1.0 } else { moves as f64 / asked_to_move.len() as f64 };
    let unsupported = sum(&|m| m.moving_unsupported);
    vec![
        Check {
            name: "object moves where the truth's does",
            value: moves_frac,
            bound: format!(
                ">= {OBJECT_MOVES_PROMPTS_MIN} of {} prompts move it in at least half as many frames",
                asked_to_move.len()
            ),
            pass: moves_frac >= OBJECT_MOVES_PROMPTS_MIN,
        },
        Check {
            name: "contact while the object moves",
            value: contact,
            bound: format!(">= {CONTACT_WHILE_MOVING_MIN} of {moving} moving frames"),
            pass: contact >= CONTACT_WHILE_MOVING_MIN,
        },
        Check {
            name: "in-contact penetration p95 (mm)",
            value: p95 * 1e3,
            bound: format!("<= {} mm over {} hand-frames", CONTACT_DEPTH_P95_MAX_M * 1e3, depths.len()),
            pass: p95 <= CONTACT_DEPTH_P95_MAX_M,
        },
        Check {
            name: "articulation travel",
            value: travel,
            bound: format!(
                ">= {TRAVEL_PROMPTS_MIN} of {} articulating prompts reach {TRAVEL_FRACTION_MIN} of the truth's travel, same direction",
                travels.len()
            ),
            pass: travel >= TRAVEL_PROMPTS_MIN,
        },
        Check {
            name: "prompts with other hands than asked",
            value: hands_wrong as f64,
            bound: format!("0 of {}", prompts.len()),
            pass: hands_wrong == 0,
        },
        Check {
            name: "moving frames with no hand within 1 cm",
            value: unsupported as f64,
            bound: "0".into(),
            pass: unsupported == 0,
        },
    ]
}

/// The checks of `generated` as a text table, with the same checks of the ground truth
/// (`truth`, from [`checks`] on the prompts with the truth in place of the generated motion)
/// beside them for reference.
pub fn checks_table(generated: &[Check], truth: &[Check]) -> String {
    let mut out = format!("{:<40} {:>9}      {:>9}  {}\n", "check", "generated", "truth", "bound");
    for (c, t) in generated.iter().zip(truth) {
        out += &format!(
            "{:<40} {:>9.3} {}  {:>9.3}  {}\n",
            c.name,
            c.value,
            if c.pass { "PASS" } else { "FAIL" },
            t.value,
            c.bound
        );
    }
    out
}

/// The prompts with their ground truth as the generated motion, for the truth column of
/// [`checks_table`].
pub fn truth_as_generated(prompts: &[Evaluated]) -> Vec<Evaluated> {
    prompts.iter().map(|e| Evaluated { generated: e.truth.clone(), ..e.clone() }).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        assert_eq!(quantile(&[], 0.95), 0.0);
        assert_eq!(quantile(&[3.0], 0.5), 3.0);
        assert!((quantile(&[4.0, 1.0, 3.0, 2.0], 0.5) - 2.5).abs() < 1e-12);
        assert!((quantile(&[0.0, 10.0], 0.95) - 9.5).abs() < 1e-12);
        assert_eq!(quantile(&[1.0, 2.0, 3.0], 1.0), 3.0);
    }

    #[test]
    fn travel_is_checked_only_where_the_truth_articulates() {
        let with = |gen: f32, truth: f32| Evaluated {
            generated: MotionMeasure { travel: gen, ..Default::default() },
            truth: MotionMeasure { travel: truth, ..Default::default() },
            prismatic: false,
        };
        assert_eq!(travel_met(&with(0.0, 0.05)), None);
        assert_eq!(travel_met(&with(0.6, 1.0)), Some(true));
        assert_eq!(travel_met(&with(0.4, 1.0)), Some(false));
        assert_eq!(travel_met(&with(-0.8, 1.0)), Some(false), "the wrong direction");
        assert_eq!(travel_met(&with(-0.8, -1.0)), Some(true), "closing");
    }
}
