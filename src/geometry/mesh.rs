//! Indexed triangle meshes.

use std::collections::HashMap;

use glam::{Affine3A, Vec3};

use crate::error::{Error, Result};

/// An indexed triangle mesh: positions in metres, faces as counter-clockwise vertex triples
/// (seen from outside, so face normals point outward).
#[derive(Clone, Debug, PartialEq)]
pub struct TriMesh {
    pub positions: Vec<Vec3>,
    pub faces: Vec<[u32; 3]>,
}

impl TriMesh {
    /// A mesh from positions and faces; fails on an empty mesh, an index out of range, a
    /// degenerate face (a repeated vertex) or a non-finite position. `what` names the mesh in errors.
    pub fn new(what: &str, positions: Vec<Vec3>, faces: Vec<[u32; 3]>) -> Result<Self> {
        let mesh = Self { positions, faces };
        mesh.validate(what)?;
        Ok(mesh)
    }

    /// Checks what [`Self::new`] checks, for a mesh whose public fields may have been edited since;
    /// consumers that index faces and positions call it first. `what` names the mesh in errors.
    pub fn validate(&self, what: &str) -> Result<()> {
        let (positions, faces) = (&self.positions, &self.faces);
        let bad = |message: String| Error::invalid("mesh", format!("{what}: {message}"));
        if positions.is_empty() || faces.is_empty() {
            return Err(bad(format!("empty ({} vertices, {} faces)", positions.len(), faces.len())));
        }
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(bad(format!("vertex {i} is not finite: {:?}", positions[i])));
        }
        for (f, face) in faces.iter().enumerate() {
            if let Some(&v) = face.iter().find(|&&v| v as usize >= positions.len()) {
                return Err(bad(format!(
                    "face {f} uses vertex {v} but there are {} vertices",
                    positions.len()
                )));
            }
            if face[0] == face[1] || face[1] == face[2] || face[0] == face[2] {
                return Err(bad(format!("face {f} repeats a vertex: {face:?}")));
            }
        }
        Ok(())
    }

    /// The three corners of face `f`.
    pub fn triangle(&self, f: usize) -> [Vec3; 3] {
        self.faces[f].map(|v| self.positions[v as usize])
    }

    /// Area of face `f` in m².
    pub fn face_area(&self, f: usize) -> f32 {
        let [a, b, c] = self.triangle(f);
        0.5 * (b - a).cross(c - a).length()
    }

    /// Total surface area in m².
    pub fn area(&self) -> f32 {
        (0..self.faces.len()).map(|f| self.face_area(f)).sum()
    }

    /// Unit outward normal of face `f` (zero for a zero-area face).
    pub fn face_normal(&self, f: usize) -> Vec3 {
        let [a, b, c] = self.triangle(f);
        (b - a).cross(c - a).normalize_or_zero()
    }

    /// Area-weighted vertex normals, unit length.
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = vec![Vec3::ZERO; self.positions.len()];
        for face in &self.faces {
            let [a, b, c] = face.map(|v| self.positions[v as usize]);
            let w = (b - a).cross(c - a);
            face.iter().for_each(|&v| n[v as usize] += w);
        }
        n.into_iter().map(Vec3::normalize_or_zero).collect()
    }

    /// Axis-aligned bounds `(min, max)`.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.positions
            .iter()
            .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), &p| {
                (lo.min(p), hi.max(p))
            })
    }

    /// Signed volume in m³ (positive for a closed mesh with outward-facing normals). Summed about
    /// the vertex centroid, so a small mesh far from the origin keeps its precision.
    pub fn signed_volume(&self) -> f32 {
        let centre = self.positions.iter().copied().sum::<Vec3>() / self.positions.len().max(1) as f32;
        // In f64: a triple product of large coordinates overflows f32.
        let volume: f64 = self
            .faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|v| (self.positions[v as usize] - centre).as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum();
        volume as f32
    }

    /// Whether the mesh is closed and consistently oriented: every directed edge appears exactly
    /// once and its reverse exactly once (a watertight 2-manifold). Returns the first offending
    /// edge otherwise.
    pub fn check_watertight(&self) -> std::result::Result<(), (u32, u32)> {
        let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
        for f in &self.faces {
            for k in 0..3 {
                *directed.entry((f[k], f[(k + 1) % 3])).or_default() += 1;
            }
        }
        for (&(a, b), &count) in &directed {
            if count != 1 || directed.get(&(b, a)) != Some(&1) {
                return Err((a, b));
            }
        }
        Ok(())
    }

    /// The mesh under a rigid or affine transform (an affine with negative determinant also
    /// reverses face winding, so normals keep pointing outward).
    pub fn transformed(&self, t: &Affine3A) -> Self {
        let positions = self.positions.iter().map(|&p| t.transform_point3(p)).collect();
        let flip = t.matrix3.determinant() < 0.0;
        let faces = self.faces.iter().map(|&[a, b, c]| if flip { [a, c, b] } else { [a, b, c] }).collect();
        Self { positions, faces }
    }

    /// This mesh and `other` as one mesh.
    pub fn merged(&self, other: &TriMesh) -> Self {
        let offset = self.positions.len() as u32;
        let mut positions = self.positions.clone();
        positions.extend_from_slice(&other.positions);
        let mut faces = self.faces.clone();
        faces.extend(other.faces.iter().map(|f| f.map(|v| v + offset)));
        Self { positions, faces }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> TriMesh {
        let p = vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
        TriMesh::new("tet", p, vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]).unwrap()
    }

    #[test]
    fn a_tetrahedron_is_closed_with_positive_volume() {
        let t = tetrahedron();
        assert!(t.check_watertight().is_ok());
        assert!((t.signed_volume() - 1.0 / 6.0).abs() < 1e-6);
        let mirrored = t.transformed(&Affine3A::from_scale(Vec3::new(-1.0, 1.0, 1.0)));
        assert!((mirrored.signed_volume() - 1.0 / 6.0).abs() < 1e-6);
        // A 1 cm tetrahedron 150 m from the origin keeps its volume.
        let far = t.transformed(&Affine3A::from_scale_rotation_translation(
            Vec3::splat(0.01),
            glam::Quat::IDENTITY,
            Vec3::new(150.0, 0.0, 0.0),
        ));
        assert!((far.signed_volume() / (1e-6 / 6.0) - 1.0).abs() < 1e-2, "{}", far.signed_volume());
        let mut open = t.clone();
        open.faces.pop();
        assert!(open.check_watertight().is_err());
    }

    #[test]
    fn bad_meshes_are_refused() {
        assert!(TriMesh::new("m", vec![], vec![]).is_err());
        assert!(TriMesh::new("m", vec![Vec3::ZERO; 3], vec![[0, 1, 3]]).is_err());
        assert!(TriMesh::new("m", vec![Vec3::ZERO; 3], vec![[0, 1, 1]]).is_err());
        assert!(TriMesh::new("m", vec![Vec3::ZERO, Vec3::X, Vec3::NAN], vec![[0, 1, 2]]).is_err());
    }
}
