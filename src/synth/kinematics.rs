//! What the generator needs to know about a hand rig to pose it by hand: the palm frame, each
//! digit's flexion axes and limits, and which vertices belong to which finger segment. Everything
//! is derived from the rig's own rest pose, so any rig in the hand format (the shipped procedural
//! rig or a converted MANO rig) works.

use std::sync::OnceLock;

use glam::{Mat3, Quat, Vec3};

use crate::error::{Error, Result};
use crate::hand::{HandPose, HandRig, ShapedHand, Side, NUM_BETAS, NUM_JOINTS, NUM_OUTPUT_JOINTS};

/// The digits in MANO order (index, middle, pinky, ring, thumb): their three joints.
pub(crate) const DIGIT_JOINTS: [[usize; 3]; 5] =
    [[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12], [13, 14, 15]];

/// The thumb's index in [`DIGIT_JOINTS`].
pub(crate) const THUMB: usize = 4;
/// The index finger's index in [`DIGIT_JOINTS`].
pub(crate) const INDEX: usize = 0;
/// How far a pinching hand tucks in its ring and little fingers (fraction of their limits).
const PINCH_TUCK: f32 = 0.75;
/// Steps over the pinch's closure when choosing how far open it comes in.
const PINCH_OPEN_STEPS: usize = 16;

/// Largest flexion per joint of a finger (degrees): knuckle, middle and end joint. A finger that
/// meets nothing ends curled at these angles.
const FINGER_MAX_DEG: [f32; 3] = [80.0, 95.0, 70.0];
/// Largest flexion of the thumb's three joints (degrees), towards the palm.
const THUMB_MAX_DEG: [f32; 3] = [35.0, 45.0, 60.0];

/// One digit: its joints, their flexion axes (rest frame of the rig) and flexion limits.
#[derive(Clone, Debug)]
pub(crate) struct Digit {
    pub joints: [usize; 3],
    pub axes: [Vec3; 3],
    pub max: [f32; 3],
}

/// A rig with one hand shape β prepared for scripted posing: the palm frame at rest, the digits, and the
/// vertex groups used by the contact searches.
#[derive(Clone, Debug)]
pub(crate) struct HandKinematics<'r> {
    pub rig: &'r HandRig,
    pub side: Side,
    pub shaped: ShapedHand,
    /// The wrist joint at rest (rig frame).
    pub rest_wrist: Vec3,
    /// A point on the palm's surface at rest, between the wrist and the knuckles.
    pub palm_origin: Vec3,
    /// Unit directions at rest: from the wrist towards the middle finger, and out of the palm.
    pub finger_dir: Vec3,
    pub palm_normal: Vec3,
    pub digits: [Digit; 5],
    /// The axis the thumb's opposition turns its first joint about (rest frame): the palm's long
    /// axis, signed so that a positive turn brings the thumb in front of the palm.
    pub opposition_axis: Vec3,
    /// The pinch shape, found the first time a pinch is fitted ([`Self::pinch`]).
    pinch: OnceLock<Option<PinchShape>>,
    /// The pinch's openings as it closes, made with it ([`Self::pinch_openings`]).
    openings: OnceLock<Vec<(f32, PinchOpening)>>,
    /// Per digit, per segment (the bone after each joint): the vertices the segment carries.
    pub segments: [[Vec<u32>; 3]; 5],
    /// Vertices on the inner side of the palm (carried by the wrist joint).
    pub palm: Vec<u32>,
    /// Every third vertex plus the palm and fingertip vertices: the collision proxy for
    /// trajectory checks.
    pub coarse: Vec<u32>,
    /// Every third vertex of [`Self::coarse`] (about one in nine): the sparse proxy for the
    /// two-hand approach check.
    pub sparse: Vec<u32>,
    /// Every vertex.
    pub all: Vec<u32>,
    /// Pairs of vertices facing each other across the hand (a vertex and the one straight
    /// behind it along its inward normal, carried by the same joint): the midpoint of a pair
    /// lies inside the hand, so a thin part between the two skins is found though neither
    /// vertex is inside it (see [`super::scene::Posed::hand_depth`]).
    pub across: Vec<[u32; 2]>,
    /// The finger segments as capsules, for the self-collision check.
    pub capsules: FingerCapsules,
}

impl<'r> HandKinematics<'r> {
    /// The kinematics of `rig` (its side's own rig, as [`crate::hand::HandModel::rig`] gives it)
    /// with the mean shape β = 0.
    pub fn new(rig: &'r HandRig) -> Result<Self> {
        Self::shaped(rig, &[0.0; NUM_BETAS])
    }

    /// The kinematics of `rig` with shape `betas`.
    pub fn shaped(rig: &'r HandRig, betas: &[f32; NUM_BETAS]) -> Result<Self> {
        let side = rig.side();
        let shaped = rig.shaped(betas)?;
        let joints = *shaped.rest_joints_m();
        let vertices = shaped.vertices_m();
        let tips = rig.tip_vertex_ids();
        let finger_dir = (joints[4] - joints[0])
            .try_normalize()
            .ok_or_else(|| Error::invalid("hand rig", "the middle knuckle sits on the wrist"))?;
        let across = joints[1] - joints[7];
        let across = (across - finger_dir * across.dot(finger_dir))
            .try_normalize()
            .ok_or_else(|| Error::invalid("hand rig", "the index and pinky knuckles are not apart"))?;
        // Index towards the thumb side: for a right hand the palm faces across × fingers; a left
        // hand (the mirror image) faces the other way.
        let handed = if side == Side::Right { 1.0 } else { -1.0 };
        let palm_normal = across.cross(finger_dir) * handed;

        let weights = &rig.parts().weights;
        let dominant = |v: usize| {
            let w = &weights[v * NUM_JOINTS..(v + 1) * NUM_JOINTS];
            (0..NUM_JOINTS).max_by(|&a, &b| w[a].total_cmp(&w[b])).expect("16 joints")
        };
        let normals = rig.template_mesh().vertex_normals();
        let mut segments: [[Vec<u32>; 3]; 5] = Default::default();
        let mut palm = Vec::new();
        for v in 0..vertices.len() {
            let j = dominant(v);
            if j == 0 {
                if normals[v].dot(palm_normal) > 0.5 {
                    palm.push(v as u32);
                }
                continue;
            }
            // A closing finger meets things with its pad, tip and sides, not its back.
            if normals[v].dot(palm_normal) > -0.3 {
                let (d, k) = ((j - 1) / 3, (j - 1) % 3);
                segments[d][k].push(v as u32);
            }
        }
        if palm.is_empty() || segments.iter().flatten().any(Vec::is_empty) {
            return Err(Error::invalid(
                "hand rig",
                "every finger segment and the palm need vertices carried mainly by their joint",
            ));
        }
        let palm_centre = palm.iter().map(|&v| vertices[v as usize]).sum::<Vec3>() / palm.len() as f32;
        let lift =
            palm.iter().map(|&v| (vertices[v as usize] - palm_centre).dot(palm_normal)).fold(0.0, f32::max);
        let palm_origin = palm_centre + palm_normal * lift;

        let digits = std::array::from_fn(|d| {
            let js = DIGIT_JOINTS[d];
            let child = |k: usize| if k < 2 { joints[js[k + 1]] } else { vertices[tips[d] as usize] };
            let axes = std::array::from_fn(|k| {
                let bone = (child(k) - joints[js[k]]).normalize_or_zero();
                // Flexion turns the bone towards the palm; the thumb turns towards a point in
                // front of the palm, opposing the fingers.
                let towards = if d == THUMB {
                    (palm_origin + palm_normal * 0.03 + finger_dir * 0.03 - joints[js[k]]).normalize_or_zero()
                } else {
                    palm_normal
                };
                bone.cross(towards).normalize_or_zero()
            });
            let max = if d == THUMB { THUMB_MAX_DEG } else { FINGER_MAX_DEG }.map(f32::to_radians);
            Digit { joints: js, axes, max }
        });
        let thumb_base = joints[DIGIT_JOINTS[THUMB][0]];
        let thumb_out = vertices[tips[THUMB] as usize] - thumb_base;
        let opposition_axis = finger_dir * finger_dir.cross(thumb_out).dot(palm_normal).signum();
        let across = facing_pairs(vertices, &normals, &dominant);
        let capsules = FingerCapsules::new(&joints, vertices, &tips, &segments);
        let mut coarse: Vec<u32> = (0..vertices.len() as u32).step_by(3).collect();
        coarse.extend(&palm);
        coarse.extend(tips);
        coarse.sort_unstable();
        coarse.dedup();
        Ok(Self {
            rig,
            side,
            rest_wrist: joints[0],
            palm_origin,
            finger_dir,
            palm_normal,
            digits,
            opposition_axis,
            pinch: OnceLock::new(),
            openings: OnceLock::new(),
            segments,
            palm,
            sparse: coarse.iter().step_by(3).copied().collect(),
            coarse,
            all: (0..vertices.len() as u32).collect(),
            across,
            capsules,
            shaped,
        })
    }

    /// Whether two fingers of the hand at `pose` pass into each other, or come within
    /// [`GENERATION_MARGIN_M`] of it (see [`FingerCapsules`]): the generator's check, a little
    /// stricter than the report's so that a pose stored as rot6d and posed again in the world
    /// still passes.
    pub fn fingers_collide(&self, pose: &HandPose) -> bool {
        self.capsules.collide(&self.rig.pose_joints(&self.shaped, pose, self.rest_wrist), GENERATION_MARGIN_M)
    }

    /// The rotation taking the rest hand to one whose fingers point along `fingers` with the palm
    /// facing `palm_facing` (both world, unit, orthogonal).
    pub fn orientation(&self, fingers: Vec3, palm_facing: Vec3) -> Mat3 {
        let rest =
            Mat3::from_cols(self.finger_dir, self.palm_normal, self.finger_dir.cross(self.palm_normal));
        let world = Mat3::from_cols(fingers, palm_facing, fingers.cross(palm_facing));
        world * rest.transpose()
    }

    /// The wrist position that puts the palm origin at `point` for orientation `rotation`.
    pub fn wrist_for_palm_at(&self, rotation: Mat3, point: Vec3) -> Vec3 {
        point - rotation * (self.palm_origin - self.rest_wrist)
    }

    /// A pose with global orientation `rotation` and the digits flexed by `flex[d][k]` (radians).
    pub fn pose(&self, rotation: Mat3, flex: &Flex) -> HandPose {
        let mut rotations = [Mat3::IDENTITY; NUM_JOINTS];
        rotations[0] = orthonormal(rotation);
        for (digit, angles) in self.digits.iter().zip(&flex.digits) {
            for k in 0..3 {
                rotations[digit.joints[k]] = Mat3::from_axis_angle(digit.axes[k], angles[k]);
            }
        }
        if flex.opposition != 0.0 {
            let first = self.digits[THUMB].joints[0];
            rotations[first] =
                Mat3::from_axis_angle(self.opposition_axis, flex.opposition) * rotations[first];
        }
        HandPose::from_matrices(rotations).expect("axis-angle rotations are proper rotations")
    }

    /// The flexion of every digit at fraction `f` of its limits.
    pub fn flex_fraction(&self, fingers: f32, thumb: f32) -> Flex {
        Flex {
            digits: std::array::from_fn(|d| {
                let f = if d == THUMB { thumb } else { fingers };
                self.digits[d].max.map(|m| m * f)
            }),
            opposition: 0.0,
        }
    }

    /// The hand's pinch: how far the thumb turns in opposition and how far the thumb and the
    /// index finger flex (fractions of their limits) for their tips to meet in front of the palm,
    /// found once per hand by a grid search over the three (opposition 20–100°, flexions 10–100 %,
    /// in steps of 10° and 10 %) for the least distance between the tips. `None` for a rig whose
    /// tips never come within 1.5 cm.
    pub fn pinch(&self) -> Option<PinchShape> {
        *self.pinch.get_or_init(|| {
            let mut best: Option<(f32, PinchShape)> = None;
            for o in 2..=10 {
                for t in 1..=10 {
                    for i in 1..=10 {
                        let shape = PinchShape {
                            opposition: (10.0 * o as f32).to_radians(),
                            thumb: 0.1 * t as f32,
                            index: 0.1 * i as f32,
                        };
                        let joints = self.pinch_joints(&shape, 1.0);
                        let gap = joints[NUM_JOINTS + THUMB].distance(joints[NUM_JOINTS + INDEX]);
                        if best.as_ref().is_none_or(|(g, _)| gap < *g) {
                            best = Some((gap, shape));
                        }
                    }
                }
            }
            best.filter(|(gap, _)| *gap < 0.015).map(|(_, shape)| shape)
        })
    }

    /// The pinch `shape` closed to `s` (0: thumb opposed but straight, fingers flat; 1: the tips
    /// meet): the thumb and the index finger flex by `s` of the shape's fractions, the other
    /// fingers are tucked in at [`PINCH_TUCK`] of their limits, out of the way (a grasp closes
    /// them onto what they meet).
    pub fn pinch_flex(&self, shape: &PinchShape, s: f32) -> Flex {
        Flex {
            digits: std::array::from_fn(|d| {
                let f = match d {
                    THUMB => shape.thumb * s,
                    INDEX => shape.index * s,
                    _ => PINCH_TUCK,
                };
                self.digits[d].max.map(|m| m * f)
            }),
            opposition: shape.opposition,
        }
    }

    /// The 21 joints of the hand at the identity orientation with its wrist at the origin, in the
    /// pinch `shape` closed to `s`.
    pub fn pinch_joints(&self, shape: &PinchShape, s: f32) -> [Vec3; NUM_OUTPUT_JOINTS] {
        let pose = self.pose(Mat3::IDENTITY, &self.pinch_flex(shape, s));
        self.rig.pose_joints(&self.shaped, &pose, Vec3::ZERO)
    }

    /// The openings of the hand's pinch ([`Self::pinch`]) closed to `s` = 0, 1/16, …, 1
    /// ([`PINCH_OPEN_STEPS`]), most closed first, with their `s`: worked out once per hand, since
    /// every pinch candidate looks among them for the first wide enough. Empty where the hand
    /// has no pinch.
    pub fn pinch_openings(&self) -> &[(f32, PinchOpening)] {
        self.openings.get_or_init(|| {
            let Some(shape) = self.pinch() else { return Vec::new() };
            (0..=PINCH_OPEN_STEPS)
                .rev()
                .map(|k| k as f32 / PINCH_OPEN_STEPS as f32)
                .map(|s| (s, self.pinch_opening(&shape, s)))
                .collect()
        })
    }

    /// The room between the thumb and the index finger of the pinch `shape` closed to `s`, at
    /// the identity orientation with the wrist at the origin: the line from the thumb's tip to
    /// the index's, the direction from the tips back to the wrist square to it, and the gap
    /// between the two digits' skins along that line (their last two segments: a curled finger's
    /// pad and middle joint bulge past its tip), with the point midway across it at the tips.
    pub fn pinch_opening(&self, shape: &PinchShape, s: f32) -> PinchOpening {
        let flex = self.pinch_flex(shape, s);
        let pose = self.pose(Mat3::IDENTITY, &flex);
        let joints = self.rig.pose_joints(&self.shaped, &pose, Vec3::ZERO);
        let (thumb_tip, index_tip) = (joints[NUM_JOINTS + THUMB], joints[NUM_JOINTS + INDEX]);
        let axis = (index_tip - thumb_tip).normalize_or_zero();
        let tips = 0.5 * (thumb_tip + index_tip);
        let to_wrist = (-tips - axis * (-tips).dot(axis)).normalize_or_zero();
        let mut vertices = Vec::new();
        let mut extent = |d: usize, inner: fn(f32, f32) -> f32, start: f32| {
            let mut x = start;
            for k in 1..3 {
                self.vertices(&pose, Vec3::ZERO, &self.segments[d][k], &mut vertices);
                x = vertices.iter().map(|v| v.dot(axis)).fold(x, inner);
            }
            x
        };
        let thumb = extent(THUMB, f32::max, f32::NEG_INFINITY);
        let index = extent(INDEX, f32::min, f32::INFINITY);
        let centre = tips + axis * (0.5 * (thumb + index) - tips.dot(axis));
        PinchOpening { axis, to_wrist, centre, gap: index - thumb }
    }

    /// The posed positions of `ids` (see [`HandRig::pose_vertices`]).
    pub fn vertices(&self, pose: &HandPose, wrist: Vec3, ids: &[u32], out: &mut Vec<Vec3>) {
        self.rig.pose_vertices(&self.shaped, pose, wrist, ids, out);
    }

    /// [`Self::vertices`] through `cache`: a hand's vertices relative to its wrist are its
    /// global orientation applied to those of the same finger pose with the identity orientation
    /// (the pose correctives leave out joint 0), so a hand that holds, or rests, with unchanged
    /// fingers is skinned once and then only turned and moved. Equal to [`Self::vertices`] up to
    /// rounding (about 1e-7 m).
    pub fn vertices_cached(
        &self,
        cache: &mut VertexCache,
        pose: &HandPose,
        wrist: Vec3,
        ids: &[u32],
        out: &mut Vec<Vec3>,
    ) {
        cache.vertices(self.rig, &self.shaped, pose, wrist, ids, out);
    }
}

impl VertexCache {
    /// [`HandRig::pose_vertices`] of `rig` and `shaped` through this cache (see
    /// [`HandKinematics::vertices_cached`]).
    pub fn vertices(
        &mut self,
        rig: &HandRig,
        shaped: &ShapedHand,
        pose: &HandPose,
        wrist: Vec3,
        ids: &[u32],
        out: &mut Vec<Vec3>,
    ) {
        let fingers: [Mat3; NUM_JOINTS - 1] = std::array::from_fn(|j| pose.rotations()[j + 1]);
        if self.fingers != Some(fingers) || self.ids != ids {
            let local = pose.with_global(Mat3::IDENTITY);
            rig.pose_vertices(shaped, &local, Vec3::ZERO, ids, &mut self.local);
            self.fingers = Some(fingers);
            self.ids.clear();
            self.ids.extend_from_slice(ids);
        }
        let global = pose.rotations()[0];
        out.clear();
        out.extend(self.local.iter().map(|&u| global * u + wrist));
    }
}

/// The last finger pose [`HandKinematics::vertices_cached`] skinned, with its vertices at the
/// identity orientation and the origin.
#[derive(Default)]
pub(crate) struct VertexCache {
    fingers: Option<[Mat3; NUM_JOINTS - 1]>,
    ids: Vec<u32>,
    local: Vec<Vec3>,
}

/// For every second vertex, the vertex carried by the same joint that lies most nearly straight
/// behind it along its inward normal (at least 4 mm behind): the hand's thickness there.
fn facing_pairs(vertices: &[Vec3], normals: &[Vec3], dominant: &dyn Fn(usize) -> usize) -> Vec<[u32; 2]> {
    let owner: Vec<usize> = (0..vertices.len()).map(dominant).collect();
    (0..vertices.len())
        .step_by(2)
        .filter_map(|v| {
            let (p, n) = (vertices[v], normals[v]);
            (0..vertices.len())
                .filter(|&u| owner[u] == owner[v])
                .filter_map(|u| {
                    let d = p - vertices[u];
                    let behind = d.dot(n);
                    let lateral = (d - n * behind).length();
                    (behind > 0.004 && lateral < 0.25 * behind).then_some((u, lateral / behind))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(u, _)| [v as u32, u as u32])
        })
        .collect()
}

/// How far two finger capsules may overlap beyond what they do at rest (metres): the rig's
/// skin bulges at the knuckles, and a capsule is only an estimate of a segment's thickness.
const SELF_OVERLAP_M: f32 = 0.0015;
/// How much farther apart the generator keeps finger capsules than the report requires
/// (metres): f32 rounding of a pose stored as rot6d and posed again at its world place moves
/// the bones by about a micrometre, and one hand-frame in 20 000 sequences sat on the line.
const GENERATION_MARGIN_M: f32 = 0.0002;

/// Each finger segment (the bone from its joint to the next joint, or to the fingertip) as a
/// capsule whose radius is the median distance of the segment's vertices from the bone, at rest
/// for the hand's shape. Two segments of different digits collide when their bones come closer
/// than the sum of their radii, less [`SELF_OVERLAP_M`]; where they are closer than that at rest
/// already (fingers side by side in the flat rest pose), closer than at rest, less the same
/// margin. Calibrated on the rest pose, so the rest pose never collides.
#[derive(Clone, Debug)]
pub(crate) struct FingerCapsules {
    radius: [[f32; 3]; 5],
    /// Per pair of segments of different digits (`(d, k)` flattened to `3·d + k`), the least
    /// distance their bones may have.
    min_gap: Vec<(usize, usize, f32)>,
}

impl FingerCapsules {
    fn new(
        rest: &[Vec3; NUM_JOINTS],
        vertices: &[Vec3],
        tips: &[u32; 5],
        segments: &[[Vec<u32>; 3]; 5],
    ) -> Self {
        let mut joints = [Vec3::ZERO; NUM_OUTPUT_JOINTS];
        joints[..NUM_JOINTS].copy_from_slice(rest);
        for (d, &t) in tips.iter().enumerate() {
            joints[NUM_JOINTS + d] = vertices[t as usize];
        }
        let radius = std::array::from_fn(|d| {
            std::array::from_fn(|k| {
                let (a, b) = bone(&joints, d, k);
                let mut r: Vec<f32> = segments[d][k]
                    .iter()
                    .map(|&v| point_segment_distance(vertices[v as usize], a, b))
                    .collect();
                r.sort_by(f32::total_cmp);
                r.get(r.len() / 2).copied().unwrap_or(0.0)
            })
        });
        let mut capsules = Self { radius, min_gap: Vec::new() };
        for i in 0..15 {
            for j in i + 1..15 {
                let ((di, ki), (dj, kj)) = ((i / 3, i % 3), (j / 3, j % 3));
                if di == dj {
                    continue;
                }
                let touching = capsules.radius[di][ki] + capsules.radius[dj][kj];
                let at_rest = capsules.distance(&joints, (di, ki), (dj, kj));
                capsules.min_gap.push((i, j, touching.min(at_rest) - SELF_OVERLAP_M));
            }
        }
        capsules
    }

    fn distance(
        &self,
        joints: &[Vec3; NUM_OUTPUT_JOINTS],
        (di, ki): (usize, usize),
        (dj, kj): (usize, usize),
    ) -> f32 {
        let (a, b) = bone(joints, di, ki);
        let (c, d) = bone(joints, dj, kj);
        segment_distance(a, b, c, d)
    }

    /// Whether the pair `(i, j, gap)` of [`Self::min_gap`] comes within `margin` of passing
    /// into each other.
    fn too_close(
        &self,
        joints: &[Vec3; NUM_OUTPUT_JOINTS],
        &(i, j, gap): &(usize, usize, f32),
        margin: f32,
    ) -> bool {
        self.distance(joints, (i / 3, i % 3), (j / 3, j % 3)) < gap + margin
    }

    /// Whether segment `k` of digit `d` passes into a segment of another digit (with the
    /// generator's margin, as [`HandKinematics::fingers_collide`]).
    pub fn segment_collides(&self, joints: &[Vec3; NUM_OUTPUT_JOINTS], d: usize, k: usize) -> bool {
        let i = 3 * d + k;
        self.min_gap
            .iter()
            .filter(|&&(a, b, _)| a == i || b == i)
            .any(|pair| self.too_close(joints, pair, GENERATION_MARGIN_M))
    }

    /// Whether two fingers of a hand with posed `joints` (the rig's 21) pass into each other, or
    /// come within `margin` (metres) of it.
    pub fn collide(&self, joints: &[Vec3; NUM_OUTPUT_JOINTS], margin: f32) -> bool {
        self.min_gap.iter().any(|pair| self.too_close(joints, pair, margin))
    }
}

/// The bone of segment `k` of digit `d` among the 21 joints: from its joint to the next one, or
/// to the fingertip.
fn bone(joints: &[Vec3; NUM_OUTPUT_JOINTS], d: usize, k: usize) -> (Vec3, Vec3) {
    let js = DIGIT_JOINTS[d];
    let end = if k < 2 { js[k + 1] } else { NUM_JOINTS + d };
    (joints[js[k]], joints[end])
}

fn point_segment_distance(p: Vec3, a: Vec3, b: Vec3) -> f32 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_squared().max(1e-12)).clamp(0.0, 1.0);
    p.distance(a + ab * t)
}

/// The least distance between the segments `ab` and `cd` (Ericson, Real-Time Collision
/// Detection, 5.1.9).
pub(crate) fn segment_distance(a: Vec3, b: Vec3, c: Vec3, d: Vec3) -> f32 {
    let (u, v, w) = (b - a, d - c, a - c);
    let (uu, uv, vv, uw, vw) = (u.dot(u), u.dot(v), v.dot(v), u.dot(w), v.dot(w));
    let eps = 1e-12;
    let (s, t) = if uu <= eps && vv <= eps {
        (0.0, 0.0)
    } else if uu <= eps {
        (0.0, (vw / vv).clamp(0.0, 1.0))
    } else if vv <= eps {
        ((-uw / uu).clamp(0.0, 1.0), 0.0)
    } else {
        let denom = uu * vv - uv * uv;
        let mut s = if denom > eps { ((uv * vw - vv * uw) / denom).clamp(0.0, 1.0) } else { 0.0 };
        let mut t = (uv * s + vw) / vv;
        if t < 0.0 {
            t = 0.0;
            s = (-uw / uu).clamp(0.0, 1.0);
        } else if t > 1.0 {
            t = 1.0;
            s = ((uv - uw) / uu).clamp(0.0, 1.0);
        }
        (s, t)
    };
    (a + u * s).distance(c + v * t)
}

/// Where a hand's thumb and index tips meet: the thumb's opposition (radians) and the thumb's and
/// index finger's flexion as fractions of their limits ([`HandKinematics::pinch`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PinchShape {
    pub opposition: f32,
    pub thumb: f32,
    pub index: f32,
}

/// The room between a pinch's thumb and index finger ([`HandKinematics::pinch_opening`]), hand
/// frame (identity orientation, wrist at the origin).
#[derive(Clone, Copy, Debug)]
pub(crate) struct PinchOpening {
    /// From the thumb's tip towards the index's.
    pub axis: Vec3,
    /// From the tips back towards the wrist, square to `axis`.
    pub to_wrist: Vec3,
    /// Midway across the gap, level with the tips.
    pub centre: Vec3,
    /// The gap between the two digits' skins along `axis` (metres; negative where they overlap).
    pub gap: f32,
}

/// A hand's finger pose for the generator: flexion angles (radians) per digit and joint
/// ([`DIGIT_JOINTS`] order, indexed as `flex[d][k]`), and the thumb's opposition (radians): a
/// turn of its first joint about the palm's long axis that brings it round in front of the palm,
/// facing the fingers, before its flexion (0 in whole-hand grasps; a pinch needs it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Flex {
    pub digits: [[f32; 3]; 5],
    pub opposition: f32,
}

impl Flex {
    /// The flat hand: every joint straight, the thumb not opposed.
    pub const ZERO: Flex = Flex { digits: [[0.0; 3]; 5], opposition: 0.0 };

    /// `self` blended towards `other` by `s`, every angle alike.
    pub fn mix(&self, other: &Flex, s: f32) -> Flex {
        Flex {
            digits: std::array::from_fn(|d| {
                std::array::from_fn(|k| self.digits[d][k] + (other.digits[d][k] - self.digits[d][k]) * s)
            }),
            opposition: self.opposition + (other.opposition - self.opposition) * s,
        }
    }
}

impl std::ops::Index<usize> for Flex {
    type Output = [f32; 3];
    fn index(&self, d: usize) -> &[f32; 3] {
        &self.digits[d]
    }
}

impl std::ops::IndexMut<usize> for Flex {
    fn index_mut(&mut self, d: usize) -> &mut [f32; 3] {
        &mut self.digits[d]
    }
}

/// `m` re-orthonormalised (Gram–Schmidt on its first two columns), for rotations built by products.
pub(crate) fn orthonormal(m: Mat3) -> Mat3 {
    Mat3::from_quat(Quat::from_mat3(&m).normalize())
}

#[cfg(test)]
mod tests {
    use glam::{Mat3, Vec3};

    use super::{segment_distance, HandKinematics, DIGIT_JOINTS, INDEX, THUMB};
    use crate::hand::{HandModel, HandPose, NUM_JOINTS};

    fn model() -> HandModel {
        HandModel::load(crate::weights::hand_rig_path(None, None)).unwrap()
    }

    #[test]
    fn segment_distance_covers_crossing_parallel_and_end_cases() {
        let d = |a: [f32; 3], b: [f32; 3], c: [f32; 3], e: [f32; 3]| {
            segment_distance(Vec3::from(a), Vec3::from(b), Vec3::from(c), Vec3::from(e))
        };
        assert!((d([-1., 0., 0.], [1., 0., 0.], [0., -1., 0.5], [0., 1., 0.5]) - 0.5).abs() < 1e-6);
        assert!((d([0., 0., 0.], [1., 0., 0.], [0., 0.3, 0.], [1., 0.3, 0.]) - 0.3).abs() < 1e-6);
        assert!((d([0., 0., 0.], [1., 0., 0.], [2., 0., 0.], [3., 0., 0.]) - 1.0).abs() < 1e-6);
        assert!((d([0., 0., 0.], [0., 0., 0.], [0., 2., 0.], [0., 2., 0.]) - 2.0).abs() < 1e-6);
    }

    /// The thumb's opposition lets its tip meet the index tip: without it, no flexion of the two
    /// brings the tips within 2 cm (they pass each other); with the pinch shape found for each
    /// hand and shape, they come within 1.5 cm, and the room between the two digits narrows
    /// steadily as the pinch closes, from wide enough for a 4 cm cap.
    #[test]
    fn an_opposed_thumb_meets_the_index_finger_in_a_pinch() {
        let model = model();
        for rig in [model.right(), model.left()] {
            for betas in [[0.0; 10], [1.5, -1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]] {
                let kin = HandKinematics::shaped(rig, &betas).unwrap();
                let tips = |flex: &super::Flex| {
                    let j = kin.rig.pose_joints(&kin.shaped, &kin.pose(Mat3::IDENTITY, flex), Vec3::ZERO);
                    j[NUM_JOINTS + THUMB].distance(j[NUM_JOINTS + INDEX])
                };
                let mut unopposed = f32::INFINITY;
                for t in 0..=10 {
                    for i in 0..=10 {
                        let mut flex = kin.flex_fraction(0.1 * i as f32, 0.1 * t as f32);
                        flex.opposition = 0.0;
                        unopposed = unopposed.min(tips(&flex));
                    }
                }
                assert!(unopposed > 0.02, "the flexion-only thumb reaches {unopposed} m from the index tip");
                let shape = kin.pinch().expect("the shipped rig pinches");
                assert!(shape.opposition > 0.0);
                assert!(tips(&kin.pinch_flex(&shape, 1.0)) < 0.015);
                let gaps: Vec<f32> = (0..=8).map(|k| kin.pinch_opening(&shape, k as f32 / 8.0).gap).collect();
                assert!(gaps[0] > 0.05, "open pinch {gaps:?}");
                assert!(gaps.windows(2).all(|w| w[1] < w[0]), "{gaps:?}");
                // Opposition brings the thumb in front of the palm.
                let thumb_tip = |opposition: f32| {
                    let flex = super::Flex { opposition, ..super::Flex::ZERO };
                    let j = kin.rig.pose_joints(&kin.shaped, &kin.pose(Mat3::IDENTITY, &flex), Vec3::ZERO);
                    (j[NUM_JOINTS + THUMB] - kin.palm_origin).dot(kin.palm_normal)
                };
                assert!(thumb_tip(shape.opposition) > thumb_tip(0.0) + 0.02);
            }
        }
    }

    /// The rest pose, open and half-closed hands are clear; a thumb flexed through the curled
    /// index finger, and an index finger swung sideways across the middle finger, collide.
    #[test]
    fn fingers_passing_into_each_other_are_found() {
        let model = model();
        for rig in [model.right(), model.left()] {
            let kin =
                HandKinematics::shaped(rig, &[1.5, -1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
            let clear = |flex| !kin.fingers_collide(&kin.pose(Mat3::IDENTITY, &flex));
            assert!(clear(kin.flex_fraction(0.0, 0.0)));
            assert!(clear(kin.flex_fraction(0.4, 0.3)));
            assert!(clear(kin.flex_fraction(1.0, 0.0)), "a fist with the thumb out");
            // Fingers curled, thumb at its limits: the thumb tip goes into the index finger.
            assert!(!clear(kin.flex_fraction(1.0, 1.0)), "the thumb passes through the curled index");
            // The index finger swung 35° about the palm normal towards the middle finger.
            let mut rotations = [Mat3::IDENTITY; NUM_JOINTS];
            let towards_middle = if rig.side() == crate::hand::Side::Right { 1.0 } else { -1.0 };
            rotations[DIGIT_JOINTS[0][0]] =
                Mat3::from_axis_angle(kin.palm_normal, towards_middle * 35f32.to_radians());
            let pose = HandPose::from_matrices(rotations).unwrap();
            assert!(kin.fingers_collide(&pose), "the index swung across the middle finger");
        }
    }
}
