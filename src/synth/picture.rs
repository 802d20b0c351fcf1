//! Pictures of scripted frames: the object at its state and the hands as posed, for the quality
//! report's contact sheet.

use glam::Vec3;

use crate::error::Result;
use crate::geometry::TriMesh;
use crate::hand::{HandModel, HandPose, Side, NUM_BETAS};
use crate::object::{ArticulatedObject, ObjectState, PartId};
use crate::render::{render, Camera, Image, RenderMesh};

/// Skin colours of the left and right hands (linear RGB), told apart on purpose.
const SKIN: [[f32; 3]; 2] = [[0.86, 0.62, 0.50], [0.70, 0.48, 0.38]];
/// Base and moving part colours.
const PARTS: [[f32; 3]; 2] = [[0.55, 0.62, 0.72], [0.85, 0.72, 0.35]];
/// The table top, a thin slab under the scene.
const TABLE: [f32; 3] = [0.80, 0.80, 0.78];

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
    let mut meshes: Vec<(TriMesh, [f32; 3])> = object
        .posed_meshes(state)
        .into_iter()
        .map(|(id, mesh)| (mesh, PARTS[usize::from(id == PartId::Moving)]))
        .collect();
    for hand in hands {
        let rig = model.rig(hand.side);
        let posed = rig.forward(&hand.betas, &hand.pose, hand.wrist)?;
        let colour = SKIN[usize::from(hand.side == Side::Right)];
        meshes.push((TriMesh::new("posed hand", posed.vertices_m, rig.faces().to_vec())?, colour));
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for (mesh, _) in &meshes {
        let (a, b) = mesh.bounds();
        lo = lo.min(a);
        hi = hi.max(b);
    }
    let centre = (lo + hi) * 0.5;
    let reach = (hi - lo).max_element().max(0.2);
    let table = crate::geometry::shapes::cuboid(Vec3::new(reach * 1.6, 0.004, reach * 1.6))?
        .transformed(&glam::Affine3A::from_translation(Vec3::new(centre.x, -0.002, centre.z)));
    meshes.push((table, TABLE));
    let camera = Camera::framing(lo, hi, 20f32.to_radians(), 35f32.to_radians());
    let drawn: Vec<RenderMesh<'_>> =
        meshes.iter().map(|(mesh, color)| RenderMesh { mesh, color: *color }).collect();
    Ok(render(&drawn, &camera, width, height))
}
