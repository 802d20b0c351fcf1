//! Hands in glTF: a skinned mesh on a 16-joint skeleton in MANO's tree, posed per frame by joint
//! rotations and the wrist position (DESIGN.md §7).
//!
//! glTF skinning is linear blend skinning without MANO's pose correctives, so an exported hand
//! shows the rig's LBS deformation; the engine's own vertices (with correctives) are in the motion
//! JSON when asked for.

use glam::{Mat4, Quat, Vec3};

use super::glb::{AnimationChannel, GlbScene, MeshData, NodeData, SkinData};
use crate::error::{Error, Result};
use crate::hand::{HandPose, HandRig, MANO_PARENTS, NUM_BETAS, NUM_JOINTS};

/// Joints a glTF vertex may be bound to.
const INFLUENCES: usize = 4;

/// One hand to export: its rig (left or right), shape, and per frame its pose and the world
/// position of its wrist joint in metres. One frame gives a static pose.
pub struct HandExport<'a> {
    pub name: &'a str,
    pub rig: &'a HandRig,
    pub betas: [f32; NUM_BETAS],
    pub poses: &'a [HandPose],
    pub wrists_m: &'a [Vec3],
    /// Linear RGBA base colour.
    pub color: [f32; 4],
}

/// The four largest skin weights of each vertex, renormalised to sum to 1.
fn top_influences(weights: &[f32]) -> (Vec<[u16; 4]>, Vec<[f32; 4]>) {
    weights
        .chunks_exact(NUM_JOINTS)
        .map(|w| {
            let mut order: Vec<usize> = (0..NUM_JOINTS).collect();
            order.sort_by(|&a, &b| w[b].total_cmp(&w[a]).then(a.cmp(&b)));
            let top: [usize; INFLUENCES] = std::array::from_fn(|k| order[k]);
            let sum: f32 = top.iter().map(|&j| w[j].max(0.0)).sum();
            let weights = top.map(|j| {
                if sum > 0.0 {
                    w[j].max(0.0) / sum
                } else if j == top[0] {
                    1.0
                } else {
                    0.0
                }
            });
            // glTF asks that a zero weight name joint 0.
            let joints = std::array::from_fn(|k| if weights[k] > 0.0 { top[k] as u16 } else { 0 });
            (joints, weights)
        })
        .unzip()
}

/// Adds the hand to `scene`, posed at frame 0: a node named after the hand at the scene root
/// holding its 16 joint nodes (`NAME_joint0` … `NAME_joint15`, the wrist a child of that node),
/// the skinned mesh on its own root node (`NAME_mesh`) and the skin. With more than one frame,
/// also its keyframes (wrist translation and every joint's rotation) as animation channels at
/// `fps`. Each hand under its own node is what importers that build armatures from the node tree
/// (Blender) need to make one armature per hand rather than one for everything at the root.
pub fn add_hand(scene: &mut GlbScene, hand: &HandExport<'_>, fps: f32) -> Result<()> {
    let frames = hand.poses.len();
    if frames == 0 || hand.wrists_m.len() != frames {
        return Err(Error::invalid(
            "hand export",
            format!(
                "{}: {} poses and {} wrist positions; need one of each per frame",
                hand.name,
                frames,
                hand.wrists_m.len()
            ),
        ));
    }
    let shaped = hand.rig.shaped(&hand.betas)?;
    let rest = shaped.rest_joints_m();
    let quat = |pose: &HandPose, j: usize| Quat::from_mat3(&pose.rotations()[j]).normalize();
    let group = scene.nodes.len();
    scene.nodes.push(NodeData {
        name: hand.name.to_string(),
        parent: None,
        translation: Vec3::ZERO,
        rotation: Quat::IDENTITY,
        mesh: None,
        skin: None,
    });
    let first = scene.nodes.len();
    for j in 0..NUM_JOINTS {
        let parent = MANO_PARENTS[j];
        let (parent_node, translation) = if parent < 0 {
            (Some(group), hand.wrists_m[0])
        } else {
            (Some(first + parent as usize), rest[j] - rest[parent as usize])
        };
        scene.nodes.push(NodeData {
            name: format!("{}_joint{j}", hand.name),
            parent: parent_node,
            translation,
            rotation: quat(&hand.poses[0], j),
            mesh: None,
            skin: None,
        });
    }
    let parts = hand.rig.parts();
    let mesh =
        crate::geometry::TriMesh { positions: shaped.vertices_m().to_vec(), faces: parts.faces.clone() };
    scene.meshes.push(MeshData {
        name: hand.name.to_string(),
        positions: mesh.positions.clone(),
        normals: mesh.vertex_normals(),
        triangles: mesh.faces,
        color: hand.color,
        skin: Some(top_influences(&parts.weights)),
    });
    scene.skins.push(SkinData {
        name: hand.name.to_string(),
        joints: (first..first + NUM_JOINTS).collect(),
        inverse_bind: rest.iter().map(|&r| Mat4::from_translation(-r)).collect(),
    });
    // A skinned mesh node sits at the root with no transform of its own (glTF ignores it).
    scene.nodes.push(NodeData {
        name: format!("{}_mesh", hand.name),
        parent: None,
        translation: Vec3::ZERO,
        rotation: Quat::IDENTITY,
        mesh: Some(scene.meshes.len() - 1),
        skin: Some(scene.skins.len() - 1),
    });
    if frames > 1 {
        let mut channels =
            vec![AnimationChannel::Translation { node: first, values: hand.wrists_m.to_vec() }];
        channels.extend((0..NUM_JOINTS).map(|j| AnimationChannel::Rotation {
            node: first + j,
            values: hand.poses.iter().map(|p| quat(p, j)).collect(),
        }));
        scene.add_channels(fps, frames, channels)?;
    }
    Ok(())
}
