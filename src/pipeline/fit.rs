//! The contact fit: the pipeline's last step (docs/pipeline.md, step 11), after ProxiRefine.
//!
//! The object track stays as generated. Each present hand is moved rigidly (its wrist
//! translated, its orientation kept) so that it touches the object where the motion means it to
//! and is inside it nowhere, and a finger that still goes into the object is straightened
//! towards its rest pose until it leaves it. What the motion "means": a hand whose nearest
//! vertex comes within [`FitParams::reach_m`] of the object touches it in that frame; in a frame
//! where the object moves and no hand is that near, the nearest hand does; and short breaks in a
//! hand's touching are bridged. A touching hand is brought to [`FitParams::gap_m`] from the
//! surface. The offsets fade in and out over [`FitParams::ramp_frames`] frames around each
//! stretch of touching and are smoothed over time, so the fit adds no jumps; a hand held on a
//! part is smoothed in that part's frame, ramping in and out; a last pass per frame then takes
//! out what penetration the smoothing let back in, frame after frame, keeping a hand that could
//! leave a thin part through either face on the side it left it in the frame before.
//!
//! Depth is measured as the metrics measure it ([`crate::metrics`]): the hand as a solid against
//! each part's closed shells, so that a finger through a thin lid counts at its full depth.

use glam::{Mat3, Quat, Vec3};
use rayon::prelude::*;
use serde::Serialize;

use super::motion::Motion;
use crate::error::{Error, Result};
use crate::hand::{HandModel, HandPose, Side, NUM_JOINTS};
use crate::metrics::moved;
use crate::object::ArticulatedObject;
use crate::synth::kinematics::{HandKinematics, DIGIT_JOINTS};
use crate::synth::scene::{Posed, SynthObject};

/// The constants of the contact fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitParams {
    /// A hand whose nearest vertex is this close to the object (or inside it) touches it in that
    /// frame, metres (3 cm).
    pub reach_m: f32,
    /// The distance a touching hand's nearest vertex is brought to, metres (1.5 mm).
    pub gap_m: f32,
    /// Depth inside the object that the fit leaves alone, metres (0.5 mm).
    pub tolerance_m: f32,
    /// Breaks in a hand's touching of at most this many frames are bridged (6 frames, 0.3 s at
    /// 20 fps).
    pub bridge_frames: usize,
    /// Frames over which a touching stretch's offset fades in before it and out after it (4).
    pub ramp_frames: usize,
    /// Largest number of corrections per hand and frame in each pass (12).
    pub iterations: usize,
}

impl Default for FitParams {
    fn default() -> Self {
        Self {
            reach_m: 0.03,
            gap_m: 0.0015,
            tolerance_m: 0.0005,
            bridge_frames: 6,
            ramp_frames: 4,
            iterations: 12,
        }
    }
}

impl FitParams {
    /// Fails unless the distances are finite and positive, the gap is above the tolerance and
    /// below the reach, and at least one iteration is allowed.
    pub fn check(&self) -> Result<()> {
        let bad = |message: String| Error::invalid("contact fit", message);
        for (name, v) in [("reach_m", self.reach_m), ("gap_m", self.gap_m), ("tolerance_m", self.tolerance_m)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!("{name} = {v} must be finite and positive")));
            }
        }
        if !(self.tolerance_m < self.gap_m && self.gap_m < self.reach_m) {
            return Err(bad(format!(
                "tolerance_m {} < gap_m {} < reach_m {} does not hold",
                self.tolerance_m, self.gap_m, self.reach_m
            )));
        }
        if self.iterations == 0 {
            return Err(bad("iterations must be at least 1".into()));
        }
        Ok(())
    }
}

/// What the contact fit did to one motion.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct FitReport {
    /// (frame, hand) pairs that touch the object after the fit's reading of the motion.
    pub touching: usize,
    /// Of those, the pairs given to the nearest hand because the object moved with no hand
    /// within reach.
    pub assigned: usize,
    /// (frame, hand) pairs that were inside the object beyond the tolerance before the fit.
    pub penetrating_before: usize,
    /// (frame, hand) pairs still inside it beyond the tolerance after the fit.
    pub penetrating_after: usize,
    /// (frame, digit) pairs straightened to leave the object.
    pub digits_opened: usize,
    /// The largest wrist offset the fit applied, metres.
    pub max_offset_m: f32,
    /// The deepest any hand goes into the object before and after the fit, metres.
    pub max_depth_before_m: f32,
    pub max_depth_after_m: f32,
    /// Why the fit did nothing, when it could not run: an object whose parts are not closed
    /// shells has no inside to keep hands out of, and a rig without a hand's proportions (a
    /// palm, fingers with segments) has no fingers to straighten.
    pub skipped: Option<String>,
}

/// One present hand with what the fit needs of its rig.
struct FitHand<'m> {
    kin: HandKinematics<'m>,
    /// Per digit ([`DIGIT_JOINTS`] order), the vertices whose dominant joint is one of its three.
    digit_vertices: [Vec<u32>; 5],
    /// Per digit, the pairs across the hand ([`HandKinematics::across`]) of those vertices.
    digit_across: [Vec<[u32; 2]>; 5],
}

impl<'m> FitHand<'m> {
    fn new(model: &'m HandModel, side: Side, betas: &[f32; crate::hand::NUM_BETAS]) -> Result<Self> {
        let rig = model.rig(side);
        let kin = HandKinematics::shaped(rig, betas)?;
        let weights = &rig.parts().weights;
        let digit_of = |v: usize| {
            let w = &weights[v * NUM_JOINTS..(v + 1) * NUM_JOINTS];
            let j = (0..NUM_JOINTS).max_by(|&a, &b| w[a].total_cmp(&w[b])).expect("16 joints");
            DIGIT_JOINTS.iter().position(|d| d.contains(&j))
        };
        let owner: Vec<Option<usize>> = (0..rig.vertex_count()).map(digit_of).collect();
        let mut digit_vertices: [Vec<u32>; 5] = Default::default();
        for (v, d) in owner.iter().enumerate() {
            if let Some(d) = d {
                digit_vertices[*d].push(v as u32);
            }
        }
        let mut digit_across: [Vec<[u32; 2]>; 5] = Default::default();
        for &[a, b] in &kin.across {
            if let (Some(d), Some(e)) = (owner[a as usize], owner[b as usize]) {
                if d == e {
                    digit_across[d].push([a, b]);
                }
            }
        }
        Ok(Self { kin, digit_vertices, digit_across })
    }

    fn vertices(&self, pose: &HandPose, wrist: Vec3) -> Result<Vec<Vec3>> {
        Ok(self.kin.rig.pose(&self.kin.shaped, pose, wrist)?.vertices_m)
    }
}

/// The deepest point of a hand (`vertices` shifted by `t`: its vertices `ids`, and the midpoints
/// of the pairs `across` it, which find a thin part between two skins) inside the object: its
/// depth as a solid, and the translation that takes it `gap` outside.
fn deepest(
    posed: &Posed<'_>,
    vertices: &[Vec3],
    t: Vec3,
    ids: &[u32],
    across: &[[u32; 2]],
    gap: f32,
) -> Option<(f32, Vec3)> {
    let mut best: Option<(f32, Vec3)> = None;
    let mut consider = |q: Vec3, extra: f32| {
        if let Some((exit, depth)) = posed.exit(q) {
            let d = depth + extra;
            if best.is_none_or(|b| d > b.0) {
                if let Some(dir) = (exit - q).try_normalize() {
                    best = Some((d, dir * (d + gap)));
                }
            }
        }
    };
    for &v in ids {
        consider(vertices[v as usize] + t, 0.0);
    }
    for &[a, b] in across {
        let (a, b) = (vertices[a as usize] + t, vertices[b as usize] + t);
        consider(0.5 * (a + b), 0.5 * a.distance(b));
    }
    best
}

/// The nearest of a hand's vertices `ids` (shifted by `t`) to the object within `max`: its
/// distance (0 inside) and the vector from it to its nearest surface point.
fn nearest(posed: &Posed<'_>, vertices: &[Vec3], t: Vec3, ids: &[u32], max: f32) -> Option<(f32, Vec3)> {
    let point = |v: u32| vertices[v as usize] + t;
    posed.nearest_of(ids.iter().map(|&v| point(v)), max).map(|(i, s, d)| (d, s - point(ids[i])))
}

/// Farthest a touching hand is pulled from (metres): a hand given a touch in a moving frame may
/// be this far away.
const PULL_MAX_M: f32 = 1.0;

/// The wrist offset that puts the hand (`vertices` at offset 0) out of the object and, where
/// `pull_above` is given, pulls it to `gap_m` from the surface when its nearest vertex is farther
/// than that; starting from `start`. Returns the best offset tried: least depth beyond the
/// tolerance, then least distance beyond `pull_above`.
fn solve_offset(
    hand: &FitHand<'_>,
    posed: &Posed<'_>,
    vertices: &[Vec3],
    start: Vec3,
    pull_above: Option<f32>,
    p: &FitParams,
) -> Vec3 {
    let ids = &hand.kin.all;
    let mut t = start;
    let mut best = (f32::MAX, t);
    for _ in 0..p.iterations {
        let pen = deepest(posed, vertices, t, ids, &hand.kin.across, p.gap_m);
        let depth = pen.map_or(0.0, |(d, _)| d);
        let near = pull_above.and_then(|_| nearest(posed, vertices, t, &hand.kin.coarse, PULL_MAX_M));
        let above = pull_above.unwrap_or(0.0);
        let gap = near.map_or(0.0, |(d, _)| d);
        let score = 10.0 * (depth - p.tolerance_m).max(0.0) + (gap - above).max(0.0);
        if score < best.0 {
            best = (score, t);
        }
        if score == 0.0 {
            break;
        }
        match (pen, near) {
            (Some((d, push)), _) if d > p.tolerance_m => t += push,
            (_, Some((d, to_surface))) if d > above => t += to_surface * ((d - p.gap_m) / d),
            _ => break,
        }
    }
    best.1
}

/// `pose` with digit `d`'s three joints turned back towards the rest pose: `s = 1` keeps them,
/// `s = 0` is the rest pose.
fn straightened(pose: &HandPose, d: usize, s: f32) -> Result<HandPose> {
    let mut rotations = *pose.rotations();
    for &j in &DIGIT_JOINTS[d] {
        let q = Quat::from_mat3(&rotations[j]).normalize();
        rotations[j] = Mat3::from_quat(Quat::IDENTITY.slerp(q, s).normalize());
    }
    HandPose::from_matrices(rotations)
}

/// The fractions of a digit's flexion tried, in order, when it goes into the object.
const STRAIGHTEN: [f32; 4] = [0.75, 0.5, 0.25, 0.0];

/// The last pass of one hand-frame: the offset solved again from the smoothed offset `t` (so
/// the hand touches where it `touches`, and is out of the object), then each digit still inside
/// straightened, and the offset solved once more for the straightened hand. Returns the
/// offset, the pose and the digits straightened.
fn finish_frame(
    hand: &FitHand<'_>,
    posed: &Posed<'_>,
    pose: &HandPose,
    wrist: Vec3,
    t: Vec3,
    touches: bool,
    p: &FitParams,
) -> Result<(Vec3, HandPose, usize)> {
    let vertices = hand.vertices(pose, wrist)?;
    let pull = touches.then_some(2.0 * p.gap_m);
    let t = solve_offset(hand, posed, &vertices, t, pull, p);
    let mut pose = *pose;
    let mut opened = 0;
    let mut vertices = hand.vertices(&pose, wrist + t)?;
    for d in 0..DIGIT_JOINTS.len() {
        let depth = |v: &[Vec3]| {
            deepest(posed, v, Vec3::ZERO, &hand.digit_vertices[d], &hand.digit_across[d], 0.0)
                .map_or(0.0, |x| x.0)
        };
        let mut least = depth(&vertices);
        if least <= p.tolerance_m {
            continue;
        }
        let mut chosen = None;
        for s in STRAIGHTEN {
            let trial = straightened(&pose, d, s)?;
            let v = hand.vertices(&trial, wrist + t)?;
            let now = depth(&v);
            if now < least {
                least = now;
                chosen = Some((trial, v));
            }
            if now <= p.tolerance_m {
                break;
            }
        }
        if let Some((trial, v)) = chosen {
            pose = trial;
            vertices = v;
            opened += 1;
        }
    }
    if opened == 0 {
        return Ok((t, pose, 0));
    }
    let vertices = hand.vertices(&pose, wrist)?;
    Ok((solve_offset(hand, posed, &vertices, t, pull, p), pose, opened))
}

/// The depth of a hand as a solid (0 when it is out of the object).
fn hand_depth(hand: &FitHand<'_>, posed: &Posed<'_>, vertices: &[Vec3]) -> f32 {
    posed.hand_depth(vertices, &hand.kin.across)
}

/// Frames a hand touches: within reach, or the nearest hand in a frame where the object moves
/// and no hand is within reach; breaks of at most `bridge` frames filled. `near[h][i]` is hand
/// `h`'s nearest distance within reach in frame `i`, `wrist_distance[h][i]` its wrist's distance
/// to the object. Returns the flags and how many were assigned to a moving frame.
fn touching_frames(
    near: &[Vec<Option<f32>>],
    wrist_distance: &[Vec<f32>],
    moving: &[bool],
    bridge: usize,
) -> (Vec<Vec<bool>>, usize) {
    let mut touch: Vec<Vec<bool>> = near.iter().map(|n| n.iter().map(Option::is_some).collect()).collect();
    let mut assigned = 0;
    for (i, &m) in moving.iter().enumerate() {
        if m && !touch.iter().any(|t| t[i]) {
            let h = (0..touch.len())
                .min_by(|&a, &b| wrist_distance[a][i].total_cmp(&wrist_distance[b][i]))
                .expect("a motion with a hand");
            touch[h][i] = true;
            assigned += 1;
        }
    }
    for t in &mut touch {
        let mut last: Option<usize> = None;
        for i in 0..t.len() {
            if t[i] {
                if let Some(l) = last {
                    if i - l - 1 <= bridge {
                        t[l + 1..i].iter_mut().for_each(|x| *x = true);
                    }
                }
                last = Some(i);
            }
        }
    }
    (touch, assigned)
}

/// Per-frame offsets faded in before and out after each stretch of touching (frames that
/// neither touch nor needed an offset of their own take a share of the nearest touching frame's
/// offset, falling linearly over `ramp` frames), then smoothed twice with the kernel
/// `[1, 2, 1] / 4` (the ends repeated).
fn blend_offsets(offsets: &[Vec3], touching: &[bool], ramp: usize) -> Vec<Vec3> {
    let n = offsets.len();
    let mut out = offsets.to_vec();
    for i in 0..n {
        if touching[i] || offsets[i] != Vec3::ZERO {
            continue;
        }
        let mut share = Vec3::ZERO;
        let mut weight = 0.0f32;
        for k in 1..=ramp {
            let w = 1.0 - k as f32 / (ramp + 1) as f32;
            for j in [i.checked_sub(k), (i + k < n).then_some(i + k)].into_iter().flatten() {
                if touching[j] && w > weight {
                    weight = w;
                    share = offsets[j] * w;
                }
            }
        }
        out[i] = share;
    }
    for _ in 0..2 {
        let prev = out.clone();
        for i in 0..n {
            let (a, b) = (prev[i.saturating_sub(1)], prev[(i + 1).min(n - 1)]);
            out[i] = 0.25 * a + 0.5 * prev[i] + 0.25 * b;
        }
    }
    out
}

/// Width (standard deviation, frames) of the Gaussian that smooths a hand's placement on the part
/// it holds.
const HOLD_SIGMA_FRAMES: f32 = 3.0;

/// One hand's track against the object, as the holding step reads it: the hand, the object's
/// solids and states, the frames the hand touches, and the constants.
struct HandOnObject<'a> {
    hand: &'a FitHand<'a>,
    solids: &'a SynthObject,
    states: &'a [crate::object::ObjectState],
    touch: &'a [bool],
    p: &'a FitParams,
}

/// Per frame, the part (its index in the object's part order) a touching hand's nearest vertex
/// is on, `None` where it does not touch.
fn held_parts(track: &HandOnObject<'_>, poses: &[HandPose], wrists: &[Vec3]) -> Result<Vec<Option<usize>>> {
    let HandOnObject { hand, solids, states, touch, p } = *track;
    (0..states.len())
        .into_par_iter()
        .map(|i| {
            if !touch[i] {
                return Ok(None);
            }
            let posed = solids.posed(&states[i], false);
            let vertices = hand.vertices(&poses[i], wrists[i])?;
            Ok(hand
                .kin
                .coarse
                .iter()
                .filter_map(|&v| posed.nearest_part_within(vertices[v as usize], p.reach_m))
                .reduce(|a, b| if b.1 < a.1 { b } else { a })
                .map(|(part, _)| part))
        })
        .collect()
}

/// A hand held on a part moves with it: over each stretch of frames in which the hand touches
/// one part, its wrist position and global orientation, taken into that part's frame, are
/// smoothed with a Gaussian of [`HOLD_SIGMA_FRAMES`] (weights renormalised at the stretch's
/// ends) and taken back; the [`FitParams::ramp_frames`] frames before and after the stretch that
/// no hold takes move a falling share of the change at its ends, so that the hand does not jump
/// into the hold or out of it. The hand then slides less on what it holds than the model's own
/// frames would have it. Returns the poses and wrists.
fn hold_on_parts(
    track: &HandOnObject<'_>,
    poses: &[HandPose],
    wrists: &[Vec3],
) -> Result<(Vec<HandPose>, Vec<Vec3>)> {
    let parts = held_parts(track, poses, wrists)?;
    let (solids, states) = (track.solids, track.states);
    let mut out_poses = poses.to_vec();
    let mut out_wrists = wrists.to_vec();
    let n = states.len();
    let mut start = 0;
    while start < n {
        let Some(part) = parts[start] else {
            start += 1;
            continue;
        };
        let mut end = start;
        while end + 1 < n && parts[end + 1] == Some(part) {
            end += 1;
        }
        if end > start {
            let id = solids.parts[part].id;
            let frames: Vec<usize> = (start..=end).collect();
            let to_world: Vec<glam::Affine3A> =
                frames.iter().map(|&i| solids.object.part_transform(id, &states[i])).collect();
            let local: Vec<(Vec3, Quat)> = frames
                .iter()
                .zip(&to_world)
                .map(|(&i, w)| {
                    let inv = w.inverse();
                    let rot = Quat::from_mat3a(&inv.matrix3) * Quat::from_mat3(&poses[i].rotations()[0]);
                    (inv.transform_point3(wrists[i]), rot.normalize())
                })
                .collect();
            let reach = (3.0 * HOLD_SIGMA_FRAMES).ceil() as isize;
            for (k, &i) in frames.iter().enumerate() {
                let (mut pos, mut rot, mut total) = (Vec3::ZERO, glam::Vec4::ZERO, 0.0);
                let reference = local[k].1;
                for d in -reach..=reach {
                    let j = k as isize + d;
                    if j < 0 || j as usize >= local.len() {
                        continue;
                    }
                    let w = (-0.5 * (d as f32 / HOLD_SIGMA_FRAMES).powi(2)).exp();
                    let (lp, lq) = local[j as usize];
                    let lq = if lq.dot(reference) < 0.0 { -lq } else { lq };
                    pos += w * lp;
                    rot += w * glam::Vec4::from(lq);
                    total += w;
                }
                let rot = Quat::from_vec4(rot / total).normalize();
                let world = to_world[k];
                out_wrists[i] = world.transform_point3(pos / total);
                let mut rotations = *poses[i].rotations();
                rotations[0] = Mat3::from_quat(Quat::from_mat3a(&world.matrix3) * rot);
                out_poses[i] = HandPose::from_matrices(rotations)?;
            }
            // Frames next to the stretch that no hold takes move a falling share of the change at
            // its end, so that the hand goes into the hold and out of it without a jump.
            let ramp = track.p.ramp_frames;
            for (edge, outside) in [
                (start, (1..=ramp).filter_map(|r| start.checked_sub(r)).collect::<Vec<_>>()),
                (end, (1..=ramp).map(|r| end + r).filter(|&j| j < n).collect()),
            ] {
                let shift = out_wrists[edge] - wrists[edge];
                let turn = Quat::from_mat3(&out_poses[edge].rotations()[0])
                    * Quat::from_mat3(&poses[edge].rotations()[0]).inverse();
                for (r, j) in outside.into_iter().enumerate() {
                    if parts[j].is_some() {
                        break;
                    }
                    let share = 1.0 - (r + 1) as f32 / (ramp + 1) as f32;
                    out_wrists[j] += share * shift;
                    let mut rotations = *out_poses[j].rotations();
                    rotations[0] = Mat3::from_quat(Quat::IDENTITY.slerp(turn, share)) * rotations[0];
                    out_poses[j] = HandPose::from_matrices(rotations)?;
                }
            }
        }
        start = end + 1;
    }
    Ok((out_poses, out_wrists))
}

/// A correction of the last pass that moves the hand this much farther between two frames than
/// its held placement moves is a jump to be undone if it can (metres).
const JUMP_M: f32 = 0.005;

/// The share of the frame before's correction that a frame in which the hand does not touch
/// carries over in [`keep_continuity`].
const CARRY_FADE: f32 = 0.75;

/// How much worse (in [`placement_score`]'s units, metres) a frame's placement may get for the
/// sake of continuity: a tenth of a millimetre of gap.
const SCORE_SLACK: f32 = 1e-4;

/// How well a hand (`vertices`, placed) sits: its depth beyond the tolerance, weighed ten times,
/// plus, where it touches, its nearest vertex's distance beyond twice the gap (what
/// [`solve_offset`] minimises, with the metrics' depth). Returns the score and the depth.
fn placement_score(
    hand: &FitHand<'_>,
    posed: &Posed<'_>,
    vertices: &[Vec3],
    touches: bool,
    p: &FitParams,
) -> (f32, f32) {
    let depth = hand_depth(hand, posed, vertices);
    let gap = if touches {
        nearest(posed, vertices, Vec3::ZERO, &hand.kin.coarse, PULL_MAX_M).map_or(PULL_MAX_M, |n| n.0)
    } else {
        0.0
    };
    (10.0 * (depth - p.tolerance_m).max(0.0) + (gap - 2.0 * p.gap_m).max(0.0), depth)
}

/// The last pass, frame after frame: a hand partly inside a thin part can leave it through
/// either face, and two neighbouring frames solved on their own may choose differently, so the
/// hand would jump from face to face. Where a frame's offset `done[i].0` moves more than
/// [`JUMP_M`] beyond what the held offsets move from the frame before, the frame is solved again
/// starting from the frame before's correction carried over, and that solution is kept when it
/// is nearer the frame before and sits as well ([`placement_score`], within [`SCORE_SLACK`]).
fn keep_continuity(
    track: &HandOnObject<'_>,
    motion: &super::motion::HandMotion,
    held_poses: &[HandPose],
    held: &[Vec3],
    mut done: Vec<(Vec3, HandPose, usize, f32)>,
) -> Result<Vec<(Vec3, HandPose, usize, f32)>> {
    let HandOnObject { hand, solids, states, touch, p } = *track;
    for i in 1..done.len() {
        let prev = done[i - 1].0;
        let jump = (done[i].0 - prev).length();
        if jump <= (held[i] - held[i - 1]).length() + JUMP_M {
            continue;
        }
        let posed = solids.posed(&states[i], false);
        // Carried over whole where the hand touches; fading out where it does not, so that a
        // hand that lets go returns to its own track over a few frames.
        let carried = prev - held[i - 1];
        let start = held[i] + if touch[i] { carried } else { CARRY_FADE * carried };
        let (t, pose, opened) =
            finish_frame(hand, &posed, &held_poses[i], motion.wrist_m[i], start, touch[i], p)?;
        if (t - prev).length() >= jump {
            continue;
        }
        let wrist = motion.wrist_m[i];
        let (score, depth) = placement_score(hand, &posed, &hand.vertices(&pose, wrist + t)?, touch[i], p);
        let (first, _) =
            placement_score(hand, &posed, &hand.vertices(&done[i].1, wrist + done[i].0)?, touch[i], p);
        if score <= first + SCORE_SLACK {
            done[i] = (t, pose, opened, depth);
        }
    }
    Ok(done)
}

/// Fits `motion`'s hands to its `object` (the object the motion shows, placed as the motion's
/// object states say) with the hand `model`: see the module docs. The object track is not
/// changed; wrists and poses are, and the joints where the motion carries them.
pub fn fit_contacts(
    motion: &mut Motion,
    object: &ArticulatedObject,
    model: &HandModel,
    params: &FitParams,
) -> Result<FitReport> {
    params.check()?;
    let frames = motion.frames();
    for (side, hand) in [(Side::Left, &motion.left), (Side::Right, &motion.right)] {
        if let Some(h) = hand {
            if h.wrist_m.len() != frames || h.poses.len() != frames {
                return Err(Error::invalid(
                    "contact fit",
                    format!(
                        "the {} hand has {} wrists and {} poses for {frames} frames",
                        side.name(),
                        h.wrist_m.len(),
                        h.poses.len()
                    ),
                ));
            }
        }
    }
    let solids = match SynthObject::new(object.clone(), String::new(), 1) {
        Ok(s) => s,
        Err(e) => return Ok(FitReport { skipped: Some(e.to_string()), ..Default::default() }),
    };
    let sides: Vec<Side> =
        [Side::Left, Side::Right].into_iter().filter(|&s| motion.hand(s).is_some()).collect();
    if sides.is_empty() || frames == 0 {
        return Ok(FitReport::default());
    }
    let hands = sides.iter().map(|&s| FitHand::new(model, s, &motion.hand(s).expect("present").betas));
    let hands: Vec<FitHand<'_>> = match hands.collect::<Result<_>>() {
        Ok(hands) => hands,
        // A rig without a hand's proportions (no palm frame or finger segments to read).
        Err(e @ Error::InvalidArgument { .. }) => {
            return Ok(FitReport { skipped: Some(e.to_string()), ..Default::default() })
        }
        Err(e) => return Err(e),
    };
    let states = &motion.object_states;
    let tracks: Vec<&super::motion::HandMotion> =
        sides.iter().map(|&s| motion.hand(s).expect("present")).collect();

    // What the motion means: per hand and frame the nearest vertex within reach, the wrist's
    // distance, and the depth before the fit.
    struct Reading {
        near: Option<f32>,
        wrist: f32,
        depth: f32,
    }
    let readings: Vec<Vec<Reading>> = hands
        .iter()
        .zip(&tracks)
        .map(|(hand, track)| {
            (0..frames)
                .into_par_iter()
                .map(|i| {
                    let posed = solids.posed(&states[i], false);
                    let vertices = hand.vertices(&track.poses[i], track.wrist_m[i])?;
                    let near =
                        nearest(&posed, &vertices, Vec3::ZERO, &hand.kin.coarse, params.reach_m).map(|n| n.0);
                    let wrist =
                        posed.nearest_point_within(track.wrist_m[i], f32::MAX).map_or(f32::MAX, |n| n.1);
                    Ok(Reading { near, wrist, depth: hand_depth(hand, &posed, &vertices) })
                })
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<_>>()?;
    let joint = object.joint();
    let moving: Vec<bool> = (0..frames).map(|i| i > 0 && moved(joint, &states[i - 1], &states[i])).collect();
    let near: Vec<Vec<Option<f32>>> = readings.iter().map(|r| r.iter().map(|x| x.near).collect()).collect();
    let wrist: Vec<Vec<f32>> = readings.iter().map(|r| r.iter().map(|x| x.wrist).collect()).collect();
    let (touching, assigned) = touching_frames(&near, &wrist, &moving, params.bridge_frames);

    let mut report = FitReport { assigned, ..Default::default() };
    for r in readings.iter().flatten() {
        report.penetrating_before += usize::from(r.depth > params.tolerance_m);
        report.max_depth_before_m = report.max_depth_before_m.max(r.depth);
    }
    report.touching = touching.iter().flatten().filter(|&&t| t).count();

    // The hands side by side (the continuity pass goes frame after frame).
    let solved: Vec<Vec<(Vec3, HandPose, usize, f32)>> = hands
        .par_iter()
        .enumerate()
        .map(|(h, hand)| {
            let (track, touch, reading) = (tracks[h], &touching[h], &readings[h]);
            // First pass: each frame on its own.
            let offsets: Vec<Vec3> = (0..frames)
                .into_par_iter()
                .map(|i| {
                    if !touch[i] && reading[i].depth <= params.tolerance_m {
                        return Ok(Vec3::ZERO);
                    }
                    let posed = solids.posed(&states[i], false);
                    let vertices = hand.vertices(&track.poses[i], track.wrist_m[i])?;
                    Ok(solve_offset(
                        hand,
                        &posed,
                        &vertices,
                        Vec3::ZERO,
                        touch[i].then_some(2.0 * params.gap_m),
                        params,
                    ))
                })
                .collect::<Result<_>>()?;
            let offsets = blend_offsets(&offsets, touch, params.ramp_frames);
            let wrists: Vec<Vec3> = track.wrist_m.iter().zip(&offsets).map(|(w, t)| *w + *t).collect();
            let on_object = HandOnObject { hand, solids: &solids, states, touch, p: params };
            let (held_poses, held_wrists) = hold_on_parts(&on_object, &track.poses, &wrists)?;
            let offsets: Vec<Vec3> = held_wrists.iter().zip(&track.wrist_m).map(|(h, w)| *h - *w).collect();
            // Last pass: what the smoothing let back in.
            let done: Vec<(Vec3, HandPose, usize, f32)> = (0..frames)
                .into_par_iter()
                .map(|i| {
                    let posed = solids.posed(&states[i], false);
                    let (t, pose, opened) = finish_frame(
                        hand,
                        &posed,
                        &held_poses[i],
                        track.wrist_m[i],
                        offsets[i],
                        touch[i],
                        params,
                    )?;
                    let depth = hand_depth(hand, &posed, &hand.vertices(&pose, track.wrist_m[i] + t)?);
                    Ok((t, pose, opened, depth))
                })
                .collect::<Result<_>>()?;
            keep_continuity(&on_object, track, &held_poses, &offsets, done)
        })
        .collect::<Result<_>>()?;
    let mut fitted: Vec<(Vec<Vec3>, Vec<HandPose>)> = Vec::with_capacity(hands.len());
    for (done, track) in solved.into_iter().zip(&tracks) {
        let mut wrists = Vec::with_capacity(frames);
        let mut poses = Vec::with_capacity(frames);
        for (i, (t, pose, opened, depth)) in done.into_iter().enumerate() {
            report.digits_opened += opened;
            report.max_offset_m = report.max_offset_m.max(t.length());
            report.max_depth_after_m = report.max_depth_after_m.max(depth);
            report.penetrating_after += usize::from(depth > params.tolerance_m);
            wrists.push(track.wrist_m[i] + t);
            poses.push(pose);
        }
        fitted.push((wrists, poses));
    }
    let had_joints = [&motion.left, &motion.right].into_iter().flatten().any(|h| h.joints_m.is_some());
    for (&side, (wrists, poses)) in sides.iter().zip(fitted) {
        let hand = match side {
            Side::Left => motion.left.as_mut(),
            Side::Right => motion.right.as_mut(),
        }
        .expect("present");
        hand.wrist_m = wrists;
        hand.poses = poses;
    }
    if had_joints {
        motion.fill_joints(model)?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use super::{blend_offsets, touching_frames};

    #[test]
    fn a_moving_frame_with_no_hand_near_goes_to_the_nearest_hand_and_short_breaks_are_bridged() {
        let near = vec![vec![Some(0.01), None, None, Some(0.0), None, None, None, None, None, None]; 1];
        let mut near2 = near.clone();
        near2.push(vec![None; 10]);
        let wrist = vec![vec![0.2; 10], vec![0.1; 10]];
        let mut moving = vec![false; 10];
        moving[8] = true;
        let (touch, assigned) = touching_frames(&near2, &wrist, &moving, 2);
        assert_eq!(assigned, 1);
        // Frames 1 and 2 bridge hand 0's two touches; hand 1 (the nearer wrist) takes frame 8.
        assert_eq!(touch[0], [true, true, true, true, false, false, false, false, false, false]);
        assert!(touch[1][8] && touch[1].iter().filter(|&&t| t).count() == 1);
        // A break longer than the bridge stays.
        let (touch, _) = touching_frames(&near, &wrist[..1], &[false; 10], 1);
        assert_eq!(&touch[0][..4], [true, false, false, true]);
    }

    #[test]
    fn offsets_fade_in_and_out_around_touching_and_have_no_jumps() {
        let mut offsets = vec![Vec3::ZERO; 14];
        let mut touching = vec![false; 14];
        for i in 6..10 {
            offsets[i] = Vec3::new(0.02, 0.0, 0.0);
            touching[i] = true;
        }
        let out = blend_offsets(&offsets, &touching, 3);
        assert!(out[0].length() < 1e-6, "{:?}", out[0]);
        for w in out.windows(2) {
            assert!((w[1] - w[0]).length() <= 0.006, "a jump of {} m", (w[1] - w[0]).length());
        }
        assert!(out[7].x > 0.015 && out[8].x > 0.015, "{out:?}");
    }
}

#[cfg(test)]
mod motion_tests {
    use glam::{Quat, Vec3};

    use super::{fit_contacts, hold_on_parts, keep_continuity, FitHand, FitParams, HandOnObject};
    use crate::hand::{HandModel, HandPose, Side};
    use crate::metrics::measure_motion;
    use crate::object::{library, ArticulatedObject, ObjectState};
    use crate::pipeline::{HandMotion, Motion, MotionObject, ObjectOrigin, Placement};
    use crate::synth::kinematics::HandKinematics;
    use crate::synth::scene::SynthObject;

    const FRAMES: usize = 24;

    fn hands() -> HandModel {
        HandModel::load(crate::weights::hand_rig_path(None, None)).unwrap()
    }

    /// The cube resting, lifted 1 cm a frame in frames 9..=15, then held.
    fn lifted(object: &ArticulatedObject) -> Vec<ObjectState> {
        let rest = object.canonical_state(0.0);
        (0..FRAMES)
            .map(|i| {
                let lift = 0.01 * (i.clamp(8, 15) - 8) as f32;
                ObjectState { translation: rest.translation + Vec3::Y * lift, ..rest }
            })
            .collect()
    }

    /// A flat right hand, palm down over the cube's top, its palm `height(i)` above the top
    /// (negative: inside), carried up with the cube; and a left hand 40 cm away.
    fn motion(object: &ArticulatedObject, model: &HandModel, height: &dyn Fn(usize) -> f32) -> Motion {
        let states = lifted(object);
        let (_, hi) = object.bounds(0.0);
        let kin = HandKinematics::new(model.rig(Side::Right)).unwrap();
        let rotation = kin.orientation(Vec3::NEG_Z, Vec3::NEG_Y);
        let pose = kin.pose(rotation, &crate::synth::kinematics::Flex::ZERO);
        let rest = object.canonical_state(0.0);
        let wrist: Vec<Vec3> = (0..FRAMES)
            .map(|i| {
                let top = Vec3::new(0.0, hi.y, 0.0) + states[i].translation - rest.translation;
                kin.wrist_for_palm_at(rotation, top + Vec3::Y * height(i))
            })
            .collect();
        let far: Vec<Vec3> = (0..FRAMES).map(|_| Vec3::new(0.4, 0.1, 0.0)).collect();
        let track = |wrist_m: Vec<Vec3>, pose: HandPose| HandMotion {
            betas: [0.0; 10],
            wrist_m,
            poses: vec![pose; FRAMES],
            joints_m: None,
        };
        Motion {
            fps: 20.0,
            text: "lift the cube".into(),
            model: "test".into(),
            seed: 0,
            object: MotionObject {
                name: object.name().into(),
                origin: ObjectOrigin::Builtin,
                placement: Placement::IDENTITY,
            },
            object_states: states,
            left: Some(track(far, HandPose::identity())),
            right: Some(track(wrist, pose)),
        }
    }

    fn largest_step(a: &Motion, b: &Motion) -> f32 {
        let offsets: Vec<Vec3> = a
            .right
            .as_ref()
            .unwrap()
            .wrist_m
            .iter()
            .zip(&b.right.as_ref().unwrap().wrist_m)
            .map(|(a, b)| *b - *a)
            .collect();
        offsets.windows(2).map(|w| w[1].distance(w[0])).fold(0.0, f32::max)
    }

    #[test]
    fn a_hand_sunk_into_a_lifted_cube_comes_out_onto_its_surface_without_jumps() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        // 5 cm above, sunk 2 cm in while the cube rises, 5 cm above again.
        let raw = motion(&cube, &model, &|i| if (7..=16).contains(&i) { -0.02 } else { 0.05 });
        let before = measure_motion(&raw, &cube, &model).unwrap();
        assert!(before.max_depth_m > 0.015, "the test hand is not sunk in: {before:?}");
        let mut fitted = raw.clone();
        let report = fit_contacts(&mut fitted, &cube, &model, &FitParams::default()).unwrap();
        let after = measure_motion(&fitted, &cube, &model).unwrap();
        assert!(after.max_depth_m <= 0.001, "still {} m deep after the fit: {report:?}", after.max_depth_m);
        assert_eq!(after.moving_in_contact, after.moving_frames, "{after:?}");
        assert_eq!(after.moving_unsupported, 0);
        assert_eq!(report.penetrating_after, 0, "{report:?}");
        assert!(report.penetrating_before >= 10, "{report:?}");
        // The object track is kept, the far hand is left alone, and the offset fades in and out.
        assert_eq!(fitted.object_states, raw.object_states);
        assert_eq!(fitted.left, raw.left);
        assert!(
            largest_step(&raw, &fitted) < 0.012,
            "the fit jumps {} m in a frame",
            largest_step(&raw, &fitted)
        );
        let (fitted_right, raw_right) = (fitted.right.as_ref().unwrap(), raw.right.as_ref().unwrap());
        for i in [0, FRAMES - 1] {
            assert_eq!(fitted_right.wrist_m[i], raw_right.wrist_m[i], "frame {i}, far from any touch, moved");
        }
    }

    #[test]
    fn a_hand_hovering_over_a_moving_cube_is_brought_onto_it() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        let raw = motion(&cube, &model, &|_| 0.02);
        let before = measure_motion(&raw, &cube, &model).unwrap();
        assert_eq!(before.moving_in_contact, 0, "{before:?}");
        let mut fitted = raw.clone();
        fit_contacts(&mut fitted, &cube, &model, &FitParams::default()).unwrap();
        let after = measure_motion(&fitted, &cube, &model).unwrap();
        assert_eq!(after.moving_in_contact, after.moving_frames, "{after:?}");
        assert!(after.max_depth_m <= 0.001, "{after:?}");
        // Every frame is within reach, so the hand sits on the cube throughout: no jumps.
        assert!(largest_step(&raw, &fitted) < 0.002, "{}", largest_step(&raw, &fitted));
    }

    #[test]
    fn a_hand_held_on_a_moving_part_jitters_less_on_it() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        let mut raw = motion(&cube, &model, &|_| 0.001);
        // The hand shakes ±3 mm sideways on the cube every frame.
        for (i, w) in raw.right.as_mut().unwrap().wrist_m.iter_mut().enumerate() {
            w.x += if i % 2 == 0 { 0.003 } else { -0.003 };
        }
        let mut fitted = raw.clone();
        fit_contacts(&mut fitted, &cube, &model, &FitParams::default()).unwrap();
        let shake = |m: &Motion| {
            let on_cube: Vec<Vec3> = m
                .right
                .as_ref()
                .unwrap()
                .wrist_m
                .iter()
                .zip(&m.object_states)
                .map(|(w, s)| *w - s.translation)
                .collect();
            on_cube.windows(2).map(|w| (w[1].x - w[0].x).abs()).sum::<f32>() / (on_cube.len() - 1) as f32
        };
        let (before, after) = (shake(&raw), shake(&fitted));
        assert!(before > 0.0055, "{before}");
        assert!(after < 0.5 * before, "the hand still shakes {after} m a frame on the cube (raw {before} m)");
        let m = measure_motion(&fitted, &cube, &model).unwrap();
        assert_eq!(m.moving_in_contact, m.moving_frames, "{m:?}");
    }

    #[test]
    fn a_hand_goes_into_a_hold_and_out_of_it_without_a_jump() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        // On the cube in frames 6..=17 (it rises in 9..=15), sliding 5 mm a frame across it;
        // still, 5 cm above it, before and after.
        let (first, last) = (6, 17);
        let mut raw = motion(&cube, &model, &|i| if (first..=last).contains(&i) { 0.001 } else { 0.05 });
        for (i, w) in raw.right.as_mut().unwrap().wrist_m.iter_mut().enumerate() {
            w.x += 0.005 * (i.clamp(first, last) as f32 - 11.5);
        }
        let right = raw.right.as_ref().unwrap();
        let touch: Vec<bool> = (0..FRAMES).map(|i| (first..=last).contains(&i)).collect();
        let hand = FitHand::new(&model, Side::Right, &right.betas).unwrap();
        let solids = SynthObject::new(cube.clone(), String::new(), 1).unwrap();
        let p = FitParams::default();
        let on_object =
            HandOnObject { hand: &hand, solids: &solids, states: &raw.object_states, touch: &touch, p: &p };
        let (poses, wrists) = hold_on_parts(&on_object, &right.poses, &right.wrist_m).unwrap();
        let shift: Vec<Vec3> = wrists.iter().zip(&right.wrist_m).map(|(a, b)| *a - *b).collect();
        let largest = shift.iter().map(|s| s.length()).fold(0.0, f32::max);
        let step = shift.windows(2).map(|w| w[1].distance(w[0])).fold(0.0, f32::max);
        // The smoothing pulls the hold's first and last frames about 1 cm towards its middle;
        // the frames around it take that up over the ramp instead of in one frame.
        assert!(largest > 0.005, "the hold moved the hand only {largest} m");
        assert!(step < 0.4 * largest, "a step of {step} m for a hold that moves the hand {largest} m");
        assert!(shift[first - 1].length() > 0.5 * shift[first].length(), "{shift:?}");
        assert_eq!(shift[first - p.ramp_frames - 1], Vec3::ZERO, "a frame beyond the ramp moved");
        assert_eq!(shift[last + p.ramp_frames + 1], Vec3::ZERO, "a frame beyond the ramp moved");
        let turn = |i: usize| {
            Quat::from_mat3(&poses[i].rotations()[0])
                .angle_between(Quat::from_mat3(&right.poses[i].rotations()[0]))
        };
        assert!((0..FRAMES).all(|i| turn(i) < 0.05), "the hold turned the hand");
    }

    #[test]
    fn a_last_pass_that_leaves_a_touching_hand_one_way_then_the_other_is_made_continuous() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        // Resting on the cube throughout; the last pass (as given here) lifted the hand 3 cm off
        // it in every other frame, a placement no better than the one it had.
        let raw = motion(&cube, &model, &|_| 0.001);
        let right = raw.right.as_ref().unwrap();
        let touch = vec![true; FRAMES];
        let hand = FitHand::new(&model, Side::Right, &right.betas).unwrap();
        let solids = SynthObject::new(cube.clone(), String::new(), 1).unwrap();
        let p = FitParams::default();
        let on_object =
            HandOnObject { hand: &hand, solids: &solids, states: &raw.object_states, touch: &touch, p: &p };
        let held = vec![Vec3::ZERO; FRAMES];
        let done: Vec<(Vec3, HandPose, usize, f32)> = (0..FRAMES)
            .map(|i| (if i % 2 == 1 { Vec3::Y * 0.03 } else { Vec3::ZERO }, right.poses[i], 0, 0.0))
            .collect();
        let kept = keep_continuity(&on_object, right, &right.poses, &held, done).unwrap();
        for (i, k) in kept.iter().enumerate() {
            assert!(k.0.length() < 0.004, "frame {i} is still {} m off", k.0.length());
        }
    }

    #[test]
    fn with_no_hand_in_reach_the_nearest_hand_takes_the_moving_frames() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        // The right hand 6 cm above the cube (out of reach); the left one 40 cm away.
        let raw = motion(&cube, &model, &|_| 0.06);
        let mut fitted = raw.clone();
        let report = fit_contacts(&mut fitted, &cube, &model, &FitParams::default()).unwrap();
        assert_eq!(report.assigned, 7, "{report:?}");
        let after = measure_motion(&fitted, &cube, &model).unwrap();
        assert_eq!(after.moving_unsupported, 0, "{after:?}");
        assert_eq!(fitted.left, raw.left, "the far hand was moved");
    }

    #[test]
    fn fitted_joints_follow_the_fitted_hands_and_bad_params_are_refused() {
        let (cube, model) = (library::builtin("cube").unwrap(), hands());
        let mut fitted = motion(&cube, &model, &|_| -0.02);
        fitted.fill_joints(&model).unwrap();
        fit_contacts(&mut fitted, &cube, &model, &FitParams::default()).unwrap();
        let right = fitted.right.as_ref().unwrap();
        for (joints, wrist) in right.joints_m.as_ref().unwrap().iter().zip(&right.wrist_m) {
            assert!((joints[0] - *wrist).length() < 1e-5);
        }
        for params in [
            FitParams { gap_m: 0.0, ..Default::default() },
            FitParams { reach_m: f32::NAN, ..Default::default() },
            FitParams { tolerance_m: 0.01, ..Default::default() },
            FitParams { iterations: 0, ..Default::default() },
        ] {
            let err = fit_contacts(&mut fitted, &cube, &model, &params).unwrap_err().to_string();
            assert!(err.contains("contact fit"), "{err}");
        }
    }
}
