//! glTF export: files the engine writes pass the Khronos validator with no errors, and bad scenes
//! are refused before anything is written.

mod common;

use duethoi::export::{write_atomically, AnimationChannel, GlbScene, MeshData, NodeData, SkinData};
use glam::{Mat4, Quat, Vec3};

/// A two-joint skinned strip plus a static box-like mesh on an animated hinge.
fn scene() -> GlbScene {
    let positions: Vec<Vec3> =
        (0..6).map(|i| Vec3::new((i / 2) as f32 * 0.1, (i % 2) as f32 * 0.02, 0.0)).collect();
    let normals = vec![Vec3::Z; 6];
    let triangles = vec![[0, 2, 1], [1, 2, 3], [2, 4, 3], [3, 4, 5]];
    let joints = vec![[0, 1, 0, 0]; 6];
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
        let first = h * 17;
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
