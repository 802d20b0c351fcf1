//! glTF export: files the engine writes pass the Khronos validator with no errors, and bad scenes
//! are refused before anything is written.

mod common;

use duethoi::export::{AnimationChannel, GlbScene, MeshData, NodeData, SkinData};
use duethoi::files::write_atomically;
use glam::{Mat4, Quat, Vec3};

/// A two-joint skinned strip plus a static box-like mesh on an animated hinge.
fn scene() -> GlbScene {
    let positions: Vec<Vec3> =
        (0..6).map(|i| Vec3::new((i / 2) as f32 * 0.1, (i % 2) as f32 * 0.02, 0.0)).collect();
    let normals = vec![Vec3::Z; 6];
    let triangles = vec![[0, 2, 1], [1, 2, 3], [2, 4, 3], [3, 4, 5]];
    // glTF wants a joint of zero weight to be joint 0: the strip's first end is all joint 0.
    let joints: Vec<[u16; 4]> = (0..6).map(|i| if i < 2 { [0; 4] } else { [0, 1, 0, 0] }).collect();
    let weights: Vec<[f32; 4]> = (0..6)
        .map(|i| {
            let w = (i / 2) as f32 / 2.0;
            [1.0 - w, w, 0.0, 0.0]
        })
        .collect();
    let bone_offset = Vec3::new(0.1, 0.0, 0.0);
    let frames = 5;
    GlbScene {
        meshes: vec![
            MeshData {
                name: "strip".into(),
                positions: positions.clone(),
                normals: normals.clone(),
                triangles: triangles.clone(),
                color: [0.9, 0.7, 0.6, 1.0],
                skin: Some((joints, weights)),
            },
            MeshData {
                name: "lid".into(),
                positions,
                normals,
                triangles,
                color: [0.3, 0.3, 0.35, 1.0],
                skin: None,
            },
        ],
        nodes: vec![
            NodeData {
                name: "root_joint".into(),
                parent: None,
                translation: Vec3::ZERO,
                rotation: Quat::IDENTITY,
                mesh: None,
                skin: None,
            },
            NodeData {
                name: "child_joint".into(),
                parent: Some(0),
                translation: bone_offset,
                rotation: Quat::IDENTITY,
                mesh: None,
                skin: None,
            },
            NodeData {
                name: "hand_mesh".into(),
                parent: None,
                translation: Vec3::ZERO,
                rotation: Quat::IDENTITY,
                mesh: Some(0),
                skin: Some(0),
            },
            NodeData {
                name: "base".into(),
                parent: None,
                translation: Vec3::new(0.0, 0.0, -0.2),
                rotation: Quat::IDENTITY,
                mesh: None,
                skin: None,
            },
            NodeData {
                name: "moving".into(),
                parent: Some(3),
                translation: Vec3::ZERO,
                rotation: Quat::IDENTITY,
                mesh: Some(1),
                skin: None,
            },
        ],
        skins: vec![SkinData {
            name: "hand".into(),
            joints: vec![0, 1],
            inverse_bind: vec![Mat4::IDENTITY, Mat4::from_translation(-bone_offset)],
        }],
        animation: Some((
            20.0,
            frames,
            vec![
                AnimationChannel::Rotation {
                    node: 1,
                    values: (0..frames).map(|i| Quat::from_rotation_z(i as f32 * 0.2)).collect(),
                },
                AnimationChannel::Translation {
                    node: 0,
                    values: (0..frames).map(|i| Vec3::new(0.0, i as f32 * 0.01, 0.0)).collect(),
                },
                AnimationChannel::Rotation {
                    node: 4,
                    values: (0..frames).map(|i| Quat::from_rotation_x(-(i as f32) * 0.3)).collect(),
                },
            ],
        )),
        extras: Default::default(),
    }
}

#[test]
fn an_animated_skinned_scene_passes_the_gltf_validator() {
    let bytes = scene().to_glb().unwrap();
    assert_eq!(&bytes[..4], b"glTF");
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize, bytes.len());
    let dir = std::env::temp_dir().join(format!("duethoi-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scene.glb");
    write_atomically(&path, &bytes).unwrap();
    if let Some(errors) = common::gltf_validation_errors(&path) {
        assert!(errors.is_empty(), "validator errors: {errors:#?}");
    }
    // A corrupted file must fail validation: the check itself works.
    let mut broken = bytes.clone();
    broken[20..24].copy_from_slice(b"XXXX");
    let bad = dir.join("broken.glb");
    write_atomically(&bad, &broken).unwrap();
    if let Some(errors) = common::gltf_validation_errors(&bad) {
        assert!(!errors.is_empty(), "the validator accepted a corrupted file");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_scenes_are_refused() {
    let mut s = scene();
    s.meshes[0].normals.pop();
    assert!(s.to_glb().is_err());
    let mut s = scene();
    s.nodes[1].parent = Some(3);
    assert!(s.to_glb().is_err());
    let mut s = scene();
    s.meshes[1].positions[0] = Vec3::NAN;
    assert!(s.to_glb().is_err());
    let mut s = scene();
    if let Some((_, _, channels)) = &mut s.animation {
        channels.push(AnimationChannel::Translation { node: 2, values: vec![Vec3::ZERO; 2] });
    }
    let err = s.to_glb().unwrap_err().to_string();
    assert!(err.contains("one per frame"), "{err}");
    assert!(GlbScene::default().to_glb().is_err());
}

#[test]
fn atomic_writes_leave_nothing_behind_on_failure() {
    let dir = std::env::temp_dir().join(format!("duethoi-atomic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("no-such-dir").join("x.glb");
    assert!(write_atomically(&missing, b"abc").is_err());
    let target = dir.join("x.glb");
    write_atomically(&target, b"first").unwrap();
    write_atomically(&target, b"second").unwrap();
    assert_eq!(std::fs::read(&target).unwrap(), b"second");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// World transforms of every node from the scene's rest TRS.
fn world_transforms(scene: &GlbScene) -> Vec<Mat4> {
    let mut world: Vec<Mat4> = Vec::with_capacity(scene.nodes.len());
    for n in &scene.nodes {
        let local = Mat4::from_rotation_translation(n.rotation, n.translation);
        world.push(n.parent.map_or(local, |p| world[p] * local));
    }
    world
}

#[test]
fn exported_hands_validate_and_their_skeleton_matches_the_hand_forward() {
    use duethoi::export::{add_hand, HandExport};
    use duethoi::hand::{HandModel, HandPose, Side};
    let model = HandModel::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/mano_synthetic_right.safetensors"
    ))
    .unwrap();
    let frames = 6;
    let poses: Vec<HandPose> = (0..frames)
        .map(|f| {
            let aa: [Vec3; 16] =
                std::array::from_fn(|j| Vec3::new(0.1 * f as f32, 0.05 * j as f32, -0.02 * f as f32));
            HandPose::from_axis_angle(&aa).unwrap()
        })
        .collect();
    let wrists: Vec<Vec3> = (0..frames).map(|f| Vec3::new(0.1, 0.2 + 0.01 * f as f32, -0.05)).collect();
    let mut scene = GlbScene::default();
    for (side, name) in [(Side::Right, "right_hand"), (Side::Left, "left_hand")] {
        let hand = HandExport {
            name,
            rig: model.rig(side),
            betas: [0.0; 10],
            poses: &poses,
            wrists_m: &wrists,
            color: [0.9, 0.7, 0.6, 1.0],
        };
        add_hand(&mut scene, &hand, 20.0).unwrap();
    }
    // Frame 0's skeleton, as a glTF viewer computes it, puts every joint where the engine does.
    let world = world_transforms(&scene);
    for (h, side) in [Side::Right, Side::Left].into_iter().enumerate() {
        let posed = model.rig(side).forward(&[0.0; 10], &poses[0], wrists[0]).unwrap();
        // Per hand: its group node, 16 joints, its mesh node.
        let first = h * 18 + 1;
        for j in 0..16 {
            let got = world[first + j].transform_point3(Vec3::ZERO);
            assert!(
                (got - posed.joints_m[j]).length() < 1e-5,
                "{side:?} joint {j}: {got} vs {}",
                posed.joints_m[j]
            );
        }
    }
    let dir = std::env::temp_dir().join(format!("duethoi-hands-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("hands.glb");
    write_atomically(&path, &scene.to_glb().unwrap()).unwrap();
    if let Some(errors) = common::gltf_validation_errors(&path) {
        assert!(errors.is_empty(), "validator errors: {errors:#?}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn every_builtin_object_exports_animated_and_validates() {
    use duethoi::export::add_object;
    use duethoi::object::library;
    let dir = common::TempDir::new("export", "objects");
    for object in library::library().unwrap() {
        let range = object.joint_range();
        let states: Vec<_> =
            (0..8).map(|i| object.canonical_state(range.min + range.span() * i as f32 / 7.0)).collect();
        let mut scene = GlbScene::default();
        add_object(&mut scene, &object, &states, 20.0).unwrap();
        // The moving node's world transform at the last frame poses its mesh as the engine does.
        if let Some((_, _, channels)) = &scene.animation {
            let last = |node: usize, want_rotation: bool| {
                channels.iter().find_map(|c| match c {
                    AnimationChannel::Translation { node: n, values } if *n == node && !want_rotation => {
                        Some((values[7], Quat::IDENTITY))
                    }
                    AnimationChannel::Rotation { node: n, values } if *n == node && want_rotation => {
                        Some((Vec3::ZERO, values[7]))
                    }
                    _ => None,
                })
            };
            let frame_transform = |node: usize| {
                let (t, _) = last(node, false).unwrap();
                let (_, r) = last(node, true).unwrap();
                Mat4::from_rotation_translation(r, t)
            };
            let world = if scene.nodes.len() > 1 {
                frame_transform(0) * frame_transform(1)
            } else {
                frame_transform(0)
            };
            let posed = object.posed_meshes(&states[7]);
            let (id, want) = posed.last().unwrap();
            let part = object.part(*id).unwrap().mesh();
            for (p, w) in part.positions.iter().zip(&want.positions).step_by(7) {
                assert!((world.transform_point3(*p) - *w).length() < 1e-5, "{}: {p} -> {w}", object.name());
            }
        }
        let path = dir.file(&format!("{}.glb", object.name()));
        write_atomically(&path, &scene.to_glb().unwrap()).unwrap();
        if let Some(errors) = common::gltf_validation_errors(&path) {
            assert!(errors.is_empty(), "{}: validator errors: {errors:#?}", object.name());
        }
    }
}

/// Each node's parent in a glTF document, from the nodes' `children`.
fn parents(doc: &serde_json::Value) -> Vec<Option<usize>> {
    let nodes = doc["nodes"].as_array().unwrap();
    let mut parent = vec![None; nodes.len()];
    for (p, node) in nodes.iter().enumerate() {
        for c in node["children"].as_array().into_iter().flatten() {
            parent[c.as_u64().unwrap() as usize] = Some(p);
        }
    }
    parent
}

#[test]
fn a_motion_scene_gives_each_hand_its_own_skeleton_root_and_carries_its_frame_rate() {
    use duethoi::render::GlbFile;
    let motion = common::laptop_motion(12, (true, true));
    let object = duethoi::object::library::builtin("laptop").unwrap();
    let hands = duethoi::hand::HandModel::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/weights/hand/duethoi_right.safetensors"
    ))
    .unwrap();
    let dir = common::TempDir::new("export", "motion");
    let path = dir.file("laptop.glb");
    write_atomically(&path, &duethoi::export::motion_glb(&motion, &object, &hands).unwrap()).unwrap();
    if let Some(errors) = common::gltf_validation_errors(&path) {
        assert!(errors.is_empty(), "validator errors: {errors:#?}");
    }
    let file = GlbFile::read(&path).unwrap();
    let doc = &file.json;
    let extras = &doc["scenes"][0]["extras"];
    assert_eq!(extras["fps"], 10.0, "{extras}");
    assert_eq!(extras["frames"], 12, "{extras}");
    assert_eq!(extras["text"], motion.text.as_str());
    assert_eq!(extras["object"], "laptop");
    let times = file.accessor(doc["animations"][0]["samplers"][0]["input"].as_u64().unwrap() as usize, 1);
    assert_eq!(times.unwrap().len(), 12);

    let roots: Vec<usize> =
        doc["scenes"][0]["nodes"].as_array().unwrap().iter().map(|n| n.as_u64().unwrap() as usize).collect();
    let parent = parents(doc);
    let name = |n: usize| doc["nodes"][n]["name"].as_str().unwrap().to_string();
    let skins = doc["skins"].as_array().unwrap();
    assert_eq!(skins.len(), 2);
    let mut groups = Vec::new();
    for skin in skins {
        let joints: Vec<usize> =
            skin["joints"].as_array().unwrap().iter().map(|j| j.as_u64().unwrap() as usize).collect();
        assert_eq!(joints.len(), 16);
        // The skeleton's root joint hangs under a node of its own, which is a scene root.
        let wrist = joints[0];
        assert!(!roots.contains(&wrist), "{} is at the scene root", name(wrist));
        let group = parent[wrist].expect("the wrist has a parent");
        assert!(roots.contains(&group), "{}'s parent {} is not a scene root", name(wrist), name(group));
        assert_eq!(skin["skeleton"].as_u64(), Some(wrist as u64));
        // Under that node are this hand's joints and nothing else.
        let under = |mut n: usize| loop {
            match parent[n] {
                Some(p) if p == group => return true,
                Some(p) => n = p,
                None => return false,
            }
        };
        let held: Vec<usize> = (0..parent.len()).filter(|&n| under(n)).collect();
        let mut sorted = joints.clone();
        sorted.sort_unstable();
        assert_eq!(held, sorted, "{} holds more than its joints", name(group));
        assert!(doc["nodes"][group].get("mesh").is_none());
        groups.push(name(group));
        // The skinned mesh node is a scene root with no transform of its own.
        let skin_index = skins.iter().position(|s| s == skin).unwrap();
        let mesh_node = (0..parent.len()).find(|&n| doc["nodes"][n]["skin"] == skin_index).unwrap();
        assert!(roots.contains(&mesh_node), "{}", name(mesh_node));
        assert!(doc["nodes"][mesh_node].get("translation").is_none());
    }
    groups.sort();
    assert_eq!(groups, ["left_hand", "right_hand"]);
    // The object's base is a root too, with its moving part its only child.
    let base = (0..parent.len()).find(|&n| name(n) == "laptop_base").unwrap();
    assert!(roots.contains(&base));
    assert_eq!(doc["nodes"][base]["children"].as_array().unwrap().len(), 1);
}

#[test]
fn object_normals_follow_the_faces_at_sharp_edges_and_stay_smooth_on_curves() {
    use duethoi::export::{add_object, CREASE_ANGLE_RAD};
    use duethoi::render::GlbFile;
    let dir = common::TempDir::new("export", "normals");
    for object in duethoi::object::library::library().unwrap() {
        let mut scene = GlbScene::default();
        add_object(&mut scene, &object, &[object.canonical_state(0.0)], 20.0).unwrap();
        let path = dir.file(&format!("{}.glb", object.name()));
        write_atomically(&path, &scene.to_glb().unwrap()).unwrap();
        let file = GlbFile::read(&path).unwrap();
        let doc = &file.json;
        for (mesh, (_, part)) in doc["meshes"].as_array().unwrap().iter().zip(object.parts()) {
            let primitive = &mesh["primitives"][0];
            let read =
                |v: &serde_json::Value, width| file.accessor(v.as_u64().unwrap() as usize, width).unwrap();
            let positions: Vec<Vec3> =
                read(&primitive["attributes"]["POSITION"], 3).chunks(3).map(Vec3::from_slice).collect();
            let normals: Vec<Vec3> =
                read(&primitive["attributes"]["NORMAL"], 3).chunks(3).map(Vec3::from_slice).collect();
            let indices: Vec<usize> = read(&primitive["indices"], 1).iter().map(|&i| i as usize).collect();
            let what = mesh["name"].as_str().unwrap();
            // The surface is the part's: the same triangles over the same points.
            let source = part.mesh();
            assert_eq!(indices.len(), source.faces.len() * 3, "{what}");
            for (t, face) in indices.chunks(3).zip(&source.faces) {
                for (&i, &v) in t.iter().zip(face) {
                    assert_eq!(positions[i], source.positions[v as usize], "{what}");
                }
            }
            // Every corner's normal lies within the crease angle of its face's true normal
            // (smoothed across a box's 90° edges it would lie up to 55° or more off).
            let mut worst = 0.0f32;
            for t in indices.chunks(3) {
                let [a, b, c] = [t[0], t[1], t[2]].map(|i| positions[i]);
                let face = (b - a).cross(c - a);
                if face.length() < 1e-12 {
                    continue;
                }
                for &i in t {
                    assert!((normals[i].length() - 1.0).abs() < 1e-4, "{what}: normal {}", normals[i]);
                    worst = worst.max(normals[i].angle_between(face));
                }
            }
            assert!(worst <= CREASE_ANGLE_RAD, "{what}: a normal {:.1}° off its face", worst.to_degrees());
            // Curved surfaces stay one smooth surface; a box's flat faces split at its edges.
            match what {
                "sphere_base" | "torus_base" | "laptop_base" => {
                    assert_eq!(positions.len(), source.positions.len(), "{what} was split")
                }
                "box_base" | "cylinder_base" => {
                    assert!(positions.len() > source.positions.len(), "{what} was not split")
                }
                _ => {}
            }
        }
        if let Some(errors) = common::gltf_validation_errors(&path) {
            assert!(errors.is_empty(), "{}: validator errors: {errors:#?}", object.name());
        }
    }
}

#[test]
fn export_sequence_writes_a_dataset_sequence_as_json_and_glb_and_refuses_unknown_ids() {
    use duethoi::pipeline::Motion;
    use duethoi::synth::SequenceReader;
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/synth");
    let dir = common::TempDir::new("export", "sequence");
    let duethoi = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().unwrap()
    };
    let (json, glb) = (dir.file("seq.json"), dir.file("seq.glb"));
    for out in [&json, &glb] {
        let o = duethoi(&["export-sequence", data, "4", "-o", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    // The JSON is the stored sequence, with the joint positions of the rig's forward added.
    let mut reader = SequenceReader::open(std::path::Path::new(data)).unwrap();
    let entry = reader.index().sequences.iter().find(|s| s.id == 4).unwrap().clone();
    let want = reader.motion(&entry).unwrap();
    let got = Motion::read_json(&json).unwrap();
    assert_eq!((got.fps, got.frames(), got.text.as_str()), (want.fps, want.frames(), entry.text.as_str()));
    assert_eq!(got.object.name, "mug");
    for (g, w) in got.object_states.iter().zip(&want.object_states) {
        assert!((g.translation - w.translation).length() < 1e-6);
    }
    let (left, want_left) = (got.left.as_ref().unwrap(), want.left.as_ref().unwrap());
    assert_eq!(left.wrist_m, want_left.wrist_m);
    let joints = left.joints_m.as_ref().expect("joints_m is written");
    // Joint 0 is the wrist.
    for (j, w) in joints.iter().zip(&left.wrist_m) {
        assert!((j[0] - *w).length() < 1e-5, "{} vs {w}", j[0]);
    }
    // The wrist moves: the sequence is not a still pose.
    assert!((left.wrist_m[0] - left.wrist_m[40]).length() > 0.02);
    if let Some(errors) = common::gltf_validation_errors(&glb) {
        assert!(errors.is_empty(), "validator errors: {errors:#?}");
    }
    let extras = &duethoi::render::GlbFile::read(&glb).unwrap().json["scenes"][0]["extras"];
    assert_eq!((extras["frames"].as_u64(), extras["text"].as_str()), (Some(64), Some(entry.text.as_str())));
    // An id the dataset lacks, or an output of another kind, is refused and writes nothing.
    for (id, name, needle) in
        [("99", "x.glb", "has no sequence 99"), ("3", "x.png", "must end in .glb or .json")]
    {
        let o = duethoi(&["export-sequence", data, id, "-o", dir.file(name).to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && stderr.contains(needle), "{stderr}");
        assert!(!dir.file(name).exists());
    }
}
