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

use serde::Serialize;

use crate::error::{Error, Result};
use crate::hand::{HandModel, Side};
use crate::object::{ArticulatedObject, Joint, ObjectState};
use crate::pipeline::Motion;
use crate::synth::kinematics::HandKinematics;
use crate::synth::scene::SynthObject;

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
}

/// Whether the object moved between `a` and `b`.
fn moved(joint: &Joint, a: &ObjectState, b: &ObjectState) -> bool {
    let turn = (a.rotation().transpose() * b.rotation()).to_cols_array();
    // The rotation angle from the trace of the relative rotation.
    let cos = ((turn[0] + turn[4] + turn[8] - 1.0) * 0.5).clamp(-1.0, 1.0);
    let articulation_step = match joint {
        Joint::Prismatic { .. } => MOVE_TRANSLATION_M,
        _ => MOVE_ARTICULATION_RAD,
    };
    (b.translation - a.translation).length() > MOVE_TRANSLATION_M
        || cos.acos() > MOVE_ROTATION_RAD
        || (b.articulation - a.articulation).abs() > articulation_step
}

/// Measures motions of one object. Its parts' solids (in their own frames, queried through each
/// frame's part transforms) are built once, and a hand's depth is that of the hand as a solid
/// ([`crate::synth`]'s `hand_depth`, vertex pairs across the hand): the same geometry and depth
/// the synthetic data report measures datasets with.
pub struct Measurer {
    solids: SynthObject,
}

impl Measurer {
    /// Builds `object`'s solids; fails on an object whose parts are not closed shells.
    pub fn new(object: &ArticulatedObject) -> Result<Self> {
        Ok(Self { solids: SynthObject::new(object.clone(), String::new(), 1)? })
    }

    /// The object measured against.
    pub fn object(&self) -> &ArticulatedObject {
        &self.solids.object
    }

    /// Measures `motion` (of this object) with the hand `model`.
    pub fn measure(&self, motion: &Motion, model: &HandModel) -> Result<MotionMeasure> {
        measure_with(&self.solids, motion, model)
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

fn measure_with(solids: &SynthObject, motion: &Motion, model: &HandModel) -> Result<MotionMeasure> {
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
    // Per present hand: its side, track, and the vertex pairs across it for its shape.
    let hands: Vec<_> = [Side::Left, Side::Right]
        .into_iter()
        .filter_map(|side| motion.hand(side).map(|h| (side, h)))
        .map(|(side, h)| Ok((side, h, HandKinematics::shaped(model.rig(side), &h.betas)?.across)))
        .collect::<Result<_>>()?;
    for (i, state) in motion.object_states.iter().enumerate() {
        let posed = solids.posed(state, false);
        // Per present hand: the distance of its nearest vertex (0 inside; None beyond
        // SUPPORT_M) and the depth of its deepest one.
        let mut nearest: Vec<Option<f32>> = Vec::with_capacity(hands.len());
        for (side, hand, across) in &hands {
            let posed_hand = model.rig(*side).forward(&hand.betas, &hand.poses[i], hand.wrist_m[i])?;
            let vertices = &posed_hand.vertices_m;
            let depth = posed.hand_depth(vertices, across);
            m.max_depth_m = m.max_depth_m.max(depth);
            let near = vertices.iter().filter_map(|&p| posed.distance_within(p, SUPPORT_M)).reduce(f32::min);
            if near.is_some_and(|d| d <= CONTACT_M) {
                m.contact_depths_m.push(depth);
            }
            nearest.push(near);
        }
        if i > 0 && moved(object.joint(), &motion.object_states[i - 1], state) {
            m.moving_frames += 1;
            let closest = nearest.iter().flatten().copied().reduce(f32::min);
            m.moving_in_contact += usize::from(closest.is_some_and(|d| d <= CONTACT_M));
            m.moving_unsupported += usize::from(closest.is_none());
        }
    }
    Ok(m)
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
