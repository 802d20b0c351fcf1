//! Pictures of hand–object frames: an articulated object at a state and posed hands over a table
//! top, seen from the person's side and above. The synthetic data report and `duethoi preview`
//! draw their frames with it.

use glam::{Affine3A, Vec3};

use crate::error::Result;
use crate::geometry::{shapes, TriMesh};
use crate::hand::{HandModel, HandPose, Side, NUM_BETAS};
use crate::object::{ArticulatedObject, ObjectState, PartId};

use super::{render, Camera, Image, RenderMesh};

/// Skin colours of the left and right hands (linear RGB), told apart on purpose.
const SKIN: [[f32; 3]; 2] = [[0.86, 0.62, 0.50], [0.70, 0.48, 0.38]];
/// Base and moving part colours.
const PARTS: [[f32; 3]; 2] = [[0.55, 0.62, 0.72], [0.85, 0.72, 0.35]];
/// The table top, a thin slab under the scene.
const TABLE: [f32; 3] = [0.80, 0.80, 0.78];
/// Camera azimuth (about +Y, from +Z towards +X) and elevation, degrees.
const VIEW_DEG: (f32, f32) = (20.0, 35.0);
/// The smallest extent (metres) a view frames, so a small object is not blown up.
const MIN_REACH_M: f32 = 0.2;

/// One hand to draw: its side, shape, pose and wrist position (world).
#[derive(Clone, Copy, Debug)]
pub struct SceneHand<'a> {
    pub side: Side,
    pub betas: &'a [f32; NUM_BETAS],
    pub pose: &'a HandPose,
    pub wrist: Vec3,
}

/// The meshes of one frame, each with its colour: the object's parts posed at `state`, then the
/// hands.
pub fn frame_meshes(
    object: &ArticulatedObject,
    state: &ObjectState,
    hands: &[SceneHand<'_>],
    model: &HandModel,
) -> Result<Vec<(TriMesh, [f32; 3])>> {
    let mut meshes: Vec<(TriMesh, [f32; 3])> = object
        .posed_meshes(state)
        .into_iter()
        .map(|(id, mesh)| (mesh, PARTS[usize::from(id == PartId::Moving)]))
        .collect();
    for hand in hands {
        let rig = model.rig(hand.side);
        let posed = rig.forward(hand.betas, hand.pose, hand.wrist)?;
        let colour = SKIN[usize::from(hand.side == Side::Right)];
        meshes.push((TriMesh::new("posed hand", posed.vertices_m, rig.faces().to_vec())?, colour));
    }
    Ok(meshes)
}

/// The box `[lo, hi]` around `meshes`.
pub fn bounds(meshes: &[(TriMesh, [f32; 3])]) -> (Vec3, Vec3) {
    meshes.iter().fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), (m, _)| {
        let (a, b) = m.bounds();
        (lo.min(a), hi.max(b))
    })
}

/// Renders `meshes` over a table top, `width × height`, with the camera framing the box
/// `[lo, hi]` (pass one box for every frame of a motion so that the view holds still).
pub fn render_meshes(
    meshes: &[(TriMesh, [f32; 3])],
    lo: Vec3,
    hi: Vec3,
    width: u32,
    height: u32,
) -> Result<Image> {
    let centre = (lo + hi) * 0.5;
    let reach = (hi - lo).max_element().max(MIN_REACH_M);
    let table = shapes::cuboid(Vec3::new(reach * 1.6, 0.004, reach * 1.6))?
        .transformed(&Affine3A::from_translation(Vec3::new(centre.x, -0.002, centre.z)));
    let table = (table, TABLE);
    let camera = Camera::framing(lo, hi, VIEW_DEG.0.to_radians(), VIEW_DEG.1.to_radians());
    let drawn: Vec<RenderMesh<'_>> = meshes
        .iter()
        .chain(std::iter::once(&table))
        .map(|(mesh, color)| RenderMesh { mesh, color: *color })
        .collect();
    Ok(render(&drawn, &camera, width, height))
}

/// One frame framed on itself: [`frame_meshes`], then [`render_meshes`] around their bounds.
pub fn render_frame(
    object: &ArticulatedObject,
    state: &ObjectState,
    hands: &[SceneHand<'_>],
    model: &HandModel,
    width: u32,
    height: u32,
) -> Result<Image> {
    let meshes = frame_meshes(object, state, hands, model)?;
    let (lo, hi) = bounds(&meshes);
    render_meshes(&meshes, lo, hi, width, height)
}
