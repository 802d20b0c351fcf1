//! Articulated objects (DESIGN.md §3, §6): a `base` part and optionally one `moving` part on
//! one joint (revolute, prismatic, or none for a rigid object), posed by an [`ObjectState`]
//! `[α, rot6d, γ]`.
//!
//! - [`ArticulatedObject`] holds the parts and the joint and poses them: a moving-part point `p`
//!   sits at `R_obj · J(γ) · p + α`, a base point at `R_obj · p + α`.
//! - [`library`] builds the built-in objects; [`ArticulatedObject::load`] and
//!   [`ArticulatedObject::save`] read and write user objects (OBJ per part + JSON spec, see
//!   `docs/formats.md`).
//! - [`ArticulatedObject::sample_surface`] gives the object encoder's surface points.
//!
//! Units are metres and radians; frames are right-handed, +Y up.

pub mod library;
mod model;
mod problem;
mod sampling;
mod spec;
mod summary;

pub use model::{
    ArticulatedObject, ArticulationWords, Joint, JointRange, ObjectInfo, ObjectState, Part, PartId, Wording,
};
pub use problem::{MeshProblem, ObjectProblem};
pub use sampling::{SurfaceSamples, DEFAULT_SAMPLE_COUNT, SURFACE_POINTS_SEED, SURFACE_SAMPLE_STREAM};
pub use spec::SPEC_FORMAT;
pub use summary::{summary_table, JointSummary, ObjectSummary};
