//! A contact sheet of a hand model: the look of a rig at a glance.

use glam::Vec3;

use super::poses::RigPose;
use crate::error::Result;
use crate::geometry::TriMesh;
use crate::hand::{HandModel, HandPose, Side, NUM_BETAS};
use crate::render::{contact_sheet, render, Camera, Image, RenderMesh};

/// Width and height of one tile, pixels.
const TILE: (u32, u32) = (360, 300);
/// Skin colour (linear RGB).
const SKIN: [f32; 3] = [0.86, 0.62, 0.50];

/// Six views of `model` at β = 0, three to a row: the rest pose from the back of the hand and
/// from the palm, the fist, the pointing hand and the spread hand (right hand), and the left hand
/// pointing. The poses are [`RigPose`]s, made for the procedural rig.
pub fn rig_contact_sheet(model: &HandModel) -> Result<Image> {
    let views: [(&str, Side, RigPose, f32, f32); 6] = [
        ("rest, back of the hand", Side::Right, RigPose::Rest, 0.0, 75.0),
        ("rest, palm", Side::Right, RigPose::Rest, 0.0, -75.0),
        ("fist", Side::Right, RigPose::Fist, 25.0, -55.0),
        ("point", Side::Right, RigPose::Point, 35.0, 35.0),
        ("spread", Side::Right, RigPose::Spread, 0.0, 75.0),
        ("left hand, point", Side::Left, RigPose::Point, -35.0, 35.0),
    ];
    let tiles = views
        .iter()
        .map(|&(label, side, pose, azimuth_deg, elevation_deg)| {
            let mesh = posed_mesh(model, side, &pose.hand_pose())?;
            let (lo, hi) = mesh.bounds();
            let camera = Camera::framing(lo, hi, azimuth_deg.to_radians(), elevation_deg.to_radians());
            let image = render(&[RenderMesh { mesh: &mesh, color: SKIN }], &camera, TILE.0, TILE.1);
            Ok((image, label.to_owned()))
        })
        .collect::<Result<Vec<_>>>()?;
    contact_sheet(&tiles, 3)
}

/// The mesh of `side`'s hand in `pose` (given for the right hand; a left hand takes its mirror
/// image) with the wrist joint at the origin.
fn posed_mesh(model: &HandModel, side: Side, pose: &HandPose) -> Result<TriMesh> {
    let rig = model.rig(side);
    let pose = match side {
        Side::Right => *pose,
        Side::Left => pose.mirrored(),
    };
    let hand = rig.forward(&[0.0; NUM_BETAS], &pose, Vec3::ZERO)?;
    TriMesh::new("posed hand", hand.vertices_m, rig.faces().to_vec())
}
