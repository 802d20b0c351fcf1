//! Mutation fuzzing of every file parser a user can feed: weight files and their config, hand
//! rigs, OBJ meshes, object specs, motion JSON, and synthetic datasets (index and shards). Each
//! case mutates a valid file (byte edits, or for JSON, values swapped for extreme ones) and
//! requires a typed error or success: no panic, no abort, and no single allocation above
//! [`MAX_ALLOCATION`] (the test allocator refuses it, which aborts the binary).
//!
//! CI runs a bounded number of cases per parser; `DUETHOI_FUZZ_CASES=N` runs N (e.g. 2000
//! locally), and `PROPTEST_SEED`-style reproduction comes from proptest's failure output.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::tiny_model::{repo, rig, tiny_config};
use common::TempDir;
use duethoi::hand::HandModel;
use duethoi::models::ModelConfig;
use duethoi::nn::{RandomParams, RecordingParams};
use duethoi::object::{library, ArticulatedObject};
use duethoi::pipeline::{Model, ModelFiles, Motion, Request};
use duethoi::text::MiniLm;
use duethoi::{CpuBackend, StoreDtype, WeightFile, WeightLoader};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use serde_json::{json, Value};

/// The largest single allocation a fuzzed input may cause. The files here are at most a few
/// hundred KB; anything near this is an input sizing memory by itself.
const MAX_ALLOCATION: usize = 1 << 30;

struct BoundedAllocator;

// SAFETY: forwards to the system allocator, refusing (null) only allocations above the bound.
unsafe impl GlobalAlloc for BoundedAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            return std::ptr::null_mut();
        }
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > MAX_ALLOCATION {
            return std::ptr::null_mut();
        }
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > MAX_ALLOCATION {
            return std::ptr::null_mut();
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOCATOR: BoundedAllocator = BoundedAllocator;

/// Cases per parser: `DUETHOI_FUZZ_CASES`, else `default` (what CI runs).
fn runner(default: u32) -> TestRunner {
    let cases = std::env::var("DUETHOI_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default);
    TestRunner::new(Config { cases, failure_persistence: None, ..Config::default() })
}

/// One byte-level edit; positions are taken modulo the file's length.
#[derive(Clone, Debug)]
enum Edit {
    Flip {
        at: usize,
        bit: u8,
    },
    Set {
        at: usize,
        byte: u8,
    },
    Insert {
        at: usize,
        bytes: Vec<u8>,
    },
    Remove {
        at: usize,
        len: usize,
    },
    Truncate {
        at: usize,
    },
    /// Writes a number that sizes things (`4294967296`, `-1`, `1e308`, ...) over the bytes at `at`.
    Number {
        at: usize,
        which: usize,
    },
}

const NUMBERS: [&str; 8] =
    ["0", "-1", "4294967296", "1e308", "18446744073709551616", "2147483648", "1e-45", "65536"];

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Edit::Flip { at, bit }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Edit::Set { at, byte }),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, bytes)| Edit::Insert { at, bytes }),
        (any::<usize>(), 1usize..64).prop_map(|(at, len)| Edit::Remove { at, len }),
        any::<usize>().prop_map(|at| Edit::Truncate { at }),
        (any::<usize>(), 0..NUMBERS.len()).prop_map(|(at, which)| Edit::Number { at, which }),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..6)
}

fn apply(bytes: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut out = bytes.to_vec();
    for e in edits {
        let len = out.len().max(1);
        match e {
            Edit::Flip { at, bit } => {
                if let Some(b) = out.get_mut(at % len) {
                    *b ^= 1 << bit;
                }
            }
            Edit::Set { at, byte } => {
                if let Some(b) = out.get_mut(at % len) {
                    *b = *byte;
                }
            }
            Edit::Insert { at, bytes } => {
                let at = at % (out.len() + 1);
                out.splice(at..at, bytes.iter().copied());
            }
            Edit::Remove { at, len: n } => {
                let at = at % len;
                let end = (at + n).min(out.len());
                out.drain(at.min(end)..end);
            }
            Edit::Truncate { at } => out.truncate(at % len),
            Edit::Number { at, which } => {
                let at = at % len;
                let number = NUMBERS[*which].as_bytes();
                let end = (at + number.len()).min(out.len());
                out.splice(at.min(end)..end, number.iter().copied());
            }
        }
    }
    out
}

/// Extreme JSON values a mutated field may take.
fn extreme(which: usize) -> Value {
    let values = [
        json!(0),
        json!(-1),
        json!(4294967296u64),
        json!(1e300),
        json!(18446744073709551615u64),
        json!(-1e300),
        json!(0.5),
        json!(""),
        json!("../../etc/passwd"),
        json!(null),
        json!([]),
        json!({}),
        json!([1e30, 1e30, 1e30]),
        json!(true),
    ];
    values[which % values.len()].clone()
}

/// Replaces the `node`-th value (depth first, modulo the count) of `value` by `extreme(which)`,
/// or removes it from its object when `which` is past the extremes.
fn mutate_json(value: &mut Value, node: usize, which: usize) {
    fn count(v: &Value) -> usize {
        1 + match v {
            Value::Array(a) => a.iter().map(count).sum(),
            Value::Object(o) => o.values().map(count).sum(),
            _ => 0,
        }
    }
    fn visit(v: &mut Value, target: &mut usize, which: usize) -> bool {
        let children: Vec<&mut Value> = match v {
            Value::Array(a) => a.iter_mut().collect(),
            Value::Object(o) => o.values_mut().collect(),
            _ => Vec::new(),
        };
        for child in children {
            if *target == 0 {
                *child = extreme(which);
                return true;
            }
            *target -= 1;
            if visit(child, target, which) {
                return true;
            }
        }
        false
    }
    let total = count(value).saturating_sub(1).max(1);
    let mut target = node % total;
    if which >= 14 {
        // Drop a key instead: the `which - 14`-th key of the first object met at or after node.
        if let Value::Object(o) = value {
            let keys: Vec<String> = o.keys().cloned().collect();
            if let Some(k) = keys.get(node % keys.len().max(1)) {
                o.remove(k);
            }
        }
        return;
    }
    visit(value, &mut target, which);
}

fn json_edits() -> impl Strategy<Value = Vec<(usize, usize)>> {
    prop::collection::vec((any::<usize>(), 0usize..16), 1..4)
}

/// Runs `check` on mutated copies of `bytes` written to `dir/name`.
fn fuzz_bytes(cases: u32, dir: &TempDir, name: &str, bytes: &[u8], check: impl Fn(&Path)) {
    let path = dir.file(name);
    runner(cases)
        .run(&edits(), |e| {
            std::fs::write(&path, apply(bytes, &e)).unwrap();
            check(&path);
            Ok(())
        })
        .unwrap();
}

/// Runs `check` on copies of `value` with extreme values swapped in, written to `dir/name`.
fn fuzz_json(cases: u32, dir: &TempDir, name: &str, value: &Value, check: impl Fn(&Path)) {
    let path = dir.file(name);
    runner(cases)
        .run(&json_edits(), |e| {
            let mut v = value.clone();
            for (node, which) in e {
                mutate_json(&mut v, node, which);
            }
            std::fs::write(&path, v.to_string()).unwrap();
            check(&path);
            Ok::<(), TestCaseError>(())
        })
        .unwrap();
}

/// Opens a weight file and decodes every tensor it lists, as a loader would.
fn read_weights(path: &Path) {
    let Ok(file) = WeightFile::open(path) else { return };
    let _ = file.describe();
    if let Ok(config) = file.config_as::<ModelConfig>() {
        let _ = config.check_limits();
    }
    let mut loader = WeightLoader::new(&file);
    let entries: Vec<(String, Vec<usize>)> =
        file.tensors().map(|e| (e.name.to_owned(), e.shape.to_vec())).collect();
    for (name, shape) in entries {
        let _ = loader.try_take(&name, &shape);
    }
    let _ = loader.finish();
}

#[test]
fn weight_files_never_panic() {
    let dir = TempDir::new("fuzz", "weights");
    let bytes = std::fs::read(repo("tests/fixtures/models/art.weights.safetensors")).unwrap();
    fuzz_bytes(64, &dir, "w.safetensors", &bytes, read_weights);
}

/// The tiny model as a whole-model weight file, and its config.
fn tiny_weights(dir: &TempDir) -> (PathBuf, Value) {
    let b = CpuBackend::new();
    let config = tiny_config(json!({}));
    let text = MiniLm::load_dir(&b, &repo("weights/text")).unwrap();
    let mut random = RandomParams::new(7);
    let mut recording = RecordingParams::new(&mut random);
    Model::from_params(&b, config.clone(), &mut recording, Box::new(text), HandModel::load(rig()).unwrap())
        .unwrap();
    let path = dir.file("tiny.safetensors");
    duethoi::save_weights(&path, &recording.recorded, &config, StoreDtype::F32).unwrap();
    (path, serde_json::to_value(&config).unwrap())
}

#[test]
fn model_configs_never_panic_or_allocate_past_the_limits() {
    let dir = TempDir::new("fuzz", "model_config");
    let (tiny, config) = tiny_weights(&dir);
    let file = WeightFile::open(&tiny).unwrap();
    let tensors: std::collections::BTreeMap<String, duethoi::HostTensor> = {
        let mut loader = WeightLoader::new(&file);
        let entries: Vec<(String, Vec<usize>)> =
            file.tensors().map(|e| (e.name.to_owned(), e.shape.to_vec())).collect();
        entries.into_iter().map(|(n, s)| (n.clone(), loader.take(&n, &s))).collect()
    };
    let b = CpuBackend::new();
    let path = dir.file("m.safetensors");
    runner(12)
        .run(&json_edits(), |e| {
            let mut c = config.clone();
            for (node, which) in e {
                mutate_json(&mut c, node, which);
            }
            duethoi::save_weights(&path, &tensors, &c, StoreDtype::F32).unwrap();
            let mut files = ModelFiles::in_dir(&repo("weights"));
            files.model = path.clone();
            files.hand_rig = rig();
            let _ = Model::load(&b, &files);
            Ok(())
        })
        .unwrap();
}

#[test]
fn hand_rigs_never_panic() {
    let dir = TempDir::new("fuzz", "hand_rig");
    let bytes = std::fs::read(rig()).unwrap();
    fuzz_bytes(64, &dir, "rig.safetensors", &bytes, |p| {
        let _ = HandModel::load(p);
    });
}

/// A laptop spec with its two OBJ parts in `dir/laptop`, and the spec's JSON.
fn laptop(dir: &TempDir) -> (PathBuf, Value) {
    let folder = dir.file("laptop");
    std::fs::create_dir_all(&folder).unwrap();
    let spec = library::builtin("laptop").unwrap().save(&folder, 0.0).unwrap();
    let value = serde_json::from_str(&std::fs::read_to_string(&spec).unwrap()).unwrap();
    (spec, value)
}

#[test]
fn obj_files_never_panic() {
    let dir = TempDir::new("fuzz", "obj");
    let (spec, value) = laptop(&dir);
    let base = spec.parent().unwrap().join(value["parts"]["base"].as_str().unwrap());
    let bytes = std::fs::read(&base).unwrap();
    let original = bytes.clone();
    fuzz_bytes(64, &dir, "m.obj", &bytes, |p| {
        let _ = duethoi::geometry::obj::read_obj(p);
        std::fs::copy(p, &base).unwrap();
        let _ = ArticulatedObject::load(&spec);
    });
    std::fs::write(&base, original).unwrap();
}

#[test]
fn object_specs_never_panic() {
    let dir = TempDir::new("fuzz", "spec");
    let (spec, value) = laptop(&dir);
    let bytes = std::fs::read(&spec).unwrap();
    fuzz_bytes(48, &dir, "laptop/b.json", &bytes, |p| {
        let _ = ArticulatedObject::load(p);
    });
    fuzz_json(48, &dir, "laptop/j.json", &value, |p| {
        let _ = ArticulatedObject::load(p);
    });
}

fn motion_json() -> &'static Value {
    static MOTION: OnceLock<Value> = OnceLock::new();
    MOTION.get_or_init(|| {
        let b = CpuBackend::new();
        let model = common::tiny_model::tiny_model(&b, json!({}));
        let mut request = Request::builtin("laptop", "open the laptop");
        request.sampler = duethoi::diffusion::Sampler::Ddim { steps: 1 };
        let motion = model.generate(&b, &[request]).unwrap().remove(0);
        serde_json::from_str(&motion.to_json()).unwrap()
    })
}

#[test]
fn motion_files_never_panic() {
    let dir = TempDir::new("fuzz", "motion");
    let value = motion_json();
    fuzz_json(64, &dir, "m.json", value, |p| {
        let _ = Motion::read_json(p);
    });
    fuzz_bytes(32, &dir, "b.json", value.to_string().as_bytes(), |p| {
        let _ = Motion::read_json(p);
    });
}

/// A copy of the fixture dataset in `dir/name`.
fn dataset_copy(dir: &TempDir, name: &str) -> PathBuf {
    let to = dir.file(name);
    common::copy_dir(&repo("tests/fixtures/synth"), &to);
    to
}

#[test]
fn synth_datasets_never_panic() {
    let dir = TempDir::new("fuzz", "synth");
    let hands =
        HandModel::load(duethoi::weights::default_dir().join(duethoi::pipeline::DEFAULT_HAND_RIG)).unwrap();
    let report = |d: &Path| {
        let _ = duethoi::synth::report(d, &hands, &mut |_, _| {});
    };
    let data = dataset_copy(&dir, "index");
    let index: Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("index.json")).unwrap()).unwrap();
    runner(16)
        .run(&json_edits(), |e| {
            let mut v = index.clone();
            for (node, which) in e {
                mutate_json(&mut v, node, which);
            }
            std::fs::write(data.join("index.json"), v.to_string()).unwrap();
            report(&data);
            Ok(())
        })
        .unwrap();
    let data = dataset_copy(&dir, "shard");
    let shard = std::fs::read(data.join("shard-00002.safetensors")).unwrap();
    runner(12)
        .run(&edits(), |e| {
            std::fs::write(data.join("shard-00002.safetensors"), apply(&shard, &e)).unwrap();
            report(&data);
            Ok(())
        })
        .unwrap();
}

/// A glTF binary of `json` with the binary chunk `bin` (both padded to 4 bytes).
fn pack_glb(json: &Value, bin: &[u8]) -> Vec<u8> {
    let mut j = json.to_string().into_bytes();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((12 + 8 + j.len() + 8 + b.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

/// Reads a scene and poses it at its first and last key time, as `duethoi preview` does.
fn pose_scene(path: &Path) {
    if let Ok(scene) = duethoi::render::GltfScene::read(path) {
        let times = scene.key_times();
        for t in [times.first().copied().unwrap_or(0.0), times.last().copied().unwrap_or(0.0), -1.0, f32::NAN]
        {
            let _ = scene.meshes_at(t);
        }
    }
}

#[test]
fn glb_scenes_never_panic() {
    let dir = TempDir::new("fuzz", "glb");
    let motion = Motion::from_json(&motion_json().to_string(), Path::new("m.json")).unwrap();
    let hands = HandModel::load(rig()).unwrap();
    let glb = duethoi::export::motion_glb(&motion, &library::builtin("laptop").unwrap(), &hands).unwrap();
    fuzz_bytes(48, &dir, "b.glb", &glb, pose_scene);
    // The JSON chunk with extreme values swapped in (indices, counts, offsets, strides), the
    // binary chunk kept.
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let json: Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let bin = &glb[20 + json_len + 8..];
    let path = dir.file("j.glb");
    runner(64)
        .run(&json_edits(), |e| {
            let mut v = json.clone();
            for (node, which) in e {
                mutate_json(&mut v, node, which);
            }
            std::fs::write(&path, pack_glb(&v, bin)).unwrap();
            pose_scene(&path);
            Ok::<(), TestCaseError>(())
        })
        .unwrap();
}
