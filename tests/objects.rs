//! The object model, the built-in library, surface sampling, user object files and the
//! `duethoi objects` listing.

use std::f32::consts::FRAC_PI_2;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use duethoi::geometry::obj::obj_text;
use duethoi::geometry::shapes::cuboid;
use duethoi::geometry::TriMesh;
use duethoi::object::library::{builtin, builtin_names, library};
use duethoi::object::{
    summary_table, ArticulatedObject, Joint, JointRange, MeshProblem, ObjectInfo, ObjectProblem, ObjectState,
    ObjectSummary, PartId, Wording, DEFAULT_SAMPLE_COUNT,
};
use duethoi::Error;
use glam::{Affine3A, Mat3, Vec3};

/// A fresh empty folder for one test's files.
fn temp_folder(label: &str) -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!(
        "objects-{label}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn info(name: &str) -> ObjectInfo {
    ObjectInfo {
        name: name.into(),
        category: name.into(),
        description: String::new(),
        wording: Wording { noun: name.into(), articulation: None, handling: vec![] },
        unseen: false,
    }
}

fn bounds_of(mesh: &TriMesh) -> (Vec3, Vec3) {
    mesh.bounds()
}

fn moving_mesh(object: &ArticulatedObject, gamma: f32) -> TriMesh {
    object.posed_mesh(PartId::Moving, &ObjectState::at_rest(gamma)).unwrap()
}

fn base_mesh(object: &ArticulatedObject) -> TriMesh {
    object.posed_mesh(PartId::Base, &ObjectState::at_rest(0.0)).unwrap()
}

fn assert_close(a: Vec3, b: Vec3, tol: f32, what: &str) {
    assert!((a - b).abs().max_element() <= tol, "{what}: {a} vs {b}");
}

// ---------------------------------------------------------------------------------------------
// The library

#[test]
fn the_library_has_the_designed_objects() {
    let names = builtin_names();
    let arctic = [
        "box",
        "laptop",
        "microwave",
        "notebook",
        "phone",
        "ketchup",
        "espresso_machine",
        "mixer",
        "waffle_iron",
        "scissors",
        "capsule_machine",
    ];
    for name in arctic {
        let object = builtin(name).unwrap();
        assert_eq!(object.joint().kind(), "revolute", "{name}");
        assert!(object.info().wording.articulation.is_some(), "{name}");
    }
    assert_eq!(builtin("drawer").unwrap().joint().kind(), "prismatic");
    let oven = builtin("oven").unwrap();
    assert_eq!(oven.joint().kind(), "revolute");
    let all = library().unwrap();
    assert_eq!(all.len(), names.len());
    let rigid: Vec<&str> = all.iter().filter(|o| o.joint().kind() == "rigid").map(|o| o.name()).collect();
    for name in ["mug", "bottle", "cube", "sphere", "cylinder", "bowl", "hammer"] {
        assert!(rigid.contains(&name), "{name} missing from {rigid:?}");
    }
    assert!(rigid.len() >= 8, "{rigid:?}");
    // The unseen categories: the paper's oven, and two rigid objects for unseen-object rows.
    let unseen: Vec<&str> = all.iter().filter(|o| o.info().unseen).map(|o| o.name()).collect();
    assert_eq!(unseen, ["oven", "teapot", "torus"]);
    let mut sorted = names.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted.len(), names.len(), "names are unique");
    for o in &all {
        assert!(!o.info().description.is_empty() && !o.info().wording.noun.is_empty(), "{}", o.name());
        assert_eq!(o.parts().count(), if o.joint().kind() == "rigid" { 1 } else { 2 }, "{}", o.name());
    }
    let err = builtin("spaceship").unwrap_err().to_string();
    assert!(err.contains("'spaceship'") && err.contains("laptop"), "{err}");
}

#[test]
fn every_part_is_closed_and_outward_at_several_articulations() {
    for object in library().unwrap() {
        let range = object.joint_range();
        for t in [0.0, 0.5, 1.0] {
            let state = ObjectState::at_rest(range.min + t * range.span());
            for (id, mesh) in object.posed_meshes(&state) {
                let what = format!("{} {id} at {}", object.name(), state.articulation);
                assert_eq!(mesh.check_watertight(), Ok(()), "{what}");
                assert!(mesh.signed_volume() > 0.0, "{what}");
            }
        }
        for (id, part) in object.parts() {
            assert!(!part.shells().is_empty());
            for (k, shell) in part.shells().iter().enumerate() {
                assert_eq!(shell.check_watertight(), Ok(()), "{} {id} shell {k}", object.name());
                assert!(shell.signed_volume() > 0.0, "{} {id} shell {k}", object.name());
            }
            let shell_faces: usize = part.shells().iter().map(|s| s.faces.len()).sum();
            assert_eq!(shell_faces, part.mesh().faces.len());
        }
    }
}

/// Believable sizes: the bounding box at articulation 0 (width x, height y, depth z) in cm lies
/// between the bounds given per object, which span real objects of the kind.
#[test]
fn sizes_are_believable() {
    let bounds: &[(&str, [f32; 3], [f32; 3])] = &[
        ("box", [15.0, 6.0, 12.0], [40.0, 20.0, 30.0]),
        ("laptop", [30.0, 1.5, 20.0], [40.0, 4.0, 28.0]),
        ("microwave", [40.0, 24.0, 30.0], [60.0, 36.0, 50.0]),
        ("notebook", [12.0, 0.5, 17.0], [25.0, 3.0, 32.0]),
        ("phone", [4.0, 1.2, 8.0], [6.5, 2.5, 11.0]),
        ("ketchup", [5.0, 15.0, 3.5], [9.0, 25.0, 7.0]),
        ("espresso_machine", [15.0, 25.0, 20.0], [35.0, 45.0, 45.0]),
        ("mixer", [15.0, 28.0, 25.0], [30.0, 45.0, 42.0]),
        ("waffle_iron", [20.0, 8.0, 25.0], [35.0, 16.0, 45.0]),
        ("scissors", [5.0, 0.4, 13.0], [12.0, 1.5, 25.0]),
        ("capsule_machine", [9.0, 20.0, 25.0], [20.0, 35.0, 45.0]),
        ("drawer", [30.0, 12.0, 30.0], [60.0, 35.0, 60.0]),
        ("oven", [38.0, 22.0, 30.0], [60.0, 40.0, 50.0]),
        ("mug", [9.0, 7.0, 6.0], [14.0, 13.0, 11.0]),
        ("bottle", [5.0, 15.0, 5.0], [10.0, 32.0, 10.0]),
        ("cube", [3.0, 3.0, 3.0], [10.0, 10.0, 10.0]),
        ("sphere", [4.0, 4.0, 4.0], [12.0, 12.0, 12.0]),
        ("cylinder", [3.0, 6.0, 3.0], [10.0, 20.0, 10.0]),
        ("bowl", [10.0, 4.0, 10.0], [22.0, 10.0, 22.0]),
        ("hammer", [8.0, 2.0, 25.0], [18.0, 5.0, 40.0]),
        ("wine_glass", [6.0, 15.0, 6.0], [11.0, 26.0, 11.0]),
        ("teapot", [18.0, 10.0, 12.0], [32.0, 22.0, 22.0]),
        ("toy_car", [4.0, 3.0, 8.0], [12.0, 10.0, 25.0]),
        ("torus", [6.0, 1.5, 6.0], [20.0, 6.0, 20.0]),
        ("flashlight", [2.5, 2.5, 12.0], [7.0, 7.0, 30.0]),
    ];
    let listed: Vec<&str> = bounds.iter().map(|b| b.0).collect();
    assert_eq!(listed, builtin_names(), "every built-in has stated bounds");
    for &(name, lo, hi) in bounds {
        let (a, b) = builtin(name).unwrap().bounds(0.0);
        let size = (b - a) * 100.0;
        for k in 0..3 {
            assert!(lo[k] <= size[k] && size[k] <= hi[k], "{name}: size {size} cm outside {lo:?}..{hi:?}");
        }
    }
}

#[test]
fn built_ins_are_given_in_the_canonical_placement() {
    for object in library().unwrap() {
        let state = object.canonical_state(0.0);
        assert_close(state.translation, Vec3::ZERO, 1e-6, object.name());
        assert_eq!(state.rotation(), Mat3::IDENTITY);
        let (lo, hi) = object.bounds(0.0);
        assert!(lo.y.abs() < 1e-6, "{} rests on y = 0", object.name());
        assert!((lo.x + hi.x).abs() < 1e-6 && (lo.z + hi.z).abs() < 1e-6, "{} centred", object.name());
    }
}

#[test]
fn canonical_placement_puts_a_user_object_on_the_table() {
    let cube = cuboid(Vec3::new(0.1, 0.2, 0.3)).unwrap();
    let off = cube.transformed(&Affine3A::from_translation(Vec3::new(1.0, 2.0, -3.0)));
    let lid = cuboid(Vec3::new(0.1, 0.02, 0.3))
        .unwrap()
        .transformed(&Affine3A::from_translation(Vec3::new(1.0, 2.11, -3.0)));
    let joint = Joint::Revolute {
        axis: Vec3::new(-2.0, 0.0, 0.0),
        pivot: Vec3::new(1.0, 2.1, -3.15),
        range: JointRange { min: 0.0, max: 2.0 },
    };
    let object = ArticulatedObject::new(info("crate"), &off, Some(&lid), joint).unwrap();
    // The axis is normalised.
    assert!(matches!(object.joint(), Joint::Revolute { axis, .. } if *axis == Vec3::NEG_X));
    // γ is clamped into the range; the placement does not depend on it.
    let state = object.canonical_state(5.0);
    assert_eq!(state.articulation, 2.0);
    assert_close(state.translation, object.canonical_state(0.0).translation, 0.0, "placement");
    let placed = object.posed_meshes(&ObjectState { articulation: 0.0, ..state });
    let (lo, hi) = placed.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), (_, m)| {
        let (a, b) = m.bounds();
        (lo.min(a), hi.max(b))
    });
    assert!(lo.y.abs() < 1e-5, "on the table: {lo}");
    assert!((lo.x + hi.x).abs() < 1e-5 && (lo.z + hi.z).abs() < 1e-5, "centred: {lo} {hi}");
}

// ---------------------------------------------------------------------------------------------
// Joints and posing

#[test]
fn a_laptop_lid_at_90_degrees_stands_up_behind_the_base() {
    let laptop = builtin("laptop").unwrap();
    let (base_lo, base_hi) = bounds_of(&base_mesh(&laptop));
    let (closed_lo, closed_hi) = bounds_of(&moving_mesh(&laptop, 0.0));
    assert!(closed_lo.y >= base_hi.y - 1e-6, "closed lid lies on the base");
    assert!(closed_hi.y - closed_lo.y < 0.01, "closed lid is flat");
    let (lo, hi) = bounds_of(&moving_mesh(&laptop, FRAC_PI_2));
    let lid_depth = closed_hi.z - closed_lo.z;
    assert!((hi.y - lo.y - lid_depth).abs() < 1e-4, "the lid's depth turned upright: {lo} {hi}");
    assert!(hi.z - lo.z < 0.01, "upright lid is thin in z");
    assert!(
        hi.z <= base_lo.z + 1e-4,
        "upright lid is behind the base: lid z ≤ {}, base from {}",
        hi.z,
        base_lo.z
    );
    assert!(lo.y >= base_hi.y - 1e-4, "upright lid rises from the base's top");
    assert!((lo.x - base_lo.x).abs() < 1e-4 && (hi.x - base_hi.x).abs() < 1e-4, "same width");
    // Opening further tilts it back, further behind.
    let (_, open_hi) = bounds_of(&moving_mesh(&laptop, 2.2));
    assert!(open_hi.y < hi.y, "tilted back is lower than upright");
}

#[test]
fn the_microwave_door_swings_about_a_vertical_axis() {
    let microwave = builtin("microwave").unwrap();
    let Joint::Revolute { axis, pivot, .. } = *microwave.joint() else { panic!("revolute") };
    assert!(axis.cross(Vec3::Y).length() < 1e-6, "vertical axis: {axis}");
    let closed = moving_mesh(&microwave, 0.0);
    let (_, base_hi) = bounds_of(&base_mesh(&microwave));
    let (closed_lo, closed_hi) = bounds_of(&closed);
    assert!(closed_lo.z >= base_hi.z - 0.03, "closed door is at the front");
    let mut last_reach = closed_hi.z;
    for gamma in [0.3, 0.6, 0.9, 1.2, 1.5] {
        let open = moving_mesh(&microwave, gamma);
        for (p, q) in closed.positions.iter().zip(&open.positions) {
            assert!((p.y - q.y).abs() < 1e-6, "door points keep their height");
            let r0 = Vec3::new(p.x - pivot.x, 0.0, p.z - pivot.z).length();
            let r1 = Vec3::new(q.x - pivot.x, 0.0, q.z - pivot.z).length();
            assert!((r0 - r1).abs() < 1e-5, "and their distance from the hinge line");
        }
        let (_, hi) = bounds_of(&open);
        assert!(hi.z > last_reach, "the door swings outward (forward)");
        last_reach = hi.z;
    }
    // At 90° the door stands at the left side, pointing forward from the hinge.
    let (lo, hi) = bounds_of(&moving_mesh(&microwave, FRAC_PI_2));
    assert!(hi.x <= pivot.x + 1e-4 && lo.z >= pivot.z - 1e-4, "{lo} {hi}");
}

#[test]
fn the_drawer_slides_along_its_axis_and_stays_in_its_range() {
    let drawer = builtin("drawer").unwrap();
    let Joint::Prismatic { axis, range } = *drawer.joint() else { panic!("prismatic") };
    assert_eq!(axis, Vec3::Z);
    assert_eq!(range, JointRange { min: 0.0, max: 0.3 });
    let rest = moving_mesh(&drawer, 0.0);
    let shift = |gamma: f32| -> Vec3 {
        let moved = moving_mesh(&drawer, gamma);
        let d = moved.positions[0] - rest.positions[0];
        for (p, q) in rest.positions.iter().zip(&moved.positions) {
            assert_close(*q - *p, d, 1e-6, "every vertex moves the same");
        }
        d
    };
    assert_close(shift(0.12), Vec3::new(0.0, 0.0, 0.12), 1e-6, "slides along +Z");
    assert_close(shift(0.5), Vec3::new(0.0, 0.0, 0.3), 1e-6, "stops at the maximum");
    assert_close(shift(-0.2), Vec3::ZERO, 1e-6, "stops at the minimum");
    // Fully out, the back of the drawer is still inside the cabinet.
    let (lo, _) = bounds_of(&moving_mesh(&drawer, 0.3));
    let (_, cabinet_hi) = bounds_of(&base_mesh(&drawer));
    assert!(lo.z < cabinet_hi.z, "drawer back {} inside the cabinet front {}", lo.z, cabinet_hi.z);
}

#[test]
fn hinged_parts_turn_about_their_pivot_line() {
    for object in library().unwrap() {
        let Joint::Revolute { axis, pivot, range } = *object.joint() else { continue };
        let rest = moving_mesh(&object, 0.0);
        let open = moving_mesh(&object, range.max);
        for (p, q) in rest.positions.iter().zip(&open.positions) {
            let (a, b) = (*p - pivot, *q - pivot);
            assert!((a.dot(axis) - b.dot(axis)).abs() < 1e-5, "{}: along the axis", object.name());
            assert!((a.length() - b.length()).abs() < 1e-5, "{}: distance to the pivot", object.name());
        }
        // Opening changes something: the moving part does not sit on the axis.
        assert!(
            rest.positions.iter().zip(&open.positions).any(|(p, q)| p.distance(*q) > 0.01),
            "{}",
            object.name()
        );
    }
}

#[test]
fn a_rigid_transform_moves_all_parts_consistently() {
    let box_ = builtin("box").unwrap();
    let rotation = Mat3::from_axis_angle(Vec3::new(0.3, 1.0, -0.2).normalize(), 0.9);
    let alpha = Vec3::new(0.4, 0.25, -0.7);
    let gamma = 0.8;
    let state = ObjectState::new(alpha, rotation, gamma);
    let rigid = Affine3A::from_mat3_translation(rotation, alpha);
    let j = box_.joint_transform(gamma);
    for (id, posed) in box_.posed_meshes(&state) {
        let local = box_.part(id).unwrap().mesh();
        for (p, q) in local.positions.iter().zip(&posed.positions) {
            // p ↦ R · J(γ) · p + α for the moving part, R · p + α for the base.
            let expected = match id {
                PartId::Base => rotation * *p + alpha,
                PartId::Moving => rotation * j.transform_point3(*p) + alpha,
            };
            assert_close(*q, expected, 1e-5, "posed point");
        }
        let at_origin = box_.posed_mesh(id, &ObjectState::at_rest(gamma)).unwrap();
        for (p, q) in at_origin.positions.iter().zip(&posed.positions) {
            assert_close(rigid.transform_point3(*p), *q, 1e-5, "same rigid motion for every part");
        }
    }
    // Distances between the parts survive the motion.
    let a = box_.posed_meshes(&ObjectState::at_rest(gamma));
    let b = box_.posed_meshes(&state);
    let (p0, p1) = (a[0].1.positions[3], a[1].1.positions[5]);
    let (q0, q1) = (b[0].1.positions[3], b[1].1.positions[5]);
    assert!((p0.distance(p1) - q0.distance(q1)).abs() < 1e-5);
    // The state's 10 numbers round-trip, and rot6d is the first two columns.
    let numbers = state.to_array();
    assert_eq!(&numbers[3..6], &rotation.x_axis.to_array());
    assert_eq!(ObjectState::from_array(numbers), state);
}

// ---------------------------------------------------------------------------------------------
// Surface sampling

/// A base cube of area 6 m² and a moving 1 × 1 × 2 box of area 10 m².
fn two_box_object() -> ArticulatedObject {
    let base = cuboid(Vec3::ONE).unwrap();
    let moving = cuboid(Vec3::new(1.0, 1.0, 2.0))
        .unwrap()
        .transformed(&Affine3A::from_translation(Vec3::new(3.0, 0.0, 0.0)));
    let joint = Joint::Prismatic { axis: Vec3::X, range: JointRange { min: 0.0, max: 1.0 } };
    ArticulatedObject::new(info("two boxes"), &base, Some(&moving), joint).unwrap()
}

#[test]
fn sampling_is_area_proportional_and_on_the_surface() {
    let object = two_box_object();
    assert!((object.part(PartId::Base).unwrap().area() - 6.0).abs() < 1e-5);
    let s = object.sample_surface(DEFAULT_SAMPLE_COUNT, 7);
    assert_eq!((s.points.len(), s.normals.len(), s.part_ids.len()), (1024, 1024, 1024));
    let on_base = s.part_ids.iter().filter(|&&id| id == PartId::Base).count();
    // Stratified sampling: within one point of 1024 · 6/16 = 384.
    assert!((383..=385).contains(&on_base), "{on_base} base points");
    let mut per_face = [0usize; 6];
    for ((p, n), id) in s.points.iter().zip(&s.normals).zip(&s.part_ids) {
        let local = if *id == PartId::Base { *p } else { *p - Vec3::new(3.0, 0.0, 0.0) };
        let half = if *id == PartId::Base { Vec3::splat(0.5) } else { Vec3::new(0.5, 0.5, 1.0) };
        assert!(local.abs().cmple(half + 1e-6).all(), "inside the box: {p}");
        // On a face: the coordinate along the normal is at the face.
        let k = n.abs().max_position();
        assert!(
            (local[k].abs() - half[k]).abs() < 1e-5 && n[k] * local[k] > 0.0,
            "on the face its normal names"
        );
        if *id == PartId::Base {
            per_face[2 * k + usize::from(n[k] > 0.0)] += 1;
        }
    }
    // Equal faces get equal shares: 64 each, within one, since a face's two triangles are one
    // stretch of the cumulative area.
    assert!(per_face.iter().all(|&c| (63..=65).contains(&c)), "{per_face:?}");
}

#[test]
fn sampling_is_deterministic_per_seed() {
    let laptop = builtin("laptop").unwrap();
    let a = laptop.sample_surface(DEFAULT_SAMPLE_COUNT, 42);
    assert_eq!(a, laptop.sample_surface(DEFAULT_SAMPLE_COUNT, 42));
    let b = laptop.sample_surface(DEFAULT_SAMPLE_COUNT, 43);
    assert_ne!(a.points, b.points);
    // Points are in part order, and both parts are present.
    let first_moving = a.part_ids.iter().position(|&id| id == PartId::Moving).unwrap();
    assert!(a.part_ids[..first_moving].iter().all(|&id| id == PartId::Base));
    assert!(a.part_ids[first_moving..].iter().all(|&id| id == PartId::Moving));
    assert!(laptop.sample_surface(0, 1).points.is_empty());
    // A rigid object samples its one part.
    let mug = builtin("mug").unwrap().sample_surface(64, 1);
    assert!(mug.part_ids.iter().all(|&id| id == PartId::Base));
}

// ---------------------------------------------------------------------------------------------
// User object files

#[test]
fn every_built_in_round_trips_through_obj_files_and_a_spec() {
    let dir = temp_folder("round-trip");
    for object in library().unwrap() {
        let range = object.joint_range();
        let gamma = range.min + 0.3 * range.span();
        let spec = object.save(&dir, gamma).unwrap();
        let back = ArticulatedObject::load(&spec).unwrap();
        assert_eq!(back.info(), object.info());
        assert_eq!(back.joint().kind(), object.joint().kind());
        let new_range = back.joint_range();
        assert!(
            (new_range.min - (range.min - gamma)).abs() < 1e-6
                && (new_range.max - (range.max - gamma)).abs() < 1e-6
        );
        assert_eq!(
            back.part(PartId::Base),
            object.part(PartId::Base),
            "{}: base read back exactly",
            object.name()
        );
        assert_eq!(back.vertex_count(), object.vertex_count());
        // The written rest pose is the old pose at γ, and articulating matches the original.
        for extra in [0.0, -0.2 * range.span(), 0.5 * range.span()] {
            if object.joint().kind() == "rigid" && extra != 0.0 {
                continue;
            }
            let old = object.posed_meshes(&ObjectState::at_rest(gamma + extra));
            let new = back.posed_meshes(&ObjectState::at_rest(extra));
            for ((_, a), (_, b)) in old.iter().zip(&new) {
                assert_eq!(a.faces, b.faces);
                for (p, q) in a.positions.iter().zip(&b.positions) {
                    assert_close(*p, *q, 2e-6, object.name());
                }
            }
        }
    }
    let laptop = builtin("laptop").unwrap();
    let err = laptop.save(&dir, 4.0).unwrap_err().to_string();
    assert!(err.contains("outside the joint range"), "{err}");
}

/// Writes `spec` as `object.json` beside a unit-cube `base.obj` and a lid `lid.obj` in a fresh
/// folder, and loads it.
fn load_spec(label: &str, spec: &str) -> (PathBuf, duethoi::Result<ArticulatedObject>) {
    let dir = temp_folder(label);
    let cube = cuboid(Vec3::new(0.3, 0.1, 0.2)).unwrap();
    let lid =
        cuboid(Vec3::new(0.3, 0.01, 0.2)).unwrap().transformed(&Affine3A::from_translation(Vec3::Y * 0.055));
    fs::write(dir.join("base.obj"), obj_text(&cube, "base")).unwrap();
    fs::write(dir.join("lid.obj"), obj_text(&lid, "lid")).unwrap();
    let path = dir.join("object.json");
    fs::write(&path, spec).unwrap();
    let loaded = ArticulatedObject::load(&path);
    (dir, loaded)
}

const GOOD_SPEC: &str = r#"{
  "format": "duethoi.object/1",
  "name": "crate",
  "units": "cm",
  "angle_units": "deg",
  "parts": { "base": "base.obj", "moving": "lid.obj" },
  "joint": { "type": "revolute", "axis": [-2, 0, 0], "pivot": [0, 5, -10], "range": [0, 90] },
  "wording": { "noun": "crate", "articulation": { "part": "lid", "increase": "open", "decrease": "close" } }
}"#;

#[test]
fn a_user_spec_loads_with_its_units() {
    let (_, loaded) = load_spec("good", GOOD_SPEC);
    let object = loaded.unwrap();
    // 30 cm-wide box written in "cm" units is 0.003 m wide: the OBJ values are scaled too.
    let (lo, hi) = object.bounds(0.0);
    assert_close(hi - lo, Vec3::new(0.003, 0.0011, 0.002), 1e-7, "scaled to metres");
    let Joint::Revolute { axis, pivot, range } = *object.joint() else { panic!("revolute") };
    assert_eq!(axis, Vec3::NEG_X);
    assert_close(pivot, Vec3::new(0.0, 0.05, -0.1), 1e-7, "pivot in metres");
    assert!((range.max - FRAC_PI_2).abs() < 1e-6 && range.min == 0.0);
    assert_eq!(object.info().category, "crate", "category defaults to the name");
    // A rigid spec needs no joint.
    let rigid = r#"{"format": "duethoi.object/1", "name": "brick", "parts": {"base": "base.obj"}}"#;
    let object = load_spec("rigid", rigid).1.unwrap();
    assert_eq!(object.joint(), &Joint::Rigid);
    assert_eq!(object.part(PartId::Moving), None);
}

/// The spec problem of a load, with the error's message checked to name `file`.
fn spec_problem(label: &str, spec: &str) -> ObjectProblem {
    let (dir, loaded) = load_spec(label, spec);
    match loaded.unwrap_err() {
        Error::ObjectFile { path, problem } => {
            assert_eq!(path, dir.join("object.json"));
            let message = Error::ObjectFile { path: path.clone(), problem: problem.clone() }.to_string();
            assert!(message.contains("object.json"), "{message}");
            problem
        }
        other => panic!("{label}: expected a spec error, got {other}"),
    }
}

#[test]
fn broken_specs_give_specific_errors() {
    let edit = |from: &str, to: &str| {
        assert!(GOOD_SPEC.contains(from), "{from}");
        GOOD_SPEC.replace(from, to)
    };
    assert!(
        matches!(spec_problem("syntax", &edit("\"crate\",", "\"crate\"")), ObjectProblem::Json(m) if m.contains("line"))
    );
    assert!(
        matches!(spec_problem("unknown-field", &edit("\"units\"", "\"unit\"")), ObjectProblem::Json(m) if m.contains("unit"))
    );
    assert_eq!(
        spec_problem("joint-type", &edit("\"revolute\"", "\"ball\"")),
        ObjectProblem::UnknownJointType("ball".into())
    );
    assert_eq!(
        spec_problem("zero-axis", &edit("[-2, 0, 0]", "[0, 0, 0]")),
        ObjectProblem::ZeroAxis { axis: [0.0; 3] }
    );
    assert_eq!(
        spec_problem("reversed", &edit("[0, 90]", "[90, 0]")),
        ObjectProblem::ReversedRange { min: 90.0, max: 0.0 }
    );
    assert_eq!(
        spec_problem("no-rest", &edit("[0, 90]", "[10, 90]")),
        ObjectProblem::RangeExcludesRest { min: 10.0, max: 90.0 }
    );
    assert!(matches!(
        spec_problem("no-moving", &edit(", \"moving\": \"lid.obj\"", "")),
        ObjectProblem::MissingPart { part: PartId::Moving, .. }
    ));
    assert!(matches!(
        spec_problem("no-base", &edit("\"base\": \"base.obj\", ", "")),
        ObjectProblem::MissingPart { part: PartId::Base, .. }
    ));
    let rigid_with_lid = edit(
        r#""type": "revolute", "axis": [-2, 0, 0], "pivot": [0, 5, -10], "range": [0, 90]"#,
        r#""type": "rigid""#,
    );
    assert_eq!(spec_problem("rigid-lid", &rigid_with_lid), ObjectProblem::UnexpectedMovingPart);
    assert_eq!(
        spec_problem("no-pivot", &edit(", \"pivot\": [0, 5, -10]", "")),
        ObjectProblem::MissingJointField { joint: "revolute", field: "pivot" }
    );
    assert_eq!(
        spec_problem("prismatic-pivot", &edit("\"revolute\"", "\"prismatic\"")),
        ObjectProblem::UnusedJointField { joint: "prismatic", field: "pivot" }
    );
    assert!(matches!(
        spec_problem("units", &edit("\"cm\"", "\"inch\"")),
        ObjectProblem::UnknownUnits { what: "units", .. }
    ));
    assert!(matches!(
        spec_problem("angle-units", &edit("\"deg\"", "\"grad\"")),
        ObjectProblem::UnknownUnits { what: "angle_units", .. }
    ));
    assert_eq!(
        spec_problem("format", &edit("duethoi.object/1", "duethoi.object/9")),
        ObjectProblem::UnsupportedFormat("duethoi.object/9".into())
    );
    assert_eq!(spec_problem("empty-name", &edit("\"crate\",", "\" \",")), ObjectProblem::EmptyName);
}

#[test]
fn missing_and_unreadable_files_name_the_file() {
    let missing_spec = Path::new(env!("CARGO_TARGET_TMPDIR")).join("no-such-object.json");
    let err = ArticulatedObject::load(&missing_spec).unwrap_err();
    assert!(matches!(&err, Error::Io { path, .. } if *path == missing_spec), "{err}");
    assert!(err.to_string().contains("no-such-object.json"));

    let (dir, loaded) = load_spec("missing-obj", &GOOD_SPEC.replace("lid.obj", "gone.obj"));
    let err = loaded.unwrap_err();
    assert!(matches!(&err, Error::Io { path, .. } if *path == dir.join("gone.obj")), "{err}");

    // A folder where a file should be.
    let (dir, _) = load_spec("folder-obj", &GOOD_SPEC.replace("lid.obj", "sub"));
    fs::create_dir_all(dir.join("sub")).unwrap();
    let err = ArticulatedObject::load(&dir.join("object.json")).unwrap_err();
    assert!(matches!(&err, Error::Io { path, .. } if *path == dir.join("sub")), "{err}");
}

/// The error of loading GOOD_SPEC with `lid.obj` replaced by `text`.
fn lid_error(label: &str, text: &[u8]) -> (PathBuf, Error) {
    let (dir, _) = load_spec(label, GOOD_SPEC);
    let lid = dir.join("lid.obj");
    fs::write(&lid, text).unwrap();
    (lid, ArticulatedObject::load(&dir.join("object.json")).unwrap_err())
}

fn lid_mesh_problem(label: &str, mesh: &TriMesh) -> MeshProblem {
    let (lid, err) = lid_error(label, obj_text(mesh, label).as_bytes());
    assert!(err.to_string().contains("lid.obj") && err.to_string().contains("part 'moving'"), "{err}");
    match err {
        Error::ObjectFile { path, problem: ObjectProblem::Mesh { part: PartId::Moving, problem } }
            if path == lid =>
        {
            problem
        }
        other => panic!("{label}: expected a mesh problem of lid.obj, got {other}"),
    }
}

#[test]
fn broken_part_meshes_give_specific_errors() {
    let cube = cuboid(Vec3::splat(0.1)).unwrap();
    let mut open = cube.clone();
    open.faces.pop();
    assert!(matches!(lid_mesh_problem("open", &open), MeshProblem::OpenEdge { .. }));

    let mut fin = cube.clone();
    fin.positions.push(Vec3::splat(0.3));
    let [a, b, _] = fin.faces[0];
    fin.faces.extend([[a, b, 8], [b, a, 8]]);
    assert!(matches!(lid_mesh_problem("non-manifold", &fin), MeshProblem::NonManifoldEdge { faces: 4, .. }));

    let mut twisted = cube.clone();
    twisted.faces[3].swap(1, 2);
    assert!(matches!(lid_mesh_problem("twisted", &twisted), MeshProblem::InconsistentOrientation { .. }));

    // A second shell turned inside out, found by its lowest vertex (9 in the file's numbering).
    let inverted = cube.transformed(&Affine3A::from_translation(Vec3::X));
    let inverted = TriMesh { faces: inverted.faces.iter().map(|&[a, b, c]| [a, c, b]).collect(), ..inverted };
    let problem = lid_mesh_problem("inside-out", &cube.merged(&inverted));
    assert!(
        matches!(problem, MeshProblem::InsideOut { vertex: 8, volume_m3 } if volume_m3 < 0.0),
        "{problem:?}"
    );
    assert!(problem.to_string().contains("vertex 9"), "{problem}");

    // OBJ-level problems come with the line.
    let (lid, err) = lid_error("nan", b"v 0 0 0\nv 1 0 0\nv 0 nan 1\nf 1 2 3\n");
    assert!(matches!(&err, Error::ObjFormat { path, line: Some(3), .. } if *path == lid), "{err}");
    let (_, err) = lid_error("inf", b"v 0 0 0\nv 1 0 0\nv 0 -inf 1\nf 1 2 3\n");
    assert!(err.to_string().contains("lid.obj: line 3: vertex coordinate '-inf' is not finite"), "{err}");
    let (lid, err) = lid_error("empty", b"# no geometry\n");
    assert!(matches!(&err, Error::ObjFormat { path, line: None, .. } if *path == lid), "{err}");
    assert!(err.to_string().contains("empty mesh"), "{err}");
    let (_, err) = lid_error("binary", &[0x89, b'P', b'N', b'G', 0xff, 0xfe]);
    assert!(err.to_string().contains("not UTF-8"), "{err}");
}

#[test]
fn objects_built_in_code_are_checked_too() {
    let cube = cuboid(Vec3::splat(0.1)).unwrap();
    let zero = Joint::Prismatic { axis: Vec3::ZERO, range: JointRange { min: 0.0, max: 0.1 } };
    let err = ArticulatedObject::new(info("bad"), &cube, Some(&cube), zero).unwrap_err();
    assert!(
        matches!(&err, Error::InvalidObject { object, problem: ObjectProblem::ZeroAxis { .. } } if object == "bad"),
        "{err}"
    );
    let nan = Joint::Revolute { axis: Vec3::X, pivot: Vec3::NAN, range: JointRange { min: 0.0, max: 1.0 } };
    let err = ArticulatedObject::new(info("bad"), &cube, Some(&cube), nan).unwrap_err();
    assert!(matches!(
        err,
        Error::InvalidObject { problem: ObjectProblem::NonFinite { what: "pivot", .. }, .. }
    ));
    let err = ArticulatedObject::new(
        info("bad"),
        &cube,
        None,
        Joint::Prismatic { axis: Vec3::X, range: JointRange { min: 0.0, max: 1.0 } },
    )
    .unwrap_err();
    assert!(matches!(
        err,
        Error::InvalidObject { problem: ObjectProblem::MissingPart { part: PartId::Moving, .. }, .. }
    ));
    let err = ArticulatedObject::new(info("bad"), &cube, Some(&cube), Joint::Rigid).unwrap_err();
    assert!(matches!(err, Error::InvalidObject { problem: ObjectProblem::UnexpectedMovingPart, .. }));
    let mut open = cube.clone();
    open.faces.truncate(6);
    let err = ArticulatedObject::new(info("bad"), &open, None, Joint::Rigid).unwrap_err();
    assert!(err.to_string().starts_with("object 'bad': part 'base': open mesh"), "{err}");
}

// ---------------------------------------------------------------------------------------------
// Listing

#[test]
fn summaries_show_ranges_in_degrees_and_centimetres() {
    let laptop = ObjectSummary::of(&builtin("laptop").unwrap());
    assert_eq!(laptop.range_text(), "0–135°");
    assert_eq!((laptop.parts, laptop.joint.kind, laptop.joint.units), (2, "revolute", Some("rad")));
    assert!((laptop.size_cm[0] - 34.0).abs() < 0.05);
    let drawer = ObjectSummary::of(&builtin("drawer").unwrap());
    assert_eq!(drawer.range_text(), "0–30 cm");
    let mug = ObjectSummary::of(&builtin("mug").unwrap());
    assert_eq!((mug.range_text().as_str(), mug.parts, mug.shells), ("–", 1, 2));
    let oven = ObjectSummary::of(&builtin("oven").unwrap());
    let table = summary_table(&[laptop.clone(), drawer, mug, oven]);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 5);
    assert!(lines[0].starts_with("name") && lines[0].contains("size W×H×D cm"));
    assert!(lines[1].starts_with("laptop") && lines[1].contains("34.0 × 2.5 × 23.5"), "{}", lines[1]);
    assert!(lines[4].contains("unseen"), "{}", lines[4]);
    let json = serde_json::to_value(&laptop).unwrap();
    assert_eq!(json["joint"]["type"], "revolute");
    assert!((json["joint"]["range"][1].as_f64().unwrap() - 135f64.to_radians()).abs() < 1e-6);
    assert_eq!(json["wording"]["articulation"]["increase"], "open");
}

#[test]
fn the_cli_lists_the_library_and_checks_user_objects() {
    let exe = env!("CARGO_BIN_EXE_duethoi");
    let out = std::process::Command::new(exe).args(["objects", "--json"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rows.as_array().unwrap().len(), builtin_names().len());
    assert_eq!(rows[0]["name"], builtin_names()[0]);

    let dir = temp_folder("cli");
    let out = std::process::Command::new(exe)
        .args(["objects", "drawer", "--write"])
        .arg(&dir)
        .args(["--articulation", "0.1"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.lines().nth(1).unwrap().starts_with("drawer"), "{table}");
    let spec = dir.join("drawer.json");
    let out = std::process::Command::new(exe).arg("objects").arg(&spec).output().unwrap();
    let listed = String::from_utf8(out.stdout).unwrap();
    assert!(out.status.success() && listed.contains("-10–20 cm"), "{listed}");

    // A value outside one object's range writes nothing, not even the folder.
    let untouched = dir.join("untouched");
    let out = std::process::Command::new(exe)
        .args(["objects", "drawer", "laptop", "--articulation", "2.0", "--write"])
        .arg(&untouched)
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("'drawer'"));
    assert!(!untouched.exists());

    let out = std::process::Command::new(exe).args(["objects", "spaceship"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("'spaceship'"));
}
