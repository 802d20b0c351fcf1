//! Weight files: round trips through `save_weights`, the config, the checked loader's one error
//! that lists every problem, and corrupt or truncated files failing with a message, not a panic.

mod common;

use common::TempDir;
use std::collections::{BTreeMap, HashMap};
use std::fs;
use std::path::Path;

use duethoi::weights::{
    save_weights, save_weights_with_indices, Dtype, IndexTensor, StoreDtype, TensorEntry, WeightFile,
    WeightLoader,
};
use duethoi::{Error, HostTensor};
use safetensors::tensor::TensorView;
use serde::Deserialize;
use serde_json::{json, Value};

fn config() -> Value {
    json!({"name": "duethoi-test", "dim": 4, "heads": 2, "blocks": [{"kind": "slot"}, {"kind": "temporal"}]})
}

/// Deterministic values with a spread of magnitudes and signs.
fn values(n: usize, seed: f32) -> Vec<f32> {
    (0..n).map(|i| ((i as f32 + seed) * 0.731).sin() * 10f32.powi(i as i32 % 5 - 2)).collect()
}

fn tensor(shape: &[usize], seed: f32) -> HostTensor {
    HostTensor::new(shape, values(shape.iter().product(), seed)).unwrap()
}

/// A small model's worth of tensors: names and `[out, in]` layouts as a PyTorch `state_dict`.
fn model_tensors() -> BTreeMap<String, HostTensor> {
    BTreeMap::from([
        ("blocks.0.attn.qkv.weight".to_owned(), tensor(&[12, 4], 1.0)),
        ("blocks.0.attn.qkv.bias".to_owned(), tensor(&[12], 2.0)),
        ("embed.weight".to_owned(), tensor(&[3, 2, 4], 3.0)),
        ("scale".to_owned(), tensor(&[], 4.0)),
    ])
}

/// Takes every tensor of `expected` with its own shape and checks the loader finds nothing wrong.
fn load_all(file: &WeightFile, expected: &BTreeMap<String, HostTensor>) -> BTreeMap<String, HostTensor> {
    let mut loader = WeightLoader::new(file);
    let loaded = expected.iter().map(|(name, t)| (name.clone(), loader.take(name, t.shape()))).collect();
    loader.finish().unwrap();
    loaded
}

/// Writes a safetensors file with arbitrary dtypes (which `save_weights` does not offer).
fn write_raw(path: &Path, tensors: &[(&str, Dtype, &[usize], Vec<u8>)], config: Option<&Value>) {
    let views: Vec<_> = tensors
        .iter()
        .map(|(name, dtype, shape, bytes)| (*name, TensorView::new(*dtype, shape.to_vec(), bytes).unwrap()))
        .collect();
    let metadata = config.map(|c| HashMap::from([("config".to_owned(), c.to_string())]));
    fs::write(path, safetensors::serialize(views, metadata).unwrap()).unwrap();
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A file from raw bytes: an 8-byte little-endian header length, the header, then `data`.
fn raw_file(header_len: u64, header: &str, data: &[u8]) -> Vec<u8> {
    let mut bytes = header_len.to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    bytes
}

/// The message of the `WeightFormat` error that opening `bytes` (written to `path`) must give.
fn format_error(path: &Path, bytes: &[u8]) -> String {
    fs::write(path, bytes).unwrap();
    let err = WeightFile::open(path).expect_err("a corrupt file must not open");
    let shown = err.to_string();
    match err {
        Error::WeightFormat { path: err_path, message } => {
            assert_eq!(err_path, path);
            assert!(shown.contains(&path.display().to_string()), "{shown}");
            message
        }
        other => panic!("{} bytes: expected WeightFormat, got {other:?}", bytes.len()),
    }
}

fn mismatch_problems(result: duethoi::Result<()>, path: &Path) -> (Vec<String>, String) {
    let err = result.expect_err("the loader should report problems");
    let message = err.to_string();
    match err {
        Error::WeightMismatch { path: err_path, problems } => {
            assert_eq!(err_path, path);
            (problems, message)
        }
        other => panic!("expected WeightMismatch, got {other:?}"),
    }
}

#[test]
fn f32_round_trip_is_exact() {
    let dir = TempDir::new("weights", "f32");
    let path = dir.file("model.safetensors");
    let tensors = model_tensors();
    save_weights(&path, &tensors, &config(), StoreDtype::F32).unwrap();

    let file = WeightFile::open(&path).unwrap();
    assert_eq!(file.path(), path);
    assert!(file.tensors().all(|entry| entry.dtype == Dtype::F32));
    assert_eq!(file.parameter_count(), 12 * 4 + 12 + 3 * 2 * 4 + 1);
    assert_eq!(load_all(&file, &tensors), tensors);
}

/// `WeightFile::open` maps the file where it can: a file replaced while it is open (as
/// `save_weights` and every writer of the engine replace one, by renaming a finished temporary)
/// leaves the open file's tensors as they were, and the new file opens with the new ones.
#[test]
fn an_open_weight_file_keeps_its_tensors_when_the_file_is_replaced() {
    let dir = TempDir::new("weights", "replaced");
    let path = dir.file("model.safetensors");
    let old = model_tensors();
    save_weights(&path, &old, &config(), StoreDtype::F32).unwrap();
    let file = WeightFile::open(&path).unwrap();
    let new: BTreeMap<String, HostTensor> =
        old.iter().map(|(name, t)| (name.clone(), tensor(t.shape(), 9.0))).collect();
    assert_ne!(new, old);
    save_weights(&path, &new, &config(), StoreDtype::F32).unwrap();
    assert_eq!(load_all(&file, &old), old);
    assert_eq!(load_all(&WeightFile::open(&path).unwrap(), &new), new);
    // The same bytes held in memory give the same tensors.
    let in_memory = WeightFile::from_bytes(&path, fs::read(&path).unwrap()).unwrap();
    assert_eq!(load_all(&in_memory, &new), new);
}

#[test]
fn f16_round_trip_is_within_f16_rounding() {
    let dir = TempDir::new("weights", "f16");
    let (path16, path32) = (dir.file("model-f16.safetensors"), dir.file("model-f32.safetensors"));
    let tensors = model_tensors();
    save_weights(&path16, &tensors, &config(), StoreDtype::F16).unwrap();
    save_weights(&path32, &tensors, &config(), StoreDtype::F32).unwrap();
    assert!(fs::metadata(&path16).unwrap().len() < fs::metadata(&path32).unwrap().len());

    let file = WeightFile::open(&path16).unwrap();
    assert!(file.tensors().all(|entry| entry.dtype == Dtype::F16));
    let loaded = load_all(&file, &tensors);
    let mut any_rounded = false;
    for (name, original) in &tensors {
        let back = &loaded[name];
        assert_eq!(back.shape(), original.shape(), "{name}");
        for (&a, &b) in original.data().iter().zip(back.data()) {
            // Half an f16 ulp relative (2^-11), plus the f16 subnormal step for tiny values.
            let tolerance = a.abs() * 2f32.powi(-11) + 2f32.powi(-25);
            assert!((a - b).abs() <= tolerance, "{name}: {a} came back as {b}");
            any_rounded |= a != b;
        }
    }
    assert!(any_rounded, "the values should not all be exact in f16; the test would prove nothing");
}

#[test]
fn f16_save_refuses_values_beyond_f16_range_and_leaves_the_old_file() {
    let dir = TempDir::new("weights", "f16-range");
    let path = dir.file("model.safetensors");
    save_weights(&path, &model_tensors(), &config(), StoreDtype::F32).unwrap();
    let before = fs::read(&path).unwrap();

    let mut tensors = model_tensors();
    tensors.insert("huge".to_owned(), HostTensor::new(&[2], vec![1.0, 1.0e6]).unwrap());
    let err = save_weights(&path, &tensors, &config(), StoreDtype::F16).unwrap_err();
    assert!(matches!(err, Error::InvalidArgument { .. }), "{err:?}");
    assert!(err.to_string().contains("huge"), "{err}");
    assert_eq!(fs::read(&path).unwrap(), before);
}

#[test]
fn bf16_tensors_load() {
    let dir = TempDir::new("weights", "bf16");
    let path = dir.file("model.safetensors");
    let original = [1.0f32, -2.5, 0.15625, 3.0e5];
    let bytes = original.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect();
    write_raw(&path, &[("w", Dtype::BF16, &[2, 2], bytes)], Some(&config()));

    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    let w = loader.take("w", &[2, 2]);
    loader.finish().unwrap();
    for (&a, &b) in original.iter().zip(w.data()) {
        assert!((a - b).abs() <= a.abs() * 2f32.powi(-8), "{a} came back as {b}");
    }
}

/// A table (`take_table`) gives, row by row, exactly what `take` gives for the whole tensor, from
/// f32, f16 and bf16 files; its problems are `take`'s, in the one error of `finish`.
#[test]
fn tables_read_rows_as_take_reads_the_tensor_and_report_the_same_problems() {
    let dir = TempDir::new("weights", "tables");
    let t = tensor(&[6, 5], 7.0);
    let mut rows_checked = 0;
    for label in ["f32", "f16", "bf16"] {
        let path = dir.file(&format!("{label}.safetensors"));
        let tensors = BTreeMap::from([("table".to_owned(), t.clone())]);
        match label {
            "f32" => save_weights(&path, &tensors, &config(), StoreDtype::F32).unwrap(),
            "f16" => save_weights(&path, &tensors, &config(), StoreDtype::F16).unwrap(),
            _ => {
                let bytes = t.data().iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect();
                write_raw(&path, &[("table", Dtype::BF16, &[6, 5], bytes)], Some(&config()));
            }
        }
        let file = WeightFile::open(&path).unwrap();
        let mut loader = WeightLoader::new(&file);
        let whole = loader.take("table", &[6, 5]);
        let table = loader.take_table("table", [6, 5]).unwrap();
        loader.finish().unwrap();
        assert_eq!(table.shape(), [6, 5]);
        let mut row = vec![0.0; 5];
        for r in 0..6 {
            table.row_into(r, &mut row);
            assert_eq!(row, whole.data()[r * 5..(r + 1) * 5], "{label} row {r}");
            rows_checked += 1;
        }
    }
    assert_eq!(rows_checked, 18);

    // Non-finite values in an f16 table, a misshapen table and a missing one.
    let path = dir.file("bad.safetensors");
    let bad = HostTensor::new(&[2, 2], vec![1.0, f32::NAN, f32::INFINITY, 2.0]).unwrap();
    let tensors = BTreeMap::from([("bad".to_owned(), bad), ("table".to_owned(), t)]);
    save_weights(&path, &tensors, &config(), StoreDtype::F16).unwrap();
    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    let zeros = loader.take_table("bad", [2, 2]).unwrap();
    let mut row = vec![1.0; 2];
    zeros.row_into(1, &mut row);
    assert_eq!(row, [0.0, 0.0]);
    loader.take_table("table", [5, 6]).unwrap();
    loader.take_table("absent", [3, 2]).unwrap();
    let (problems, _) = mismatch_problems(loader.finish(), &path);
    assert_eq!(problems.len(), 3, "{problems:#?}");
    assert!(problems[0].contains("`bad`") && problems[0].contains("2 NaN/Inf"), "{problems:#?}");
    assert!(problems[1].starts_with("misshapen: `table`"), "{problems:#?}");
    assert!(problems[2].starts_with("missing: `absent`"), "{problems:#?}");
}

#[test]
fn integer_tensors_load_from_i32_and_i64() {
    let dir = TempDir::new("weights", "indices");
    let path = dir.file("model.safetensors");
    let small = [-1i32, 0, 7, i32::MAX, i32::MIN, 3];
    let large = [-1i64, 1 << 40, i64::MIN, 5];
    write_raw(
        &path,
        &[
            ("faces", Dtype::I32, &[2, 3], small.iter().flat_map(|v| v.to_le_bytes()).collect()),
            ("ids", Dtype::I64, &[4], large.iter().flat_map(|v| v.to_le_bytes()).collect()),
        ],
        Some(&config()),
    );
    let file = WeightFile::open(&path).unwrap();
    assert_eq!(file.entry("faces"), Some(TensorEntry { name: "faces", dtype: Dtype::I32, shape: &[2, 3] }));
    assert_eq!(file.entry("absent"), None);

    let mut loader = WeightLoader::new(&file);
    assert_eq!(loader.take_indices("faces", &[2, 3]), small.map(i64::from));
    assert_eq!(loader.take_indices("ids", &[4]), large);
    loader.finish().unwrap();
}

#[test]
fn integer_tensors_report_missing_misshapen_and_float_dtypes_in_the_one_error() {
    let dir = TempDir::new("weights", "indices-bad");
    let path = dir.file("model.safetensors");
    write_raw(
        &path,
        &[
            ("faces", Dtype::I64, &[3, 2], [0i64; 6].iter().flat_map(|v| v.to_le_bytes()).collect()),
            ("parents", Dtype::F32, &[2], f32_bytes(&[-1.0, 0.0])),
            ("tips", Dtype::U8, &[2], vec![1, 2]),
        ],
        Some(&config()),
    );
    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    // Placeholders keep the expected element count.
    assert_eq!(loader.take_indices("faces", &[2, 3]), vec![0; 6]);
    assert_eq!(loader.take_indices("parents", &[2]), vec![0; 2]);
    assert_eq!(loader.take_indices("tips", &[2]), vec![0; 2]);
    assert_eq!(loader.take_indices("weights_ids", &[4]), vec![0; 4]);

    let (problems, message) = mismatch_problems(loader.finish(), &path);
    assert_eq!(problems.len(), 4, "{problems:#?}");
    assert!(message.contains("`faces` expected shape [2, 3], found [3, 2]"), "{message}");
    assert!(message.contains("`parents` is F32"), "{message}");
    assert!(message.contains("`tips` is U8"), "{message}");
    assert!(message.contains("missing: `weights_ids`"), "{message}");
    assert!(!message.contains("unexpected"), "taken tensors are not unexpected: {message}");
}

#[test]
fn integer_tensors_round_trip_through_save_weights_with_indices() {
    let dir = TempDir::new("weights", "indices-save");
    let path = dir.file("model.safetensors");
    let floats = model_tensors();
    let faces = IndexTensor::new(&[2, 3], vec![0, 1, 2, 2, 1, 3]).unwrap();
    let parents = IndexTensor::new(&[3], vec![-1, 0, 1]).unwrap();
    let indices = BTreeMap::from([("faces".to_owned(), faces.clone()), ("parents".to_owned(), parents)]);
    save_weights_with_indices(&path, &floats, &indices, &config(), StoreDtype::F16).unwrap();

    let file = WeightFile::open(&path).unwrap();
    assert_eq!(file.entry("faces").unwrap().dtype, Dtype::I64);
    assert_eq!(file.entry("embed.weight").unwrap().dtype, Dtype::F16);
    let mut loader = WeightLoader::new(&file);
    assert_eq!(loader.take_indices("faces", &[2, 3]), faces.values());
    assert_eq!(loader.take_indices("parents", &[3]), [-1, 0, 1]);
    for (name, t) in &floats {
        loader.take(name, t.shape());
    }
    loader.finish().unwrap();

    assert!(IndexTensor::new(&[2, 2], vec![1, 2, 3]).is_err());
    let clash = BTreeMap::from([("scale".to_owned(), IndexTensor::new(&[], vec![1]).unwrap())]);
    let err =
        save_weights_with_indices(dir.file("clash.safetensors"), &floats, &clash, &config(), StoreDtype::F32)
            .unwrap_err();
    assert!(matches!(err, Error::InvalidArgument { .. }) && err.to_string().contains("scale"), "{err}");
    assert!(!dir.file("clash.safetensors").exists());
}

#[test]
fn config_reads_back_as_json_and_as_a_type() {
    #[derive(Deserialize, Debug, PartialEq)]
    struct ModelConfig {
        name: String,
        dim: usize,
        heads: usize,
    }
    #[derive(Deserialize, Debug)]
    #[allow(dead_code)]
    struct OtherConfig {
        layers: usize,
    }

    let dir = TempDir::new("weights", "config");
    let path = dir.file("model.safetensors");
    save_weights(&path, &model_tensors(), &config(), StoreDtype::F32).unwrap();
    let file = WeightFile::open(&path).unwrap();

    assert_eq!(file.config().unwrap(), &config());
    assert_eq!(
        file.config_as::<ModelConfig>().unwrap(),
        ModelConfig { name: "duethoi-test".to_owned(), dim: 4, heads: 2 }
    );
    match file.config_as::<OtherConfig>() {
        Err(err @ Error::Config { .. }) => {
            let message = err.to_string();
            assert!(message.contains("layers") && message.contains(&path.display().to_string()), "{message}");
        }
        other => panic!("expected Error::Config, got {other:?}"),
    }
}

#[test]
fn missing_config_is_a_config_error_but_tensors_still_load() {
    let dir = TempDir::new("weights", "no-config");
    let path = dir.file("model.safetensors");
    write_raw(&path, &[("w", Dtype::F32, &[2], f32_bytes(&[1.0, 2.0]))], None);

    let file = WeightFile::open(&path).unwrap();
    for err in [file.config().unwrap_err(), file.config_as::<Value>().unwrap_err()] {
        let message = err.to_string();
        assert!(matches!(err, Error::Config { ref path, .. } if path == file.path()), "{err:?}");
        assert!(message.contains("no \"config\""), "{message}");
    }
    let mut loader = WeightLoader::new(&file);
    assert_eq!(loader.take("w", &[2]).data(), &[1.0, 2.0]);
    loader.finish().unwrap();
}

#[test]
fn config_that_is_not_json_is_a_config_error() {
    let dir = TempDir::new("weights", "bad-config");
    let path = dir.file("model.safetensors");
    let views = vec![("w", TensorView::new(Dtype::F32, vec![1], &[0, 0, 128, 63]).unwrap())];
    let metadata = HashMap::from([("config".to_owned(), "{dim: 4".to_owned())]);
    fs::write(&path, safetensors::serialize(views, Some(metadata)).unwrap()).unwrap();

    let err = WeightFile::open(&path).unwrap().config().unwrap_err();
    assert!(matches!(err, Error::Config { .. }), "{err:?}");
    assert!(err.to_string().contains("not valid JSON"), "{err}");
}

#[test]
fn one_error_lists_missing_unexpected_misshapen_and_wrong_dtype() {
    let dir = TempDir::new("weights", "mismatch");
    let path = dir.file("model.safetensors");
    write_raw(
        &path,
        &[
            ("good.weight", Dtype::F32, &[2, 3], f32_bytes(&values(6, 0.0))),
            ("transposed.weight", Dtype::F32, &[3, 2], f32_bytes(&values(6, 1.0))),
            ("step.index", Dtype::I64, &[2], [7i64, 9].iter().flat_map(|v| v.to_le_bytes()).collect()),
            ("leftover.bias", Dtype::F32, &[3], f32_bytes(&values(3, 2.0))),
        ],
        Some(&config()),
    );

    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    assert_eq!(loader.take("good.weight", &[2, 3]).data(), values(6, 0.0));
    // The placeholders keep the expected shape so a model can still be assembled.
    assert_eq!(loader.take("transposed.weight", &[2, 3]), HostTensor::zeros(&[2, 3]));
    assert_eq!(loader.take("step.index", &[2]), HostTensor::zeros(&[2]));
    assert_eq!(loader.take("absent.weight", &[4, 4]), HostTensor::zeros(&[4, 4]));

    let (problems, message) = mismatch_problems(loader.finish(), &path);
    assert_eq!(problems.len(), 4, "{problems:#?}");
    for name in ["transposed.weight", "step.index", "absent.weight", "leftover.bias"] {
        assert!(message.contains(name), "{name} is not in: {message}");
    }
    assert!(!message.contains("good.weight"), "{message}");
    assert!(message.contains("[2, 3]") && message.contains("[3, 2]"), "expected vs found shape: {message}");
    assert!(message.contains("I64"), "{message}");
}

#[test]
fn optional_tensors_may_be_absent_but_not_wrong() {
    let dir = TempDir::new("weights", "optional");
    let path = dir.file("model.safetensors");
    write_raw(
        &path,
        &[
            ("proj.bias", Dtype::F32, &[2], f32_bytes(&[0.5, -0.5])),
            ("norm.bias", Dtype::F32, &[3], f32_bytes(&[1.0, 2.0, 3.0])),
        ],
        Some(&config()),
    );
    let file = WeightFile::open(&path).unwrap();

    let mut loader = WeightLoader::new(&file);
    assert_eq!(loader.take_optional("proj.bias", &[2]).unwrap().data(), &[0.5, -0.5]);
    assert_eq!(loader.take_optional("out.bias", &[2]), None);
    assert_eq!(loader.take_optional("norm.bias", &[4]), Some(HostTensor::zeros(&[4])));
    let (problems, _) = mismatch_problems(loader.finish(), &path);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(problems[0].contains("norm.bias"), "{problems:#?}");
}

#[test]
fn non_finite_values_are_reported_with_their_count() {
    let dir = TempDir::new("weights", "non-finite");
    let path = dir.file("model.safetensors");
    let mut tensors = model_tensors();
    tensors.insert(
        "bad.weight".to_owned(),
        HostTensor::new(&[5], vec![1.0, f32::NAN, 2.0, f32::INFINITY, f32::NAN]).unwrap(),
    );
    save_weights(&path, &tensors, &config(), StoreDtype::F16).unwrap();

    let file = WeightFile::open(&path).unwrap();
    let mut loader = WeightLoader::new(&file);
    for (name, t) in &tensors {
        loader.take(name, t.shape());
    }
    let (problems, _) = mismatch_problems(loader.finish(), &path);
    assert_eq!(problems.len(), 1, "{problems:#?}");
    assert!(problems[0].contains("bad.weight") && problems[0].contains("3 NaN/Inf"), "{problems:#?}");
}

#[test]
fn truncated_files_are_format_errors_at_every_cut() {
    let dir = TempDir::new("weights", "truncated");
    let path = dir.file("model.safetensors");
    save_weights(&path, &model_tensors(), &config(), StoreDtype::F32).unwrap();
    let whole = fs::read(&path).unwrap();
    let header_len = u64::from_le_bytes(whole[..8].try_into().unwrap()) as usize;
    let data_len = whole.len() - 8 - header_len;
    assert!(data_len > 8, "the data section should be long enough to cut inside it");

    let cuts = [
        0,
        3,
        8,
        8 + header_len / 2,
        8 + header_len - 1,
        8 + header_len,
        8 + header_len + data_len / 2,
        whole.len() - 1,
    ];
    let cut_path = dir.file("cut.safetensors");
    for cut in cuts {
        let message = format_error(&cut_path, &whole[..cut]);
        assert!(message.contains("truncated"), "cut at {cut}: {message}");
    }
}

#[test]
fn garbage_bytes_are_format_errors() {
    let dir = TempDir::new("weights", "garbage");
    let path = dir.file("garbage.safetensors");
    let mut state = 0x2545_f491_u32;
    let garbage: Vec<u8> = (0..4096)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state as u8
        })
        .collect();
    assert!(!format_error(&path, &garbage).is_empty());

    // A plausible header length followed by bytes that are not UTF-8.
    let mut plausible = 64u64.to_le_bytes().to_vec();
    plausible.extend_from_slice(&[0xff; 128]);
    assert!(format_error(&path, &plausible).contains("UTF-8"));
}

#[test]
fn header_length_beyond_the_file_is_a_format_error() {
    let dir = TempDir::new("weights", "long-header");
    let path = dir.file("model.safetensors");
    save_weights(&path, &model_tensors(), &config(), StoreDtype::F32).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    let claimed = bytes.len() as u64 + 1000;
    bytes[..8].copy_from_slice(&claimed.to_le_bytes());

    let message = format_error(&path, &bytes);
    assert!(message.contains("header length") && message.contains(&claimed.to_string()), "{message}");

    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(format_error(&path, &bytes).contains("100 MB"));
}

#[test]
fn header_that_is_not_json_is_a_format_error() {
    let dir = TempDir::new("weights", "not-json");
    let path = dir.file("model.safetensors");
    let header = "this is not json at all";
    let message = format_error(&path, &raw_file(header.len() as u64, header, &[]));
    assert!(message.contains("JSON"), "{message}");
}

#[test]
fn offsets_beyond_the_data_are_format_errors() {
    let dir = TempDir::new("weights", "offsets");
    let path = dir.file("model.safetensors");
    let header = r#"{"w":{"dtype":"F32","shape":[100],"data_offsets":[0,400]}}"#;
    let message = format_error(&path, &raw_file(header.len() as u64, header, &[0; 16]));
    assert!(message.contains("400") && message.contains("16") && message.contains("truncated"), "{message}");
}

#[test]
fn data_length_that_does_not_fit_dtype_and_shape_names_the_tensor() {
    let dir = TempDir::new("weights", "span");
    let path = dir.file("model.safetensors");
    let header = r#"{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]},"w":{"dtype":"F32","shape":[2,2],"data_offsets":[4,12]}}"#;
    let message = format_error(&path, &raw_file(header.len() as u64, header, &[0; 12]));
    assert!(message.contains("`w`") && message.contains("16") && message.contains('8'), "{message}");
}

#[test]
fn trailing_bytes_are_a_format_error() {
    let dir = TempDir::new("weights", "trailing");
    let path = dir.file("model.safetensors");
    save_weights(&path, &model_tensors(), &config(), StoreDtype::F32).unwrap();
    let mut bytes = fs::read(&path).unwrap();
    bytes.extend_from_slice(&[0; 5]);
    assert!(format_error(&path, &bytes).contains("trailing"));
}

#[test]
fn nonexistent_path_is_an_io_error_naming_it() {
    let dir = TempDir::new("weights", "nonexistent");
    let path = dir.file("no-such-model.safetensors");
    match WeightFile::open(&path) {
        Err(err @ Error::Io { .. }) => {
            assert!(err.to_string().contains("no-such-model.safetensors"), "{err}");
            assert!(matches!(err, Error::Io { path: ref p, .. } if *p == path));
        }
        other => panic!("expected Error::Io, got {other:?}"),
    }
}

#[test]
fn save_replaces_atomically_and_leaves_no_temporary_files() {
    let dir = TempDir::new("weights", "atomic");
    let path = dir.file("model.safetensors");
    save_weights(&path, &model_tensors(), &config(), StoreDtype::F32).unwrap();
    let replacement = BTreeMap::from([("only".to_owned(), tensor(&[2], 9.0))]);
    save_weights(&path, &replacement, &json!({"v": 2}), StoreDtype::F32).unwrap();

    let file = WeightFile::open(&path).unwrap();
    assert_eq!(file.config().unwrap(), &json!({"v": 2}));
    assert_eq!(load_all(&file, &replacement), replacement);
    let names: Vec<_> = fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, ["model.safetensors"]);

    let err =
        save_weights(dir.file("missing-dir/model.safetensors"), &replacement, &config(), StoreDtype::F32)
            .unwrap_err();
    assert!(
        matches!(err, Error::Io { ref path, .. } if path.ends_with("missing-dir/model.safetensors")),
        "{err:?}"
    );
}

#[test]
fn describe_prints_config_and_a_tensor_table_with_total() {
    let dir = TempDir::new("weights", "describe");
    let path = dir.file("model.safetensors");
    let tensors = BTreeMap::from([
        ("a.weight".to_owned(), tensor(&[2, 3], 0.0)),
        ("blocks.0.b".to_owned(), tensor(&[4], 1.0)),
    ]);
    save_weights(&path, &tensors, &json!({"dim": 4}), StoreDtype::F16).unwrap();
    let file = WeightFile::open(&path).unwrap();
    assert_eq!(
        file.tensors().collect::<Vec<_>>(),
        [
            TensorEntry { name: "a.weight", dtype: Dtype::F16, shape: &[2, 3] },
            TensorEntry { name: "blocks.0.b", dtype: Dtype::F16, shape: &[4] },
        ]
    );

    let expected = "\
config:
{
  \"dim\": 4
}

name        dtype  shape   params
a.weight    F16    [2, 3]       6
blocks.0.b  F16    [4]          4
total                          10
";
    assert_eq!(file.describe(), expected);

    // A trained file's other metadata comes after the config: JSON pretty-printed, text as it is.
    let trained = dir.file("trained.safetensors");
    let views = vec![("w", TensorView::new(Dtype::F32, vec![1], &[0u8, 0, 128, 63]).unwrap())];
    let metadata = HashMap::from([
        ("config".to_owned(), json!({"dim": 4}).to_string()),
        ("module".to_owned(), "duethoi".to_owned()),
        ("provenance".to_owned(), json!({"data": {"seed": 7}, "torch": "2.15.0"}).to_string()),
    ]);
    fs::write(&trained, safetensors::serialize(views, Some(metadata)).unwrap()).unwrap();
    let shown = WeightFile::open(&trained).unwrap().describe();
    let at = |s: &str| shown.find(s).unwrap_or_else(|| panic!("{s:?} not in:\n{shown}"));
    assert!(at("config:") < at("module: duethoi\n") && at("module:") < at("provenance:\n{"));
    assert!(shown.contains("\"seed\": 7") && shown.contains("\"torch\": \"2.15.0\""), "{shown}");

    let bare = dir.file("bare.safetensors");
    write_raw(&bare, &[("w", Dtype::F32, &[1], f32_bytes(&[1.0]))], None);
    assert!(WeightFile::open(&bare)
        .unwrap()
        .describe()
        .starts_with("config: none (the safetensors metadata has no"));
}
