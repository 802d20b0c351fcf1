//! `duethoi eval` end to end: a small dataset made with `duethoi synth`, its test prompts run
//! through the shipped model and measured next to their ground truth; the ground truth measured
//! against itself (`--pred D --gt D`) and against motion files with known offsets; mismatched
//! datasets and bad options refused with the reason.

mod common;

use std::process::Command;

use common::TempDir;

fn duethoi(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().expect("the duethoi binary runs")
}

#[test]
fn eval_measures_generated_motion_next_to_the_truth() {
    let dir = TempDir::new("eval", "run");
    let data = dir.file("data");
    let d = data.to_str().unwrap();
    let out = duethoi(&[
        "synth",
        "--out",
        d,
        "--sequences",
        "10",
        "--seed",
        "4",
        "--objects",
        "laptop,mug",
        "--test",
        "0.4",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = dir.file("eval.json");
    let sheets = dir.file("sheets");
    let out = duethoi(&[
        "eval",
        d,
        "--limit",
        "3",
        "--steps",
        "2",
        "--batch",
        "2",
        "--samples",
        "2",
        "--backend",
        "cpu",
        "--json",
        json.to_str().unwrap(),
        "--sheets",
        "1",
        "--sheets-dir",
        sheets.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{}", stdout, String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("all (3 prompts)") && stdout.contains("in-contact penetration p95"), "{stdout}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let prompts = report["prompts"].as_array().unwrap();
    assert_eq!(prompts.len(), 3);
    for p in prompts {
        assert!(p["id"].is_u64() && p["text"].is_string() && p["mode"].is_string(), "{p}");
        assert!(p["truth"]["frames"] == 64 && p["generated"]["frames"] == 64, "{p}");
        // The scripted truth moves its object with a hand on it.
        assert!(p["truth"]["moving_frames"].as_u64().unwrap() > 0, "{p}");
        assert_eq!(p["truth"]["moving_unsupported"], 0, "{p}");
        assert_eq!(p["generated"]["hands"], p["truth"]["hands"], "the hands asked for");
        // Two samples a prompt, the first with seed 0 + id.
        assert_eq!(p["comparisons"].as_array().unwrap().len(), 2, "{p}");
        assert_eq!(p["seed"], p["id"], "{p}");
    }
    let all = report["rows"].as_array().unwrap().iter().find(|r| r["name"] == "all").unwrap();
    assert_eq!(all["metrics"]["prompts"], 3);
    assert_eq!((&all["metrics"]["samples"], &report["samples"]), (&6.into(), &2.into()));
    // Two samples of different seeds differ: the diversity within a prompt has a value.
    assert!(all["metrics"]["sd_cm"].as_f64().unwrap() > 0.0, "{all}");
    assert!(all["truth_metrics"]["sd_cm"].is_null(), "the truth is one sample");
    // The truth's held contacts open MDev windows; against itself it deviates only by the
    // slip its windows allow (a held vertex within 3 mm of one point of the part), far under
    // a millimetre a frame.
    assert!(all["truth_metrics"]["mdev_windows"].as_u64().unwrap() > 0, "{all}");
    assert!(all["truth_metrics"]["mdev_mm"].as_f64().unwrap() < 0.1, "{all}");
    assert_eq!(
        all["metrics"]["mdev_windows"].as_u64().unwrap(),
        2 * all["truth_metrics"]["mdev_windows"].as_u64().unwrap()
    );
    assert!(all["metrics"]["phy"].is_f64() && all["truth_metrics"]["c_f1"] == 1.0, "{all}");
    let truth_support = all["truth_checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "moving frames with no hand within 1 cm")
        .unwrap();
    assert_eq!(truth_support["pass"], true);
    assert_eq!(std::fs::read_dir(&sheets).unwrap().count(), 1);
}

#[test]
fn eval_refuses_a_dataset_the_model_cannot_run() {
    let dir = TempDir::new("eval", "refuse");
    let short = dir.file("short");
    let out = duethoi(&[
        "synth",
        "--out",
        short.to_str().unwrap(),
        "--sequences",
        "3",
        "--frames",
        "40",
        "--objects",
        "mug",
        "--test",
        "0.5",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = duethoi(&["eval", short.to_str().unwrap(), "--backend", "cpu"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("40 frames per sequence, the model 64"), "{err}");
    let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/synth");
    let out = duethoi(&["eval", "/nonexistent/data", "--backend", "cpu"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("/nonexistent/data/index.json"), "{err}");
    let out = duethoi(&["eval", fixture, "--sampler", "ddpm", "--steps", "3"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--steps"));
}

const FIXTURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/synth");

/// The report's row `name`: its metrics of the generated motion and of the ground truth.
fn row<'a>(report: &'a serde_json::Value, name: &str) -> (&'a serde_json::Value, &'a serde_json::Value) {
    let row = report["rows"].as_array().unwrap().iter().find(|r| r["name"] == name).unwrap();
    (&row["metrics"], &row["truth_metrics"])
}

fn value(metrics: &serde_json::Value, name: &str) -> f64 {
    metrics[name].as_f64().unwrap_or_else(|| panic!("{name} has no value in {metrics}"))
}

#[test]
fn the_ground_truth_against_itself_is_plausible_and_error_free() {
    let dir = TempDir::new("eval", "truth");
    let json = dir.file("truth.json");
    let out = duethoi(&[
        "eval",
        "--pred",
        FIXTURE,
        "--gt",
        FIXTURE,
        "--split",
        "train",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("Phy") && stdout.contains("all (10 prompts)"), "{stdout}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("prompt 10/10"), "progress on stderr");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let (generated, truth) = row(&report, "all");
    assert_eq!(generated, truth, "the prediction is the truth");
    // The synthetic data's own physics: scripted grasps keep hands out of the object and on it
    // while it moves.
    assert!(value(generated, "phy") >= 0.95, "{generated}");
    assert!(value(generated, "c_rate") >= 0.9 && value(generated, "c_stab") >= 0.9, "{generated}");
    for zero in ["mpjpe_a_mm", "mpjpe_ra_mm", "ote_cm"] {
        assert_eq!(value(generated, zero), 0.0, "{zero}");
    }
    assert!(value(generated, "ore_deg") < 0.1, "acos of a trace near 1 in f32");
    assert_eq!((value(generated, "c_f1"), value(generated, "c_f1_map")), (1.0, 1.0));
    assert!(value(generated, "od_cm") > 1.0, "different prompts differ");
    // The train split against itself, each sequence's own id left out of its reference: the
    // nearest other sequence of its object is some distance away.
    assert!(value(generated, "nn_rel_m") > 0.0, "{generated}");
    assert!(generated["sd_cm"].is_null(), "one sample per prompt");
    assert_eq!(report["prompts"].as_array().unwrap().len(), 10);
}

#[test]
fn motion_files_are_matched_by_id_and_their_samples_compared() {
    let dir = TempDir::new("eval", "files");
    let pred = dir.file("pred");
    std::fs::create_dir_all(&pred).unwrap();
    let mut reader = duethoi::synth::SequenceReader::open(std::path::Path::new(FIXTURE)).unwrap();
    let test: Vec<_> =
        reader.index().sequences.iter().filter(|s| s.split == duethoi::synth::Split::Test).cloned().collect();
    assert_eq!(test.len(), 2);
    for entry in &test {
        let truth = reader.motion(entry).unwrap();
        truth.write_json(&pred.join(format!("{}_a.json", entry.id))).unwrap();
        // A second sample with every hand 2 cm higher.
        let mut lifted = truth.clone();
        for hand in [&mut lifted.left, &mut lifted.right].into_iter().flatten() {
            for w in &mut hand.wrist_m {
                w.y += 0.02;
            }
        }
        lifted.write_json(&pred.join(format!("{}_b.json", entry.id))).unwrap();
    }
    let json = dir.file("files.json");
    let out = duethoi(&[
        "eval",
        "--pred",
        pred.to_str().unwrap(),
        "--gt",
        FIXTURE,
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let (generated, _) = row(&report, "all");
    assert_eq!(generated["samples"], 4);
    // One sample is the truth, the other 2 cm off: MPJPE_A is their mean, 10 mm; the samples
    // are 2 cm apart. f32 positions near 0.3 m: 1e-3 mm.
    assert!((value(generated, "mpjpe_a_mm") - 10.0).abs() < 1e-2, "{generated}");
    assert!(value(generated, "mpjpe_ra_mm") < 1e-2, "{generated}");
    assert!((value(generated, "sd_cm") - 2.0).abs() < 1e-3, "{generated}");
    assert_eq!(value(generated, "ote_cm"), 0.0);

    // A prediction whose id the ground truth lacks, and a file not named by id.
    std::fs::copy(pred.join(format!("{}_a.json", test[0].id)), pred.join("9999.json")).unwrap();
    let out = duethoi(&["eval", "--pred", pred.to_str().unwrap(), "--gt", FIXTURE]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("sequence 9999 of --pred has no ground truth"), "{err}");
    std::fs::rename(pred.join("9999.json"), pred.join("best.json")).unwrap();
    let out = duethoi(&["eval", "--pred", pred.to_str().unwrap(), "--gt", FIXTURE]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("must start with its sequence id"), "{err}");
}

#[test]
fn the_retrieval_baseline_gives_each_prompt_the_nearest_training_sequence_of_its_object_and_hands() {
    let dir = TempDir::new("eval", "retrieval");
    let json = dir.file("retrieval.json");
    let out = duethoi(&[
        "eval",
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/synth"),
        "--baseline",
        "retrieval",
        "--backend",
        "cpu",
        "--json",
        json.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Test prompt 9 moves the laptop with the left hand alone, which no training sequence does.
    assert!(stdout.starts_with("retrieval baseline: 1 prompts"), "{stdout}");
    assert!(stdout.contains("(1 without a training sequence of their object and hands)"), "{stdout}");
    assert!(
        stderr.contains("prompt 9 has no retrieval: no training sequence of 'laptop' with its hands"),
        "{stderr}"
    );
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    // Test prompt 2 ("the left and right hands drink from the mug together") is answered by a
    // training sequence of the mug in both hands: the nearest instruction among sequences 4, 6
    // and 7 by the text encoder is 7's ("pass the mug from the left hand to the right hand").
    let retrieved: Vec<(u64, u64)> = report["retrieved"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["id"].as_u64().unwrap(), r["retrieved"].as_u64().unwrap()))
        .collect();
    assert_eq!(retrieved, [(2, 7)]);
    let similarity = report["retrieved"][0]["similarity"].as_f64().unwrap();
    assert!(similarity > 0.5 && similarity < 0.99, "{similarity}");
    // A retrieved motion is a training sequence: its nearest training sequence is itself.
    let all = report["rows"].as_array().unwrap().iter().find(|r| r["name"] == "all").unwrap();
    assert!(all["metrics"]["nn_rel_m"].as_f64().unwrap() < 1e-6, "{all}");
    assert_eq!(all["metrics"]["phy"], 1.0, "scripted motion is plausible");
    assert!(all["metrics"]["mpjpe_a_mm"].as_f64().unwrap() > 1.0, "another sequence than the truth");
}
