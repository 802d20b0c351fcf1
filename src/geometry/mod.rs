//! Geometry shared by the hand, the objects, the data generator and export: triangle meshes in
//! metres in the engine's right-handed, +Y-up frame, rotation representations and left ↔ right
//! mirroring (DESIGN.md §3).

mod mesh;
pub mod mirror;
pub mod obj;
pub mod proximity;
pub mod rotation;
pub mod shapes;

pub use mesh::{CreasedMesh, TriMesh};
