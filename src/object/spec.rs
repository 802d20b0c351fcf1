//! User objects on disk: one OBJ file per part and a JSON joint spec (`duethoi.object/1`,
//! documented in `docs/formats.md`), read with [`ArticulatedObject::load`] and written with
//! [`ArticulatedObject::save`].

use std::fs;
use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::model::{check_parts_fit_joint, validated_range};
use super::{ArticulatedObject, Joint, JointRange, ObjectInfo, ObjectProblem, Part, PartId, Wording};
use crate::error::{Error, Result};
use crate::geometry::obj::{read_obj, write_obj};

/// The `format` value of an object spec.
pub const SPEC_FORMAT: &str = "duethoi.object/1";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecFile {
    format: String,
    name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    category: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    description: Option<String>,
    #[serde(default = "default_units")]
    units: String,
    #[serde(default = "default_angle_units")]
    angle_units: String,
    parts: SpecParts,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    joint: Option<SpecJoint>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    wording: Option<Wording>,
    #[serde(default)]
    unseen: bool,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecParts {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    base: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    moving: Option<PathBuf>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpecJoint {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    axis: Option<[f32; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pivot: Option<[f32; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    range: Option<[f32; 2]>,
}

fn default_units() -> String {
    "m".into()
}

fn default_angle_units() -> String {
    "rad".into()
}

/// Metres per unit of a length unit name.
fn metres_per(units: &str) -> std::result::Result<f32, ObjectProblem> {
    match units {
        "m" => Ok(1.0),
        "cm" => Ok(0.01),
        "mm" => Ok(0.001),
        other => Err(ObjectProblem::UnknownUnits {
            what: "units",
            value: other.into(),
            expected: "\"m\", \"cm\" or \"mm\"",
        }),
    }
}

/// Radians per unit of an angle unit name.
fn radians_per(units: &str) -> std::result::Result<f32, ObjectProblem> {
    match units {
        "rad" => Ok(1.0),
        "deg" => Ok(std::f32::consts::PI / 180.0),
        other => Err(ObjectProblem::UnknownUnits {
            what: "angle_units",
            value: other.into(),
            expected: "\"rad\" or \"deg\"",
        }),
    }
}

impl SpecJoint {
    /// The joint in metres and radians. Checks that the type is known, that the fields its type
    /// needs are given and no others, and the range as written (before unit conversion).
    fn to_joint(&self, metres: f32, radians: f32) -> std::result::Result<Joint, ObjectProblem> {
        let kind: &'static str = match self.kind.as_str() {
            "rigid" => "rigid",
            "revolute" => "revolute",
            "prismatic" => "prismatic",
            other => return Err(ObjectProblem::UnknownJointType(other.into())),
        };
        let fields =
            [("axis", self.axis.is_some()), ("pivot", self.pivot.is_some()), ("range", self.range.is_some())];
        for (field, given) in fields {
            let needed = match kind {
                "rigid" => false,
                "prismatic" => field != "pivot",
                _ => true,
            };
            match (needed, given) {
                (true, false) => return Err(ObjectProblem::MissingJointField { joint: kind, field }),
                (false, true) => return Err(ObjectProblem::UnusedJointField { joint: kind, field }),
                _ => {}
            }
        }
        let axis = Vec3::from_array(self.axis.unwrap_or_default());
        let pivot = Vec3::from_array(self.pivot.unwrap_or_default()) * metres;
        let [min, max] = self.range.unwrap_or_default();
        // Checked as written, so that an error quotes the user's numbers.
        let range = validated_range(JointRange { min, max })?;
        let scaled = |scale: f32| JointRange { min: range.min * scale, max: range.max * scale };
        Ok(match kind {
            "rigid" => Joint::Rigid,
            "prismatic" => Joint::Prismatic { axis, range: scaled(metres) },
            _ => Joint::Revolute { axis, pivot, range: scaled(radians) },
        })
    }
}

impl ArticulatedObject {
    /// Reads a user object from its JSON spec at `spec_path` and the OBJ files it names (paths
    /// relative to the spec's folder, or absolute). Lengths are scaled from the spec's `units` to
    /// metres and angles from `angle_units` to radians; the axis is normalised.
    ///
    /// Errors name the file at fault: [`Error::Io`] for a file that cannot be read,
    /// [`Error::ObjFormat`] for a broken OBJ (with the line), and [`Error::ObjectFile`] for a
    /// spec that is not valid JSON or breaks the schema (unknown joint type or units, a missing
    /// part or joint field, a zero axis, a reversed range) or a part mesh that is not closed and
    /// outward.
    pub fn load(spec_path: &Path) -> Result<Self> {
        let spec_error = |problem| Error::ObjectFile { path: spec_path.to_path_buf(), problem };
        crate::limits::check_file_size(spec_path)?;
        let text = fs::read_to_string(spec_path)
            .map_err(|source| Error::Io { path: spec_path.to_path_buf(), source })?;
        let spec: SpecFile =
            serde_json::from_str(&text).map_err(|e| spec_error(ObjectProblem::Json(e.to_string())))?;
        if spec.format != SPEC_FORMAT {
            return Err(spec_error(ObjectProblem::UnsupportedFormat(spec.format)));
        }
        let metres = metres_per(&spec.units).map_err(spec_error)?;
        let radians = radians_per(&spec.angle_units).map_err(spec_error)?;
        let joint = match &spec.joint {
            Some(j) => j.to_joint(metres, radians).and_then(Joint::validated).map_err(spec_error)?,
            None => Joint::Rigid,
        };
        let Some(base_file) = &spec.parts.base else {
            return Err(spec_error(ObjectProblem::MissingPart {
                part: PartId::Base,
                reason: "every object has one (\"parts\": {\"base\": \"FILE.obj\"})",
            }));
        };
        check_parts_fit_joint(spec.parts.moving.is_some(), &joint).map_err(spec_error)?;

        let folder = spec_path.parent().unwrap_or(Path::new(""));
        let read_part = |id: PartId, file: &Path| -> Result<Part> {
            let path = folder.join(file);
            let mut mesh = read_obj(&path)?;
            mesh.positions.iter_mut().for_each(|p| *p *= metres);
            Part::new(&mesh).map_err(|problem| Error::ObjectFile {
                path,
                problem: ObjectProblem::Mesh { part: id, problem },
            })
        };
        let base = read_part(PartId::Base, base_file)?;
        let moving = spec.parts.moving.as_deref().map(|f| read_part(PartId::Moving, f)).transpose()?;
        let info = ObjectInfo {
            category: spec.category.unwrap_or_else(|| spec.name.clone()),
            description: spec.description.unwrap_or_default(),
            wording: spec.wording.unwrap_or_else(|| Wording {
                noun: spec.name.replace('_', " "),
                articulation: None,
                handling: Vec::new(),
            }),
            unseen: spec.unseen,
            name: spec.name,
        };
        Self::from_parts(info, base, moving, joint).map_err(spec_error)
    }

    /// Writes the object into `folder` (which must exist) as `NAME.json` with `NAME.base.obj`
    /// and, if articulated, `NAME.moving.obj`, where NAME is the object's name with characters
    /// other than letters, digits, `-` and `_` replaced by `_`. Returns the spec's path.
    ///
    /// The moving part is written as it is at articulation `gamma` (rad or m, inside the joint
    /// range), which becomes the new rest pose: the written range is shifted by `−gamma`. Files
    /// are in metres and radians. Each file is written atomically; a failed write leaves the
    /// file it was writing as it was. `gamma` outside the range is an
    /// [`Error::InvalidArgument`].
    pub fn save(&self, folder: &Path, gamma: f32) -> Result<PathBuf> {
        let range = self.joint_range();
        if !range.contains(gamma) {
            return Err(Error::invalid(
                "articulation",
                format!(
                    "{gamma} lies outside the joint range [{}, {}] of '{}'",
                    range.min,
                    range.max,
                    self.name()
                ),
            ));
        }
        let stem: String = self
            .name()
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' })
            .collect();
        let shifted = JointRange { min: range.min - gamma, max: range.max - gamma };
        let joint = match *self.joint() {
            Joint::Rigid => None,
            Joint::Revolute { axis, pivot, .. } => Some(SpecJoint {
                kind: "revolute".into(),
                axis: Some(axis.to_array()),
                pivot: Some(pivot.to_array()),
                range: Some([shifted.min, shifted.max]),
            }),
            Joint::Prismatic { axis, .. } => Some(SpecJoint {
                kind: "prismatic".into(),
                axis: Some(axis.to_array()),
                pivot: None,
                range: Some([shifted.min, shifted.max]),
            }),
        };
        let file_of = |id: PartId| PathBuf::from(format!("{stem}.{}.obj", id.name()));
        let info = self.info();
        let spec = SpecFile {
            format: SPEC_FORMAT.into(),
            name: info.name.clone(),
            category: Some(info.category.clone()),
            description: Some(info.description.clone()),
            units: default_units(),
            angle_units: default_angle_units(),
            parts: SpecParts {
                base: Some(file_of(PartId::Base)),
                moving: self.part(PartId::Moving).map(|_| file_of(PartId::Moving)),
            },
            joint,
            wording: Some(info.wording.clone()),
            unseen: info.unseen,
        };
        let rest = super::ObjectState::at_rest(gamma);
        for (id, part) in self.parts() {
            let mesh = part.mesh().transformed(&self.part_transform(id, &rest));
            let comment =
                format!("{} ({}), {} part, metres, written by duethoi", info.name, info.category, id);
            write_obj(&folder.join(file_of(id)), &mesh, &comment)?;
        }
        let spec_path = folder.join(format!("{stem}.json"));
        let mut json = serde_json::to_string_pretty(&spec)
            .map_err(|e| Error::Io { path: spec_path.clone(), source: e.into() })?;
        json.push('\n');
        crate::files::write_atomically(&spec_path, json.as_bytes())?;
        Ok(spec_path)
    }
}
