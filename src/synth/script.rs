//! Scripted sequences: who does what (mode, roles, verb), when (reach, hold, release), where
//! (grasps from the banks, the person's stance, placements), and the checks every frame must pass.
//!
//! A hand's life in a sequence: at rest before the person → reach (a cubic Bézier from the rest
//! pose to the grasp, arriving along the grasp's surface normal, on the minimum-jerk profile; the
//! hand opens on the way and closes onto the surface at the end) → hold (rigidly attached to the
//! part it grasps, so it moves exactly with it) → release (fingers open, the hand backs off
//! along the normal and returns to a rest pose) → rest.

use std::collections::HashMap;
use std::sync::Mutex;

use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::grasp::{forearm_alignment, refit, search, shoulder, Grasp, Role};
use super::kinematics::{Flex, HandKinematics, VertexCache};
use super::language::{ArticulationHands, HandlingHands};
use super::scene::SynthObject;
use super::timing::{bezier, min_jerk, move_seconds, progress, retime, window, Pose, Track};
use crate::hand::{HandPose, Side, NUM_BETAS};
use crate::object::{ObjectState, PartId};
use crate::rng;

/// The four modes of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    SingleArticulated,
    SingleRigid,
    BimanualArticulated,
    BimanualRigid,
}

impl Mode {
    pub const ALL: [Mode; 4] =
        [Mode::SingleArticulated, Mode::SingleRigid, Mode::BimanualArticulated, Mode::BimanualRigid];

    /// The name in the CLI, the index and the report.
    pub fn name(self) -> &'static str {
        match self {
            Mode::SingleArticulated => "single_articulated",
            Mode::SingleRigid => "single_rigid",
            Mode::BimanualArticulated => "bimanual_articulated",
            Mode::BimanualRigid => "bimanual_rigid",
        }
    }

    pub fn from_name(name: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == name)
    }

    /// The code stored in the shards (`mode` tensor).
    pub fn code(self) -> u8 {
        self as u8
    }

    pub fn bimanual(self) -> bool {
        matches!(self, Mode::BimanualArticulated | Mode::BimanualRigid)
    }

    pub fn articulated(self) -> bool {
        matches!(self, Mode::SingleArticulated | Mode::BimanualArticulated)
    }
}

/// What a hand is doing at a frame (the `hand_phase` codes of the shards).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Absent, or resting before or after its part.
    Away = 0,
    Reach = 1,
    /// Holding its part: the manipulation frames, in contact.
    Hold = 2,
    Release = 3,
}

/// How a rigid object moves for a handling verb.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Handling {
    /// Up, a little way over, and down at a new place and yaw.
    Lift,
    /// Up, tipped over about a horizontal axis and back, down.
    Tilt,
    /// Up, turned about the vertical and tipped to look at it, down at the new yaw.
    Turn,
    /// Up, shaken up and down, down.
    Shake,
    /// One hand lifts it and hands it to the other, which puts it down.
    Pass,
    /// Pushed along the table away from the person by palms on it.
    Push,
    /// Pulled along the table towards the person.
    Pull,
    /// Slid along the table in any direction ("move", "slide").
    Slide,
    /// Turned about the vertical where it stands, on the table.
    Spin,
    /// Rolled along the table under the palm, turning about a horizontal axis it is round
    /// about (a ball, a rolling pin); an object round about no such axis slides instead (a toy
    /// car's wheels are part of its rigid body).
    Roll,
}

impl Handling {
    /// The motion scripted for a handling verb; `None` for verbs the generator cannot show
    /// (opening a screw cap, calling with a phone), which the run reports as skipped.
    pub fn of(verb: &str) -> Option<Handling> {
        Some(match verb {
            "lift" | "toast with" | "carry" | "pick up" | "hold" => Handling::Lift,
            "pour from" | "pour" | "drink from" => Handling::Tilt,
            "inspect" | "turn" | "flip" => Handling::Turn,
            "shake" | "hammer with" => Handling::Shake,
            "pass" => Handling::Pass,
            "push" => Handling::Push,
            "pull" => Handling::Pull,
            "move" | "slide" => Handling::Slide,
            "rotate" | "spin" => Handling::Spin,
            "roll" => Handling::Roll,
            _ => return None,
        })
    }

    /// Whether the object stays on the table, moved by pressing palms ([`Role::Press`])
    /// rather than lifted by a grasp ([`Role::Hold`]).
    pub fn on_table(self) -> bool {
        matches!(self, Handling::Push | Handling::Pull | Handling::Slide | Handling::Spin | Handling::Roll)
    }
}

/// What a sequence shows, with owned words.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Plan {
    Articulate { increase: bool, hands: ArticulationHands },
    Handle { verb: String, hands: HandlingHands },
}

impl Plan {
    pub fn action(&self) -> super::language::Action<'_> {
        match self {
            Plan::Articulate { increase, hands } => {
                super::language::Action::Articulate { increase: *increase, hands: *hands }
            }
            Plan::Handle { verb, hands } => super::language::Action::Handle { verb, hands: *hands },
        }
    }

    /// The verb as the index records it ("open", "close", "pour from").
    pub fn verb(&self, object: &SynthObject) -> String {
        match self {
            Plan::Articulate { increase, .. } => {
                let words = object.object.info().wording.articulation.as_ref();
                words
                    .map(|w| if *increase { w.increase.clone() } else { w.decrease.clone() })
                    .unwrap_or_default()
            }
            Plan::Handle { verb, .. } => verb.clone(),
        }
    }
}

/// One hand at one frame.
#[derive(Clone, Debug)]
pub(crate) struct HandFrame {
    pub wrist: Vec3,
    pub pose: HandPose,
    pub phase: Phase,
}

/// A scripted sequence, canonical frame (the object starts at its canonical state).
#[derive(Clone, Debug)]
pub(crate) struct Scripted {
    pub object: usize,
    pub mode: Mode,
    pub plan: Plan,
    pub states: Vec<ObjectState>,
    /// Per hand, left then right: its role and frames, `None` when it takes no part.
    pub hands: [Option<(Role, Vec<HandFrame>)>; 2],
    /// Per hand, left then right: the hand shape β (zeros for an absent hand).
    pub betas: [[f32; NUM_BETAS]; 2],
    /// How many attempts the script took (failed ones broke a check).
    pub attempts: u32,
}

/// Why a scripted attempt failed; counted per (object, mode) pair so that a pair that never
/// scripts is reported with its reason.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub enum Failure {
    /// The object has no verb the generator can show in this mode.
    NoVerb,
    /// No grasp of the banks fits: none reachable from the person's side, clear of the other
    /// part over the motion, or on its own side of the other hand.
    NoGrasp,
    /// The grasps leave too little of the joint range to move through.
    ShortTravel,
    /// The motion does not fit in the clip.
    NoTime,
    /// A grasp does not fit the sequence's hand shape.
    Shape,
    /// A frame has a hand too deep in the object or the table.
    Penetration,
    /// The two hands come too close.
    HandsTouch,
    /// Two fingers of a hand pass into each other.
    SelfCollision,
    /// A hand away from the object (resting, or absent from the manipulation) touches it.
    AwayTouching,
    /// The object goes into the table.
    BelowTable,
    /// The sequence touches no label point.
    NoContact,
}

impl Failure {
    /// The reason in words, for the CLI and the coverage table.
    pub fn reason(self) -> &'static str {
        match self {
            Failure::NoVerb => "no verb the generator can show",
            Failure::NoGrasp => "no grasp fits (reachable, clear of the moving part, hands apart)",
            Failure::ShortTravel => "the grasps leave under 30 % of the joint range",
            Failure::NoTime => "the motion does not fit the clip",
            Failure::Shape => "the grasps do not fit the drawn hand shapes",
            Failure::Penetration => "hands go deeper than 3 mm into the object or table",
            Failure::HandsTouch => "the two hands collide",
            Failure::SelfCollision => "two fingers of a hand pass into each other",
            Failure::AwayTouching => "a resting hand touches the object",
            Failure::BelowTable => "the object goes into the table",
            Failure::NoContact => "no label point is touched",
        }
    }
}

/// The shape β of a hand in a sequence: each component independently normal with mean 0 and
/// standard deviation [`BETA_STD`] (the rig's units are about one standard deviation of adult
/// hands), clamped to ±[`BETA_LIMIT`], the range the shipped rig is checked over.
pub const BETA_STD: f32 = 0.8;
pub const BETA_LIMIT: f32 = 2.0;

fn hand_shape(draw: &mut Draw) -> [f32; NUM_BETAS] {
    std::array::from_fn(|_| (draw.normal() * BETA_STD).clamp(-BETA_LIMIT, BETA_LIMIT))
}

/// The deepest a hand may go into the object or the table in any frame of a kept sequence
/// (metres): reaching and releasing paths must stay as clear as the grasps.
pub const MAX_SEQUENCE_DEPTH_M: f32 = 0.003;
/// The deepest a holding hand may go (metres): well under the reach and release limit, so
/// that holds are shallow contact, not pressed to the acceptance limit.
pub const MAX_HOLD_DEPTH_M: f32 = 0.002;
/// How far a hand that is away (resting) stays from the object (metres): it must not touch it.
pub const AWAY_CLEARANCE_M: f32 = 0.01;
/// The least distance between the grasped points of two hands on one object (metres): two
/// palms side by side need about this much.
const TWO_HAND_SPACING_M: f32 = 0.05;
/// The same for the grasps of a handover (metres).
const HANDOVER_SPACING_M: f32 = 0.08;
/// The same for two palms on one face, side by side (metres): a palm is about 9 cm wide.
const PALMS_SIDE_BY_SIDE_M: f32 = 0.1;
/// The closest two hands may come (metres).
const MIN_HAND_GAP_M: f32 = 0.004;
/// The gap between the sparse hand proxies of [`Scripter::approach_clear`] (metres): about
/// their vertex spacing.
const APPROACH_GAP_M: f32 = 0.005;
/// Attempts per sequence before it is given up as impossible.
pub const MAX_ATTEMPTS: u32 = 40;
/// Grasps drawn from a bank for one hand before it is given up: each is refitted to the
/// sequence's hand shape, which some do not fit.
const REFIT_TRIES: usize = 6;
/// Grasps per bank, and candidates searched to fill it.
const BANK_SIZE: usize = 24;
const BANK_TRIES: usize = 600;
/// Relaxed flexion of a resting hand (fraction of the limits), fingers and thumb.
const RELAXED: (f32, f32) = (0.18, 0.1);

/// Index of a side in the per-hand arrays: left 0, right 1.
pub(crate) fn slot(side: Side) -> usize {
    usize::from(side == Side::Right)
}

const SIDES: [Side; 2] = [Side::Left, Side::Right];

/// Grasp banks per (object, side, role), built once.
pub(crate) struct Banks {
    map: HashMap<(usize, Side, Role), Vec<Grasp>>,
}

impl Banks {
    /// Every bank the objects need for `modes`, searched in parallel; deterministic given `seed`.
    /// After an interrupt ([`crate::interrupt::requested`]) the banks not yet begun are left
    /// empty, so the caller must check for it before using them.
    /// `handlings[o]` are the motions object `o`'s verbs ask for: a press bank is searched only
    /// for objects moved along the table, a hold bank only for objects lifted.
    pub fn build(
        objects: &[SynthObject],
        kins: &[HandKinematics<'_>; 2],
        modes: &[Mode],
        handlings: &[Vec<Handling>],
        seed: u64,
    ) -> Self {
        let mut keys = Vec::new();
        for (o, object) in objects.iter().enumerate() {
            let rigid_modes = modes.iter().any(|m| !m.articulated());
            for side in SIDES {
                if object.articulated() && modes.iter().any(|m| m.articulated()) {
                    keys.push((o, side, Role::Actuate));
                    if modes.contains(&Mode::BimanualArticulated) {
                        keys.push((o, side, Role::Steady));
                    }
                }
                if rigid_modes && handlings[o].iter().any(|h| !h.on_table()) {
                    keys.push((o, side, Role::Hold));
                }
                if rigid_modes && handlings[o].iter().any(|h| h.on_table()) {
                    keys.push((o, side, Role::Press));
                }
            }
        }
        let map = keys
            .into_par_iter()
            .map(|(o, side, role)| {
                // After a signal the banks still to search stay empty; the caller stops.
                if crate::interrupt::requested() {
                    return ((o, side, role), Vec::new());
                }
                let bank_seed = seed ^ rng_key(&[o as u64, slot(side) as u64, role as u64]);
                let (grasps, _) =
                    search(&objects[o], &kins[slot(side)], role, bank_seed, BANK_SIZE, BANK_TRIES);
                ((o, side, role), grasps)
            })
            .collect();
        Self { map }
    }

    pub fn get(&self, object: usize, side: Side, role: Role) -> &[Grasp] {
        self.map.get(&(object, side, role)).map_or(&[], Vec::as_slice)
    }

    /// Whether `mode` can be scripted on `object` with these banks and `verbs`.
    pub fn supports(&self, object: usize, mode: Mode, verbs: &[Handling]) -> bool {
        let has = |side, role| !self.get(object, side, role).is_empty();
        match mode {
            Mode::SingleArticulated => SIDES.iter().any(|&s| has(s, Role::Actuate)),
            Mode::BimanualArticulated => {
                SIDES.iter().any(|&s| has(s, Role::Actuate) && has(s.mirrored(), Role::Steady))
                    || SIDES.iter().all(|&s| has(s, Role::Actuate))
            }
            Mode::SingleRigid | Mode::BimanualRigid => verbs.iter().any(|&h| self.can_show(object, mode, h)),
        }
    }

    /// Whether the banks hold what `handling` needs in the rigid `mode`: an opposed hold for one
    /// hand lifting, holds on both sides for two, presses where it stays on the table.
    pub fn can_show(&self, object: usize, mode: Mode, handling: Handling) -> bool {
        let role = if handling.on_table() { Role::Press } else { Role::Hold };
        let fits = |side: Side| {
            self.get(object, side, role).iter().any(|g| role == Role::Press || mode.bimanual() || g.opposed)
        };
        match mode {
            Mode::SingleRigid => handling != Handling::Pass && SIDES.iter().any(|&s| fits(s)),
            Mode::BimanualRigid => SIDES.iter().all(|&s| fits(s)),
            _ => false,
        }
    }

    /// How many grasps each bank holds, for the summary.
    pub fn sizes(&self) -> Vec<((usize, Side, Role), usize)> {
        let mut sizes: Vec<_> = self.map.iter().map(|(k, v)| (*k, v.len())).collect();
        sizes.sort_by_key(|((o, s, r), _)| (*o, slot(*s), *r as u8));
        sizes
    }
}

/// A 64-bit key from a few numbers (for seeds and streams).
pub(crate) fn rng_key(parts: &[u64]) -> u64 {
    parts.iter().fold(0x9E37_79B9_7F4A_7C15u64, |h, &p| {
        let mixed = (h ^ p).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        mixed ^ (mixed >> 31)
    })
}

/// Uniform numbers for one sequence: Philox under the dataset seed, one stream per sequence.
pub(crate) struct Draw {
    seed: u64,
    stream: u64,
    counter: u64,
}

impl Draw {
    pub fn new(seed: u64, stream: u64) -> Self {
        Self { seed, stream, counter: 0 }
    }

    pub fn uniform(&mut self) -> f32 {
        self.counter += 1;
        rng::uniform(self.seed, self.stream, self.counter)
    }

    pub fn normal(&mut self) -> f32 {
        self.counter += 1;
        rng::normal(self.seed, self.stream, self.counter)
    }

    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }

    pub fn index(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f32) as usize).min(n.saturating_sub(1))
    }

    pub fn chance(&mut self, p: f32) -> bool {
        self.uniform() < p
    }

    pub fn sign(&mut self) -> f32 {
        if self.chance(0.5) {
            1.0
        } else {
            -1.0
        }
    }

    pub fn side(&mut self, right: f32) -> Side {
        if self.chance(right) {
            Side::Right
        } else {
            Side::Left
        }
    }
}

/// Scripts sequences on prepared objects with their banks.
pub(crate) struct Scripter<'a> {
    pub objects: &'a [SynthObject],
    pub kins: &'a [HandKinematics<'a>; 2],
    pub banks: &'a Banks,
    pub frames: usize,
    pub fps: f32,
    /// The bank grasps refitted for these hands, by the banked grasp's address: a sequence's
    /// attempts draw the same grasps again, and a refit depends only on the grasp and the hand.
    pub refits: Mutex<HashMap<usize, Option<Grasp>>>,
}

/// When a hand does what, in frames.
#[derive(Clone, Copy, Debug)]
struct Times {
    reach: usize,
    contact: usize,
    release: usize,
    done: usize,
}

/// One hand's part in a sequence.
struct HandPlan {
    side: Side,
    grasp: Grasp,
    times: Times,
    rest_start: Pose,
    rest_end: Pose,
    follow: Follow,
    /// How far its fingers close on the way in (see [`PRESHAPE`]).
    preshape: f32,
}

/// How a holding hand moves with what it holds.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Follow {
    /// Rigidly attached to its part.
    Part,
    /// Carried along with the travel of the object's point at this place (its frame) only: a
    /// palm on a rolling ball moves with the ball's centre and stays on top while the ball
    /// turns under it.
    Translation(Vec3),
}

impl Scripter<'_> {
    /// Seconds to frames.
    fn frames_of(&self, seconds: f32) -> usize {
        (seconds * self.fps).round().max(1.0) as usize
    }

    /// Scripts `mode` on object `object` with the handling verbs `verbs` (rigid modes) and hand
    /// shapes drawn for the sequence, trying up to [`MAX_ATTEMPTS`] draws; the most frequent
    /// failure when none passes the checks.
    pub fn script(
        &self,
        object: usize,
        mode: Mode,
        verbs: &[String],
        draw: &mut Draw,
    ) -> Result<Scripted, Failure> {
        let betas = [hand_shape(draw), hand_shape(draw)];
        let shaped = [
            HandKinematics::shaped(self.kins[0].rig, &betas[0]).map_err(|_| Failure::Shape)?,
            HandKinematics::shaped(self.kins[1].rig, &betas[1]).map_err(|_| Failure::Shape)?,
        ];
        let sequence = Scripter {
            objects: self.objects,
            kins: &shaped,
            banks: self.banks,
            frames: self.frames,
            fps: self.fps,
            refits: Mutex::default(),
        };
        let mut failures: HashMap<Failure, u32> = HashMap::new();
        for attempt in 1..=MAX_ATTEMPTS {
            match sequence.attempt(object, mode, verbs, draw) {
                Ok(mut s) => {
                    s.attempts = attempt;
                    for (k, hand) in s.hands.iter().enumerate() {
                        s.betas[k] = if hand.is_some() { betas[k] } else { [0.0; NUM_BETAS] };
                    }
                    return Ok(s);
                }
                Err(f) => *failures.entry(f).or_default() += 1,
            }
        }
        Err(failures
            .into_iter()
            .max_by_key(|&(f, n)| (n, std::cmp::Reverse(f)))
            .map_or(Failure::NoGrasp, |(f, _)| f))
    }

    fn attempt(&self, o: usize, mode: Mode, verbs: &[String], draw: &mut Draw) -> Result<Scripted, Failure> {
        let yaw = draw.range(-0.5, 0.5);
        let budget = self.frames as f32 / self.fps * 0.97;
        match mode {
            Mode::SingleArticulated | Mode::BimanualArticulated => {
                self.articulated(o, mode, yaw, budget, draw)
            }
            Mode::SingleRigid | Mode::BimanualRigid => {
                let usable: Vec<&String> = verbs
                    .iter()
                    .filter(|v| Handling::of(v).is_some_and(|h| self.banks.can_show(o, mode, h)))
                    .collect();
                if usable.is_empty() {
                    return Err(Failure::NoVerb);
                }
                // Small objects go from hand to hand rather than into both hands at once.
                let (lo, hi) = self.objects[o].object.bounds(0.0);
                let small = (hi - lo).max_element() < 0.13;
                let pass = usable.iter().position(|v| Handling::of(v) == Some(Handling::Pass));
                let verb = match pass {
                    Some(p) if mode == Mode::BimanualRigid && small && draw.chance(0.8) => usable[p].clone(),
                    _ => usable[draw.index(usable.len())].clone(),
                };
                self.rigid(o, mode, &verb, yaw, budget, draw)
            }
        }
    }

    /// The times of the first of two hands on a rigid object: it arrives 0.2–0.35 s before the
    /// second, so the two open hands do not reach into the same space at once.
    fn staggered(&self, times: Times, draw: &mut Draw) -> Times {
        let stagger = self.frames_of(draw.range(0.2, 0.35));
        let contact = times.contact.saturating_sub(stagger).max(1);
        Times { reach: times.reach.min(contact - 1), contact, ..times }
    }

    /// Durations (seconds) scaled to fit `budget`.
    fn fit(durations: &mut [f32], budget: f32) {
        let total: f32 = durations.iter().sum();
        if total > budget {
            durations.iter_mut().for_each(|d| *d *= budget / total);
        }
    }

    fn articulated(
        &self,
        o: usize,
        mode: Mode,
        yaw: f32,
        budget: f32,
        draw: &mut Draw,
    ) -> Result<Scripted, Failure> {
        let object = &self.objects[o];
        let range = object.object.joint_range();
        let increase = draw.chance(0.6);
        let actor = draw.side(0.62);
        // Both hands on the part now and then, and always where the base offers no grasp.
        let no_steady = self.banks.get(o, actor.mirrored(), Role::Steady).is_empty();
        let both_on_part = mode == Mode::BimanualArticulated
            && SIDES.iter().all(|&s| !self.banks.get(o, s, Role::Actuate).is_empty())
            && (no_steady || draw.chance(0.3));
        let hands = match mode {
            Mode::SingleArticulated => ArticulationHands::One(actor),
            _ if both_on_part => ArticulationHands::BothOnPart,
            _ => ArticulationHands::ActorAndSteady { actor },
        };
        // Articulation: from near the closed end to somewhere past the middle of the range, no
        // further than the chosen grasps stay clear. A hand on the part grasps it where the
        // motion starts: closed for opening, open for closing (grasps found at the open state).
        let mut closed = range.min + range.span() * draw.range(0.0, 0.08);
        let mut open = range.min + range.span() * draw.range(0.5, 1.0);
        let start = if increase { closed } else { open };
        let start_state = object.object.canonical_state(start);
        let roles: Vec<(Side, Role)> = match hands {
            ArticulationHands::One(side) => vec![(side, Role::Actuate)],
            ArticulationHands::ActorAndSteady { actor } => {
                vec![(actor, Role::Actuate), (actor.mirrored(), Role::Steady)]
            }
            ArticulationHands::BothOnPart => SIDES.iter().map(|&s| (s, Role::Actuate)).collect(),
        };
        let lateral = Mat3::from_rotation_y(yaw) * Vec3::X;
        let mut grasps: Vec<Grasp> = Vec::new();
        for &(side, role) in &roles {
            let at = |g: &Grasp| object.object.part_transform(g.part, &start_state).transform_point3(g.point);
            let first = grasps.first().map(|g| (at(g), g.side, g.role));
            let (lo, hi) = (closed, open);
            // A second hand takes a grasp on its own side of the first one, a hand's width away
            // when both hold the same part.
            let accept = |g: &Grasp, relaxed: bool| {
                let fits = match role {
                    Role::Actuate => g.clear_from <= start && start <= g.clear_until,
                    // A steadying hand may come once the part has moved off the base (a laptop's
                    // palm rest is under the closed lid) and go before it returns, but it holds
                    // through at least half of the motion.
                    _ => g.clear_until >= lo + 0.3 * range.span() && g.clear_from <= 0.5 * (lo + hi),
                };
                fits && first.is_none_or(|(p, first_side, first_role)| {
                    let s = if first_side == Side::Right { -1.0 } else { 1.0 };
                    let gap = if first_role == role { 0.15 } else { 0.06 };
                    let aside = (at(g) - p).dot(lateral) * s;
                    // Where no grasp is that far aside, a steadying hand on a small base may
                    // hold it below or behind the other (a bottle's body under its cap, a blade
                    // in front of a ring), not crossing over to the other hand's side.
                    aside > gap
                        || (relaxed && first_role != role && aside > -0.01 && at(g).distance(p) > 0.08)
                })
            };
            let g = self
                .pick_where(o, side, role, &start_state, yaw, draw, |g| accept(g, false))
                .or_else(|| self.pick_where(o, side, role, &start_state, yaw, draw, |g| accept(g, true)))
                .ok_or(Failure::NoGrasp)?;
            open = open.min(g.clear_until);
            if role == Role::Actuate {
                closed = closed.max(g.clear_from);
                // The hand comes and goes from the person's side: no further open than the
                // grasped face still looks up or towards the person (a closed lid's top becomes
                // the back of an open screen, which only a reach around it could get to).
                let towards_person = Mat3::from_rotation_y(yaw) * Vec3::Z;
                let faces_person = |gamma: f32| {
                    let to_world =
                        object.object.part_transform(g.part, &object.object.canonical_state(gamma));
                    let n = to_world.transform_vector3(g.normal).normalize();
                    n.y > 0.45 || n.dot(towards_person) > 0.45
                };
                while open > closed && !faces_person(open) {
                    open -= 0.02 * range.span();
                }
            }
            grasps.push(g);
        }
        if open - closed < 0.3 * range.span() {
            return Err(Failure::ShortTravel);
        }
        let (g0, g1) = if increase { (closed, open) } else { (open, closed) };

        let mut d =
            [draw.range(0.0, 0.3), draw.range(0.75, 1.1), draw.range(1.0, 1.6), draw.range(0.55, 0.8)];
        Self::fit(&mut d, budget - 0.2);
        let lead = self.frames_of(d[0]).min(self.frames / 8);
        let contact = lead + self.frames_of(d[1]);
        let settle = self.frames_of(0.1);
        let m0 = contact + settle;
        let m1 = m0 + self.frames_of(d[2]);
        let release = m1 + settle;
        let done = (release + self.frames_of(d[3])).min(self.frames);
        if release + 2 >= self.frames {
            return Err(Failure::NoTime);
        }
        let actor_times = Times { reach: lead, contact, release, done };
        let gamma = |i: usize| g0 + (g1 - g0) * min_jerk(progress(i, m0, m1));
        let states: Vec<ObjectState> =
            (0..self.frames).map(|i| object.object.canonical_state(gamma(i))).collect();

        let mut plans = Vec::new();
        match hands {
            ArticulationHands::One(side) | ArticulationHands::ActorAndSteady { actor: side } => {
                plans.push((side, Role::Actuate, actor_times));
                if let ArticulationHands::ActorAndSteady { .. } = hands {
                    // The steadying hand arrives first and leaves last, unless its grasp needs
                    // the part off the base: then it arrives once the opening part has cleared
                    // it, or leaves before the closing part comes back, with a quarter of the
                    // range to spare for the path from above.
                    let early = self.frames_of(draw.range(0.05, 0.3));
                    let late = self.frames_of(draw.range(0.05, 0.25));
                    let reach = lead.saturating_sub(early);
                    let mut contact = (reach + self.frames_of(0.85)).min(m0);
                    let mut release = (actor_times.release + late).min(self.frames - 2);
                    let needs = grasps[1].clear_from + 0.25 * range.span();
                    if needs > closed {
                        let clear: Vec<usize> = (0..self.frames).filter(|&i| gamma(i) >= needs).collect();
                        let (&first, &last) =
                            (clear.first().ok_or(Failure::NoGrasp)?, clear.last().ok_or(Failure::NoGrasp)?);
                        if increase {
                            contact = contact.max(first);
                        } else {
                            release = release.min(last);
                        }
                    }
                    if release < contact + self.frames_of(0.4) {
                        return Err(Failure::NoGrasp);
                    }
                    let times = Times {
                        reach: reach.max(contact.saturating_sub(self.frames_of(0.85))),
                        contact,
                        release,
                        done: (release + self.frames_of(d[3])).min(self.frames),
                    };
                    plans.push((side.mirrored(), Role::Steady, times));
                }
            }
            ArticulationHands::BothOnPart => {
                for side in SIDES {
                    let shift = self.frames_of(draw.range(0.0, 0.15));
                    let times = Times { reach: lead.saturating_sub(shift), ..actor_times };
                    plans.push((side, Role::Actuate, times));
                }
            }
        }
        let plan = Plan::Articulate { increase, hands };
        self.finish(o, mode, plan, states, &plans, &grasps, yaw, Follow::Part, draw)
    }

    fn rigid(
        &self,
        o: usize,
        mode: Mode,
        verb: &str,
        yaw: f32,
        budget: f32,
        draw: &mut Draw,
    ) -> Result<Scripted, Failure> {
        let object = &self.objects[o];
        let handling = Handling::of(verb).ok_or(Failure::NoVerb)?;
        if handling.on_table() {
            return self.along_table(o, mode, verb, handling, yaw, budget, draw);
        }
        let start_state = object.object.canonical_state(0.0);
        let start = Pose::new(start_state.rotation(), start_state.translation);
        let facing = Mat3::from_rotation_y(yaw);
        let lateral = facing * Vec3::X;
        let towards_person = facing * Vec3::Z;
        let place = |draw: &mut Draw, side_bias: f32| {
            let offset =
                lateral * (side_bias + draw.range(-0.08, 0.08)) + towards_person * draw.range(-0.06, 0.08);
            let yaw = draw.range(-0.8, 0.8);
            Pose::new(Mat3::from_rotation_y(yaw), start.translation + Vec3::new(offset.x, 0.0, offset.z))
        };
        let raised = |draw: &mut Draw, lo: f32, hi: f32| Pose {
            translation: start.translation
                + Vec3::Y * draw.range(lo, hi)
                + towards_person * draw.range(0.0, 0.08),
            rotation: start.rotation,
        };

        if handling == Handling::Pass {
            if mode != Mode::BimanualRigid {
                return Err(Failure::NoVerb);
            }
            let from = draw.side(0.5);
            let to_sign = if from == Side::Right { -1.0 } else { 1.0 };
            let mut d = [
                draw.range(0.0, 0.2),
                draw.range(0.7, 0.9),
                draw.range(0.6, 0.8),
                draw.range(0.2, 0.3),
                draw.range(0.6, 0.8),
                draw.range(0.4, 0.6),
            ];
            Self::fit(&mut d, budget - 0.2);
            let lead = self.frames_of(d[0]);
            let contact = lead + self.frames_of(d[1]);
            let lift = contact + self.frames_of(0.1);
            let handover = lift + self.frames_of(d[2]);
            let let_go = handover + self.frames_of(d[3]);
            let placed = let_go + self.frames_of(d[4]);
            let release_to = placed + self.frames_of(0.05);
            let done_to = (release_to + self.frames_of(d[5])).min(self.frames);
            if release_to + 2 >= self.frames {
                return Err(Failure::NoTime);
            }
            let mut over = raised(draw, 0.14, 0.22);
            over.translation += lateral * (to_sign * draw.range(0.03, 0.1));
            over.rotation = (glam::Quat::from_rotation_y(draw.range(-0.5, 0.5)) * over.rotation).normalize();
            let mut keys = vec![(lift, start), (handover, over)];
            let mut tail = vec![(let_go, over), (placed, place(draw, to_sign * 0.12))];
            if !retime(&mut keys, self.fps) || !retime(&mut tail, self.fps) {
                return Err(Failure::NoTime);
            }
            keys.extend(tail);
            let track = Track { keys };
            let states = rigid_states(&track, self.frames);
            let plans = vec![
                (
                    from,
                    Role::Hold,
                    Times {
                        reach: lead,
                        contact,
                        release: let_go,
                        done: (let_go + self.frames_of(d[5])).min(self.frames),
                    },
                ),
                (
                    from.mirrored(),
                    Role::Hold,
                    Times {
                        reach: handover.saturating_sub(self.frames_of(0.75)),
                        contact: handover,
                        release: release_to,
                        done: done_to,
                    },
                ),
            ];
            // The receiving hand takes the object from the other side of the giving hand.
            let given =
                self.pick(o, from, Role::Hold, &states[contact], yaw, draw).ok_or(Failure::NoGrasp)?;
            let at = &states[handover];
            let normal_of =
                |g: &Grasp| object.object.part_transform(g.part, at).transform_vector3(g.normal).normalize();
            // On another face, or a palm's width apart on the same one (a flat ring held by two
            // sides from above); nearer on a small object, which has no room for 8 cm.
            let (lo, hi) = object.object.bounds(0.0);
            let spacing = HANDOVER_SPACING_M.min(0.7 * (hi - lo).max_element());
            let held = self.holding_proxy(o, from, at, &given);
            let taken = self
                .pick_where(o, from.mirrored(), Role::Hold, at, yaw, draw, |g| {
                    g.opposed
                        && grasps_apart(object, at, &given, g, spacing)
                        && (normal_of(g).dot(normal_of(&given)) < 0.5
                            || grasps_apart(object, at, &given, g, PALMS_SIDE_BY_SIDE_M))
                        && self.approach_clear(o, from.mirrored(), at, &held, g)
                })
                .ok_or(Failure::NoGrasp)?;
            let plan = Plan::Handle { verb: verb.to_owned(), hands: HandlingHands::Pass { from } };
            return self.finish(o, mode, plan, states, &plans, &[given, taken], yaw, Follow::Part, draw);
        }

        let mut d = [draw.range(0.0, 0.3), draw.range(0.75, 1.0), draw.range(1.2, 1.6), draw.range(0.5, 0.7)];
        Self::fit(&mut d, budget - 0.2);
        let lead = self.frames_of(d[0]);
        let contact = lead + self.frames_of(d[1]);
        let m0 = contact + self.frames_of(0.1);
        let m1 = m0 + self.frames_of(d[2]);
        let release = m1 + self.frames_of(0.05);
        let done = (release + self.frames_of(d[3])).min(self.frames);
        if release + 2 >= self.frames {
            return Err(Failure::NoTime);
        }
        let at = |f: f32| m0 + ((m1 - m0) as f32 * f).round() as usize;
        let up = raised(draw, 0.12, 0.22);
        let end = place(draw, 0.0);
        let keys = match handling {
            Handling::Lift => vec![(m0, start), (at(0.45), up), (at(0.55), up), (m1, end)],
            // Raised while tipped, so that a pour fits the 1.2–1.6 s of a clip's manipulation
            // at the speed limits of `move_seconds`.
            Handling::Tilt => {
                let axis = if draw.chance(0.5) { towards_person } else { lateral };
                let mut tipped = raised(draw, 0.08, 0.14);
                tipped.rotation = (glam::Quat::from_axis_angle(axis, draw.sign() * draw.range(0.7, 1.1))
                    * tipped.rotation)
                    .normalize();
                vec![(m0, start), (at(0.45), tipped), (at(0.55), tipped), (m1, end)]
            }
            Handling::Turn => {
                let mut turned = raised(draw, 0.12, 0.2);
                let turn = glam::Quat::from_rotation_y(draw.sign() * draw.range(0.6, 1.2));
                let tip = glam::Quat::from_axis_angle(lateral, draw.range(-0.4, 0.4));
                turned.rotation = (tip * turn * turned.rotation).normalize();
                let mut landing = end;
                landing.rotation = (turn * start.rotation).normalize();
                vec![(m0, start), (at(0.5), turned), (m1, landing)]
            }
            Handling::Shake => {
                let amp = draw.range(0.025, 0.04);
                let mut keys = vec![(m0, start), (at(0.3), up)];
                for (k, f) in [0.45f32, 0.6, 0.75].into_iter().enumerate() {
                    let mut p = up;
                    p.translation.y += if k % 2 == 0 { amp } else { -amp };
                    keys.push((at(f), p));
                }
                keys.push((m1, end));
                keys
            }
            Handling::Pass
            | Handling::Push
            | Handling::Pull
            | Handling::Slide
            | Handling::Spin
            | Handling::Roll => unreachable!("handled above"),
        };
        let mut keys = keys;
        if !retime(&mut keys, self.fps) {
            return Err(Failure::NoTime);
        }
        keys.dedup_by_key(|(f, _)| *f);
        let states = rigid_states(&Track { keys }, self.frames);
        let times = Times { reach: lead, contact, release, done };
        let mut preset = Vec::new();
        let (plans, hands) = if mode == Mode::BimanualRigid {
            let (earlier, first) = (self.staggered(times, draw), draw.side(0.5));
            // Two hands may also squeeze the object between their palms, on opposite faces.
            let at = &states[contact];
            let a = self.pick_where(o, first, Role::Hold, at, yaw, draw, |_| true).ok_or(Failure::NoGrasp)?;
            let apart = |g: &Grasp| grasps_apart(object, at, &a, g, two_hand_spacing(&a, g));
            let held = self.holding_proxy(o, first, at, &a);
            let b = self
                .pick_where(o, first.mirrored(), Role::Hold, at, yaw, draw, |g| {
                    ((a.opposed && g.opposed) || g.normal.dot(a.normal) < -0.7)
                        && apart(g)
                        && self.approach_clear(o, first.mirrored(), at, &held, g)
                })
                .ok_or(Failure::NoGrasp)?;
            preset.extend([a, b]);
            (vec![(first, Role::Hold, earlier), (first.mirrored(), Role::Hold, times)], HandlingHands::Both)
        } else {
            let side = draw.side(0.62);
            (vec![(side, Role::Hold, times)], HandlingHands::One(side))
        };
        let plan = Plan::Handle { verb: verb.to_owned(), hands };
        self.finish(o, mode, plan, states, &plans, &preset, yaw, Follow::Part, draw)
    }

    /// An object moved along the table by one or two pressing palms: pushed away from the
    /// person, pulled towards them, slid any way, turned where it stands, or rolled. It stays
    /// on the table (upright, closed) and moves in one minimum-jerk motion while held; a palm
    /// on a side face only pushes into that face, one on top moves it any way.
    #[allow(clippy::too_many_arguments)]
    fn along_table(
        &self,
        o: usize,
        mode: Mode,
        verb: &str,
        handling: Handling,
        yaw: f32,
        budget: f32,
        draw: &mut Draw,
    ) -> Result<Scripted, Failure> {
        let object = &self.objects[o];
        let start_state = object.object.canonical_state(object.object.joint_range().min);
        let facing = Mat3::from_rotation_y(yaw);
        let (lateral, towards_person) = (facing * Vec3::X, facing * Vec3::Z);
        let roll_axis = (handling == Handling::Roll)
            .then(|| rolling_axes(object))
            .and_then(|axes| (!axes.is_empty()).then(|| axes[draw.index(axes.len())]));
        let spread = Mat3::from_rotation_y(draw.range(-0.6, 0.6));
        let sign = draw.sign();
        let direction = match (handling, roll_axis) {
            (Handling::Push, _) => spread * -towards_person,
            (Handling::Pull, _) => spread * towards_person,
            (Handling::Spin, _) => Vec3::ZERO,
            // Rolling goes across the axis the object is round about.
            (Handling::Roll, Some((axis, _))) => axis.cross(Vec3::Y).normalize() * sign,
            _ if draw.chance(0.5) => spread * lateral * sign,
            _ => spread * towards_person * sign,
        };
        let (distance, turn) = match handling {
            Handling::Spin => (0.0, sign * draw.range(0.6, 1.4)),
            Handling::Roll if roll_axis.is_some() => (draw.range(0.06, 0.15), 0.0),
            Handling::Push | Handling::Pull => (draw.range(0.06, 0.12), draw.range(-0.3, 0.3)),
            _ => (draw.range(0.06, 0.15), draw.range(-0.3, 0.3)),
        };
        // Reaches start early: the hands rest out beyond a big object's footprint.
        let mut d = [draw.range(0.0, 0.15), draw.range(0.9, 1.2), draw.range(1.0, 1.4), draw.range(0.5, 0.7)];
        Self::fit(&mut d, budget - 0.2);
        let lead = self.frames_of(d[0]);
        let contact = lead + self.frames_of(d[1]);
        let m0 = contact + self.frames_of(0.1);
        let m1 = m0 + self.frames_of(d[2]).max(self.frames_of(move_seconds(distance, turn.abs())));
        let release = m1 + self.frames_of(0.05);
        let done = (release + self.frames_of(d[3])).min(self.frames);
        if release + 2 >= self.frames {
            return Err(Failure::NoTime);
        }
        let start = start_state.translation;
        let states: Vec<ObjectState> = (0..self.frames)
            .map(|i| {
                let s = min_jerk(progress(i, m0, m1));
                match roll_axis {
                    // Turned about its centre by the distance over the radius, so the point on
                    // the table stays put; the object frame's origin (its lowest point at rest)
                    // goes round the centre.
                    Some((_, radius)) => {
                        let rotation = Mat3::from_axis_angle(
                            Vec3::Y.cross(direction).normalize(),
                            s * distance / radius,
                        );
                        let centre = Vec3::Y * radius;
                        let origin = start + direction * (s * distance) + centre - rotation * centre;
                        ObjectState::new(origin, rotation, start_state.articulation)
                    }
                    // A turn spins about the object's centre, which sits over the canonical origin.
                    None => ObjectState::new(
                        start + direction * (s * distance),
                        Mat3::from_rotation_y(s * turn),
                        start_state.articulation,
                    ),
                }
            })
            .collect();
        // Grasps that can move the object this way: a palm on top moves it any way, one on a
        // side face pushes into that face; a rolled object is pressed from above.
        let at = &states[contact];
        let moves_it = |g: &Grasp| {
            let n = object.object.part_transform(g.part, at).transform_vector3(g.normal).normalize();
            let top = n.y > 0.6;
            match handling {
                Handling::Roll if roll_axis.is_some() => top,
                Handling::Spin => true,
                _ => top || (n.y.abs() < 0.5 && (-n).dot(direction) > 0.5),
            }
        };
        let times = Times { reach: lead, contact, release, done };
        let follow = match roll_axis {
            Some((_, radius)) => Follow::Translation(Vec3::Y * radius),
            None => Follow::Part,
        };
        let (plans, hands, preset) = if mode == Mode::BimanualRigid {
            let (earlier, first) = (self.staggered(times, draw), draw.side(0.5));
            let a =
                self.pick_where(o, first, Role::Press, at, yaw, draw, moves_it).ok_or(Failure::NoGrasp)?;
            let held = self.holding_proxy(o, first, at, &a);
            let b = self
                .pick_where(o, first.mirrored(), Role::Press, at, yaw, draw, |g| {
                    moves_it(g)
                        && grasps_apart(object, at, &a, g, two_hand_spacing(&a, g))
                        && self.approach_clear(o, first.mirrored(), at, &held, g)
                })
                .ok_or(Failure::NoGrasp)?;
            (
                vec![(first, Role::Press, earlier), (first.mirrored(), Role::Press, times)],
                HandlingHands::Both,
                vec![a, b],
            )
        } else {
            let side = draw.side(0.62);
            let g = self.pick_where(o, side, Role::Press, at, yaw, draw, moves_it).ok_or(Failure::NoGrasp)?;
            (vec![(side, Role::Press, times)], HandlingHands::One(side), vec![g])
        };
        let plan = Plan::Handle { verb: verb.to_owned(), hands };
        self.finish(o, mode, plan, states, &plans, &preset, yaw, follow, draw)
    }

    /// Picks grasps for `plans`, builds the hands' frames and checks the whole sequence.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        &self,
        o: usize,
        mode: Mode,
        plan: Plan,
        states: Vec<ObjectState>,
        plans: &[(Side, Role, Times)],
        preset: &[Grasp],
        yaw: f32,
        follow: Follow,
        draw: &mut Draw,
    ) -> Result<Scripted, Failure> {
        let object = &self.objects[o];
        let last = &states[self.frames - 1];
        let mut chosen: Vec<HandPlan> = Vec::new();
        for (k, &(side, role, times)) in plans.iter().enumerate() {
            let grasp = match preset.get(k) {
                Some(g) => g.clone(),
                None => self
                    .pick(o, side, role, &states[times.contact.min(self.frames - 1)], yaw, draw)
                    .ok_or(Failure::NoGrasp)?,
            };
            // The grasp is refitted for this sequence's hand shape; it must stay clear over the
            // articulations it holds the part through.
            let held = &states[times.contact.min(self.frames - 1)..times.release.min(self.frames)];
            let (lo, hi) = held.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), s| {
                (lo.min(s.articulation), hi.max(s.articulation))
            });
            if lo <= hi && !grasp.clear_between(lo, hi) {
                return Err(Failure::Shape);
            }
            let rest_start = self.rest_pose(o, side, &states[0], yaw, draw);
            let rest_end = self.rest_pose(o, side, last, yaw, draw);
            // Reaches and returns take long enough for their distance (see `move_seconds`).
            let part_at = |i: usize| self.carrier(o, grasp.part, follow, &states, times.contact, i);
            // The curved path runs up to about a third longer than the straight line.
            let needed = |from: Vec3, to: Vec3| self.frames_of(move_seconds(1.35 * from.distance(to), 0.0));
            let mut times = times;
            let mut rest_start = rest_start;
            let target = grasp.placed(&part_at(times.contact)).0;
            // A hand resting too far out for the time before contact starts nearer (a big
            // object's footprint pushes the rest poses out).
            let available = times.contact as f32 / self.fps;
            let reachable = ((available - 0.1) / 1.25 / 1.35).max(0.0);
            let distance = rest_start.translation.distance(target);
            if distance > reachable {
                if reachable < 0.6 * distance {
                    return Err(Failure::NoTime);
                }
                rest_start.translation =
                    target + (rest_start.translation - target) * (0.97 * reachable / distance);
            }
            let reach = needed(rest_start.translation, target);
            if times.contact - times.reach < reach {
                times.reach = times.contact.checked_sub(reach).ok_or(Failure::NoTime)?;
            }
            let out = grasp.placed(&part_at(times.release)).0;
            let normal = part_at(times.release).transform_vector3(grasp.normal).normalize();
            let path = self.release_path(
                o,
                &states[times.release.min(self.frames - 1)],
                out,
                normal,
                rest_end.translation,
            );
            // A path raised over the object is longer than its ends' distance: its control
            // polygon bounds it.
            let polygon: f32 = path.windows(2).map(|w| w[0].distance(w[1])).sum();
            let back = needed(out, rest_end.translation).max(self.frames_of(move_seconds(polygon, 0.0)));
            // A return that outlasts the clip is cut by its end, not hurried.
            times.done = times.done.max(times.release + back);
            chosen.push(HandPlan { side, grasp, times, rest_start, rest_end, follow, preshape: 0.0 });
        }
        // A hand arriving while the other already holds the object shapes its grip on the way.
        if let [a, b] = chosen.as_mut_slice() {
            if !mode.articulated() {
                let later = if a.times.contact > b.times.contact { a } else { b };
                later.preshape = PRESHAPE;
            }
        }
        // Two hands on one object sit on their own sides of it.
        if let [a, b] = chosen.as_slice() {
            let lateral = Mat3::from_rotation_y(yaw) * Vec3::X;
            let (l, r) = if a.side == Side::Left { (a, b) } else { (b, a) };
            let at = |h: &HandPlan| {
                object
                    .object
                    .part_transform(h.grasp.part, &states[h.times.contact])
                    .transform_point3(h.grasp.point)
            };
            if (at(r) - at(l)).dot(lateral) < 0.02 {
                return Err(Failure::NoGrasp);
            }
        }
        let mut hands: [Option<(Role, Vec<HandFrame>)>; 2] = [None, None];
        for (h, &(_, role, _)) in chosen.iter().zip(plans) {
            hands[slot(h.side)] = Some((role, self.hand_frames(h, &states, o)));
        }
        let scripted =
            Scripted { object: o, mode, plan, states, hands, betas: [[0.0; NUM_BETAS]; 2], attempts: 0 };
        self.check(&scripted)?;
        Ok(scripted)
    }

    /// The frame a holding hand's grasp is placed in at frame `i`: its part's frame, or, for a
    /// hand that follows the object's translation only, the part's frame at `contact` moved as
    /// the object has moved since.
    fn carrier(
        &self,
        o: usize,
        part: PartId,
        follow: Follow,
        states: &[ObjectState],
        contact: usize,
        i: usize,
    ) -> glam::Affine3A {
        let object = &self.objects[o].object;
        let state = |i: usize| &states[i.min(self.frames - 1)];
        match follow {
            Follow::Part => object.part_transform(part, state(i)),
            Follow::Translation(centre) => {
                let at = |i: usize| object.part_transform(PartId::Base, state(i)).transform_point3(centre);
                glam::Affine3A::from_translation(at(i) - at(contact))
                    * object.part_transform(part, state(contact))
            }
        }
    }

    /// A grasp from the bank of (`o`, `side`, `role`) whose forearm comes from the person's
    /// shoulder with the object at `state`, fitted to this sequence's hand shape.
    /// Sparse proxy vertices ([`HandKinematics::sparse`]) of the hand on `side` holding `grasp`
    /// with fingers `flex`, its wrist `offset` out along the grasp's normal, the object at `state`.
    #[allow(clippy::too_many_arguments)]
    fn proxy(
        &self,
        o: usize,
        side: Side,
        state: &ObjectState,
        grasp: &Grasp,
        offset: f32,
        flex: &Flex,
    ) -> Vec<Vec3> {
        let kin = &self.kins[slot(side)];
        let to_world = self.objects[o].object.part_transform(grasp.part, state);
        let (wrist, rotation) = grasp.placed(&to_world);
        let normal = to_world.transform_vector3(grasp.normal).normalize();
        let mut out = Vec::new();
        kin.vertices(&kin.pose(rotation, flex), wrist + normal * offset, &kin.sparse, &mut out);
        out
    }

    /// The proxy of the hand on `side` holding `grasp` (object at `state`), for
    /// [`Self::approach_clear`].
    fn holding_proxy(&self, o: usize, side: Side, state: &ObjectState, grasp: &Grasp) -> Vec<Vec3> {
        self.proxy(o, side, state, grasp, 0.0, &grasp.flex)
    }

    /// Whether the hand on `side` can come in to `incoming` without coming near the other hand,
    /// which already holds the object (`held`, its [`Self::holding_proxy`]) at `state`: the
    /// second of two hands must not sweep through the first one's fingers. The reach's last
    /// stretch as [`Self::hand_frames`] draws it (in along the normal from 9 cm out while the
    /// preshaped fingers close onto the grasp) is posed at five points, and the sparse proxies
    /// must stay [`APPROACH_GAP_M`] apart; the frame check measures the real gap afterwards.
    fn approach_clear(
        &self,
        o: usize,
        side: Side,
        state: &ObjectState,
        held: &[Vec3],
        incoming: &Grasp,
    ) -> bool {
        let relaxed = self.kins[slot(side)].flex_fraction(RELAXED.0, RELAXED.1);
        [0.6, 0.8, 0.85, 0.9, 0.95].iter().all(|&s| {
            let offset = 0.09 * (1.0 - min_jerk(s));
            let flex = reach_flex(&relaxed, incoming, PRESHAPE, s);
            !within(held, &self.proxy(o, side, state, incoming, offset, &flex), APPROACH_GAP_M)
        })
    }

    fn pick(
        &self,
        o: usize,
        side: Side,
        role: Role,
        state: &ObjectState,
        yaw: f32,
        draw: &mut Draw,
    ) -> Option<Grasp> {
        self.pick_where(o, side, role, state, yaw, draw, |g| role != Role::Hold || g.opposed)
    }

    /// [`Self::pick`] among the grasps that pass `keep`. The bank's grasps are the mean hand's:
    /// this sequence's hand closes onto the same site anew ([`refit`]), and a drawn grasp it
    /// does not fit gives way to another, up to [`REFIT_TRIES`].
    #[allow(clippy::too_many_arguments)]
    fn pick_where(
        &self,
        o: usize,
        side: Side,
        role: Role,
        state: &ObjectState,
        yaw: f32,
        draw: &mut Draw,
        keep: impl Fn(&Grasp) -> bool,
    ) -> Option<Grasp> {
        let object = &self.objects[o];
        let kin = &self.kins[slot(side)];
        let mut fitting: Vec<&Grasp> = self
            .banks
            .get(o, side, role)
            .iter()
            .filter(|g| keep(g))
            .filter(|g| {
                let to_world = object.object.part_transform(g.part, state);
                let (wrist, rotation) = g.placed(&to_world);
                // The hand stays on its own side of the object, not reaching across the body.
                let lateral = Mat3::from_rotation_y(yaw) * Vec3::X;
                let s = if side == Side::Right { 1.0 } else { -1.0 };
                let across = (to_world.transform_point3(g.point) - state.translation).dot(lateral) * s;
                forearm_alignment(rotation * kin.finger_dir, wrist, state.translation + shoulder(side, yaw))
                    > 0.1
                    && across > -0.04
            })
            .collect();
        for _ in 0..REFIT_TRIES {
            if fitting.is_empty() {
                break;
            }
            let banked = fitting.swap_remove(draw.index(fitting.len()));
            let key = banked as *const Grasp as usize;
            let cached = self.refits.lock().expect("refit cache").get(&key).cloned();
            let fitted = cached.unwrap_or_else(|| {
                let fitted = refit(object, kin, banked).ok();
                self.refits.lock().expect("refit cache").insert(key, fitted.clone());
                fitted
            });
            // The refitted hand must still hold the way the role asks (`keep`).
            if let Some(grasp) = fitted.filter(|g| keep(g)) {
                return Some(grasp);
            }
        }
        None
    }

    /// A resting hand in front of the person on `side`, around the object where it is at
    /// `state` (it may have been put down elsewhere): palm down above the table, fingers towards
    /// the object, slightly rolled in.
    fn rest_pose(&self, o: usize, side: Side, state: &ObjectState, yaw: f32, draw: &mut Draw) -> Pose {
        let object = &self.objects[o];
        // Far enough out that the resting hand's fingers (about 19 cm from the wrist) clear the
        // object whichever way it is turned.
        let (lo, hi) = swept_bounds(object);
        let reach = Vec3::new(lo.x.abs().max(hi.x.abs()), 0.0, lo.z.abs().max(hi.z.abs())).length() + 0.05;
        let s = if side == Side::Right { 1.0 } else { -1.0 };
        let centre = state.translation;
        let spot = Mat3::from_rotation_y(yaw + s * draw.range(0.0, 0.3))
            * Vec3::new(s * draw.range(0.13, 0.22), 0.0, reach + draw.range(0.1, 0.16));
        let wrist = Vec3::new(centre.x + spot.x, draw.range(0.07, 0.1), centre.z + spot.z);
        let towards = (Vec3::new(centre.x, wrist.y, centre.z) - wrist).normalize();
        let fingers = (Mat3::from_rotation_y(-s * draw.range(0.0, 0.35)) * towards).normalize();
        let kin = &self.kins[slot(side)];
        let roll = Mat3::from_axis_angle(fingers, s * draw.range(0.1, 0.3));
        Pose::new(roll * kin.orientation(fingers, -Vec3::Y), wrist)
    }

    /// The height a hand going around the object at `state` passes at: the object's top plus
    /// room for the hand below the wrist.
    fn top(&self, o: usize, state: &ObjectState) -> f32 {
        let object = &self.objects[o];
        object.object.posed_meshes(state).iter().map(|(_, m)| m.bounds().1.y).fold(0.0, f32::max) + 0.06
    }

    /// The cubic Bézier a hand returns along from the wrist position `grasp` on a surface with
    /// normal `normal`, the object at `state`, to its rest position `rest`: out along the normal,
    /// over the object when the grasp is on its far side, and over the part's top edge when the
    /// grasped face is turned away from the person (an opened lid's outer face).
    fn release_path(
        &self,
        o: usize,
        state: &ObjectState,
        grasp: Vec3,
        normal: Vec3,
        rest: Vec3,
    ) -> [Vec3; 4] {
        let mut p1 = grasp + normal * 0.09;
        let mut p2 = rest + Vec3::Y * 0.1 + (p1 - rest) * 0.3;
        let top = self.top(o, state);
        if behind(state, grasp, rest) {
            p1.y = p1.y.max(top.min(grasp.y + 0.15));
            p2.y = p2.y.max(top);
        } else if normal.dot(rest - grasp) < 0.0 {
            p1.y = p1.y.max(top + 0.05);
            p2.y = p2.y.max(top + 0.1);
        }
        [grasp, p1, p2, rest]
    }

    /// One hand's frames for its plan over the object states.
    fn hand_frames(&self, h: &HandPlan, states: &[ObjectState], o: usize) -> Vec<HandFrame> {
        let kin = &self.kins[slot(h.side)];
        let part_at = |i: usize| self.carrier(o, h.grasp.part, h.follow, states, h.times.contact, i);
        let relaxed = kin.flex_fraction(RELAXED.0, RELAXED.1);
        let t = h.times;
        let (gw_in, gr_in) = h.grasp.placed(&part_at(t.contact));
        let n_in = part_at(t.contact).transform_vector3(h.grasp.normal).normalize();
        let (gw_out, gr_out) = h.grasp.placed(&part_at(t.release));
        let n_out = part_at(t.release).transform_vector3(h.grasp.normal).normalize();
        let rest_wrist = |p: &Pose| p.translation;
        let state_at = |i: usize| &states[i.min(self.frames - 1)];
        (0..self.frames)
            .map(|i| {
                let (wrist, rotation, flex, phase) = if i < t.reach {
                    (rest_wrist(&h.rest_start), h.rest_start.matrix(), relaxed, Phase::Away)
                } else if i < t.contact {
                    let s = progress(i, t.reach, t.contact);
                    let p0 = h.rest_start.translation;
                    let p2 = gw_in + n_in * 0.09;
                    let mut p1 = p0 + Vec3::Y * 0.1 + (p2 - p0) * 0.3;
                    if behind(state_at(t.contact), gw_in, p0) {
                        p1.y = p1.y.max(self.top(o, state_at(t.contact)));
                    }
                    let wrist = bezier(p0, p1, p2, gw_in, min_jerk(s));
                    let rot = h.rest_start.towards(&Pose::new(gr_in, gw_in), window(s, 0.0, 0.75)).matrix();
                    (wrist, rot, reach_flex(&relaxed, &h.grasp, h.preshape, s), Phase::Reach)
                } else if i < t.release {
                    let (wrist, rot) = h.grasp.placed(&part_at(i));
                    (wrist, rot, h.grasp.flex, Phase::Hold)
                } else if i < t.done {
                    let s = progress(i, t.release, t.done);
                    let [p0, p1, p2, p3] =
                        self.release_path(o, state_at(t.release), gw_out, n_out, h.rest_end.translation);
                    let wrist = bezier(p0, p1, p2, p3, min_jerk(s));
                    let rot = Pose::new(gr_out, gw_out).towards(&h.rest_end, window(s, 0.25, 1.0)).matrix();
                    let flex = h
                        .grasp
                        .flex
                        .mix(&h.grasp.open, window(s, 0.0, 0.2))
                        .mix(&relaxed, window(s, 0.5, 1.0));
                    (wrist, rot, flex, Phase::Release)
                } else {
                    (rest_wrist(&h.rest_end), h.rest_end.matrix(), relaxed, Phase::Away)
                };
                HandFrame { wrist, pose: kin.pose(rotation, &flex), phase }
            })
            .collect()
    }

    /// Every frame: no hand deeper than [`MAX_SEQUENCE_DEPTH_M`] in the object or the table
    /// ([`MAX_HOLD_DEPTH_M`] while holding), no hand that is away within [`AWAY_CLEARANCE_M`] of
    /// the object, the hands apart, the object above the table.
    fn check(&self, s: &Scripted) -> Result<(), Failure> {
        let object = &self.objects[s.object];
        let mut vertices = [Vec::new(), Vec::new()];
        let mut caches = [VertexCache::default(), VertexCache::default()];
        for (i, state) in s.states.iter().enumerate() {
            let posed = object.posed(state, true);
            for (k, hand) in s.hands.iter().enumerate() {
                vertices[k].clear();
                let Some((_, frames)) = hand else { continue };
                let f = &frames[i];
                self.kins[k].vertices_cached(
                    &mut caches[k],
                    &f.pose,
                    f.wrist,
                    &self.kins[k].all,
                    &mut vertices[k],
                );
                if self.kins[k].fingers_collide(&f.pose) {
                    return Err(Failure::SelfCollision);
                }
                let limit = if f.phase == Phase::Hold { MAX_HOLD_DEPTH_M } else { MAX_SEQUENCE_DEPTH_M };
                if posed.hand_deeper(&vertices[k], &self.kins[k].across, limit) {
                    return Err(Failure::Penetration);
                }
                if f.phase == Phase::Away
                    && object.posed(state, false).touches(&vertices[k], AWAY_CLEARANCE_M)
                {
                    return Err(Failure::AwayTouching);
                }
            }
            if !vertices[0].is_empty() && !vertices[1].is_empty() && hands_touch(&vertices[0], &vertices[1]) {
                return Err(Failure::HandsTouch);
            }
            // Only rigid handling moves the object off its canonical place on the table.
            if !s.mode.articulated() {
                let lowest = object
                    .hull
                    .iter()
                    .flat_map(|(id, points)| {
                        let to_world = object.object.part_transform(*id, state);
                        points.iter().map(move |&p| to_world.transform_point3(p).y)
                    })
                    .fold(f32::INFINITY, f32::min);
                if lowest < -0.001 {
                    return Err(Failure::BelowTable);
                }
            }
        }
        Ok(())
    }
}

/// The object's bounds (its own frame) over the whole joint range: what a resting hand must clear.
fn swept_bounds(object: &SynthObject) -> (Vec3, Vec3) {
    let range = object.object.joint_range();
    let (a, b) = object.object.bounds(range.min);
    let (c, d) = object.object.bounds(range.max);
    let (e, f) = object.object.bounds(0.5 * (range.min + range.max));
    (a.min(c).min(e), b.max(d).max(f))
}

/// Whether two grasps on an object at `state` are at least `spacing` apart (their grasped
/// points; see [`two_hand_spacing`]).
fn grasps_apart(object: &SynthObject, state: &ObjectState, a: &Grasp, b: &Grasp, spacing: f32) -> bool {
    let at = |g: &Grasp| object.object.part_transform(g.part, state).transform_point3(g.point);
    at(a).distance(at(b)) >= spacing
}

/// How far apart two hands holding an object at once grasp it: [`TWO_HAND_SPACING_M`] on
/// opposite faces (the object between the palms), else [`PALMS_SIDE_BY_SIDE_M`] (two hands side
/// by side, or round a bar from both sides, whose fingers would meet nearer than a palm's width).
fn two_hand_spacing(a: &Grasp, b: &Grasp) -> f32 {
    if a.normal.dot(b.normal) < -0.7 {
        TWO_HAND_SPACING_M
    } else {
        PALMS_SIDE_BY_SIDE_M
    }
}

/// The horizontal axes of its own frame (X, Z) an object standing canonical is round about, with
/// the radius: turned about the axis through the middle of its height by any angle, its lowest
/// point stays within 2 mm of the table (a ball about both, a rolling pin lying along X about X).
pub(crate) fn rolling_axes(object: &SynthObject) -> Vec<(Vec3, f32)> {
    let state = object.object.canonical_state(object.object.joint_range().min);
    let points: Vec<Vec3> = object
        .hull
        .iter()
        .flat_map(|(id, points)| {
            let to_world = object.object.part_transform(*id, &state);
            points.iter().map(move |&p| to_world.transform_point3(p))
        })
        .collect();
    let (lo, hi) = object.object.bounds(state.articulation);
    let centre = Vec3::new(0.0, 0.5 * (lo.y + hi.y), 0.0);
    [Vec3::X, Vec3::Z]
        .into_iter()
        .filter(|&axis| {
            (0..12).all(|k| {
                let turn = Mat3::from_axis_angle(axis, k as f32 * std::f32::consts::TAU / 12.0);
                let lowest =
                    points.iter().map(|&p| (turn * (p - centre)).y + centre.y).fold(f32::INFINITY, f32::min);
                lowest.abs() <= 0.002
            })
        })
        .map(|axis| (axis, centre.y))
        .collect()
}

/// Whether a hand at `grasp` is on the far side of the object at `state` from `rest` (seen from
/// above).
fn behind(state: &ObjectState, grasp: Vec3, rest: Vec3) -> bool {
    let flat = |v: Vec3| Vec3::new(v.x - state.translation.x, 0.0, v.z - state.translation.z);
    flat(grasp).dot(flat(rest)) < 0.0
}

/// The object states of a rigid track (articulation 0).
fn rigid_states(track: &Track, frames: usize) -> Vec<ObjectState> {
    (0..frames)
        .map(|i| {
            let p = track.at(i);
            ObjectState::new(p.translation, p.matrix(), 0.0)
        })
        .collect()
}

/// How far the fingers of a hand reaching for an object the other hand already holds are closed
/// towards its grasp as it comes in: it shapes its grip on the way rather than arriving flat (a
/// flat hand's fingers stick out past a small object into the space of the holding hand). A
/// hand reaching alone comes in open, which clears lids and handles best.
const PRESHAPE: f32 = 0.4;

/// The fingers of a hand reaching for `grasp` at progress `s` of its reach: from `relaxed` they
/// open during the first half, to the grasp's open shape (flat, or a pinch's open thumb and
/// index) or `preshape` of the way from it to the grasp ([`PRESHAPE`]), and close onto the grasp
/// in the last 20 %.
fn reach_flex(relaxed: &Flex, grasp: &Grasp, preshape: f32, s: f32) -> Flex {
    let opened = grasp.open.mix(&grasp.flex, preshape);
    relaxed.mix(&opened, window(s, 0.0, 0.5)).mix(&grasp.flex, window(s, 0.8, 1.0))
}

/// Whether two hands' proxy vertices come closer than [`MIN_HAND_GAP_M`].
fn hands_touch(a: &[Vec3], b: &[Vec3]) -> bool {
    within(a, b, MIN_HAND_GAP_M)
}

/// Whether some point of `a` is closer than `gap` to some point of `b`.
fn within(a: &[Vec3], b: &[Vec3], gap: f32) -> bool {
    let bounds = |v: &[Vec3]| {
        v.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), &p| {
            (lo.min(p), hi.max(p))
        })
    };
    let (alo, ahi) = bounds(a);
    let (blo, bhi) = bounds(b);
    if (alo - gap).cmpgt(bhi).any() || (blo - gap).cmpgt(ahi).any() {
        return false;
    }
    let gap2 = gap * gap;
    a.iter()
        .filter(|p| p.cmpge(blo - gap).all() && p.cmple(bhi + gap).all())
        .any(|p| b.iter().any(|q| p.distance_squared(*q) < gap2))
}
