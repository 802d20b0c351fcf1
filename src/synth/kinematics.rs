//! What the generator needs to know about a hand rig to pose it by hand: the palm frame, each
//! digit's flexion axes and limits, and which vertices belong to which finger segment. Everything
//! is derived from the rig's own rest pose, so any rig in the hand format (the shipped procedural
//! rig or a converted MANO rig) works.

use glam::{Mat3, Quat, Vec3};

use crate::error::{Error, Result};
use crate::hand::{HandPose, HandRig, ShapedHand, Side, NUM_BETAS, NUM_JOINTS};

/// The digits in MANO order (index, middle, pinky, ring, thumb): their three joints.
pub(crate) const DIGIT_JOINTS: [[usize; 3]; 5] =
    [[1, 2, 3], [4, 5, 6], [7, 8, 9], [10, 11, 12], [13, 14, 15]];

/// The thumb's index in [`DIGIT_JOINTS`].
pub(crate) const THUMB: usize = 4;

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
    /// Per digit, per segment (the bone after each joint): the vertices the segment carries.
    pub segments: [[Vec<u32>; 3]; 5],
    /// Vertices on the inner side of the palm (carried by the wrist joint).
    pub palm: Vec<u32>,
    /// Every third vertex plus the palm and fingertip vertices: the collision proxy for
    /// trajectory checks.
    pub coarse: Vec<u32>,
    /// Every vertex.
    pub all: Vec<u32>,
    /// Pairs of vertices facing each other across the hand (a vertex and the one straight
    /// behind it along its inward normal, carried by the same joint): the midpoint of a pair
    /// lies inside the hand, so a thin part between the two skins is found though neither
    /// vertex is inside it (see [`super::scene::Posed::hand_depth`]).
    pub across: Vec<[u32; 2]>,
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
        let across = facing_pairs(vertices, &normals, &dominant);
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
            segments,
            palm,
            coarse,
            all: (0..vertices.len() as u32).collect(),
            across,
            shaped,
        })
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
        for (digit, angles) in self.digits.iter().zip(flex) {
            for k in 0..3 {
                rotations[digit.joints[k]] = Mat3::from_axis_angle(digit.axes[k], angles[k]);
            }
        }
        HandPose::from_matrices(rotations).expect("axis-angle rotations are proper rotations")
    }

    /// The flexion of every digit at fraction `f` of its limits.
    pub fn flex_fraction(&self, fingers: f32, thumb: f32) -> Flex {
        std::array::from_fn(|d| {
            let f = if d == THUMB { thumb } else { fingers };
            self.digits[d].max.map(|m| m * f)
        })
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

/// Flexion angles (radians) per digit and joint, [`DIGIT_JOINTS`] order.
pub(crate) type Flex = [[f32; 3]; 5];

/// `m` re-orthonormalised (Gram–Schmidt on its first two columns), for rotations built by products.
pub(crate) fn orthonormal(m: Mat3) -> Mat3 {
    Mat3::from_quat(Quat::from_mat3(&m).normalize())
}
