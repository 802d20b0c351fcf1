//! The hand format `duethoi.hand/1` (`docs/formats.md`): a safetensors file holding a rig's
//! arrays in MANO's layout, with a [`HandConfig`] as JSON under the metadata key `config`.

use std::collections::BTreeMap;
use std::path::Path;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::rig::{rig_problems, HandRig, HandRigParts, PosePca, Side};
use super::{FINGER_AXIS_ANGLE_LEN, MANO_PARENTS, NUM_BETAS, NUM_JOINTS, NUM_POSE_FEATURES, NUM_TIPS};
use crate::error::{Error, Result};
use crate::tensor::HostTensor;
use crate::weights::{save_weights_with_indices, IndexTensor, StoreDtype, WeightFile, WeightLoader};

/// The value of the config's `format` field.
pub const HAND_FORMAT: &str = "duethoi.hand/1";

/// The value of the config's `translation` field: the hand state's `T` is the world position of
/// the wrist joint 0 (the forward places joint 0 at `T`), not MANO's `transl`.
pub const TRANSLATION_CONVENTION: &str = "wrist_joint";

/// The config of a hand-format file (JSON under the safetensors metadata key `config`). Fields
/// beyond these are allowed and ignored.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HandConfig {
    /// Always [`HAND_FORMAT`].
    pub format: String,
    /// The hand the arrays describe.
    pub side: Side,
    /// A short name of the rig.
    pub name: String,
    /// Where the rig comes from and under which licence.
    pub source: String,
    /// Always [`TRANSLATION_CONVENTION`].
    pub translation: String,
}

/// `(name, columns)` of the two tensors whose leading axis sets `V` and `F`.
const SIZED_BY: [(&str, usize); 2] = [("v_template", 3), ("faces", 3)];

impl HandRig {
    /// Reads and validates a hand-format file (`docs/formats.md`).
    ///
    /// Fails with [`Error::Io`] or [`Error::WeightFormat`] for an unreadable file,
    /// [`Error::Config`] for a config that is missing or not `duethoi.hand/1`, and one
    /// [`Error::WeightMismatch`] listing every tensor that is missing, misshapen, of the wrong
    /// dtype or non-finite, and then every rule the values break: parents other than MANO's,
    /// face or fingertip indices out of range, skin weights that do not sum to 1.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_file(&WeightFile::open(path)?)
    }

    /// [`HandRig::load`] on an opened file.
    pub fn from_file(file: &WeightFile) -> Result<Self> {
        let config_error = |message: String| Error::Config { path: file.path().to_path_buf(), message };
        let config: HandConfig = file.config_as()?;
        if config.format != HAND_FORMAT {
            return Err(config_error(format!(
                "format is {:?}; this is not a hand file this engine reads ({HAND_FORMAT:?})",
                config.format
            )));
        }
        if config.translation != TRANSLATION_CONVENTION {
            return Err(config_error(format!(
                "translation is {:?}; {HAND_FORMAT} drives the rig by the wrist joint's position \
                 ({TRANSLATION_CONVENTION:?})",
                config.translation
            )));
        }
        let mismatch = |problems| Error::WeightMismatch { path: file.path().to_path_buf(), problems };

        let sizes: Vec<std::result::Result<usize, String>> =
            SIZED_BY.iter().map(|&(name, cols)| leading_dim(file, name, cols)).collect();
        let problems: Vec<String> = sizes.iter().filter_map(|s| s.clone().err()).collect();
        let [Ok(v), Ok(f)] = [&sizes[0], &sizes[1]].map(Clone::clone) else {
            return Err(mismatch(problems));
        };
        let path = file.path().display();
        crate::limits::check(
            format!("{path}: vertices (v_template)"),
            v,
            crate::limits::MAX_HAND_VERTICES,
            "MAX_HAND_VERTICES",
        )?;
        crate::limits::check(format!("{path}: faces"), f, crate::limits::MAX_MESH_FACES, "MAX_MESH_FACES")?;

        let mut loader = WeightLoader::new(file);
        let v_template = loader.take("v_template", &[v, 3]);
        let shapedirs = loader.take("shapedirs", &[v, 3, NUM_BETAS]);
        let posedirs = loader.take("posedirs", &[v, 3, NUM_POSE_FEATURES]);
        let j_regressor = loader.take("J_regressor", &[NUM_JOINTS, v]);
        let weights = loader.take("weights", &[v, NUM_JOINTS]);
        let parents = loader.take_indices("kintree_parents", &[NUM_JOINTS]);
        let faces = loader.take_indices("faces", &[f, 3]);
        let tips = loader.take_indices("tip_vertex_ids", &[NUM_TIPS]);
        let components = loader.take_optional("hands_components", &[FINGER_AXIS_ANGLE_LEN; 2]);
        let mean = loader.take_optional("hands_mean", &[FINGER_AXIS_ANGLE_LEN]);
        loader.finish()?;

        let mut problems = Vec::new();
        if parents != MANO_PARENTS.map(i64::from) {
            problems.push(format!(
                "`kintree_parents` is {parents:?}; the hand format uses MANO's tree {MANO_PARENTS:?} \
                 (joints 0 wrist, 1–3 index, 4–6 middle, 7–9 pinky, 10–12 ring, 13–15 thumb)"
            ));
        }
        let faces = vertex_indices("faces", &faces, v, &mut problems);
        let tips = vertex_indices("tip_vertex_ids", &tips, v, &mut problems);
        let pose_pca = match (components, mean) {
            (Some(c), Some(m)) => Some(PosePca { components: c.into_data(), mean: m.into_data() }),
            (None, None) => None,
            (c, _) => {
                let (has, lacks) = if c.is_some() {
                    ("hands_components", "hands_mean")
                } else {
                    ("hands_mean", "hands_components")
                };
                problems
                    .push(format!("`{has}` is present but `{lacks}` is missing; the pose PCA needs both"));
                None
            }
        };
        let parts = HandRigParts {
            side: config.side,
            name: config.name,
            source: config.source,
            v_template: v_template.data().chunks_exact(3).map(Vec3::from_slice).collect(),
            shapedirs: shapedirs.into_data(),
            posedirs: posedirs.into_data(),
            j_regressor: j_regressor.into_data(),
            weights: weights.into_data(),
            faces: faces.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
            tip_vertex_ids: std::array::from_fn(|k| tips[k]),
            pose_pca,
        };
        problems.extend(rig_problems(&parts));
        if problems.is_empty() {
            HandRig::new(parts)
        } else {
            Err(mismatch(problems))
        }
    }

    /// Writes the rig as a hand-format file (floats as `F32`, indices as `I64`), atomically
    /// (see [`crate::save_weights`]).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let p = self.parts();
        let v = self.vertex_count();
        let float = |shape: &[usize], data: Vec<f32>| HostTensor::new(shape, data);
        let mut tensors = BTreeMap::from([
            (
                "v_template".to_owned(),
                float(&[v, 3], p.v_template.iter().flat_map(|x| x.to_array()).collect())?,
            ),
            ("shapedirs".to_owned(), float(&[v, 3, NUM_BETAS], p.shapedirs.clone())?),
            ("posedirs".to_owned(), float(&[v, 3, NUM_POSE_FEATURES], p.posedirs.clone())?),
            ("J_regressor".to_owned(), float(&[NUM_JOINTS, v], p.j_regressor.clone())?),
            ("weights".to_owned(), float(&[v, NUM_JOINTS], p.weights.clone())?),
        ]);
        if let Some(pca) = &p.pose_pca {
            tensors.insert(
                "hands_components".to_owned(),
                float(&[FINGER_AXIS_ANGLE_LEN; 2], pca.components.clone())?,
            );
            tensors.insert("hands_mean".to_owned(), float(&[FINGER_AXIS_ANGLE_LEN], pca.mean.clone())?);
        }
        let indices = BTreeMap::from([
            (
                "kintree_parents".to_owned(),
                IndexTensor::new(&[NUM_JOINTS], MANO_PARENTS.map(i64::from).to_vec())?,
            ),
            (
                "faces".to_owned(),
                IndexTensor::new(
                    &[p.faces.len(), 3],
                    p.faces.iter().flatten().map(|&i| i64::from(i)).collect(),
                )?,
            ),
            (
                "tip_vertex_ids".to_owned(),
                IndexTensor::new(&[NUM_TIPS], p.tip_vertex_ids.map(i64::from).to_vec())?,
            ),
        ]);
        let config = HandConfig {
            format: HAND_FORMAT.to_owned(),
            side: p.side,
            name: p.name.clone(),
            source: p.source.clone(),
            translation: TRANSLATION_CONVENTION.to_owned(),
        };
        save_weights_with_indices(path, &tensors, &indices, &config, StoreDtype::F32)
    }
}

/// The leading axis of `name` if its shape is `[N, cols]`, else the problem.
fn leading_dim(file: &WeightFile, name: &str, cols: usize) -> std::result::Result<usize, String> {
    match file.entry(name) {
        None => Err(format!("missing: `{name}` (expected shape [N, {cols}])")),
        Some(e) if e.shape.len() == 2 && e.shape[1] == cols && e.shape[0] > 0 => Ok(e.shape[0]),
        Some(e) => {
            Err(format!("misshapen: `{name}` expected shape [N, {cols}] with N ≥ 1, found {:?}", e.shape))
        }
    }
}

/// `values` as vertex indices below `v`; out-of-range values become 0 and are reported (count
/// and the first) in `problems`.
fn vertex_indices(name: &str, values: &[i64], v: usize, problems: &mut Vec<String>) -> Vec<u32> {
    let in_range = |i: i64| u32::try_from(i).ok().filter(|&i| (i as usize) < v);
    let bad: Vec<usize> = (0..values.len()).filter(|&k| in_range(values[k]).is_none()).collect();
    if let Some(&first) = bad.first() {
        problems.push(format!(
            "`{name}`: {} indices lie outside 0..{v} (the vertex count); the first is element {first}, {}",
            bad.len(),
            values[first]
        ));
    }
    values.iter().map(|&i| in_range(i).unwrap_or(0)).collect()
}
