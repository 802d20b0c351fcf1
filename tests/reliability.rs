//! Inputs that used to crash, exhaust memory or take minutes (docs/reliability.md): tampered
//! weight configs.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use common::TempDir;
use duethoi::pipeline::{Model, ModelFiles};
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

