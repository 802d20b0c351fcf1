//! A generated [`Motion`] in glTF: the object (base and moving part, keyframed per frame) and
//! each present hand as a skinned mesh on its 16-joint skeleton, all at the motion's fps
//! (DESIGN.md §7).

use super::glb::GlbScene;
use super::hand::{add_hand, HandExport};
use super::object::add_object;
use crate::error::{Error, Result};
use crate::hand::{HandModel, Side};
use crate::object::ArticulatedObject;
use crate::pipeline::Motion;

/// Colour of the left hand (linear RGBA).
pub const LEFT_HAND_COLOR: [f32; 4] = [0.86, 0.62, 0.5, 1.0];
/// Colour of the right hand (linear RGBA).
pub const RIGHT_HAND_COLOR: [f32; 4] = [0.78, 0.52, 0.42, 1.0];

/// Adds `motion` to `scene`: `object` (which must be the motion's, by name) posed by its object
/// track, and the hands through `hands`'s rig of each side (`left_hand`, `right_hand`). The
/// scene's extras get the instruction (`text`) and the object's name (`object`).
pub fn add_motion(
    scene: &mut GlbScene,
    motion: &Motion,
    object: &ArticulatedObject,
    hands: &HandModel,
) -> Result<()> {
    if object.name() != motion.object.name {
        return Err(Error::invalid(
            "motion export",
            format!("the motion is of '{}' but the object given is '{}'", motion.object.name, object.name()),
        ));
    }
    add_object(scene, object, &motion.object_states, motion.fps)?;
    scene.extras.insert("text".into(), motion.text.clone().into());
    scene.extras.insert("object".into(), motion.object.name.clone().into());
    for (side, name, color) in
        [(Side::Left, "left_hand", LEFT_HAND_COLOR), (Side::Right, "right_hand", RIGHT_HAND_COLOR)]
    {
        if let Some(hand) = motion.hand(side) {
            let export = HandExport {
                name,
                rig: hands.rig(side),
                betas: hand.betas,
                poses: &hand.poses,
                wrists_m: &hand.wrist_m,
                color,
            };
            add_hand(scene, &export, motion.fps)?;
        }
    }
    Ok(())
}

/// `motion` as a `.glb` file's bytes (see [`add_motion`]).
pub fn motion_glb(motion: &Motion, object: &ArticulatedObject, hands: &HandModel) -> Result<Vec<u8>> {
    let mut scene = GlbScene::default();
    add_motion(&mut scene, motion, object, hands)?;
    scene.to_glb()
}
