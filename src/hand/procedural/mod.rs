//! The project's own open right-hand rig, built procedurally (MANO's files cannot ship): MANO's
//! 16 joints, tree and conventions on a mesh of its own, in the hand format (`docs/formats.md`).
//! `weights/hand/duethoi_right.safetensors` is [`procedural_right_rig`] saved with
//! [`crate::hand::HandRig::save`] (`duethoi hand-rig`); `weights/hand/README.md` says how it is
//! made and what it holds.
//!
//! Frame: MANO's canonical right-hand frame, metres: the flat hand with the back of the hand up
//! (+Y, palm facing −Y), fingers along −X, the thumb on the +Z side, the wrist joint at the
//! origin (the forward places it at `T`).
//!
//! - `surface`: one closed genus-0 mesh, palm loft + finger tubes + thumb tube;
//! - `skinning`: skin weights blended across every joint, and the joint regressor;
//! - `correctives`: pose correctives fitted to dual-quaternion skinning;
//! - shape directions: the ten [`ShapeDirection`]s, each the mesh's change for a change of the
//!   hand's measurements (the central difference over ±1 unit, so β = ±1 is exact up to the
//!   curvature of the measurements' effect);
//! - [`RigPose`] and [`rig_contact_sheet`]: named poses and a picture, to look at the rig.
//!
//! Everything is deterministic: no randomness, `f64` in a fixed order with IEEE basic operations
//! and `sqrt` only (see `portable_math`), so the file is the same bytes wherever it is rebuilt.

mod correctives;
mod params;
mod picture;
mod portable_math;
mod poses;
mod skinning;
mod surface;

pub use params::ShapeDirection;
pub use picture::rig_contact_sheet;
pub use poses::RigPose;

use glam::DVec3;

use self::params::HandParams;
use self::surface::HandSurface;
use super::rig::{HandRig, HandRigParts, Side};
use super::{NUM_BETAS, NUM_JOINTS};
use crate::error::Result;

/// The rig's name in its config.
pub const PROCEDURAL_RIG_NAME: &str = "duethoi-procedural-right-v1";

/// Where the rig comes from and its licence, as its config says.
pub const PROCEDURAL_RIG_SOURCE: &str =
    "duethoi procedural hand (src/hand/procedural, `duethoi hand-rig`); MIT OR Apache-2.0, like the crate";

/// The procedural adult right hand as a rig: template, 10 shape directions, pose correctives,
/// joint regressor, skin weights (at most 4 joints per vertex), faces and fingertip vertices (the
/// apex of each digit's cap, in the order index, middle, pinky, ring, thumb). No pose PCA.
pub fn procedural_right_rig() -> Result<HandRig> {
    let params = HandParams::adult();
    let thumb_turn = HandSurface::best_thumb_turn(&params);
    let surface = HandSurface::build(&params, thumb_turn);
    let v_count = surface.positions.len();

    let mut shapedirs = vec![0.0f32; v_count * 3 * NUM_BETAS];
    for direction in ShapeDirection::ALL {
        let plus = HandSurface::build(&params.shaped(direction, 1.0), thumb_turn).positions;
        let minus = HandSurface::build(&params.shaped(direction, -1.0), thumb_turn).positions;
        for (v, (p, m)) in plus.iter().zip(&minus).enumerate() {
            let d = (*p - *m) * 0.5;
            for (c, x) in d.to_array().iter().enumerate() {
                shapedirs[(v * 3 + c) * NUM_BETAS + direction.beta_index()] = *x as f32;
            }
        }
    }
    let weights = skinning::skin_weights(&surface, &params);
    let regressor = skinning::joint_regressor(&surface, &params)?;
    let posedirs = correctives::pose_correctives(&surface.positions, &weights, &params)?;

    HandRig::new(HandRigParts {
        side: Side::Right,
        name: PROCEDURAL_RIG_NAME.to_owned(),
        source: PROCEDURAL_RIG_SOURCE.to_owned(),
        v_template: surface.positions.iter().map(|p: &DVec3| p.as_vec3()).collect(),
        shapedirs,
        posedirs: posedirs.iter().map(|&x| x as f32).collect(),
        j_regressor: regressor.iter().flatten().map(|&x| x as f32).collect(),
        weights: weights.iter().flat_map(|row: &[f64; NUM_JOINTS]| row.map(|x| x as f32)).collect(),
        faces: surface.faces,
        tip_vertex_ids: surface.tips,
        pose_pca: None,
    })
}
