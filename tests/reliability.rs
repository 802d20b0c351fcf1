//! Inputs that used to crash, exhaust memory or take minutes: tampered weight configs, tampered
//! dataset indexes, huge polygons, extreme coordinates, and the all-or-nothing writer of
//! partial outputs (docs/reliability.md).

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use common::TempDir;
use duethoi::files::{partial_path, remove_stale_partials, PartialOutputs};
use duethoi::hand::HandModel;
use duethoi::object::{library, ArticulatedObject};
use duethoi::pipeline::{Model, ModelFiles, DEFAULT_HAND_RIG};
use duethoi::{CpuBackend, Error};
use safetensors::tensor::TensorView;
use safetensors::SafeTensors;
use serde_json::{json, Value};

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(path)
}

/// A copy of the shipped model file at `to` with its config changed by `tamper`.
fn with_config(to: &Path, tamper: impl FnOnce(&mut Value)) {
    let bytes = std::fs::read(repo("weights/duethoi-small.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let (_, metadata) = SafeTensors::read_metadata(&bytes).unwrap();
    let mut config: Value = serde_json::from_str(&metadata.metadata().as_ref().unwrap()["config"]).unwrap();
    tamper(&mut config);
    let views: Vec<(String, TensorView<'_>)> = st
        .tensors()
        .into_iter()
        .map(|(name, t)| (name, TensorView::new(t.dtype(), t.shape().to_vec(), t.data()).unwrap()))
        .collect();
    let meta = HashMap::from([("config".to_owned(), config.to_string())]);
    std::fs::write(to, safetensors::serialize(views, Some(meta)).unwrap()).unwrap();
}

fn load(model: &Path) -> duethoi::Result<Model<CpuBackend>> {
    let mut files = ModelFiles::in_dir(&repo("weights"));
    files.model = model.to_path_buf();
    Model::load(&CpuBackend::new(), &files)
}

#[test]
fn oversized_config_values_are_refused_naming_file_and_field() {
    let dir = TempDir::new("reliability", "config_limits");
    let cases: [(&str, Value, &str); 5] = [
        ("dual", json!({"dim": 1u64 << 31}), "dual.dim"),
        ("dual", json!({"dim": 1u64 << 20}), "dual.dim"),
        ("diffusion", json!({"steps": 100_000_000_000u64}), "diffusion.steps"),
        ("frames", json!(1_000_000_000u64), "frames"),
        ("points", json!(10_000_000_000u64), "points"),
    ];
    for (k, (key, value, field)) in cases.into_iter().enumerate() {
        let path = dir.file(&format!("m{k}.safetensors"));
        with_config(&path, |c| match (c.get_mut(key), &value) {
            (Some(Value::Object(section)), Value::Object(fields)) => section.extend(fields.clone()),
            _ => c[key] = value.clone(),
        });
        let err = load(&path).err().expect("a tampered config fails");
        let text = err.to_string();
        assert!(matches!(err, Error::Config { .. }), "{field}: {text}");
        assert!(text.contains(path.to_str().unwrap()) && text.contains(&format!("{field} = ")), "{text}");
        assert!(text.contains("limits"), "the message names the limit: {text}");
    }
}

#[test]
fn a_config_far_larger_than_its_file_stops_before_allocating_it() {
    // Within every limit, but 64 blocks of width 16384 would need hundreds of GiB of tensors
    // the file does not hold; the loader stops at its placeholder budget.
    let dir = TempDir::new("reliability", "placeholder_budget");
    let path = dir.file("wide.safetensors");
    with_config(&path, |c| {
        c["dual"]["dim"] = json!(16_384);
        c["dual"]["blocks"] = json!(64);
    });
    let err = load(&path).err().expect("the file does not fit the config");
    let text = err.to_string();
    assert!(matches!(err, Error::WeightMismatch { .. }), "{text}");
    assert!(text.contains("stopped at") && text.contains("MAX_PLACEHOLDER_BYTES"), "{text}");
}

/// A copy of the fixture dataset (mug, laptop, oven; 12 sequences in 3 shards) with its index
/// changed by `tamper`.
fn tampered_dataset(dir: &TempDir, name: &str, tamper: impl FnOnce(&mut Value)) -> PathBuf {
    let src = repo("tests/fixtures/synth");
    let to = dir.file(name);
    common::copy_dir(&src, &to);
    let mut index: Value =
        serde_json::from_str(&std::fs::read_to_string(to.join("index.json")).unwrap()).unwrap();
    tamper(&mut index);
    std::fs::write(to.join("index.json"), index.to_string()).unwrap();
    to
}

fn hands() -> HandModel {
    HandModel::load(duethoi::weights::default_dir().join(DEFAULT_HAND_RIG)).unwrap()
}

#[test]
fn a_tampered_dataset_index_is_an_error_naming_the_field() {
    let dir = TempDir::new("reliability", "index");
    std::fs::create_dir_all(dir.file("spec")).unwrap();
    let spec = library::builtin("mug").unwrap().save(&dir.file("spec"), 0.0).unwrap();
    let spec = spec.to_str().unwrap().to_owned();
    type Tamper = Box<dyn FnOnce(&mut Value)>;
    let cases: Vec<(&str, Tamper, &str)> = vec![
        ("row", Box::new(|i| i["sequences"][1]["row"] = json!(9)), "sequences[1].row = 9"),
        ("shard", Box::new(|i| i["sequences"][2]["shard"] = json!(7)), "sequences[2].shard = 7"),
        ("id", Box::new(|i| i["sequences"][3]["id"] = json!(40)), "sequences[3].id = 40"),
        (
            "source",
            Box::new(move |i| {
                for e in i["sequences"].as_array_mut().unwrap() {
                    e["source"] = json!(spec.clone());
                }
            }),
            "is not what its source",
        ),
        ("fps", Box::new(|i| i["fps"] = json!(0.0)), "fps = 0"),
        ("mode", Box::new(|i| i["modes"][0] = json!("juggling")), "unknown mode 'juggling'"),
        ("splits", Box::new(|i| i["splits"]["train"] = json!(3)), "splits.train"),
        (
            "shards",
            // One past where the shard starts, so the shards no longer tile the sequences.
            Box::new(|i| i["shards"][1]["first"] = json!(i["shards"][1]["first"].as_u64().unwrap() + 1)),
            "shards[1]",
        ),
        ("shard_file", Box::new(|i| i["shards"][0]["file"] = json!("../x")), "shards[0].file"),
        ("object", Box::new(|i| i["sequences"][0]["object"] = json!("toaster")), "sequences[0].object"),
    ];
    let model = hands();
    for (name, tamper, needle) in cases {
        let data = tampered_dataset(&dir, name, tamper);
        let err =
            duethoi::synth::report(&data, &model, &mut |_, _| {}).err().expect("a tampered index fails");
        let text = err.to_string();
        assert!(text.contains("index.json") && text.contains(needle), "{name}: {text}");
    }
}

/// A spec beside `base.obj` for a rigid object whose base is `obj`.
fn rigid_spec(dir: &TempDir, name: &str, obj: &str) -> PathBuf {
    let folder = dir.file(name);
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("base.obj"), obj).unwrap();
    let spec = json!({"format": "duethoi.object/1", "name": name, "parts": {"base": "base.obj"}});
    std::fs::write(folder.join("spec.json"), spec.to_string()).unwrap();
    folder.join("spec.json")
}

#[test]
fn a_polygon_of_a_million_vertices_is_refused_in_well_under_a_second() {
    let dir = TempDir::new("reliability", "polygon");
    let n = 1_000_000;
    let mut obj = String::with_capacity(40 * n);
    for i in 0..n {
        let a = i as f32 / n as f32 * std::f32::consts::TAU;
        obj.push_str(&format!("v {} 0 {}\n", a.cos() * 0.1, a.sin() * 0.1));
    }
    obj.push('f');
    for i in 1..=n {
        obj.push_str(&format!(" {i}"));
    }
    obj.push('\n');
    let spec = rigid_spec(&dir, "disc", &obj);
    let started = Instant::now();
    let err = ArticulatedObject::load(&spec).expect_err("a flat open disc is not a closed part");
    let seconds = started.elapsed().as_secs_f32();
    // Linear work takes about 0.5 s here in a release build; the old repeated-vertex check
    // compared every pair of the polygon's vertices and took 43-60 s.
    assert!(seconds < 5.0, "took {seconds} s: {err}");
    assert!(err.to_string().contains("open mesh"), "{err}");

    let mut repeated = (1..=1000).map(|i| format!("v {i} 0 0\n")).collect::<String>();
    repeated
        .push_str(&format!("f {} 500\n", (1..=1000).map(|i| i.to_string()).collect::<Vec<_>>().join(" ")));
    let err = duethoi::geometry::obj::parse_obj(&repeated, Path::new("long.obj")).unwrap_err().to_string();
    assert!(err.contains("line 1001") && err.contains("uses vertex 500 twice"), "{err}");
}

/// A closed cube `size` metres on a side, as OBJ text.
fn cube(size: f32) -> String {
    let mesh = duethoi::geometry::shapes::cuboid(glam::Vec3::splat(size)).unwrap();
    duethoi::geometry::obj::obj_text(&mesh, "cube")
}

#[test]
fn extreme_coordinates_and_axes_get_the_right_message() {
    let dir = TempDir::new("reliability", "extremes");
    ArticulatedObject::load(&rigid_spec(&dir, "unit", &cube(0.1))).expect("the test cube is valid");
    let err = ArticulatedObject::load(&rigid_spec(&dir, "huge", &cube(2e30))).unwrap_err().to_string();
    assert!(err.contains("beyond the limit") && !err.contains("NaN"), "{err}");

    // A long axis is a direction like any other, not "zero length".
    std::fs::create_dir_all(dir.file("laptop")).unwrap();
    let laptop = library::builtin("laptop").unwrap().save(&dir.file("laptop"), 0.0).unwrap();
    let mut spec: Value = serde_json::from_str(&std::fs::read_to_string(&laptop).unwrap()).unwrap();
    spec["joint"]["axis"] = json!([1e20, 1e20, 1e20]);
    std::fs::write(&laptop, spec.to_string()).unwrap();
    let object = ArticulatedObject::load(&laptop).unwrap();
    let duethoi::object::Joint::Revolute { axis, .. } = *object.joint() else { panic!("a hinge") };
    assert!((axis - glam::Vec3::splat(1.0 / 3f32.sqrt())).length() < 1e-6, "{axis}");
}

#[test]
fn partial_outputs_are_all_renamed_or_all_removed() {
    let dir = TempDir::new("reliability", "partial_outputs");
    let finals: Vec<PathBuf> = (0..3).map(|i| dir.file(&format!("m_{i}.json"))).collect();
    let mut outputs = PartialOutputs::new(&finals).unwrap();
    outputs.write(0, b"0").unwrap();
    outputs.write(1, b"1").unwrap();
    drop(outputs); // an error before the last one
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "a dropped run leaves nothing");

    let mut outputs = PartialOutputs::new(&finals).unwrap();
    outputs.write(0, b"0").unwrap();
    outputs.write(1, b"1").unwrap();
    std::fs::create_dir(&finals[2]).unwrap(); // the last rename cannot replace a folder
    std::fs::write(dir.file("m_2.json/keep"), b"").unwrap();
    outputs.write(2, b"2").unwrap();
    assert!(outputs.commit().is_err());
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, ["m_2.json"], "only the folder that was there stays");
    std::fs::remove_dir_all(&finals[2]).unwrap();

    let mut outputs = PartialOutputs::new(&finals).unwrap();
    for (i, bytes) in [b"0", b"1", b"2"].iter().enumerate() {
        outputs.write(i, *bytes).unwrap();
    }
    outputs.commit().unwrap();
    for (i, path) in finals.iter().enumerate() {
        assert_eq!(std::fs::read(path).unwrap(), i.to_string().as_bytes());
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 3);
}

#[test]
fn partial_outputs_of_dead_processes_are_removed_and_live_ones_kept() {
    let dir = TempDir::new("reliability", "stale");
    let out = dir.file("data");
    let dead = std::process::Command::new("true").spawn().unwrap();
    let dead_pid = dead.id();
    let mut dead = dead;
    dead.wait().unwrap();
    let stale = dir.file(&format!(".data.partial-{dead_pid}"));
    std::fs::create_dir(&stale).unwrap();
    std::fs::write(stale.join("shard-00000.safetensors"), b"half").unwrap();
    let mine = partial_path(&out);
    std::fs::create_dir(&mine).unwrap();
    let other = dir.file(&format!(".other.partial-{dead_pid}"));
    std::fs::write(&other, b"not ours").unwrap();
    let removed = remove_stale_partials(&[out]).unwrap();
    if cfg!(target_os = "linux") {
        assert_eq!(removed, std::slice::from_ref(&stale));
        assert!(!stale.exists());
    }
    assert!(mine.exists() && other.exists(), "only stale partials of the named output go");
}

#[test]
fn a_synth_shard_larger_than_the_available_memory_is_refused_before_work() {
    let Some(available) = duethoi::limits::available_memory() else {
        eprintln!("*** no MemAvailable on this system: nothing to compare against ***");
        return;
    };
    let dir = TempDir::new("reliability", "shard_memory");
    let options = duethoi::synth::SynthOptions {
        out: dir.file("data"),
        sequences: 8192,
        seed: 0,
        objects: vec!["mug".into()],
        modes: Vec::new(),
        frames: duethoi::limits::MAX_FRAMES,
        fps: 20.0,
        points: duethoi::limits::MAX_POINTS,
        shard_size: duethoi::limits::MAX_SHARD_SEQUENCES,
        val_fraction: 0.1,
        test_fraction: 0.1,
        task: None,
    };
    // About 150 GB for this shard; a machine with more cannot show the refusal.
    if available > 150 << 30 {
        eprintln!("*** {} GiB available: the largest shard fits ***", available >> 30);
        return;
    }
    let embed = |_: &[&str]| -> duethoi::Result<Vec<Vec<f32>>> { unreachable!("refused before any text") };
    let err = duethoi::synth::synthesize(&options, &hands(), "rig", &embed, &mut |_, _, _| {}).unwrap_err();
    assert!(matches!(err, Error::OutOfMemory { .. }), "{err}");
    assert!(err.to_string().contains("memory is available"), "{err}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "nothing was written");
    assert!(duethoi::limits::check_memory("a small shard", 1 << 20).is_ok());
}
