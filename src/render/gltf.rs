//! A reader of glTF 2.0 binary scenes (`.glb`) for pictures: triangle meshes with their base
//! colours, the node tree, skins, and translation/rotation/scale keyframes, evaluated at a frame
//! into posed world-space meshes (skinned meshes by linear blend skinning, as glTF defines it).
//! It reads what the engine's exporter writes and the same subset from other tools; what it
//! does not handle (sparse accessors, morph targets, cubic-spline keys, external buffers) is an
//! error that says so. Every index and size in the file is checked before use.

use std::path::Path;

use glam::{Mat4, Quat, Vec3, Vec4};
use serde_json::Value;

use crate::error::{Error, Result};
use crate::geometry::TriMesh;

const GLB_MAGIC: u32 = 0x4654_6C67;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

/// Per vertex up to four (joint, weight) pairs: the joints index the node's skin's joint list.
type SkinWeights = (Vec<[u32; 4]>, Vec<[f32; 4]>);

/// One drawable primitive: positions in its node's frame, triangles, colour and skin weights.
struct Primitive {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    color: [f32; 3],
    skin: Option<SkinWeights>,
}

struct Node {
    children: Vec<usize>,
    translation: Vec3,
    rotation: Quat,
    scale: Vec3,
    mesh: Option<usize>,
    skin: Option<usize>,
}

struct Skin {
    joints: Vec<usize>,
    inverse_bind: Vec<Mat4>,
}

enum Property {
    Translation(Vec<Vec3>),
    Rotation(Vec<Quat>),
    Scale(Vec<Vec3>),
}

struct Channel {
    node: usize,
    step: bool,
    times: Vec<f32>,
    values: Property,
}

/// A parsed scene, ready to be posed at any frame of its animation.
pub struct GltfScene {
    meshes: Vec<Vec<Primitive>>,
    nodes: Vec<Node>,
    skins: Vec<Skin>,
    channels: Vec<Channel>,
    roots: Vec<usize>,
}

/// The parts of a `.glb` file: its JSON document and its binary chunk.
fn split_glb(bytes: &[u8]) -> std::result::Result<(Value, &[u8]), String> {
    let word = |at: usize| -> std::result::Result<u32, String> {
        bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| format!("the file ends at byte {} inside its header", bytes.len()))
    };
    if word(0)? != GLB_MAGIC {
        return Err("not a glTF binary (.glb) file: the magic is not 'glTF'".into());
    }
    if word(4)? != 2 {
        return Err(format!("glTF binary version {} (only 2 is read)", word(4)?));
    }
    let total = (word(8)? as usize).min(bytes.len());
    let (mut at, mut json, mut bin) = (12usize, None, &[][..]);
    while at + 8 <= total {
        let (len, kind) = (word(at)? as usize, word(at + 4)?);
        let body = bytes
            .get(at + 8..(at + 8).saturating_add(len))
            .ok_or_else(|| format!("a chunk at byte {at} claims {len} bytes past the end of the file"))?;
        match kind {
            CHUNK_JSON => {
                json = Some(serde_json::from_slice(body).map_err(|e| format!("the JSON chunk: {e}"))?)
            }
            CHUNK_BIN if bin.is_empty() => bin = body,
            _ => {}
        }
        at = at + 8 + len.div_ceil(4) * 4;
    }
    Ok((json.ok_or("no JSON chunk")?, bin))
}

/// Reads a whole accessor as rows of `width` f32s (float, or unsigned integer components as
/// their values).
fn accessor(doc: &Value, bin: &[u8], index: &Value, width: usize) -> std::result::Result<Vec<f32>, String> {
    let i = index.as_u64().ok_or("an accessor index is not a number")? as usize;
    let acc = doc["accessors"].get(i).ok_or(format!("accessor {i} does not exist"))?;
    if acc.get("sparse").is_some() {
        return Err(format!("accessor {i} is sparse (not read)"));
    }
    let count = acc["count"].as_u64().ok_or(format!("accessor {i} has no count"))? as usize;
    let components = match acc["type"].as_str() {
        Some("SCALAR") => 1,
        Some("VEC2") => 2,
        Some("VEC3") => 3,
        Some("VEC4") => 4,
        Some("MAT4") => 16,
        other => return Err(format!("accessor {i} has type {other:?}")),
    };
    if components != width {
        return Err(format!("accessor {i} has {components} components, {width} expected"));
    }
    let (size, read): (usize, fn(&[u8]) -> f32) = match acc["componentType"].as_u64() {
        Some(5126) => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        Some(5125) => (4, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32),
        Some(5123) => (2, |b| u16::from_le_bytes([b[0], b[1]]) as f32),
        Some(5121) => (1, |b| b[0] as f32),
        other => return Err(format!("accessor {i} has component type {other:?}")),
    };
    let view_index = acc["bufferView"].as_u64().ok_or(format!("accessor {i} has no buffer view"))? as usize;
    let view =
        doc["bufferViews"].get(view_index).ok_or(format!("buffer view {view_index} does not exist"))?;
    if view["buffer"].as_u64().unwrap_or(0) != 0 {
        return Err(format!("buffer view {view_index} uses another buffer than the .glb's own"));
    }
    // Byte ranges in u64 with checked sums, so no value in the file can overflow them.
    let past = || format!("accessor {i} reads past its buffer view or the binary chunk");
    let view_offset = view["byteOffset"].as_u64().unwrap_or(0);
    let view_len =
        view["byteLength"].as_u64().ok_or(format!("buffer view {view_index} has no byteLength"))?;
    let view_end = view_offset.checked_add(view_len).filter(|&e| e <= bin.len() as u64).ok_or_else(past)?;
    let start = view_offset.checked_add(acc["byteOffset"].as_u64().unwrap_or(0)).ok_or_else(past)?;
    let element = (size * components) as u64;
    let stride = view["byteStride"].as_u64().map_or(element, |s| s.max(element));
    let end = match count as u64 {
        0 => Some(start),
        n => (n - 1)
            .checked_mul(stride)
            .and_then(|x| x.checked_add(start))
            .and_then(|x| x.checked_add(element)),
    };
    if end.is_none_or(|e| e > view_end) {
        return Err(past());
    }
    // Within the chunk, so these fit in usize.
    let (start, stride) = (start as usize, stride as usize);
    let mut out = Vec::with_capacity(count * components);
    for e in 0..count {
        let base = start + e * stride;
        out.extend((0..components).map(|c| read(&bin[base + c * size..])));
    }
    Ok(out)
}

fn vec3(v: &Value, default: Vec3) -> Vec3 {
    match v.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect::<Vec<_>>()) {
        Some(a) if a.len() == 3 => Vec3::new(a[0] as f32, a[1] as f32, a[2] as f32),
        _ => default,
    }
}

fn parse(doc: &Value, bin: &[u8]) -> std::result::Result<GltfScene, String> {
    let list = |key: &str| doc[key].as_array().cloned().unwrap_or_default();
    let node_count = list("nodes").len();
    let node_index = |v: &Value, what: &str| -> std::result::Result<usize, String> {
        v.as_u64().map(|i| i as usize).filter(|&i| i < node_count).ok_or(format!("{what}: {v} is not a node"))
    };
    let mut meshes = Vec::new();
    for (m, mesh) in list("meshes").iter().enumerate() {
        let mut prims = Vec::new();
        for p in mesh["primitives"].as_array().cloned().unwrap_or_default() {
            if p["mode"].as_u64().unwrap_or(4) != 4 {
                continue; // points and lines draw nothing here
            }
            if p.get("targets").is_some() {
                return Err(format!("mesh {m} has morph targets (not read)"));
            }
            let positions: Vec<Vec3> = accessor(doc, bin, &p["attributes"]["POSITION"], 3)?
                .chunks_exact(3)
                .map(Vec3::from_slice)
                .collect();
            let flat: Vec<u32> = match p.get("indices") {
                Some(i) => accessor(doc, bin, i, 1)?.into_iter().map(|x| x as u32).collect(),
                None => (0..positions.len() as u32).collect(),
            };
            if let Some(bad) = flat.iter().find(|&&i| i as usize >= positions.len()) {
                return Err(format!("mesh {m}: index {bad} past its {} vertices", positions.len()));
            }
            let triangles = flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
            let material = p["material"].as_u64().and_then(|i| doc["materials"].get(i as usize));
            let c = material.map_or(Value::Null, |m| m["pbrMetallicRoughness"]["baseColorFactor"].clone());
            let color = vec3(
                &Value::Array(c.as_array().map(|a| a.iter().take(3).cloned().collect()).unwrap_or_default()),
                Vec3::splat(0.7),
            )
            .to_array();
            let skin = match (p["attributes"].get("JOINTS_0"), p["attributes"].get("WEIGHTS_0")) {
                (Some(j), Some(w)) => {
                    let joints: Vec<[u32; 4]> = accessor(doc, bin, j, 4)?
                        .chunks_exact(4)
                        .map(|c| [c[0] as u32, c[1] as u32, c[2] as u32, c[3] as u32])
                        .collect();
                    let weights: Vec<[f32; 4]> =
                        accessor(doc, bin, w, 4)?.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
                    if joints.len() != positions.len() || weights.len() != positions.len() {
                        return Err(format!("mesh {m}: skin attributes do not match its vertices"));
                    }
                    Some((joints, weights))
                }
                _ => None,
            };
            prims.push(Primitive { positions, triangles, color, skin });
        }
        meshes.push(prims);
    }
    let mut skins = Vec::new();
    for (s, skin) in list("skins").iter().enumerate() {
        let joints = skin["joints"]
            .as_array()
            .ok_or(format!("skin {s} has no joints"))?
            .iter()
            .map(|j| node_index(j, &format!("skin {s}")))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let inverse_bind = match skin.get("inverseBindMatrices") {
            Some(a) => accessor(doc, bin, a, 16)?.chunks_exact(16).map(Mat4::from_cols_slice).collect(),
            None => vec![Mat4::IDENTITY; joints.len()],
        };
        if inverse_bind.len() != joints.len() {
            return Err(format!(
                "skin {s}: {} inverse bind matrices for {} joints",
                inverse_bind.len(),
                joints.len()
            ));
        }
        skins.push(Skin { joints, inverse_bind });
    }
    let mut nodes = Vec::new();
    let mut has_parent = vec![false; node_count];
    for (n, node) in list("nodes").iter().enumerate() {
        let children = node["children"]
            .as_array()
            .cloned()
            .unwrap_or_default()
            .iter()
            .map(|c| node_index(c, &format!("node {n}'s children")))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        for &c in &children {
            if std::mem::replace(&mut has_parent[c], true) || c == n {
                return Err(format!("node {c} has two parents or is its own child"));
            }
        }
        let (mut translation, mut rotation, mut scale) =
            (vec3(&node["translation"], Vec3::ZERO), Quat::IDENTITY, vec3(&node["scale"], Vec3::ONE));
        if let Some(r) = node["rotation"].as_array().filter(|r| r.len() == 4) {
            let r: Vec<f32> = r.iter().map(|x| x.as_f64().unwrap_or(0.0) as f32).collect();
            rotation = Quat::from_xyzw(r[0], r[1], r[2], r[3]).normalize();
        }
        if let Some(m) = node["matrix"].as_array().filter(|m| m.len() == 16) {
            let m: Vec<f32> = m.iter().map(|x| x.as_f64().unwrap_or(0.0) as f32).collect();
            (scale, rotation, translation) = Mat4::from_cols_slice(&m).to_scale_rotation_translation();
        }
        let pick = |key: &str, len: usize| node[key].as_u64().map(|i| i as usize).filter(|&i| i < len);
        nodes.push(Node {
            children,
            translation,
            rotation,
            scale,
            mesh: pick("mesh", meshes.len()),
            skin: pick("skin", skins.len()),
        });
    }
    let mut channels = Vec::new();
    if let Some(anim) = doc["animations"].get(0) {
        let samplers = anim["samplers"].as_array().cloned().unwrap_or_default();
        for ch in anim["channels"].as_array().cloned().unwrap_or_default() {
            let node = node_index(&ch["target"]["node"], "an animation channel")?;
            let sampler = ch["sampler"]
                .as_u64()
                .and_then(|s| samplers.get(s as usize))
                .ok_or("a channel's sampler is missing")?;
            let step = match sampler["interpolation"].as_str().unwrap_or("LINEAR") {
                "LINEAR" => false,
                "STEP" => true,
                other => return Err(format!("{other} keyframes are not read")),
            };
            let times = accessor(doc, bin, &sampler["input"], 1)?;
            let values = match ch["target"]["path"].as_str() {
                Some("translation") => Property::Translation(
                    accessor(doc, bin, &sampler["output"], 3)?
                        .chunks_exact(3)
                        .map(Vec3::from_slice)
                        .collect(),
                ),
                Some("scale") => Property::Scale(
                    accessor(doc, bin, &sampler["output"], 3)?
                        .chunks_exact(3)
                        .map(Vec3::from_slice)
                        .collect(),
                ),
                Some("rotation") => Property::Rotation(
                    accessor(doc, bin, &sampler["output"], 4)?
                        .chunks_exact(4)
                        .map(|q| Quat::from_vec4(Vec4::from_slice(q)).normalize())
                        .collect(),
                ),
                _ => continue, // morph weights
            };
            let keys = match &values {
                Property::Translation(v) | Property::Scale(v) => v.len(),
                Property::Rotation(v) => v.len(),
            };
            if keys != times.len() || keys == 0 || times.iter().any(|t| !t.is_finite()) {
                return Err(format!("a channel of node {node} has {} times for {keys} values", times.len()));
            }
            channels.push(Channel { node, step, times, values });
        }
    }
    let roots = match doc["scenes"].get(doc["scene"].as_u64().unwrap_or(0) as usize) {
        Some(scene) => scene["nodes"]
            .as_array()
            .cloned()
            .unwrap_or_default()
            .iter()
            .map(|r| node_index(r, "the scene's nodes"))
            .collect::<std::result::Result<Vec<_>, _>>()?,
        None => (0..node_count).filter(|&n| !has_parent[n]).collect(),
    };
    Ok(GltfScene { meshes, nodes, skins, channels, roots })
}

fn glb_error(path: &Path, message: String) -> Error {
    Error::invalid("glTF scene", format!("{}: {message}", path.display()))
}

/// A `.glb` file split into its JSON document and binary chunk, for reading any part of it
/// (the scene's extras, the node tree, an accessor's values) as written.
pub struct GlbFile {
    pub json: Value,
    pub bin: Vec<u8>,
}

impl GlbFile {
    /// Reads and splits a `.glb` file; errors name the file and what is wrong in it.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        let (json, bin) = split_glb(&bytes).map_err(|m| glb_error(path, m))?;
        Ok(Self { json, bin: bin.to_vec() })
    }

    /// The values of accessor `index` as rows of `width` numbers (floats, or unsigned integers
    /// as their values), flattened.
    pub fn accessor(&self, index: usize, width: usize) -> Result<Vec<f32>> {
        accessor(&self.json, &self.bin, &Value::from(index), width)
            .map_err(|m| Error::invalid("glTF accessor", m))
    }
}

impl GltfScene {
    /// Reads a `.glb` file; errors name the file and what is wrong in it.
    pub fn read(path: &Path) -> Result<Self> {
        let file = GlbFile::read(path)?;
        parse(&file.json, &file.bin).map_err(|m| glb_error(path, m))
    }

    /// The animation's key times: those of its longest channel (none for a still scene).
    pub fn key_times(&self) -> Vec<f32> {
        self.channels.iter().map(|c| &c.times).max_by_key(|t| t.len()).cloned().unwrap_or_default()
    }

    /// Every drawable triangle mesh at time `t` (seconds), in the world frame, with its colour.
    pub fn meshes_at(&self, t: f32) -> Result<Vec<(TriMesh, [f32; 3])>> {
        let mut local: Vec<(Vec3, Quat, Vec3)> =
            self.nodes.iter().map(|n| (n.translation, n.rotation, n.scale)).collect();
        for c in &self.channels {
            let k = c.times.partition_point(|&x| x <= t);
            let (a, b, f) = match k {
                0 => (0, 0, 0.0),
                k if k >= c.times.len() => (k - 1, k - 1, 0.0),
                k => {
                    let (t0, t1) = (c.times[k - 1], c.times[k]);
                    let f = if c.step || t1 <= t0 { 0.0 } else { (t - t0) / (t1 - t0) };
                    (k - 1, k, f)
                }
            };
            let l = &mut local[c.node];
            match &c.values {
                Property::Translation(v) => l.0 = v[a].lerp(v[b], f),
                Property::Rotation(v) => l.1 = v[a].slerp(v[b], f),
                Property::Scale(v) => l.2 = v[a].lerp(v[b], f),
            }
        }
        let mut world = vec![None; self.nodes.len()];
        let mut stack: Vec<(usize, Mat4)> = self.roots.iter().map(|&r| (r, Mat4::IDENTITY)).collect();
        while let Some((n, parent)) = stack.pop() {
            if world[n].is_some() {
                continue;
            }
            let (t, r, s) = local[n];
            let m = parent * Mat4::from_scale_rotation_translation(s, r, t);
            world[n] = Some(m);
            stack.extend(self.nodes[n].children.iter().map(|&c| (c, m)));
        }
        let mut out = Vec::new();
        for (n, node) in self.nodes.iter().enumerate() {
            let (Some(mesh), Some(node_world)) = (node.mesh, world[n]) else { continue };
            for p in &self.meshes[mesh] {
                let positions: Vec<Vec3> = match (&p.skin, node.skin) {
                    (Some((joints, weights)), Some(s)) => {
                        let skin = &self.skins[s];
                        let mats: Vec<Mat4> = skin
                            .joints
                            .iter()
                            .zip(&skin.inverse_bind)
                            .map(|(&j, ib)| world[j].unwrap_or(Mat4::IDENTITY) * *ib)
                            .collect();
                        let mut out = Vec::with_capacity(p.positions.len());
                        for ((v, js), ws) in p.positions.iter().zip(joints).zip(weights) {
                            let mut acc = Vec3::ZERO;
                            for (j, w) in js.iter().zip(ws) {
                                let m = mats.get(*j as usize).ok_or_else(|| {
                                    Error::invalid(
                                        "glTF scene",
                                        format!("a vertex names joint {j} of a {}-joint skin", mats.len()),
                                    )
                                })?;
                                acc += *w * m.transform_point3(*v);
                            }
                            out.push(acc);
                        }
                        out
                    }
                    _ => p.positions.iter().map(|&v| node_world.transform_point3(v)).collect(),
                };
                out.push((TriMesh::new("glTF mesh", positions, p.triangles.clone())?, p.color));
            }
        }
        Ok(out)
    }
}
