//! Articulated objects in glTF: a node for the base part and, as its child, a node for the moving
//! part, posed about the joint (DESIGN.md §7). Part meshes stay in the object's own frame; the
//! base node carries the object's placement per frame and the moving node the joint transform.

use glam::{Affine3A, Quat, Vec3};

use super::glb::{AnimationChannel, GlbScene, MeshData, NodeData};
use crate::error::{Error, Result};
use crate::object::{ArticulatedObject, ObjectState, PartId};

/// Colours of the base and the moving part (linear RGBA).
pub const BASE_COLOR: [f32; 4] = [0.55, 0.6, 0.68, 1.0];
pub const MOVING_COLOR: [f32; 4] = [0.85, 0.55, 0.3, 1.0];

/// Where two faces of a part meet at more than this angle, the exported mesh splits its vertices
/// so that each side shades flat; below it, normals are shared and the surface shades smooth.
/// Blender's auto smooth default; the built-in curved surfaces bend less than this per edge.
pub const CREASE_ANGLE_RAD: f32 = 30.0 * std::f32::consts::PI / 180.0;

fn rigid(t: &Affine3A) -> (Vec3, Quat) {
    let (_, rotation, translation) = t.to_scale_rotation_translation();
    (translation, rotation.normalize())
}

/// Adds `object` to `scene`, posed by `states[0]`, its part meshes split at edges sharper than
/// [`CREASE_ANGLE_RAD`]; with more than one state, also its keyframes
/// (base placement and joint motion) at `fps`. Returns the base node's index.
pub fn add_object(
    scene: &mut GlbScene,
    object: &ArticulatedObject,
    states: &[ObjectState],
    fps: f32,
) -> Result<usize> {
    let Some(first) = states.first() else {
        return Err(Error::invalid(
            "object export",
            format!("{}: no object states to export", object.name()),
        ));
    };
    let mut nodes = Vec::new();
    for (id, part) in object.parts() {
        let mesh = part.mesh().split_at_creases(CREASE_ANGLE_RAD);
        scene.meshes.push(MeshData {
            name: format!("{}_{}", object.name(), id.name()),
            positions: mesh.positions,
            normals: mesh.normals,
            triangles: mesh.faces,
            color: if id == PartId::Base { BASE_COLOR } else { MOVING_COLOR },
            skin: None,
        });
        let local = |s: &ObjectState| match id {
            PartId::Base => rigid(&s.object_transform()),
            PartId::Moving => rigid(&object.joint_transform(s.articulation)),
        };
        let (translation, rotation) = local(first);
        let parent = if id == PartId::Base { None } else { nodes.first().copied() };
        scene.nodes.push(NodeData {
            name: format!("{}_{}", object.name(), id.name()),
            parent,
            translation,
            rotation,
            mesh: Some(scene.meshes.len() - 1),
            skin: None,
        });
        let node = scene.nodes.len() - 1;
        nodes.push(node);
        if states.len() > 1 {
            let (ts, rs): (Vec<Vec3>, Vec<Quat>) = states.iter().map(local).unzip();
            scene.add_channels(
                fps,
                states.len(),
                vec![
                    AnimationChannel::Translation { node, values: ts },
                    AnimationChannel::Rotation { node, values: rs },
                ],
            )?;
        }
    }
    Ok(nodes[0])
}
