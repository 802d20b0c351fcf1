//! The measurements the procedural hand is built from ([`HandParams`]), the default adult right
//! hand, and the ten shape directions as changes of those measurements.
//!
//! Frame (MANO's canonical right-hand frame, DESIGN.md §3): metres, the flat hand with the back of
//! the hand up (+Y, palm facing −Y), fingers pointing along −X, the thumb on the +Z side. The wrist
//! joint is at the origin.

use glam::DVec3;

use super::portable_math::{radians, sin_cos};

/// A digit, with MANO's joint numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Digit {
    Index,
    Middle,
    Pinky,
    Ring,
    Thumb,
}

impl Digit {
    /// All digits in MANO's order, which is also the order of the fingertips.
    pub(super) const ALL: [Digit; 5] = [Digit::Index, Digit::Middle, Digit::Pinky, Digit::Ring, Digit::Thumb];

    /// The four fingers side by side across the palm, from the thumb side (+Z) to the little
    /// finger side.
    pub(super) const ACROSS_PALM: [Digit; 4] = [Digit::Index, Digit::Middle, Digit::Ring, Digit::Pinky];

    /// The first of the digit's three joints (its base: MCP for a finger, CMC for the thumb).
    pub(super) fn first_joint(self) -> usize {
        match self {
            Digit::Index => 1,
            Digit::Middle => 4,
            Digit::Pinky => 7,
            Digit::Ring => 10,
            Digit::Thumb => 13,
        }
    }

    /// The digit's position in [`Digit::ALL`] (and in the fingertip order).
    pub(super) fn index(self) -> usize {
        Digit::ALL.iter().position(|&d| d == self).expect("ALL lists every digit")
    }
}

/// One digit: a chain of three bones from its base joint, with its flesh as elliptic sections.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct DigitParams {
    /// The base joint (MCP of a finger, CMC of the thumb), metres.
    pub base_m: DVec3,
    /// Unit directions of the three bones, proximal first.
    pub directions: [DVec3; 3],
    /// The nail side of the digit (unit; made perpendicular to each bone where used).
    pub dorsal: DVec3,
    /// Bone lengths: base → second joint → third joint → fingertip, metres.
    pub bones_m: [f64; 3],
    /// Distance along the chain from the base joint where the digit's tube leaves the palm
    /// (fingers: the web between fingers; thumb: the opening in the palm), metres.
    pub start_m: f64,
    /// Half-widths (across the nail) at the tube's start, the second joint, the third joint and
    /// the start of the rounded tip, metres.
    pub half_widths_m: [f64; 4],
    /// Half-thickness towards the nail side, as a fraction of the half-width.
    pub dorsal_ratio: f64,
    /// Half-thickness towards the pad side, as a fraction of the half-width.
    pub palmar_ratio: f64,
}

impl DigitParams {
    /// The base joint and the three joints after it (the last is the fingertip), metres.
    pub(super) fn joints_m(&self) -> [DVec3; 4] {
        let mut j = [self.base_m; 4];
        for b in 0..3 {
            j[b + 1] = j[b] + self.directions[b] * self.bones_m[b];
        }
        j
    }
}

/// The palm's measurements (the part of the hand between the wrist and the finger webs).
#[derive(Clone, Debug, PartialEq)]
pub(super) struct PalmParams {
    /// Where the mesh ends on the forearm side (+X of the wrist joint), metres.
    pub wrist_end_x_m: f64,
    /// Half-width (along Z) and half-thickness (along Y) of the wrist's cross-section, metres.
    pub wrist_half_width_m: f64,
    pub wrist_half_thickness_m: f64,
    /// The centre of the wrist's cross-section in (y, z), metres.
    pub wrist_centre_yz_m: [f64; 2],
    /// How far the closing dome of the wrist bulges past `wrist_end_x_m`, metres.
    pub wrist_dome_m: f64,
    /// Lateral widening of each finger's section where it joins the palm (the web), a factor.
    pub web_widen: f64,
    /// The rise of the knuckles (MCP heads) above the back of the palm, metres.
    pub knuckle_rise_m: f64,
    /// The fleshy pads under the finger bases on the palm side, metres.
    pub palmar_pad_m: f64,
    /// How far the palm's two sides bulge out at the knuckles, metres.
    pub side_bulge_m: f64,
    /// The thenar (thumb-side) and hypothenar (little-finger-side) mounds of the palm, metres.
    pub thenar_m: f64,
    pub hypothenar_m: f64,
}

/// All measurements of the procedural hand.
#[derive(Clone, Debug, PartialEq)]
pub(super) struct HandParams {
    /// Digits in [`Digit::ALL`] order.
    pub digits: [DigitParams; 5],
    pub palm: PalmParams,
}

/// A straight finger leaving its MCP joint at `base` turned `spread_deg` degrees from −X
/// towards the thumb side (+Z).
fn finger(
    base: [f64; 3],
    spread_deg: f64,
    bones_m: [f64; 3],
    start_m: f64,
    half_widths_m: [f64; 4],
) -> DigitParams {
    let (s, c) = sin_cos(radians(spread_deg));
    let dir = DVec3::new(-c, 0.0, s);
    DigitParams {
        base_m: DVec3::from_array(base),
        directions: [dir; 3],
        dorsal: DVec3::Y,
        bones_m,
        start_m,
        half_widths_m,
        dorsal_ratio: 0.74,
        palmar_ratio: 0.86,
    }
}

impl HandParams {
    /// A believable adult right hand (average adult joint-to-joint bone lengths, rounded to half
    /// millimetres): 18.5 cm from the wrist joint to the middle fingertip, 8.7 cm across the
    /// knuckles, 9.4 cm from the wrist joint to the middle finger's MCP.
    pub(super) fn adult() -> Self {
        let thumb = DigitParams {
            base_m: DVec3::new(-0.0210, -0.0120, 0.0260),
            directions: [
                DVec3::new(-0.60, -0.26, 0.76).normalize(),
                DVec3::new(-0.78, 0.02, 0.62).normalize(),
                DVec3::new(-0.86, 0.06, 0.51).normalize(),
            ],
            dorsal: DVec3::new(0.0, 0.55, 0.83).normalize(),
            bones_m: [0.0420, 0.0310, 0.0265],
            start_m: 0.020,
            half_widths_m: [0.0130, 0.0112, 0.0102, 0.0096],
            dorsal_ratio: 0.78,
            palmar_ratio: 0.88,
        };
        Self {
            digits: [
                finger(
                    [-0.0905, 0.0, 0.0325],
                    5.0,
                    [0.0400, 0.0235, 0.0210],
                    0.019,
                    [0.0098, 0.0092, 0.0084, 0.0080],
                ),
                finger(
                    [-0.0935, 0.0, 0.0110],
                    1.0,
                    [0.0430, 0.0265, 0.0215],
                    0.020,
                    [0.0100, 0.0094, 0.0086, 0.0081],
                ),
                finger(
                    [-0.0805, -0.0030, -0.0285],
                    -9.0,
                    [0.0320, 0.0190, 0.0190],
                    0.0155,
                    [0.0082, 0.0078, 0.0071, 0.0068],
                ),
                finger(
                    [-0.0890, -0.0010, -0.0095],
                    -3.5,
                    [0.0405, 0.0255, 0.0210],
                    0.019,
                    [0.0094, 0.0089, 0.0081, 0.0077],
                ),
                thumb,
            ],
            palm: PalmParams {
                wrist_end_x_m: 0.016,
                wrist_half_width_m: 0.0285,
                wrist_half_thickness_m: 0.0160,
                wrist_centre_yz_m: [-0.001, 0.001],
                wrist_dome_m: 0.006,
                web_widen: 1.08,
                knuckle_rise_m: 0.003,
                palmar_pad_m: 0.002,
                side_bulge_m: 0.002,
                thenar_m: 0.006,
                hypothenar_m: 0.003,
            },
        }
    }

    /// The digit's measurements.
    pub(super) fn digit(&self, d: Digit) -> &DigitParams {
        &self.digits[d.index()]
    }

    /// The 16 joints at rest (MANO order, metres): the wrist at the origin, then each digit's
    /// three joints.
    pub(super) fn joints_m(&self) -> [DVec3; 16] {
        let mut joints = [DVec3::ZERO; 16];
        for d in Digit::ALL {
            let j = self.digit(d).joints_m();
            joints[d.first_joint()..d.first_joint() + 3].copy_from_slice(&j[..3]);
        }
        joints
    }
}

/// The ten shape directions (β₀…β₉), each a change of measurements by about one standard
/// deviation of adult hands per unit of β.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShapeDirection {
    /// β₀: the whole hand 6% larger about the wrist joint.
    Size,
    /// β₁: the knuckles 7% further apart across the palm (fingers and thumb move apart; the
    /// wrist widens 5%).
    PalmWidth,
    /// β₂: the knuckles and the thumb's base 5% further from the wrist.
    PalmLength,
    /// β₃: the four fingers 6% longer.
    FingerLength,
    /// β₄: all five digits 8% thicker.
    FingerThickness,
    /// β₅: the thumb 7% longer.
    ThumbLength,
    /// β₆: the index finger 5% longer.
    IndexLength,
    /// β₇: the ring finger 5% longer.
    RingLength,
    /// β₈: the little finger 7% longer.
    PinkyLength,
    /// β₉: the palm and wrist 10% thicker (back to palm), the digits 5%.
    HandThickness,
}

impl ShapeDirection {
    /// All ten, in β order.
    pub const ALL: [ShapeDirection; 10] = [
        ShapeDirection::Size,
        ShapeDirection::PalmWidth,
        ShapeDirection::PalmLength,
        ShapeDirection::FingerLength,
        ShapeDirection::FingerThickness,
        ShapeDirection::ThumbLength,
        ShapeDirection::IndexLength,
        ShapeDirection::RingLength,
        ShapeDirection::PinkyLength,
        ShapeDirection::HandThickness,
    ];

    /// The direction's index in β.
    pub fn beta_index(self) -> usize {
        ShapeDirection::ALL.iter().position(|&d| d == self).expect("ALL lists every direction")
    }
}

impl HandParams {
    /// These measurements moved `amount` units (standard deviations) along `direction`.
    pub(super) fn shaped(&self, direction: ShapeDirection, amount: f64) -> HandParams {
        let mut p = self.clone();
        let by = |percent: f64| 1.0 + 0.01 * percent * amount;
        let lengthen = |d: &mut DigitParams, f: f64| d.bones_m.iter_mut().for_each(|b| *b *= f);
        let fingers = [Digit::Index, Digit::Middle, Digit::Ring, Digit::Pinky];
        match direction {
            ShapeDirection::Size => {
                let f = by(6.0);
                for d in &mut p.digits {
                    d.base_m *= f;
                    lengthen(d, f);
                    d.start_m *= f;
                    d.half_widths_m.iter_mut().for_each(|w| *w *= f);
                }
                let palm = &mut p.palm;
                for x in [
                    &mut palm.wrist_end_x_m,
                    &mut palm.wrist_half_width_m,
                    &mut palm.wrist_half_thickness_m,
                    &mut palm.wrist_dome_m,
                    &mut palm.knuckle_rise_m,
                    &mut palm.palmar_pad_m,
                    &mut palm.side_bulge_m,
                    &mut palm.thenar_m,
                    &mut palm.hypothenar_m,
                ] {
                    *x *= f;
                }
                palm.wrist_centre_yz_m.iter_mut().for_each(|c| *c *= f);
            }
            ShapeDirection::PalmWidth => {
                p.digits.iter_mut().for_each(|d| d.base_m.z *= by(7.0));
                p.palm.wrist_half_width_m *= by(5.0);
            }
            ShapeDirection::PalmLength => p.digits.iter_mut().for_each(|d| d.base_m.x *= by(5.0)),
            ShapeDirection::FingerLength => {
                fingers.iter().for_each(|d| lengthen(&mut p.digits[d.index()], by(6.0)))
            }
            ShapeDirection::FingerThickness => {
                p.digits.iter_mut().for_each(|d| d.half_widths_m.iter_mut().for_each(|w| *w *= by(8.0)))
            }
            ShapeDirection::ThumbLength => lengthen(&mut p.digits[Digit::Thumb.index()], by(7.0)),
            ShapeDirection::IndexLength => lengthen(&mut p.digits[Digit::Index.index()], by(5.0)),
            ShapeDirection::RingLength => lengthen(&mut p.digits[Digit::Ring.index()], by(5.0)),
            ShapeDirection::PinkyLength => lengthen(&mut p.digits[Digit::Pinky.index()], by(7.0)),
            ShapeDirection::HandThickness => {
                let palm = &mut p.palm;
                for x in [
                    &mut palm.wrist_half_thickness_m,
                    &mut palm.knuckle_rise_m,
                    &mut palm.palmar_pad_m,
                    &mut palm.thenar_m,
                    &mut palm.hypothenar_m,
                ] {
                    *x *= by(10.0);
                }
                for d in &mut p.digits {
                    d.dorsal_ratio *= by(5.0);
                    d.palmar_ratio *= by(5.0);
                }
            }
        }
        p
    }
}
