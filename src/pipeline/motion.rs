//! What the pipeline returns: a [`Motion`], the object track and the two hand tracks of one
//! generated sequence, in the world frame after the request's placement.

use glam::Vec3;

use super::request::Placement;
use crate::error::Result;
use crate::hand::{HandModel, HandPose, Side, NUM_BETAS, NUM_OUTPUT_JOINTS};
use crate::object::ObjectState;

/// Where a motion's object came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectOrigin {
    /// The built-in library (`crate::object::library::builtin` resolves the name).
    Builtin,
    /// An object the caller supplied (a user spec, or one built in code).
    User,
}

impl ObjectOrigin {
    /// `builtin` or `user`, as in the motion file.
    pub fn name(self) -> &'static str {
        match self {
            ObjectOrigin::Builtin => "builtin",
            ObjectOrigin::User => "user",
        }
    }
}

/// The object of a motion: what it is and how the canonical sequence was placed.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionObject {
    /// The object's name.
    pub name: String,
    /// Built-in or supplied by the user.
    pub origin: ObjectOrigin,
    /// The rigid transform that was applied to the canonical sequence.
    pub placement: Placement,
}

/// One hand's track.
#[derive(Clone, Debug, PartialEq)]
pub struct HandMotion {
    /// Shape β, as the request gave it.
    pub betas: [f32; NUM_BETAS],
    /// `T` per frame: the world position of the wrist joint, metres.
    pub wrist_m: Vec<Vec3>,
    /// `P` per frame: the 16 joint rotations (global orient first, world frame for joint 0,
    /// parent-relative for the others), proper rotations.
    pub poses: Vec<HandPose>,
    /// Per frame the 21 joint positions (16 rig joints, then the fingertips index, middle,
    /// pinky, ring, thumb), world frame, metres; `None` when the request left them out.
    pub joints_m: Option<Vec<[Vec3; NUM_OUTPUT_JOINTS]>>,
}

/// A generated sequence: `frames()` frames at `fps`, world frame (metres, radians, +Y up) after
/// the placement.
#[derive(Clone, Debug, PartialEq)]
pub struct Motion {
    /// Frames per second.
    pub fps: f32,
    /// The instruction it was generated from.
    pub text: String,
    /// The model config's name (`duethoi-small`, `paper`, …).
    pub model: String,
    /// The request's seed.
    pub seed: u64,
    /// The object and its placement.
    pub object: MotionObject,
    /// The object state per frame: the object frame's world translation α, its rotation β
    /// (orthonormal rot6d) and the articulation γ inside the joint range (0 for a rigid object).
    pub object_states: Vec<ObjectState>,
    /// The left hand's track; `None` when the left hand takes no part.
    pub left: Option<HandMotion>,
    /// The right hand's track; `None` when the right hand takes no part.
    pub right: Option<HandMotion>,
}

impl Motion {
    /// The number of frames.
    pub fn frames(&self) -> usize {
        self.object_states.len()
    }

    /// The track of the hand on `side`, if it takes part.
    pub fn hand(&self, side: Side) -> Option<&HandMotion> {
        match side {
            Side::Left => self.left.as_ref(),
            Side::Right => self.right.as_ref(),
        }
    }

    /// Fills each present hand's `joints_m` by the forward of `hands`'s rig of its side (with
    /// pose correctives, as generation does), replacing what was there.
    pub fn fill_joints(&mut self, hands: &HandModel) -> Result<()> {
        for (side, hand) in [(Side::Left, &mut self.left), (Side::Right, &mut self.right)] {
            let Some(hand) = hand else { continue };
            let rig = hands.rig(side);
            let joints = hand
                .poses
                .iter()
                .zip(&hand.wrist_m)
                .map(|(pose, &wrist)| Ok(rig.forward(&hand.betas, pose, wrist)?.joints_m))
                .collect::<Result<Vec<_>>>()?;
            hand.joints_m = Some(joints);
        }
        Ok(())
    }
}
