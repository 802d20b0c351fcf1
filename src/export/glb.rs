//! A glTF 2.0 binary writer for the scenes the engine exports: triangle meshes (optionally
//! skinned, with up to four joints per vertex), a node tree with translation/rotation, skins with
//! inverse bind matrices, and linearly interpolated translation/rotation keyframes.

use glam::{Mat4, Quat, Vec3};
use serde_json::{json, Value};

use crate::error::{Error, Result};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

/// One triangle mesh with a base colour; `skin` gives each vertex up to four (joint, weight)
/// pairs, joints indexing the skin's joint list, weights summing to 1.
#[derive(Clone, Debug)]
pub struct MeshData {
    pub name: String,
    /// Positions in metres, in the mesh node's frame.
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    /// Linear RGBA in `[0, 1]`.
    pub color: [f32; 4],
    pub skin: Option<(Vec<[u16; 4]>, Vec<[f32; 4]>)>,
}

/// A node: name, parent (an earlier node), local rest transform, and what it carries.
#[derive(Clone, Debug)]
pub struct NodeData {
    pub name: String,
    pub parent: Option<usize>,
    pub translation: Vec3,
    pub rotation: Quat,
    pub mesh: Option<usize>,
    pub skin: Option<usize>,
}

/// A skin: its joint nodes and, per joint, the inverse of the joint's world transform at bind time.
#[derive(Clone, Debug)]
pub struct SkinData {
    pub name: String,
    pub joints: Vec<usize>,
    pub inverse_bind: Vec<Mat4>,
}

/// Keyframes of one node property, one value per frame of the animation.
#[derive(Clone, Debug)]
pub enum AnimationChannel {
    Translation { node: usize, values: Vec<Vec3> },
    Rotation { node: usize, values: Vec<Quat> },
}

/// A scene under construction; [`GlbScene::to_glb`] serialises it.
#[derive(Clone, Debug, Default)]
pub struct GlbScene {
    pub meshes: Vec<MeshData>,
    pub nodes: Vec<NodeData>,
    pub skins: Vec<SkinData>,
    /// Frame rate and channels of the one animation, if any; every channel has `frames` values.
    pub animation: Option<(f32, usize, Vec<AnimationChannel>)>,
    /// What the scene's `extras` carry besides `fps` and `frames`, which [`GlbScene::to_glb`]
    /// writes there from the animation (glTF itself stores no frame rate).
    pub extras: serde_json::Map<String, Value>,
}

/// Accumulates the binary chunk: each accessor gets its own 4-byte-aligned buffer view.
struct Bin {
    bytes: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Bin {
    fn push(&mut self, data: &[u8], target: Option<u32>, accessor: Value) -> usize {
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
        let mut view = json!({"buffer": 0, "byteOffset": self.bytes.len(), "byteLength": data.len()});
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bytes.extend_from_slice(data);
        self.views.push(view);
        let mut accessor = accessor;
        accessor["bufferView"] = json!(self.views.len() - 1);
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    fn vec3s(&mut self, v: &[Vec3], target: Option<u32>, bounds: bool) -> usize {
        let flat: Vec<f32> = v.iter().flat_map(|p| p.to_array()).collect();
        let mut acc = json!({"componentType": FLOAT, "count": v.len(), "type": "VEC3"});
        if bounds {
            let (lo, hi) = v
                .iter()
                .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), &p| {
                    (lo.min(p), hi.max(p))
                });
            acc["min"] = json!(lo.to_array());
            acc["max"] = json!(hi.to_array());
        }
        self.push(bytemuck::cast_slice(&flat), target, acc)
    }
}

fn invalid(message: String) -> Error {
    Error::invalid("glTF export", message)
}

impl GlbScene {
    /// Adds keyframe channels to the scene's animation, creating it at `fps` with `frames` frames;
    /// every contributor must agree on both.
    pub fn add_channels(&mut self, fps: f32, frames: usize, channels: Vec<AnimationChannel>) -> Result<()> {
        match &mut self.animation {
            None => self.animation = Some((fps, frames, channels)),
            Some((f, n, existing)) if *f == fps && *n == frames => existing.extend(channels),
            Some((f, n, _)) => {
                return Err(invalid(format!(
                    "animation is {n} frames at {f} fps; cannot add {frames} at {fps}"
                )));
            }
        }
        Ok(())
    }

    /// Checks references and sizes, then serialises the scene as a `.glb` byte string.
    pub fn to_glb(&self) -> Result<Vec<u8>> {
        self.validate()?;
        let mut bin = Bin { bytes: Vec::new(), views: Vec::new(), accessors: Vec::new() };
        let mut meshes = Vec::new();
        let mut materials = Vec::new();
        for m in &self.meshes {
            let mut attributes = json!({
                "POSITION": bin.vec3s(&m.positions, Some(ARRAY_BUFFER), true),
                "NORMAL": bin.vec3s(&m.normals, Some(ARRAY_BUFFER), false),
            });
            if let Some((joints, weights)) = &m.skin {
                let j: Vec<u16> = joints.iter().flatten().copied().collect();
                let w: Vec<f32> = weights.iter().flatten().copied().collect();
                attributes["JOINTS_0"] = json!(bin.push(
                    bytemuck::cast_slice(&j),
                    Some(ARRAY_BUFFER),
                    json!({"componentType": UNSIGNED_SHORT, "count": joints.len(), "type": "VEC4"})
                ));
                attributes["WEIGHTS_0"] = json!(bin.push(
                    bytemuck::cast_slice(&w),
                    Some(ARRAY_BUFFER),
                    json!({"componentType": FLOAT, "count": weights.len(), "type": "VEC4"})
                ));
            }
            let idx: Vec<u32> = m.triangles.iter().flatten().copied().collect();
            let indices = bin.push(
                bytemuck::cast_slice(&idx),
                Some(ELEMENT_ARRAY_BUFFER),
                json!({"componentType": UNSIGNED_INT, "count": idx.len(), "type": "SCALAR"}),
            );
            materials.push(json!({
                "name": m.name,
                "pbrMetallicRoughness": {"baseColorFactor": m.color, "metallicFactor": 0.0, "roughnessFactor": 0.8},
            }));
            meshes.push(json!({
                "name": m.name,
                "primitives": [{"attributes": attributes, "indices": indices, "material": materials.len() - 1}],
            }));
        }
        let mut nodes: Vec<Value> = self
            .nodes
            .iter()
            .map(|n| {
                let mut v = json!({"name": n.name});
                if n.translation != Vec3::ZERO {
                    v["translation"] = json!(n.translation.to_array());
                }
                if n.rotation != Quat::IDENTITY {
                    v["rotation"] = json!(n.rotation.normalize().to_array());
                }
                if let Some(m) = n.mesh {
                    v["mesh"] = json!(m);
                }
                if let Some(s) = n.skin {
                    v["skin"] = json!(s);
                }
                v
            })
            .collect();
        for (i, n) in self.nodes.iter().enumerate() {
            if let Some(p) = n.parent {
                let children = nodes[p]["children"].as_array().cloned().unwrap_or_default();
                let mut children = children;
                children.push(json!(i));
                nodes[p]["children"] = Value::Array(children);
            }
        }
        let skins: Vec<Value> = self
            .skins
            .iter()
            .map(|s| {
                let flat: Vec<f32> = s.inverse_bind.iter().flat_map(|m| m.to_cols_array()).collect();
                let ibm = bin.push(
                    bytemuck::cast_slice(&flat),
                    None,
                    json!({"componentType": FLOAT, "count": s.inverse_bind.len(), "type": "MAT4"}),
                );
                json!({"name": s.name, "joints": s.joints, "inverseBindMatrices": ibm, "skeleton": s.joints[0]})
            })
            .collect();
        let mut animations = Vec::new();
        if let Some((fps, frames, channels)) = &self.animation {
            let times: Vec<f32> = (0..*frames).map(|i| i as f32 / fps).collect();
            let input = bin.push(
                bytemuck::cast_slice(&times),
                None,
                json!({"componentType": FLOAT, "count": frames, "type": "SCALAR",
                       "min": [times[0]], "max": [times[frames - 1]]}),
            );
            let mut samplers = Vec::new();
            let mut chans = Vec::new();
            for c in channels {
                let (node, path, output) = match c {
                    AnimationChannel::Translation { node, values } => {
                        (*node, "translation", bin.vec3s(values, None, false))
                    }
                    AnimationChannel::Rotation { node, values } => {
                        let flat: Vec<f32> = values.iter().flat_map(|q| q.normalize().to_array()).collect();
                        let out = bin.push(
                            bytemuck::cast_slice(&flat),
                            None,
                            json!({"componentType": FLOAT, "count": values.len(), "type": "VEC4"}),
                        );
                        (*node, "rotation", out)
                    }
                };
                samplers.push(json!({"input": input, "output": output, "interpolation": "LINEAR"}));
                chans.push(json!({"sampler": samplers.len() - 1, "target": {"node": node, "path": path}}));
            }
            animations.push(json!({"name": "motion", "channels": chans, "samplers": samplers}));
        }
        let roots: Vec<usize> = (0..self.nodes.len()).filter(|&i| self.nodes[i].parent.is_none()).collect();
        while bin.bytes.len() % 4 != 0 {
            bin.bytes.push(0);
        }
        let mut extras = self.extras.clone();
        if let Some((fps, frames, _)) = &self.animation {
            extras.insert("fps".into(), json!(fps));
            extras.insert("frames".into(), json!(frames));
        }
        let mut scene = json!({"nodes": roots});
        if !extras.is_empty() {
            scene["extras"] = Value::Object(extras);
        }
        let mut doc = json!({
            "asset": {"version": "2.0", "generator": concat!("duethoi ", env!("CARGO_PKG_VERSION"))},
            "scene": 0,
            "scenes": [scene],
            "nodes": nodes,
            "buffers": [{"byteLength": bin.bytes.len()}],
            "bufferViews": bin.views,
            "accessors": bin.accessors,
        });
        if !meshes.is_empty() {
            doc["meshes"] = json!(meshes);
            doc["materials"] = json!(materials);
        }
        if !skins.is_empty() {
            doc["skins"] = json!(skins);
        }
        if !animations.is_empty() {
            doc["animations"] = json!(animations);
        }
        let mut text =
            serde_json::to_vec(&doc).map_err(|e| invalid(format!("serialising the JSON chunk: {e}")))?;
        while text.len() % 4 != 0 {
            text.push(b' ');
        }
        let total = 12 + 8 + text.len() + 8 + bin.bytes.len();
        let mut out = Vec::with_capacity(total);
        out.extend_from_slice(b"glTF");
        out.extend_from_slice(&2u32.to_le_bytes());
        out.extend_from_slice(&(total as u32).to_le_bytes());
        out.extend_from_slice(&(text.len() as u32).to_le_bytes());
        out.extend_from_slice(b"JSON");
        out.extend_from_slice(&text);
        out.extend_from_slice(&(bin.bytes.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin.bytes);
        Ok(out)
    }

    fn validate(&self) -> Result<()> {
        if self.nodes.is_empty() {
            return Err(invalid("the scene has no nodes".into()));
        }
        for (i, m) in self.meshes.iter().enumerate() {
            let n = m.positions.len();
            if n == 0 || m.triangles.is_empty() {
                return Err(invalid(format!("mesh {:?} is empty", m.name)));
            }
            if m.normals.len() != n {
                return Err(invalid(format!(
                    "mesh {i} {:?}: {} normals for {n} positions",
                    m.name,
                    m.normals.len()
                )));
            }
            if m.positions.iter().chain(&m.normals).any(|p| !p.is_finite()) {
                return Err(invalid(format!("mesh {:?} has non-finite positions or normals", m.name)));
            }
            if let Some(t) = m.triangles.iter().flatten().find(|&&v| v as usize >= n) {
                return Err(invalid(format!("mesh {:?}: index {t} out of range ({n} vertices)", m.name)));
            }
            if let Some((j, w)) = &m.skin {
                if j.len() != n || w.len() != n {
                    return Err(invalid(format!(
                        "mesh {:?}: skin data for {} vertices, mesh has {n}",
                        m.name,
                        j.len()
                    )));
                }
            }
        }
        for (i, node) in self.nodes.iter().enumerate() {
            if node.parent.is_some_and(|p| p >= i) {
                return Err(invalid(format!("node {:?}: a parent must come before its child", node.name)));
            }
            if node.mesh.is_some_and(|m| m >= self.meshes.len())
                || node.skin.is_some_and(|s| s >= self.skins.len())
            {
                return Err(invalid(format!("node {:?} refers to a missing mesh or skin", node.name)));
            }
            if !node.translation.is_finite() || !node.rotation.is_finite() {
                return Err(invalid(format!("node {:?} has a non-finite transform", node.name)));
            }
        }
        for s in &self.skins {
            if s.joints.is_empty()
                || s.joints.len() != s.inverse_bind.len()
                || s.joints.iter().any(|&j| j >= self.nodes.len())
            {
                return Err(invalid(format!(
                    "skin {:?}: joints and inverse bind matrices do not match",
                    s.name
                )));
            }
        }
        if let Some((fps, frames, channels)) = &self.animation {
            if !(*fps > 0.0) || *frames == 0 {
                return Err(invalid(format!(
                    "animation needs fps > 0 and at least one frame (fps {fps}, {frames} frames)"
                )));
            }
            for c in channels {
                let (node, count, finite) = match c {
                    AnimationChannel::Translation { node, values } => {
                        (*node, values.len(), values.iter().all(|v| v.is_finite()))
                    }
                    AnimationChannel::Rotation { node, values } => {
                        (*node, values.len(), values.iter().all(|v| v.is_finite()))
                    }
                };
                if node >= self.nodes.len() || count != *frames || !finite {
                    return Err(invalid(format!("animation channel of node {node}: {count} finite values needed, one per frame ({frames})")));
                }
            }
        }
        Ok(())
    }
}
