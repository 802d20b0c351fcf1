//! One hand or one object written to a file whose extension picks the format: a `.glb` scene
//! (a skinned hand with its 16-joint skeleton; an object's parts as nodes, the moving part a child
//! of the base) or a Wavefront `.obj` mesh (`duethoi export-hand`, `duethoi export-object`).

use std::path::Path;

use glam::Vec3;

use super::{add_hand, add_object, GlbScene, HandExport};
use crate::error::{Error, Result};
use crate::geometry::{obj::write_obj, TriMesh};
use crate::hand::{HandPose, HandRig, Side, NUM_BETAS};
use crate::object::{ArticulatedObject, ObjectState};

/// The skin colour of an exported hand (linear RGBA).
const HAND_COLOR: [f32; 4] = [0.9, 0.72, 0.62, 1.0];
/// The frame rate of a one-frame export's animation (frames per second).
const EXPORT_FPS: f32 = 20.0;

/// A mesh file's format, by the path's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    Glb,
    Obj,
}

impl MeshFormat {
    /// The format `path` names: `.glb` or `.obj` (any case); `what` names the path's option in
    /// the error.
    pub fn of_path(what: &'static str, path: &Path) -> Result<MeshFormat> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("glb") => Ok(MeshFormat::Glb),
            Some("obj") => Ok(MeshFormat::Obj),
            _ => Err(Error::InvalidArgument {
                what,
                message: format!("{}: the file must end in .glb or .obj", path.display()),
            }),
        }
    }
}

/// Writes the hand of `rig` with shape `betas` in `pose`, its wrist at the origin, to `path`
/// (`.glb` or `.obj`), atomically; `pose_name` goes into an OBJ's comment.
pub fn write_hand(
    path: &Path,
    format: MeshFormat,
    rig: &HandRig,
    betas: &[f32; NUM_BETAS],
    pose: &HandPose,
    pose_name: &str,
) -> Result<()> {
    let side = rig.side();
    match format {
        MeshFormat::Glb => {
            let mut scene = GlbScene::default();
            let hand = HandExport {
                name: if side == Side::Left { "left_hand" } else { "right_hand" },
                rig,
                betas: *betas,
                poses: std::slice::from_ref(pose),
                wrists_m: &[Vec3::ZERO],
                color: HAND_COLOR,
            };
            add_hand(&mut scene, &hand, EXPORT_FPS)?;
            crate::files::write_atomically(path, &scene.to_glb()?)
        }
        MeshFormat::Obj => {
            let posed = rig.forward(betas, pose, Vec3::ZERO)?;
            let mesh = TriMesh { positions: posed.vertices_m, faces: rig.faces().to_vec() };
            write_obj(path, &mesh, &format!("duethoi {} hand, pose {pose_name}", side.name()))
        }
    }
}

/// Writes `object` at articulation `articulation` (checked against its range; `what` names it in
/// the error), canonically placed, to `path` (`.glb` or `.obj`, the parts merged), atomically.
pub fn write_object(
    path: &Path,
    format: MeshFormat,
    object: &ArticulatedObject,
    what: &'static str,
    articulation: f32,
) -> Result<()> {
    object.check_articulation(what, articulation)?;
    let state: ObjectState = object.canonical_state(articulation);
    match format {
        MeshFormat::Glb => {
            let mut scene = GlbScene::default();
            add_object(&mut scene, object, &[state], EXPORT_FPS)?;
            crate::files::write_atomically(path, &scene.to_glb()?)
        }
        MeshFormat::Obj => {
            let posed = object.posed_meshes(&state);
            let mesh = posed.iter().skip(1).fold(posed[0].1.clone(), |m, (_, p)| m.merged(p));
            let comment = format!("duethoi object '{}' at articulation {articulation}", object.name());
            write_obj(path, &mesh, &comment)
        }
    }
}
