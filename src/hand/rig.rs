//! A hand rig's arrays ([`HandRigParts`]), their validation ([`HandRig::new`]), mirroring between
//! sides, and the two-sided [`HandModel`].

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::forward::SkinTerms;
use super::{FINGER_AXIS_ANGLE_LEN, NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES, NUM_TIPS};
use crate::error::{Error, Result};
use crate::geometry::mirror::{mirror_axis_angle, mirror_point};
use crate::geometry::TriMesh;

/// How far a vertex's skin weights may sum from 1. Weights exported in f32 from f64 sums are off
/// by ~1e-7; 1e-4 accepts that rounding and still refuses weights that were never normalised.
const WEIGHT_SUM_TOLERANCE: f32 = 1e-4;

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// The left hand.
    Left,
    /// The right hand.
    Right,
}

impl Side {
    /// The other hand.
    pub fn mirrored(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// `"left"` or `"right"`, as the hand format's config spells it.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// MANO's pose PCA over the 15 finger joints: a finger pose (axis-angle of joints 1..15, radians,
/// 45 numbers) is `mean + Σᵢ cᵢ · components[i]` for coefficients `c`.
#[derive(Clone, Debug, PartialEq)]
pub struct PosePca {
    /// `[45, 45]` row-major; row `i` is component `i` (radians per unit coefficient).
    pub components: Vec<f32>,
    /// `[45]`, the finger pose with all coefficients zero (radians).
    pub mean: Vec<f32>,
}

/// The arrays of a hand rig, in the layout of the hand format (`docs/formats.md`). `V` is the
/// vertex count, `F` the face count. Positions are metres in the rig's own frame, the frame the
/// forward's global orient rotates about the wrist. The kinematic tree is MANO's
/// ([`super::MANO_PARENTS`]) and not stored here.
#[derive(Clone, Debug, PartialEq)]
pub struct HandRigParts {
    /// The hand this rig is.
    pub side: Side,
    /// A short name (e.g. `procedural-v1`, `MANO_RIGHT`).
    pub name: String,
    /// Where the rig comes from and under which licence.
    pub source: String,
    /// `[V]` rest-pose vertices at β = 0, metres.
    pub v_template: Vec<Vec3>,
    /// `[V, 3, 10]` row-major: the offset of vertex `v`, coordinate `c`, per unit of `β_k` (metres).
    pub shapedirs: Vec<f32>,
    /// `[V, 3, 135]` row-major: the offset of vertex `v`, coordinate `c`, per unit of pose feature
    /// `k = 9·(j − 1) + 3·row + col`, the element `(R_j − I)[row, col]` of joint `j` in 1..15
    /// (metres).
    pub posedirs: Vec<f32>,
    /// `[16, V]` row-major: joint `j` at rest is `Σ_v J_regressor[j, v] · v_shaped[v]`.
    pub j_regressor: Vec<f32>,
    /// `[V, 16]` row-major skin weights; each row sums to 1.
    pub weights: Vec<f32>,
    /// Triangles, counter-clockwise seen from outside (normals point outward).
    pub faces: Vec<[u32; 3]>,
    /// The fingertip vertices, in the order index, middle, pinky, ring, thumb.
    pub tip_vertex_ids: [u32; NUM_TIPS],
    /// MANO's pose PCA, where the rig has one.
    pub pose_pca: Option<PosePca>,
}

/// A validated hand rig: [`HandRigParts`] whose sizes agree, whose values are finite, whose skin
/// weights sum to 1 per vertex and whose faces and fingertips name existing vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct HandRig {
    parts: HandRigParts,
    /// What skinning reads per vertex, derived from `parts`.
    terms: SkinTerms,
}

impl HandRig {
    /// Validates `parts`; [`Error::InvalidArgument`] lists every problem found.
    pub fn new(parts: HandRigParts) -> Result<Self> {
        let problems = rig_problems(&parts);
        if problems.is_empty() {
            Ok(Self::validated(parts))
        } else {
            Err(Error::invalid("hand rig", format!("`{}`: {}", parts.name, problems.join("; "))))
        }
    }

    fn validated(parts: HandRigParts) -> Self {
        Self { terms: SkinTerms::of(&parts), parts }
    }

    /// The per-vertex terms skinning reads.
    pub(super) fn terms(&self) -> &SkinTerms {
        &self.terms
    }

    /// The rig's arrays.
    pub fn parts(&self) -> &HandRigParts {
        &self.parts
    }

    /// The rig's arrays, by value.
    pub fn into_parts(self) -> HandRigParts {
        self.parts
    }

    /// The hand this rig is.
    pub fn side(&self) -> Side {
        self.parts.side
    }

    /// The number of vertices `V`.
    pub fn vertex_count(&self) -> usize {
        self.parts.v_template.len()
    }

    /// The triangles, counter-clockwise seen from outside.
    pub fn faces(&self) -> &[[u32; 3]] {
        &self.parts.faces
    }

    /// The fingertip vertices, in the order index, middle, pinky, ring, thumb.
    pub fn tip_vertex_ids(&self) -> [u32; NUM_TIPS] {
        self.parts.tip_vertex_ids
    }

    /// The rest-pose mesh at β = 0 (metres, the rig's frame).
    pub fn template_mesh(&self) -> TriMesh {
        TriMesh { positions: self.parts.v_template.clone(), faces: self.parts.faces.clone() }
    }

    /// The same rig for the other hand: every position and offset mirrored `x → −x`, pose
    /// correctives re-signed for mirrored poses (`R → M R M`), PCA components mirrored per joint
    /// (axis-angle `(x, y, z) → (x, −y, −z)`), and face winding reversed so normals still point
    /// outward. For a mirrored pose and wrist it skins to the mirror image of this rig's mesh.
    /// Mirroring twice gives back this rig exactly.
    pub fn mirrored(&self) -> HandRig {
        let p = &self.parts;
        // M = diag(−1, 1, 1): coordinate 0 flips.
        let m = |c: usize| if c == 0 { -1.0f32 } else { 1.0 };
        let shapedirs = p
            .shapedirs
            .chunks_exact(3 * NUM_BETAS)
            .flat_map(|vertex| {
                vertex
                    .chunks_exact(NUM_BETAS)
                    .enumerate()
                    .flat_map(move |(c, d)| d.iter().map(move |&x| x * m(c)))
            })
            .collect();
        // (M R M − I)[r, c] = m_r m_c (R − I)[r, c], so the corrective of coordinate `axis` for
        // feature (r, c) must carry m_axis · m_r · m_c to stay the mirror image.
        let posedirs = p
            .posedirs
            .chunks_exact(NUM_POSE_FEATURES)
            .enumerate()
            .flat_map(|(row, dirs)| {
                let axis = row % 3;
                dirs.iter().enumerate().map(move |(k, &x)| {
                    let (r, c) = ((k % 9) / 3, k % 3);
                    x * m(axis) * m(r) * m(c)
                })
            })
            .collect();
        let pose_pca = p.pose_pca.as_ref().map(|pca| PosePca {
            components: pca.components.chunks_exact(3).flat_map(mirror_axis_angle_slice).collect(),
            mean: pca.mean.chunks_exact(3).flat_map(mirror_axis_angle_slice).collect(),
        });
        HandRig::validated(HandRigParts {
            side: p.side.mirrored(),
            name: p.name.clone(),
            source: p.source.clone(),
            v_template: p.v_template.iter().map(|&v| mirror_point(v)).collect(),
            shapedirs,
            posedirs,
            j_regressor: p.j_regressor.clone(),
            weights: p.weights.clone(),
            faces: p.faces.iter().map(|&[a, b, c]| [a, c, b]).collect(),
            tip_vertex_ids: p.tip_vertex_ids,
            pose_pca,
        })
    }

    /// The finger pose (axis-angle of joints 1..15, radians) of MANO PCA `coefficients` (at most
    /// 45; missing ones are zero): `mean + Σᵢ cᵢ · components[i]`. Fails if the rig has no PCA,
    /// or on too many or non-finite coefficients.
    pub fn finger_pose_from_pca(&self, coefficients: &[f32]) -> Result<[Vec3; NUM_JOINTS - 1]> {
        let what = "pose PCA coefficients";
        let Some(pca) = &self.parts.pose_pca else {
            return Err(Error::invalid(what, format!("the rig `{}` has no pose PCA", self.parts.name)));
        };
        if coefficients.len() > FINGER_AXIS_ANGLE_LEN {
            return Err(Error::invalid(
                what,
                format!("{} coefficients given; the PCA has {FINGER_AXIS_ANGLE_LEN}", coefficients.len()),
            ));
        }
        if let Some(i) = coefficients.iter().position(|c| !c.is_finite()) {
            return Err(Error::invalid(what, format!("coefficient {i} is {}", coefficients[i])));
        }
        let mut pose = pca.mean.clone();
        for (c, component) in coefficients.iter().zip(pca.components.chunks_exact(FINGER_AXIS_ANGLE_LEN)) {
            pose.iter_mut().zip(component).for_each(|(p, &d)| *p += c * d);
        }
        Ok(std::array::from_fn(|j| Vec3::from_slice(&pose[3 * j..3 * j + 3])))
    }
}

fn mirror_axis_angle_slice(aa: &[f32]) -> [f32; 3] {
    mirror_axis_angle(Vec3::from_slice(aa)).to_array()
}

/// Every way `p` fails to be a valid rig (empty when it is one).
pub(crate) fn rig_problems(p: &HandRigParts) -> Vec<String> {
    let v = p.v_template.len();
    if v == 0 {
        return vec!["`v_template` has no vertices".to_owned()];
    }
    let mut problems = Vec::new();
    let mut sized = |name: &str, len: usize, dims: &str, want: usize| {
        if len != want {
            problems.push(format!("`{name}` holds {len} values; {dims} with V = {v} needs {want}"));
        }
    };
    sized("shapedirs", p.shapedirs.len(), "[V, 3, 10]", v * 3 * NUM_BETAS);
    sized("posedirs", p.posedirs.len(), "[V, 3, 135]", v * 3 * NUM_POSE_FEATURES);
    sized("J_regressor", p.j_regressor.len(), "[16, V]", NUM_JOINTS * v);
    sized("weights", p.weights.len(), "[V, 16]", v * NUM_JOINTS);
    if let Some(pca) = &p.pose_pca {
        sized("hands_components", pca.components.len(), "[45, 45]", FINGER_AXIS_ANGLE_LEN.pow(2));
        sized("hands_mean", pca.mean.len(), "[45]", FINGER_AXIS_ANGLE_LEN);
    }
    if !problems.is_empty() {
        return problems;
    }
    let template: Vec<f32> = p.v_template.iter().flat_map(|v| v.to_array()).collect();
    let mut floats: Vec<(&str, &[f32])> = vec![
        ("v_template", &template),
        ("shapedirs", &p.shapedirs),
        ("posedirs", &p.posedirs),
        ("J_regressor", &p.j_regressor),
        ("weights", &p.weights),
    ];
    if let Some(pca) = &p.pose_pca {
        floats.extend([("hands_components", pca.components.as_slice()), ("hands_mean", &pca.mean)]);
    }
    for (name, values) in floats {
        let bad = values.iter().filter(|x| !x.is_finite()).count();
        if bad > 0 {
            problems.push(format!("`{name}` has {bad} NaN/Inf values out of {}", values.len()));
        }
    }
    let sums: Vec<f32> = p.weights.chunks_exact(NUM_JOINTS).map(|row| row.iter().sum()).collect();
    // Written so that a NaN sum counts as off.
    let sums_to_one = |s: f32| (s - 1.0).abs() <= WEIGHT_SUM_TOLERANCE;
    let off: Vec<usize> = (0..v).filter(|&i| !sums_to_one(sums[i])).collect();
    if let Some(&first) = off.first() {
        problems.push(format!(
            "`weights`: {} of {v} vertices have weights that do not sum to 1 (within {WEIGHT_SUM_TOLERANCE}); \
             the first is vertex {first}, summing to {}",
            off.len(),
            sums[first]
        ));
    }
    if p.faces.is_empty() {
        problems.push("`faces` is empty".to_owned());
    }
    let bad_faces: Vec<usize> =
        (0..p.faces.len()).filter(|&f| p.faces[f].iter().any(|&i| i as usize >= v)).collect();
    if let Some(&first) = bad_faces.first() {
        problems.push(format!(
            "`faces`: {} faces use a vertex index outside 0..{v}; the first is face {first}, {:?}",
            bad_faces.len(),
            p.faces[first]
        ));
    }
    if let Some(k) = p.tip_vertex_ids.iter().position(|&i| i as usize >= v) {
        problems.push(format!(
            "`tip_vertex_ids`: fingertip {k} is vertex {} but there are {v} vertices",
            p.tip_vertex_ids[k]
        ));
    }
    problems
}

/// A hand model for both hands: the canonical right rig and its mirror image, the left rig.
///
/// Batched forwards run every hand through the right rig: a left hand's pose, wrist and outputs
/// are mirrored (DESIGN.md §3), which gives the same vertices as skinning the left rig directly
/// (a test checks this). Meshes for export take their faces from [`HandModel::rig`] of the hand's
/// side, so left-hand normals point outward too.
#[derive(Clone, Debug, PartialEq)]
pub struct HandModel {
    right: HandRig,
    left: HandRig,
}

impl HandModel {
    /// A model from a rig of either side; a left rig is mirrored into the canonical right rig.
    pub fn new(rig: HandRig) -> Self {
        let right = match rig.side() {
            Side::Right => rig,
            Side::Left => rig.mirrored(),
        };
        let left = right.mirrored();
        Self { right, left }
    }

    /// Loads a hand-format file ([`HandRig::load`]) of either side.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self> {
        Ok(Self::new(HandRig::load(path)?))
    }

    /// The hand model of an opened hand-format file ([`HandRig::from_file`]), e.g. one read
    /// from memory ([`crate::weights::WeightFile::from_bytes`]).
    pub fn from_file(file: &crate::weights::WeightFile) -> Result<Self> {
        Ok(Self::new(HandRig::from_file(file)?))
    }

    /// The canonical right rig.
    pub fn right(&self) -> &HandRig {
        &self.right
    }

    /// The left rig: the mirror image of the right rig, faces rewound to point outward.
    pub fn left(&self) -> &HandRig {
        &self.left
    }

    /// The rig of `side`.
    pub fn rig(&self, side: Side) -> &HandRig {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }
}
