//! Pictures of scripted frames for the quality report's contact sheet: the object at its state
//! and the hands as posed, drawn by [`crate::render::scene`].

use glam::Vec3;

use crate::error::Result;
use crate::hand::{HandModel, HandPose, Side, NUM_BETAS};
use crate::object::{ArticulatedObject, ObjectState};
use crate::render::scene::{self, SceneHand};
use crate::render::Image;

/// One hand to draw: its side, shape, pose and wrist position (world).
pub(crate) struct DrawnHand {
    pub side: Side,
    pub betas: [f32; NUM_BETAS],
    pub pose: HandPose,
    pub wrist: Vec3,
}

/// The object at `state` with `hands`, seen from the person's side and above, `width × height`.
pub(crate) fn render_frame(
    object: &ArticulatedObject,
    state: &ObjectState,
    hands: &[DrawnHand],
    model: &HandModel,
    width: u32,
    height: u32,
) -> Result<Image> {
    let hands: Vec<SceneHand<'_>> = hands
        .iter()
        .map(|h| SceneHand { side: h.side, betas: &h.betas, pose: &h.pose, wrist: h.wrist })
        .collect();
    scene::render_frame(object, state, &hands, model, width, height)
}
