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

    /// The mesh with its vertices split along sharp edges, for flat shading across creases and
    /// smooth shading elsewhere: an edge is sharp where its two faces' normals differ by more than
    /// `crease_rad` (or where it does not join exactly two faces). The corners of one vertex that
    /// are connected through smooth edges share one new vertex, whose normal is the area-weighted
    /// mean of those corners' faces; a vertex with no sharp edge stays one vertex.
    pub fn split_at_creases(&self, crease_rad: f32) -> CreasedMesh {
        let face_normals: Vec<Vec3> = (0..self.faces.len()).map(|f| self.face_normal(f)).collect();
        // Union-find over corners (face · 3 + k): two corners of one vertex are joined across
        // every smooth edge their faces share.
        let mut class: Vec<usize> = (0..self.faces.len() * 3).collect();
        fn root(class: &mut [usize], mut c: usize) -> usize {
            while class[c] != c {
                class[c] = class[class[c]];
                c = class[c];
            }
            c
        }
        let mut edges: HashMap<(u32, u32), Vec<(usize, usize, usize)>> = HashMap::new();
        for (f, face) in self.faces.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (face[k], face[(k + 1) % 3]);
                let (ka, kb) = if a < b { (k, (k + 1) % 3) } else { ((k + 1) % 3, k) };
                edges.entry((a.min(b), a.max(b))).or_default().push((f, ka, kb));
            }
        }
        let cos_crease = crease_rad.cos();
        for sides in edges.values() {
            let &[(f, fa, fb), (g, ga, gb)] = sides.as_slice() else { continue };
            let (n, m) = (face_normals[f], face_normals[g]);
            // A zero-area face takes its neighbours' normal rather than splitting them.
            let smooth = n == Vec3::ZERO || m == Vec3::ZERO || n.dot(m) >= cos_crease;
            if smooth {
                for (x, y) in [(f * 3 + fa, g * 3 + ga), (f * 3 + fb, g * 3 + gb)] {
                    let (rx, ry) = (root(&mut class, x), root(&mut class, y));
                    class[rx.max(ry)] = rx.min(ry);
                }
            }
        }
        let mut new_index: HashMap<usize, u32> = HashMap::new();
        let mut out = CreasedMesh::default();
        let mut sums: Vec<Vec3> = Vec::new();
        for (f, face) in self.faces.iter().enumerate() {
            let [a, b, c] = self.triangle(f);
            let weighted = (b - a).cross(c - a);
            let mut triangle = [0u32; 3];
            for k in 0..3 {
                let r = root(&mut class, f * 3 + k);
                let v = *new_index.entry(r).or_insert_with(|| {
                    out.positions.push(self.positions[face[k] as usize]);
                    out.source_vertex.push(face[k]);
                    sums.push(Vec3::ZERO);
                    (sums.len() - 1) as u32
                });
                sums[v as usize] += weighted;
                triangle[k] = v;
            }
            out.faces.push(triangle);
        }
        out.normals = sums.into_iter().map(|n| n.normalize_or(Vec3::Y)).collect();
        out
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

/// A mesh split at its sharp edges ([`TriMesh::split_at_creases`]): positions and unit normals
/// per new vertex, faces over the new vertices, and the original vertex each new one came from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CreasedMesh {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub faces: Vec<[u32; 3]>,
    pub source_vertex: Vec<u32>,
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

    /// The largest angle (radians) between a corner's normal and its face's normal.
    fn worst_corner_angle(m: &CreasedMesh) -> f32 {
        m.faces
            .iter()
            .flat_map(|f| {
                let [a, b, c] = f.map(|v| m.positions[v as usize]);
                let n = (b - a).cross(c - a).normalize();
                f.map(|v| m.normals[v as usize].angle_between(n))
            })
            .fold(0.0, f32::max)
    }

    #[test]
    fn a_cube_splits_into_flat_faces_and_a_sphere_stays_smooth() {
        let cube = crate::geometry::shapes::cuboid(Vec3::splat(0.1)).unwrap();
        assert_eq!(cube.positions.len(), 8);
        // Smoothed over its corners, a cube's normals lie 54.7° off every face.
        let smooth = CreasedMesh {
            positions: cube.positions.clone(),
            normals: cube.vertex_normals(),
            faces: cube.faces.clone(),
            source_vertex: (0..8).collect(),
        };
        assert!(worst_corner_angle(&smooth) > 0.9);
        let split = cube.split_at_creases(30f32.to_radians());
        assert_eq!(split.positions.len(), 24, "three vertices per corner, one per face");
        assert_eq!(split.faces.len(), cube.faces.len());
        assert!(worst_corner_angle(&split) < 1e-4, "{}", worst_corner_angle(&split));
        for (p, &s) in split.positions.iter().zip(&split.source_vertex) {
            assert_eq!(*p, cube.positions[s as usize]);
        }
        // A sphere of 32 segments bends 11.25° per edge: nothing is sharp, nothing splits.
        let sphere = crate::geometry::shapes::sphere(0.05, 32).unwrap();
        let split = sphere.split_at_creases(30f32.to_radians());
        assert_eq!(split.positions.len(), sphere.positions.len());
        let normals = sphere.vertex_normals();
        for (n, &s) in split.normals.iter().zip(&split.source_vertex) {
            assert!((*n - normals[s as usize]).length() < 1e-5);
        }
        // Above every edge's angle, the cube stays one smooth vertex per corner.
        assert_eq!(cube.split_at_creases(100f32.to_radians()).positions.len(), 8);
    }
}
