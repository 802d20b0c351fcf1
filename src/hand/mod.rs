//! The hand layer (DESIGN.md §6): MANO's model — shape blend shapes, joint regressor, pose
//! correctives, forward kinematics, linear blend skinning and fingertip vertices — for any rig in
//! the project's hand format `duethoi.hand/1` (`docs/formats.md`).
//!
//! - [`HandRig`] holds one rig's arrays ([`HandRigParts`]), validated; it loads from and saves to
//!   the hand format and runs the CPU forward for one hand ([`HandRig::forward`]).
//! - [`HandModel`] holds the canonical right rig and its mirror image, the left rig. Batched
//!   forwards ([`HandModel::forward`], [`GpuHandModel::forward`]) run every hand through the right
//!   rig, mirroring the inputs and outputs of left hands (DESIGN.md §3).
//! - [`GpuHandModel`] uploads a model's rig once and runs forward kinematics, pose correctives and
//!   skinning in `shaders/skinning.wgsl` over frames × hands.
//! - [`procedural`] builds the project's own open right-hand rig, the shipped
//!   `weights/hand/duethoi_right.safetensors`.
//!
//! Conventions (DESIGN.md §3): metres and radians; 16 joints in MANO order and tree
//! ([`MANO_PARENTS`]), global orient first; 21 output joints = those 16 then the fingertip
//! vertices in the order index, middle, pinky, ring, thumb. A hand's state is `T`, the world
//! position of the wrist joint 0 (not MANO's `transl`: for MANO data `T = transl + J₀(β)`), and
//! `P`, 16 joint rotations relative to the parent joint (joint 0: relative to the world).

mod format;
mod forward;
mod gpu;
pub mod ops;
pub mod procedural;
mod rig;

pub use format::{HandConfig, HAND_FORMAT, TRANSLATION_CONVENTION};
pub use forward::{HandBatch, HandOutput, HandPose, HandTrack, PosedHand, ShapedHand};
pub use gpu::{GpuHandModel, GpuHandOutput, GpuHandShapes};
pub use ops::{HandOps, HandTensors};
pub use rig::{HandModel, HandRig, HandRigParts, PosePca, Side};

/// Joints of the rig, in MANO order: 0 wrist, 1–3 index, 4–6 middle, 7–9 pinky, 10–12 ring,
/// 13–15 thumb.
pub const NUM_JOINTS: usize = 16;

/// Fingertip vertices, in the order index, middle, pinky, ring, thumb.
pub const NUM_TIPS: usize = 5;

/// Joints a forward returns: the 16 rig joints, then the 5 fingertips.
pub const NUM_OUTPUT_JOINTS: usize = NUM_JOINTS + NUM_TIPS;

/// Shape coefficients β.
pub const NUM_BETAS: usize = 10;

/// Pose-corrective features: `(R_j − I)` row-major for joints 1..15, 9 each.
pub const NUM_POSE_FEATURES: usize = 9 * (NUM_JOINTS - 1);

/// Numbers in a rot6d hand pose `P`: 6 per joint, joint 0 (global orient) first.
pub const POSE_ROT6D_LEN: usize = 6 * NUM_JOINTS;

/// Axis-angle numbers of the 15 finger joints (joints 1..15), the space of MANO's pose PCA.
pub const FINGER_AXIS_ANGLE_LEN: usize = 3 * (NUM_JOINTS - 1);

/// The parent of each joint in MANO's kinematic tree (−1 for the wrist).
pub const MANO_PARENTS: [i32; NUM_JOINTS] = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14];

/// The parent of joint `j ≥ 1`, as an index.
fn parent(j: usize) -> usize {
    MANO_PARENTS[j] as usize
}
