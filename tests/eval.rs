//! `duethoi eval` end to end: a small dataset made with `duethoi synth`, its test prompts run
//! through the shipped model and measured next to their ground truth; mismatched datasets and
//! bad options refused with the reason.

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
    }
    let all = report["checks"].as_array().unwrap().iter().find(|c| c["mode"] == "all").unwrap();
    let truth_support = all["truth"]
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
