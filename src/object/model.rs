//! The articulated object: a base part, optionally a moving part on one joint, and the object
//! state that poses them (DESIGN.md §3).

use std::collections::HashMap;
use std::fmt;

use glam::{Affine3A, Mat3, Vec3};
use serde::{Deserialize, Serialize};

use super::problem::{MeshProblem, ObjectProblem};
use crate::error::{Error, Result};
use crate::geometry::rotation::{matrix_to_rot6d, rot6d_to_matrix};
use crate::geometry::TriMesh;

/// Which part of an object. The number a model sees is [`PartId::index`]; it displays as
/// [`PartId::name`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PartId {
    /// The part fixed to the object frame: at `R_obj · p + α`.
    Base,
    /// The part on the joint: at `R_obj · J(γ) · p + α`.
    Moving,
}

impl PartId {
    /// Both parts, base first.
    pub const ALL: [PartId; 2] = [PartId::Base, PartId::Moving];

    /// 0 for the base, 1 for the moving part (the part id of surface samples).
    pub fn index(self) -> u32 {
        match self {
            PartId::Base => 0,
            PartId::Moving => 1,
        }
    }

    /// "base" or "moving", as in object specs.
    pub fn name(self) -> &'static str {
        match self {
            PartId::Base => "base",
            PartId::Moving => "moving",
        }
    }
}

impl fmt::Display for PartId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One part: a triangle mesh in the object frame (metres, at articulation 0) made of one or more
/// closed, outward-oriented shells (its connected pieces, such as a mug's body and its handle).
/// Shells may overlap; a point is inside the part when it is inside any shell.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    mesh: TriMesh,
    shells: Vec<TriMesh>,
}

impl Part {
    /// Checks that `mesh` is closed and outward, and splits it into its shells. The mesh keeps
    /// the vertices its faces use, shell by shell.
    pub(crate) fn new(mesh: &TriMesh) -> std::result::Result<Self, MeshProblem> {
        // Beyond this, areas and volumes of the part leave f32's range and mean nothing.
        let far = |p: &Vec3| p.abs().max_element() > crate::limits::MAX_COORDINATE_M;
        if let Some(vertex) = mesh.positions.iter().position(far) {
            return Err(MeshProblem::TooFar {
                vertex: vertex as u32,
                distance_m: mesh.positions[vertex].as_dvec3().length() as f32,
            });
        }
        check_edges(mesh)?;
        let shells = split_shells(mesh)?;
        let merged = shells[1..].iter().fold(shells[0].clone(), |all, shell| all.merged(shell));
        Ok(Self { mesh: merged, shells })
    }

    /// All shells as one mesh (metres, object frame, articulation 0).
    pub fn mesh(&self) -> &TriMesh {
        &self.mesh
    }

    /// The closed shells, each a connected, watertight, outward mesh (metres, object frame).
    pub fn shells(&self) -> &[TriMesh] {
        &self.shells
    }

    /// Surface area in m² (the sum over shells, overlaps counted twice).
    pub fn area(&self) -> f32 {
        self.mesh.area()
    }
}

/// Fails on the first edge, in face order, that is not shared by exactly two faces running it
/// in opposite directions.
fn check_edges(mesh: &TriMesh) -> std::result::Result<(), MeshProblem> {
    let mut directed: HashMap<(u32, u32), usize> = HashMap::new();
    let edges = || mesh.faces.iter().flat_map(|f| (0..3).map(move |k| (f[k], f[(k + 1) % 3])));
    for edge in edges() {
        *directed.entry(edge).or_default() += 1;
    }
    for (a, b) in edges() {
        let (forward, backward) = (directed[&(a, b)], directed.get(&(b, a)).copied().unwrap_or(0));
        let edge = [a, b];
        if forward + backward > 2 {
            return Err(MeshProblem::NonManifoldEdge { edge, faces: forward + backward });
        }
        if forward == 2 {
            return Err(MeshProblem::InconsistentOrientation { edge });
        }
        if backward == 0 {
            return Err(MeshProblem::OpenEdge { edge });
        }
    }
    Ok(())
}

/// The connected pieces of a closed mesh, ordered by their lowest vertex, vertices kept in
/// order; each must enclose a positive volume.
fn split_shells(mesh: &TriMesh) -> std::result::Result<Vec<TriMesh>, MeshProblem> {
    let mut parent: Vec<u32> = (0..mesh.positions.len() as u32).collect();
    fn root(parent: &mut [u32], mut v: u32) -> u32 {
        while parent[v as usize] != v {
            parent[v as usize] = parent[parent[v as usize] as usize];
            v = parent[v as usize];
        }
        v
    }
    for f in &mesh.faces {
        for k in 1..3 {
            let (a, b) = (root(&mut parent, f[0]), root(&mut parent, f[k]));
            parent[a.max(b) as usize] = a.min(b);
        }
    }
    // Roots are the lowest vertex of each piece, so sorting by root orders pieces by it.
    let mut faces_of: Vec<(u32, Vec<[u32; 3]>)> = Vec::new();
    let mut piece_of_root: HashMap<u32, usize> = HashMap::new();
    for f in &mesh.faces {
        let r = root(&mut parent, f[0]);
        let piece = *piece_of_root.entry(r).or_insert_with(|| {
            faces_of.push((r, Vec::new()));
            faces_of.len() - 1
        });
        faces_of[piece].1.push(*f);
    }
    faces_of.sort_by_key(|(r, _)| *r);
    faces_of
        .into_iter()
        .map(|(lowest, faces)| {
            let mut used: Vec<u32> = faces.iter().flatten().copied().collect();
            used.sort_unstable();
            used.dedup();
            let new_index: HashMap<u32, u32> = used.iter().enumerate().map(|(i, &v)| (v, i as u32)).collect();
            let shell = TriMesh {
                positions: used.iter().map(|&v| mesh.positions[v as usize]).collect(),
                faces: faces.iter().map(|f| f.map(|v| new_index[&v])).collect(),
            };
            let volume_m3 = shell.signed_volume();
            if volume_m3 > 0.0 {
                Ok(shell)
            } else {
                Err(MeshProblem::InsideOut { vertex: lowest, volume_m3 })
            }
        })
        .collect()
}

/// The interval a joint coordinate may take: radians for a revolute joint, metres for a
/// prismatic one; `min ≤ 0 ≤ max`, since the part meshes are given at 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointRange {
    /// Lowest articulation (rad or m).
    pub min: f32,
    /// Highest articulation (rad or m).
    pub max: f32,
}

impl JointRange {
    /// `value` limited to the range (NaN stays NaN).
    pub fn clamp(&self, value: f32) -> f32 {
        value.max(self.min).min(self.max)
    }

    /// Whether `value` lies in the closed range.
    pub fn contains(&self, value: f32) -> bool {
        (self.min..=self.max).contains(&value)
    }

    /// `max − min` (rad or m).
    pub fn span(&self) -> f32 {
        self.max - self.min
    }
}

/// How the moving part hangs on the base, in the object frame (metres, radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Joint {
    /// No moving part: a rigid object, whose articulation is always 0.
    Rigid,
    /// Rotation by γ radians about the line through `pivot` (m) along the unit `axis`, right-handed
    /// (counter-clockwise seen from the tip of the axis).
    Revolute { axis: Vec3, pivot: Vec3, range: JointRange },
    /// Translation by γ metres along the unit `axis`.
    Prismatic { axis: Vec3, range: JointRange },
}

impl Joint {
    /// "rigid", "revolute" or "prismatic", as in object specs.
    pub fn kind(&self) -> &'static str {
        match self {
            Joint::Rigid => "rigid",
            Joint::Revolute { .. } => "revolute",
            Joint::Prismatic { .. } => "prismatic",
        }
    }

    /// The articulation range: radians (revolute), metres (prismatic), `[0, 0]` (rigid).
    pub fn range(&self) -> JointRange {
        match *self {
            Joint::Rigid => JointRange { min: 0.0, max: 0.0 },
            Joint::Revolute { range, .. } | Joint::Prismatic { range, .. } => range,
        }
    }

    /// The joint transform `J(γ)` in the object frame, with `gamma` clamped to the range first
    /// (a joint cannot move past its limits). The identity for a rigid joint.
    pub fn transform(&self, gamma: f32) -> Affine3A {
        let gamma = self.range().clamp(gamma);
        match *self {
            Joint::Rigid => Affine3A::IDENTITY,
            Joint::Revolute { axis, pivot, .. } => {
                Affine3A::from_translation(pivot)
                    * Affine3A::from_axis_angle(axis, gamma)
                    * Affine3A::from_translation(-pivot)
            }
            Joint::Prismatic { axis, .. } => Affine3A::from_translation(axis * gamma),
        }
    }

    /// This joint with its axis normalised, after checking that values are finite, the axis is
    /// not zero and the range is ordered and contains 0.
    pub(crate) fn validated(self) -> std::result::Result<Joint, ObjectProblem> {
        let unit_axis = |axis: Vec3| {
            if !axis.is_finite() {
                return Err(ObjectProblem::NonFinite { what: "axis", values: axis.to_array().to_vec() });
            }
            // Scaled to a largest component of 1 first, so that a long axis ([1e20, 1e20, 1e20])
            // does not overflow on its way to unit length.
            let largest = axis.abs().max_element();
            (largest > 0.0)
                .then(|| (axis / largest).normalize())
                .ok_or(ObjectProblem::ZeroAxis { axis: axis.to_array() })
        };
        match self {
            Joint::Rigid => Ok(Joint::Rigid),
            Joint::Revolute { axis, pivot, range } => {
                if !pivot.is_finite() {
                    return Err(ObjectProblem::NonFinite {
                        what: "pivot",
                        values: pivot.to_array().to_vec(),
                    });
                }
                if pivot.abs().max_element() > crate::limits::MAX_COORDINATE_M {
                    return Err(ObjectProblem::FarPivot { pivot: pivot.to_array() });
                }
                Ok(Joint::Revolute { axis: unit_axis(axis)?, pivot, range: validated_range(range)? })
            }
            Joint::Prismatic { axis, range } => {
                Ok(Joint::Prismatic { axis: unit_axis(axis)?, range: validated_range(range)? })
            }
        }
    }

    /// The same joint for the object moved by `offset` (metres).
    pub(crate) fn translated(self, offset: Vec3) -> Joint {
        match self {
            Joint::Revolute { axis, pivot, range } => Joint::Revolute { axis, pivot: pivot + offset, range },
            other => other,
        }
    }
}

/// Words for the articulation of an object, for language templates.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArticulationWords {
    /// The moving part as a noun: "lid", "door", "drawer".
    pub part: String,
    /// The verb for increasing γ: "open", "pull out".
    pub increase: String,
    /// The verb for decreasing γ: "close", "push in".
    pub decrease: String,
}

/// Words for an object, for language templates ("open the laptop lid", "pass the mug").
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wording {
    /// The object as a noun: "laptop", "espresso machine".
    pub noun: String,
    /// Words for its joint; `None` for a rigid object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub articulation: Option<ArticulationWords>,
    /// Verbs for handling the whole object: "lift", "pass", "drink from".
    #[serde(default)]
    pub handling: Vec<String>,
}

/// What an object is, apart from its geometry.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectInfo {
    /// Identifier, unique in the library: lowercase, `_` between words ("espresso_machine").
    pub name: String,
    /// The class of object, used for data splits and evaluation ("laptop", "mug").
    pub category: String,
    /// One or two sentences on the object, its size and its joint.
    pub description: String,
    /// Words for language templates.
    pub wording: Wording,
    /// Whether the category is kept out of training (the paper's unseen category: `oven`).
    pub unseen: bool,
}

/// The state of an object in one frame, `O = [α, β, γ]` (DESIGN.md §3).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectState {
    /// α: where the object frame's origin is in the world, metres.
    pub translation: Vec3,
    /// β: the object's rotation as rot6d (the first two columns of the rotation matrix).
    pub rot6d: [f32; 6],
    /// γ: the articulation, radians (revolute) or metres (prismatic); 0 for a rigid object.
    pub articulation: f32,
}

impl ObjectState {
    /// The object at the world origin, unrotated, with articulation `gamma` (rad or m).
    pub fn at_rest(gamma: f32) -> Self {
        Self::new(Vec3::ZERO, Mat3::IDENTITY, gamma)
    }

    /// A state from a translation (m), a rotation matrix and an articulation (rad or m).
    pub fn new(translation: Vec3, rotation: Mat3, articulation: f32) -> Self {
        Self { translation, rot6d: matrix_to_rot6d(rotation), articulation }
    }

    /// The 10 numbers `[α (3), β (6), γ]` in the order of the model's object slot.
    pub fn to_array(&self) -> [f32; 10] {
        let mut out = [0.0; 10];
        out[..3].copy_from_slice(&self.translation.to_array());
        out[3..9].copy_from_slice(&self.rot6d);
        out[9] = self.articulation;
        out
    }

    /// The state from `[α (3), β (6), γ]`.
    pub fn from_array(values: [f32; 10]) -> Self {
        let mut rot6d = [0.0; 6];
        rot6d.copy_from_slice(&values[3..9]);
        Self { translation: Vec3::new(values[0], values[1], values[2]), rot6d, articulation: values[9] }
    }

    /// The rotation `R_obj` (Gram–Schmidt on β, so any non-degenerate β gives a rotation).
    pub fn rotation(&self) -> Mat3 {
        rot6d_to_matrix(self.rot6d)
    }

    /// The rigid transform of the object frame: `p ↦ R_obj · p + α`.
    pub fn object_transform(&self) -> Affine3A {
        Affine3A::from_mat3_translation(self.rotation(), self.translation)
    }
}

/// An object: a base part, optionally a moving part on one joint, and what it is.
///
/// Its frame (metres, +Y up) is the frame the meshes and the joint are given in. For every
/// built-in object this frame is the canonical placement at rest: standing on the table plane
/// `y = 0`, footprint centred at `x = z = 0`, front towards +Z, width along X.
#[derive(Clone, Debug, PartialEq)]
pub struct ArticulatedObject {
    info: ObjectInfo,
    base: Part,
    moving: Option<Part>,
    joint: Joint,
}

impl ArticulatedObject {
    /// An object from its parts, each one mesh of one or more closed, outward-oriented shells in
    /// the object frame (metres) at articulation 0, and its joint. The name must not be empty.
    /// A rigid joint takes no moving part; a revolute or prismatic one needs one. The joint axis
    /// is normalised; its range must be ordered and contain 0. Problems are an
    /// [`Error::InvalidObject`].
    pub fn new(info: ObjectInfo, base: &TriMesh, moving: Option<&TriMesh>, joint: Joint) -> Result<Self> {
        let name = info.name.clone();
        let invalid = |problem| Error::InvalidObject { object: name.clone(), problem };
        let joint = joint.validated().map_err(invalid)?;
        let part = |id: PartId, mesh: &TriMesh| {
            Part::new(mesh).map_err(|problem| invalid(ObjectProblem::Mesh { part: id, problem }))
        };
        let base = part(PartId::Base, base)?;
        let moving = moving.map(|m| part(PartId::Moving, m)).transpose()?;
        Self::from_parts(info, base, moving, joint).map_err(invalid)
    }

    /// An object from checked parts and a validated joint.
    pub(crate) fn from_parts(
        info: ObjectInfo,
        base: Part,
        moving: Option<Part>,
        joint: Joint,
    ) -> std::result::Result<Self, ObjectProblem> {
        if info.name.trim().is_empty() {
            return Err(ObjectProblem::EmptyName);
        }
        check_parts_fit_joint(moving.is_some(), &joint)?;
        Ok(Self { info, base, moving, joint })
    }

    /// Name, category, description and wording.
    pub fn info(&self) -> &ObjectInfo {
        &self.info
    }

    /// The object's identifier (`info().name`).
    pub fn name(&self) -> &str {
        &self.info.name
    }

    /// The joint, in the object frame (axis unit length).
    pub fn joint(&self) -> &Joint {
        &self.joint
    }

    /// The articulation range γ may take: radians, metres, or `[0, 0]` for a rigid object.
    pub fn joint_range(&self) -> JointRange {
        self.joint.range()
    }

    /// The state a DualFormer object slot `[α (3), β (6), γ]` stands for: β orthonormalised by
    /// Gram–Schmidt, γ clamped to the joint range (0 for a rigid object).
    pub fn state_from_slot(&self, o: &[f32; 10]) -> ObjectState {
        let rot6d: [f32; 6] = o[3..9].try_into().expect("six rot6d numbers");
        ObjectState::new(Vec3::from_slice(&o[..3]), rot6d_to_matrix(rot6d), self.joint_range().clamp(o[9]))
    }

    /// Fails unless `articulation` lies inside the joint range; `what` names it in the error.
    pub fn check_articulation(&self, what: &'static str, articulation: f32) -> Result<()> {
        let range = self.joint_range();
        if range.contains(articulation) {
            return Ok(());
        }
        Err(Error::InvalidArgument {
            what,
            message: format!(
                "{articulation} lies outside the joint range [{}, {}] of '{}'",
                range.min,
                range.max,
                self.name()
            ),
        })
    }

    /// The part `id`, if the object has it (a rigid object has no moving part).
    pub fn part(&self, id: PartId) -> Option<&Part> {
        match id {
            PartId::Base => Some(&self.base),
            PartId::Moving => self.moving.as_ref(),
        }
    }

    /// The parts the object has, base first.
    pub fn parts(&self) -> impl Iterator<Item = (PartId, &Part)> {
        PartId::ALL.into_iter().filter_map(|id| self.part(id).map(|p| (id, p)))
    }

    /// The joint transform `J(γ)` in the object frame (`gamma` clamped to the range).
    pub fn joint_transform(&self, gamma: f32) -> Affine3A {
        self.joint.transform(gamma)
    }

    /// Where part `id` sits for `state`: `R_obj · J(γ) · p + α` for the moving part and
    /// `R_obj · p + α` for the base, mapping the part's object-frame points to the world.
    pub fn part_transform(&self, id: PartId, state: &ObjectState) -> Affine3A {
        let object = state.object_transform();
        match id {
            PartId::Base => object,
            PartId::Moving => object * self.joint.transform(state.articulation),
        }
    }

    /// Part `id`'s mesh posed by `state` (world frame, metres); `None` if the object lacks it.
    pub fn posed_mesh(&self, id: PartId, state: &ObjectState) -> Option<TriMesh> {
        self.part(id).map(|p| p.mesh.transformed(&self.part_transform(id, state)))
    }

    /// Every part's mesh posed by `state`, base first.
    pub fn posed_meshes(&self, state: &ObjectState) -> Vec<(PartId, TriMesh)> {
        self.parts().map(|(id, p)| (id, p.mesh.transformed(&self.part_transform(id, state)))).collect()
    }

    /// Axis-aligned bounds `(min, max)` of the whole object in its own frame (metres) at
    /// articulation `gamma` (clamped to the range).
    pub fn bounds(&self, gamma: f32) -> (Vec3, Vec3) {
        self.posed_meshes(&ObjectState::at_rest(gamma))
            .iter()
            .map(|(_, m)| m.bounds())
            .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), (a, b)| {
                (lo.min(a), hi.max(b))
            })
    }

    /// The canonical state at articulation `gamma` (clamped to the range): no rotation (zero
    /// yaw), and the translation that puts the object as it is at articulation 0 on the table
    /// (lowest point at `y = 0`) with its bounding box centred at `x = z = 0`. Articulating
    /// later does not move the object. For built-in objects the translation is zero.
    pub fn canonical_state(&self, gamma: f32) -> ObjectState {
        let (lo, hi) = self.bounds(0.0);
        let centre = (lo + hi) * 0.5;
        ObjectState::new(
            Vec3::new(-centre.x, -lo.y, -centre.z),
            Mat3::IDENTITY,
            self.joint_range().clamp(gamma),
        )
    }

    /// Vertices over all parts.
    pub fn vertex_count(&self) -> usize {
        self.parts().map(|(_, p)| p.mesh.positions.len()).sum()
    }

    /// Triangles over all parts.
    pub fn face_count(&self) -> usize {
        self.parts().map(|(_, p)| p.mesh.faces.len()).sum()
    }
}

/// `range` if it is finite, ordered and contains 0 (the articulation the meshes are given in).
pub(crate) fn validated_range(range: JointRange) -> std::result::Result<JointRange, ObjectProblem> {
    if !(range.min.is_finite() && range.max.is_finite()) {
        return Err(ObjectProblem::NonFinite { what: "range", values: vec![range.min, range.max] });
    }
    if range.min > range.max {
        return Err(ObjectProblem::ReversedRange { min: range.min, max: range.max });
    }
    if !range.contains(0.0) {
        return Err(ObjectProblem::RangeExcludesRest { min: range.min, max: range.max });
    }
    Ok(range)
}

/// A rigid joint takes no moving part; the others need one.
pub(crate) fn check_parts_fit_joint(
    has_moving: bool,
    joint: &Joint,
) -> std::result::Result<(), ObjectProblem> {
    match (joint, has_moving) {
        (Joint::Rigid, true) => Err(ObjectProblem::UnexpectedMovingPart),
        (Joint::Revolute { .. } | Joint::Prismatic { .. }, false) => Err(ObjectProblem::MissingPart {
            part: PartId::Moving,
            reason: "a revolute or prismatic joint moves it",
        }),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::shapes::cuboid;

    #[test]
    fn mesh_problems_are_told_apart() {
        let cube = cuboid(Vec3::ONE).unwrap();
        assert!(check_edges(&cube).is_ok());
        let mut open = cube.clone();
        open.faces.pop();
        assert!(matches!(check_edges(&open), Err(MeshProblem::OpenEdge { .. })));
        let mut flipped = cube.clone();
        flipped.faces[0] = [flipped.faces[0][0], flipped.faces[0][2], flipped.faces[0][1]];
        assert!(matches!(check_edges(&flipped), Err(MeshProblem::InconsistentOrientation { .. })));
        let mut fin = cube.clone();
        fin.positions.push(Vec3::splat(3.0));
        let [a, b, _] = fin.faces[0];
        fin.faces.extend([[a, b, 8], [b, a, 8]]);
        assert!(matches!(check_edges(&fin), Err(MeshProblem::NonManifoldEdge { faces: 4, .. })));
        let inside_out = TriMesh {
            positions: cube.positions.clone(),
            faces: cube.faces.iter().map(|&[a, b, c]| [a, c, b]).collect(),
        };
        assert!(matches!(split_shells(&inside_out), Err(MeshProblem::InsideOut { vertex: 0, .. })));
    }

    #[test]
    fn shells_are_split_in_vertex_order() {
        let a = cuboid(Vec3::ONE).unwrap();
        let b = a.transformed(&Affine3A::from_translation(Vec3::X * 0.5));
        let part = Part::new(&a.merged(&b)).unwrap();
        assert_eq!(part.shells(), &[a.clone(), b.clone()]);
        assert_eq!(part.mesh(), &a.merged(&b));
    }

    #[test]
    fn state_array_round_trip_and_range_clamp() {
        let r = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
        let s = ObjectState::new(Vec3::new(0.1, 0.2, 0.3), r, 0.5);
        assert_eq!(ObjectState::from_array(s.to_array()), s);
        assert!(s.rotation().abs_diff_eq(r, 1e-6));
        let range = JointRange { min: 0.0, max: 1.0 };
        assert_eq!((range.clamp(-1.0), range.clamp(2.0), range.clamp(0.25)), (0.0, 1.0, 0.25));
    }
}
