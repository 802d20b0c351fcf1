//! What can be wrong with an object definition. An [`ObjectProblem`] is carried by
//! [`Error::ObjectFile`](crate::Error::ObjectFile) (with the file it was found in) or
//! [`Error::InvalidObject`](crate::Error::InvalidObject) (with the object's name).

use super::PartId;

/// A part mesh that is not a closed, outward-oriented surface. Vertex indices count from 0 in
/// the part mesh as given (for an OBJ file: the file's vertex `k + 1`); the messages number
/// vertices from 1, as OBJ files do.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum MeshProblem {
    /// An edge with one face only: the surface has a hole there.
    #[error(
        "open mesh: the edge between vertices {} and {} belongs to one face only, so the surface \
         has a hole (if the mesh is closed but its faces do not share vertices, weld them)",
        .edge[0] + 1, .edge[1] + 1
    )]
    OpenEdge { edge: [u32; 2] },

    /// An edge shared by more than two faces.
    #[error("non-manifold mesh: the edge between vertices {} and {} belongs to {faces} faces", .edge[0] + 1, .edge[1] + 1)]
    NonManifoldEdge { edge: [u32; 2], faces: usize },

    /// Two faces that run an edge the same way: neighbouring faces disagree on which side is out.
    #[error(
        "inconsistent orientation: two faces run the edge from vertex {} to vertex {} the same \
         way (neighbouring faces must wind oppositely along a shared edge)",
        .edge[0] + 1, .edge[1] + 1
    )]
    InconsistentOrientation { edge: [u32; 2] },

    /// A closed shell with zero or negative signed volume: its faces point inward (or it is flat).
    #[error(
        "the closed shell containing vertex {} is inside out or flat (signed volume {volume_m3:e} \
         m³): faces must wind counter-clockwise seen from outside",
        .vertex + 1
    )]
    InsideOut { vertex: u32, volume_m3: f32 },

    /// A vertex farther from the object origin than [`crate::limits::MAX_COORDINATE_M`].
    #[error(
        "vertex {} lies {distance_m:e} m from the object origin, beyond the limit of {max_m} m \
         (duethoi::limits::MAX_COORDINATE_M; is the spec's \"units\" right?)",
        .vertex + 1, max_m = crate::limits::MAX_COORDINATE_M
    )]
    TooFar { vertex: u32, distance_m: f32 },
}

/// Why a set of parts and a joint do not make an object, or why an object spec cannot be read.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ObjectProblem {
    /// One part's mesh is not closed and outward.
    #[error("part '{part}': {problem}")]
    Mesh { part: PartId, problem: MeshProblem },

    /// A part the object needs is not given (`reason` says why it is needed).
    #[error("the '{part}' part is missing: {reason}")]
    MissingPart { part: PartId, reason: &'static str },

    /// A rigid object given a moving part.
    #[error("a rigid object has no moving part, but one is given (use a revolute or prismatic joint)")]
    UnexpectedMovingPart,

    /// A joint field its type needs is absent (`field`: "axis", "pivot" or "range").
    #[error("the {joint} joint needs a \"{field}\"")]
    MissingJointField { joint: &'static str, field: &'static str },

    /// A joint field its type does not use (a pivot on a prismatic joint, anything on a rigid one).
    #[error("a {joint} joint has no \"{field}\"")]
    UnusedJointField { joint: &'static str, field: &'static str },

    /// A joint axis that cannot be normalised.
    #[error("the joint axis {axis:?} has zero length")]
    ZeroAxis { axis: [f32; 3] },

    /// A joint pivot farther from the object origin than [`crate::limits::MAX_COORDINATE_M`].
    #[error(
        "the joint pivot {pivot:?} lies beyond {max_m} m of the object origin \
         (duethoi::limits::MAX_COORDINATE_M)", max_m = crate::limits::MAX_COORDINATE_M
    )]
    FarPivot { pivot: [f32; 3] },

    /// A joint value that is NaN or infinite (`what`: "axis", "pivot" or "range").
    #[error("the joint {what} {values:?} is not finite")]
    NonFinite { what: &'static str, values: Vec<f32> },

    /// A joint range whose minimum exceeds its maximum (in the units it was given in).
    #[error("the joint range is reversed: min {min} is above max {max}")]
    ReversedRange { min: f32, max: f32 },

    /// A joint range that excludes 0, the articulation the part meshes are given in.
    #[error(
        "the joint range [{min}, {max}] does not contain 0, the articulation the part meshes are given in"
    )]
    RangeExcludesRest { min: f32, max: f32 },

    /// A joint type other than "revolute", "prismatic" or "rigid".
    #[error("unknown joint type \"{0}\" (expected \"revolute\", \"prismatic\" or \"rigid\")")]
    UnknownJointType(String),

    /// A unit name the spec format does not know (`what`: "units" or "angle_units").
    #[error("unknown {what} \"{value}\" (expected {expected})")]
    UnknownUnits { what: &'static str, value: String, expected: &'static str },

    /// A spec whose `format` is not this engine's.
    #[error("unsupported format \"{0}\" (expected \"{expected}\")", expected = super::spec::SPEC_FORMAT)]
    UnsupportedFormat(String),

    /// An empty object name.
    #[error("the object name is empty")]
    EmptyName,

    /// A spec that is not valid JSON or does not follow the schema (serde's message, with line
    /// and column).
    #[error("not a valid object spec: {0}")]
    Json(String),
}
