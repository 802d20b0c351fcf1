//! Named poses for the procedural rig ([`RigPose`]), for its pictures and tests.

use glam::{DVec3, Mat3};

use super::params::{Digit, HandParams};
use super::portable_math::radians;
use crate::hand::{HandPose, NUM_JOINTS};

/// A named hand pose, in the procedural rig's joint frames: each digit joint turns about its
/// bone's lateral axis (flexion, positive towards the palm) and then its dorsal axis (abduction,
/// positive towards the thumb side for a finger, away from the index finger for the thumb); the
/// global orient (joint 0) is the identity. On another rig (MANO) the same numbers give a similar but
/// not identical pose, since its joint axes differ.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RigPose {
    /// The rest pose: the flat hand.
    Rest,
    /// All fingers curled into the palm, the thumb folded over them.
    Fist,
    /// The index finger straight, the other fingers curled, the thumb over them.
    Point,
    /// The fingers spread apart and the thumb stretched away.
    Spread,
}

/// Flexion and abduction of the three joints of one digit, degrees.
type DigitAngles = [(f64, f64); 3];

const CURLED: DigitAngles = [(80.0, 0.0), (100.0, 0.0), (70.0, 0.0)];
const STRAIGHT: DigitAngles = [(0.0, 0.0); 3];
const THUMB_FOLDED: DigitAngles = [(25.0, -10.0), (35.0, 0.0), (45.0, 0.0)];

impl RigPose {
    /// Every named pose.
    pub const ALL: [RigPose; 4] = [RigPose::Rest, RigPose::Fist, RigPose::Point, RigPose::Spread];

    /// A short lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            RigPose::Rest => "rest",
            RigPose::Fist => "fist",
            RigPose::Point => "point",
            RigPose::Spread => "spread",
        }
    }

    /// The pose named `name` ([`Self::name`]); `what` names the option in the error.
    pub fn from_name(what: &'static str, name: &str) -> crate::Result<RigPose> {
        RigPose::ALL.into_iter().find(|p| p.name() == name).ok_or_else(|| crate::Error::InvalidArgument {
            what,
            message: format!("unknown pose {name:?}; one of {:?}", RigPose::ALL.map(|p| p.name())),
        })
    }

    /// Joint angles per digit ([`Digit::ALL`] order).
    fn angles(self) -> [DigitAngles; 5] {
        match self {
            RigPose::Rest => [STRAIGHT; 5],
            RigPose::Fist => [CURLED, CURLED, CURLED, CURLED, THUMB_FOLDED],
            RigPose::Point => [STRAIGHT, CURLED, CURLED, CURLED, THUMB_FOLDED],
            RigPose::Spread => [
                [(-5.0, 12.0), (0.0, 0.0), (0.0, 0.0)],
                [(-5.0, 2.0), (0.0, 0.0), (0.0, 0.0)],
                [(-5.0, -20.0), (0.0, 0.0), (0.0, 0.0)],
                [(-5.0, -9.0), (0.0, 0.0), (0.0, 0.0)],
                [(-10.0, 12.0), (-10.0, 0.0), (0.0, 0.0)],
            ],
        }
    }

    /// The pose's 16 rotations (relative to the parent joint, joint 0 the identity).
    pub fn hand_pose(self) -> HandPose {
        let params = HandParams::adult();
        let mut rotations = [Mat3::IDENTITY; NUM_JOINTS];
        for (digit, angles) in Digit::ALL.into_iter().zip(self.angles()) {
            let d = params.digit(digit);
            for (bone, (flex, abduction)) in angles.into_iter().enumerate() {
                let axis = d.directions[bone];
                let dorsal: DVec3 = (d.dorsal - axis * d.dorsal.dot(axis)).normalize();
                let lateral = dorsal.cross(axis);
                rotations[digit.first_joint() + bone] =
                    Mat3::from_axis_angle(lateral.as_vec3(), radians(flex) as f32)
                        * Mat3::from_axis_angle(dorsal.as_vec3(), radians(abduction) as f32);
            }
        }
        HandPose::from_matrices(rotations).expect("products of axis-angle rotations are rotations")
    }
}
