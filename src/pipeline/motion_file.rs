//! The motion file `duethoi.motion/1` (docs/formats.md, with its JSON Schema): a [`Motion`] as
//! JSON, written atomically and read back with every value checked.

use std::path::Path;

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use super::motion::{HandMotion, Motion, MotionObject, ObjectOrigin};
use super::request::Placement;
use crate::error::{Error, Result};
use crate::geometry::rotation::rot6d_to_matrix;
use crate::hand::{HandPose, NUM_BETAS, NUM_OUTPUT_JOINTS};
use crate::object::ObjectState;

/// The `format` field of a motion file.
pub const MOTION_FORMAT: &str = "duethoi.motion/1";

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MotionFile {
    format: String,
    model: String,
    seed: u64,
    fps: f32,
    frames: usize,
    text: String,
    object: ObjectFile,
    object_track: ObjectTrackFile,
    hands: HandsFile,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectFile {
    name: String,
    source: String,
    placement: PlacementFile,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlacementFile {
    translation_m: [f32; 3],
    rotation_xyzw: [f32; 4],
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectTrackFile {
    translation_m: Vec<[f32; 3]>,
    rot6d: Vec<[f32; 6]>,
    articulation: Vec<f32>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HandsFile {
    left: Option<HandFile>,
    right: Option<HandFile>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HandFile {
    betas: [f32; NUM_BETAS],
    wrist_m: Vec<[f32; 3]>,
    /// 96 numbers per frame (serde has no arrays that long).
    pose_rot6d: Vec<Vec<f32>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    joints_m: Option<Vec<Vec<[f32; 3]>>>,
}

impl HandFile {
    fn of(hand: &HandMotion) -> Self {
        Self {
            betas: hand.betas,
            wrist_m: hand.wrist_m.iter().map(|w| w.to_array()).collect(),
            pose_rot6d: hand.poses.iter().map(|p| p.to_rot6d().to_vec()).collect(),
            joints_m: hand
                .joints_m
                .as_ref()
                .map(|frames| frames.iter().map(|j| j.iter().map(|p| p.to_array()).collect()).collect()),
        }
    }

    fn into_hand(self, frames: usize, side: &str) -> std::result::Result<HandMotion, String> {
        let at = |what: &str| format!("hands.{side}.{what}");
        check_finite(&at("betas"), &self.betas)?;
        check_frames(&at("wrist_m"), self.wrist_m.len(), frames)?;
        check_frames(&at("pose_rot6d"), self.pose_rot6d.len(), frames)?;
        let wrist_m = vec3s(&at("wrist_m"), &self.wrist_m)?;
        let poses = self
            .pose_rot6d
            .iter()
            .enumerate()
            .map(|(i, p)| {
                HandPose::from_rot6d(p)
                    .map_err(|e| format!("{}[{i}]: {}", at("pose_rot6d"), error_message(e)))
            })
            .collect::<std::result::Result<_, _>>()?;
        let joints_m = match self.joints_m {
            None => None,
            Some(frames_joints) => {
                check_frames(&at("joints_m"), frames_joints.len(), frames)?;
                let joints = frames_joints
                    .iter()
                    .enumerate()
                    .map(|(i, joints)| {
                        let what = format!("{}[{i}]", at("joints_m"));
                        let joints = vec3s(&what, joints)?;
                        <[Vec3; NUM_OUTPUT_JOINTS]>::try_from(joints).map_err(|j| {
                            format!("{what}: {} joints; a hand has {NUM_OUTPUT_JOINTS}", j.len())
                        })
                    })
                    .collect::<std::result::Result<_, _>>()?;
                Some(joints)
            }
        };
        Ok(HandMotion { betas: self.betas, wrist_m, poses, joints_m })
    }
}

impl Motion {
    /// The motion as `duethoi.motion/1` JSON (compact, one line, then a newline).
    pub fn to_json(&self) -> String {
        let placement = &self.object.placement;
        let file = MotionFile {
            format: MOTION_FORMAT.to_string(),
            model: self.model.clone(),
            seed: self.seed,
            fps: self.fps,
            frames: self.frames(),
            text: self.text.clone(),
            object: ObjectFile {
                name: self.object.name.clone(),
                source: self.object.origin.name().to_string(),
                placement: PlacementFile {
                    translation_m: placement.translation_m.to_array(),
                    rotation_xyzw: placement.rotation.to_array(),
                },
            },
            object_track: ObjectTrackFile {
                translation_m: self.object_states.iter().map(|s| s.translation.to_array()).collect(),
                rot6d: self.object_states.iter().map(|s| s.rot6d).collect(),
                articulation: self.object_states.iter().map(|s| s.articulation).collect(),
            },
            hands: HandsFile {
                left: self.left.as_ref().map(HandFile::of),
                right: self.right.as_ref().map(HandFile::of),
            },
        };
        let mut text =
            serde_json::to_string(&file).expect("a motion serialises (no maps with non-string keys)");
        text.push('\n');
        text
    }

    /// A motion from `duethoi.motion/1` JSON. `path` names the source in errors. Fails with
    /// [`Error::MotionFormat`] on malformed JSON, an unknown or missing field, another format,
    /// track lengths that disagree with `frames`, non-finite numbers or rotations that are not
    /// rotations.
    pub fn from_json(text: &str, path: &Path) -> Result<Motion> {
        let bad = |message: String| Error::MotionFormat { path: path.to_path_buf(), message };
        let file: MotionFile = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        file.into_motion().map_err(bad)
    }

    /// Writes the motion's JSON to `path` atomically.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        crate::files::write_atomically(path, self.to_json().as_bytes())
    }

    /// Reads a motion file.
    pub fn read_json(path: &Path) -> Result<Motion> {
        crate::limits::check_file_size(path)?;
        let text =
            std::fs::read_to_string(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        Self::from_json(&text, path)
    }
}

impl MotionFile {
    fn into_motion(self) -> std::result::Result<Motion, String> {
        if self.format != MOTION_FORMAT {
            return Err(format!("format is {:?}; this engine reads {MOTION_FORMAT:?}", self.format));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(format!("fps is {}; it must be positive", self.fps));
        }
        let frames = self.frames;
        if frames == 0 || frames > crate::limits::MAX_FRAMES {
            return Err(format!(
                "frames is {frames}; a motion has 1 to {} frames (duethoi::limits::MAX_FRAMES)",
                crate::limits::MAX_FRAMES
            ));
        }
        let origin = match self.object.source.as_str() {
            "builtin" => ObjectOrigin::Builtin,
            "user" => ObjectOrigin::User,
            other => return Err(format!("object.source is {other:?}; expected \"builtin\" or \"user\"")),
        };
        let p = &self.object.placement;
        check_finite("object.placement.translation_m", &p.translation_m)?;
        check_finite("object.placement.rotation_xyzw", &p.rotation_xyzw)?;
        let rotation = Quat::from_array(p.rotation_xyzw);
        if (rotation.length() - 1.0).abs() > 1e-3 {
            return Err(format!(
                "object.placement.rotation_xyzw {:?} is not a unit quaternion",
                p.rotation_xyzw
            ));
        }
        let placement = Placement { translation_m: Vec3::from_array(p.translation_m), rotation };
        let track = &self.object_track;
        for (what, len) in [
            ("object_track.translation_m", track.translation_m.len()),
            ("object_track.rot6d", track.rot6d.len()),
            ("object_track.articulation", track.articulation.len()),
        ] {
            check_frames(what, len, frames)?;
        }
        let translations = vec3s("object_track.translation_m", &track.translation_m)?;
        check_finite("object_track.articulation", &track.articulation)?;
        let object_states = translations
            .iter()
            .zip(&track.rot6d)
            .zip(&track.articulation)
            .enumerate()
            .map(|(i, ((&t, r), &gamma))| {
                check_finite(&format!("object_track.rot6d[{i}]"), r)?;
                Ok(ObjectState::new(t, rot6d_to_matrix(*r), gamma))
            })
            .collect::<std::result::Result<_, String>>()?;
        let left = self.hands.left.map(|h| h.into_hand(frames, "left")).transpose()?;
        let right = self.hands.right.map(|h| h.into_hand(frames, "right")).transpose()?;
        Ok(Motion {
            fps: self.fps,
            text: self.text,
            model: self.model,
            seed: self.seed,
            object: MotionObject { name: self.object.name, origin, placement },
            object_states,
            left,
            right,
        })
    }
}

fn check_frames(what: &str, len: usize, frames: usize) -> std::result::Result<(), String> {
    if len == frames {
        Ok(())
    } else {
        Err(format!("{what} has {len} entries; frames is {frames}"))
    }
}

fn check_finite(what: &str, values: &[f32]) -> std::result::Result<(), String> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(format!("{what}[{i}] is not finite")),
    }
}

fn vec3s(what: &str, values: &[[f32; 3]]) -> std::result::Result<Vec<Vec3>, String> {
    for (i, v) in values.iter().enumerate() {
        check_finite(&format!("{what}[{i}]"), v)?;
    }
    Ok(values.iter().map(|v| Vec3::from_array(*v)).collect())
}

/// The message of an engine error without its category prefix.
fn error_message(e: Error) -> String {
    match e {
        Error::InvalidArgument { message, .. } => message,
        other => other.to_string(),
    }
}
