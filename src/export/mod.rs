//! Writers for what the engine produces: glTF 2.0 binary (`.glb`) scenes with meshes, node
//! hierarchies, skins and keyframe animation (DESIGN.md §7). Files are written atomically ([`crate::files`]).

mod glb;
mod hand;
mod mesh_file;
mod motion;
mod object;

pub use glb::{AnimationChannel, GlbScene, MeshData, NodeData, SkinData};
pub use hand::{add_hand, HandExport};
pub use mesh_file::{write_hand, write_object, MeshFormat};
pub use motion::{add_motion, motion_glb, LEFT_HAND_COLOR, RIGHT_HAND_COLOR};
pub use object::{add_object, BASE_COLOR, CREASE_ANGLE_RAD, MOVING_COLOR};
