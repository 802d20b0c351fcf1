//! `duethoi generate` end to end on the shipped seed weights: outputs, numbering of samples,
//! progress on stderr, and clear errors that leave nothing written.

mod common;

use std::process::{Command, Output};

use common::tiny_model::rig;
use common::{gltf_validation_errors, TempDir};
use duethoi::pipeline::Motion;

fn duethoi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().expect("the binary runs")
}

fn generate_args<'a>(rig: &'a str, out: &'a str) -> Vec<&'a str> {
    vec!["generate", "--object", "laptop", "--text", "open the laptop", "--backend", "cpu", "--steps", "2"]
        .into_iter()
        .chain(["--hand-rig", rig, "-o", out])
        .collect()
}

#[test]
fn generate_writes_numbered_json_samples_and_glb() {
    let dir = TempDir::new("cli_generate", "outputs");
    let rig = rig();
    let rig = rig.to_str().unwrap();
    let out = dir.file("m.json");
    let mut args = generate_args(rig, out.to_str().unwrap());
    args.extend(["--samples", "2", "--seed", "5", "--hands", "right", "--place", "0.2,0.7,0", "--yaw", "90"]);
    let o = duethoi(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("sample 2/2: denoising step 2/2"), "no progress on stderr: {stderr}");
    assert!(stderr.contains("duethoi-small"), "the model is not named: {stderr}");
    for (i, seed) in [(0, 5), (1, 6)] {
        let motion = Motion::read_json(&dir.file(&format!("m_{i}.json"))).unwrap();
        assert_eq!((motion.seed, motion.frames(), motion.object.name.as_str()), (seed, 64, "laptop"));
        assert!(motion.left.is_none() && motion.right.is_some());
        assert!((motion.object.placement.translation_m - glam::Vec3::new(0.2, 0.7, 0.0)).length() < 1e-6);
    }
    assert!(!out.exists(), "with two samples the outputs are numbered");

    let glb = dir.file("m.glb");
    let o = duethoi(&generate_args(rig, glb.to_str().unwrap()));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    if let Some(errors) = gltf_validation_errors(&glb) {
        assert!(errors.is_empty(), "{errors:#?}");
    }
}

#[test]
fn bad_arguments_fail_clearly_and_write_nothing() {
    let dir = TempDir::new("cli_generate", "errors");
    let rig = rig();
    let rig = rig.to_str().unwrap();
    let json = dir.file("m.json");
    let json = json.to_str().unwrap();
    let obj = dir.file("m.obj");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (generate_args(rig, obj.to_str().unwrap()), "must end in .glb or .json"),
        ([generate_args(rig, json), vec!["--frames", "10"]].concat(), "exactly 64"),
        ([generate_args(rig, json), vec!["--sampler", "ddpm"]].concat(), "DDPM runs all 1000 steps"),
        ([generate_args(rig, json), vec!["--guidance", "inf"]].concat(), "guidance"),
        ([generate_args(rig, json), vec!["--guidance", "-1"]].concat(), "-1 is not a guidance scale"),
        ([generate_args(rig, json), vec!["--seed", "-1"]].concat(), "invalid value '-1' for '--seed"),
        ([generate_args(rig, json), vec!["--samples", "10001"]].concat(), "MAX_SAMPLES"),
        ([generate_args(rig, json), vec!["--articulation", "9"]].concat(), "joint range"),
        ([generate_args(rig, json), vec!["--samples", "0"]].concat(), "at least one sample"),
        ([generate_args(rig, json), vec!["--place", "1,2"]].concat(), "--place"),
        (
            generate_args(rig, json)
                .into_iter()
                .map(|a| if a == "open the laptop" { "  " } else { a })
                .collect(),
            "empty",
        ),
        (generate_args("/nonexistent/rig.safetensors", json), "/nonexistent/rig.safetensors"),
        (generate_args(rig, "/nonexistent/dir/m.json"), "does not exist"),
    ];
    for (args, needle) in cases {
        let o = duethoi(&args);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(needle), "{args:?}: {stderr:?} lacks {needle:?}");
    }
    let unknown = duethoi(&["generate", "--object", "toaster", "--text", "x", "-o", json, "--hand-rig", rig]);
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("no built-in object is called 'toaster'"));
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "an error left files behind");
}

#[test]
fn generate_on_the_gpu_backend_writes_a_valid_glb_and_motion() {
    if common::gpu().is_none() {
        return;
    }
    let dir = TempDir::new("cli_generate", "gpu");
    let rig = rig();
    let rig = rig.to_str().unwrap();
    for file in ["g.glb", "g.json"] {
        let out = dir.file(file);
        let args: Vec<&str> = generate_args(rig, out.to_str().unwrap())
            .into_iter()
            .map(|a| if a == "cpu" { "gpu" } else { a })
            .collect();
        let o = duethoi(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        if file.ends_with(".glb") {
            if let Some(errors) = gltf_validation_errors(&out) {
                assert!(errors.is_empty(), "{errors:#?}");
            }
        } else {
            let motion = Motion::read_json(&out).unwrap();
            assert_eq!(motion.frames(), 64);
        }
    }
}

#[test]
fn samples_are_written_all_or_none() {
    let dir = TempDir::new("cli_generate", "all_or_none");
    let rig = rig();
    let out = dir.file("m.glb");
    std::fs::create_dir(dir.file("m_1.glb")).unwrap();
    let args = [generate_args(rig.to_str().unwrap(), out.to_str().unwrap()), vec!["--samples", "3"]].concat();
    let o = duethoi(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("m_1.glb is a folder"), "{stderr}");
    let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, ["m_1.glb"], "no sample is written when one cannot be");
}

#[test]
fn hands_follow_the_text_unless_given_and_a_disagreement_is_said() {
    let dir = TempDir::new("cli_generate", "hands");
    let rig = rig();
    let rig = rig.to_str().unwrap();
    let out = dir.file("m.json");
    let text_args = |text: &'static str| -> Vec<&str> {
        generate_args(rig, out.to_str().unwrap())
            .into_iter()
            .map(|a| if a == "open the laptop" { text } else { a })
            .collect()
    };
    let o = duethoi(&text_args("open the laptop with the left hand"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let motion = Motion::read_json(&out).unwrap();
    assert!(motion.left.is_some() && motion.right.is_none(), "the text names the left hand");

    let o = duethoi(&[text_args("open the laptop with both hands"), vec!["--hands", "left"]].concat());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("the text names both hand(s) but --hands is left"), "{stderr}");
    let motion = Motion::read_json(&out).unwrap();
    assert!(motion.left.is_some() && motion.right.is_none(), "--hands wins");
}

#[test]
fn no_contact_fit_gives_the_model_output_with_the_same_object_track() {
    // The shipped rig (the fit needs a hand's proportions; the tests' tiny rig is skipped).
    let dir = TempDir::new("cli_generate", "contact_fit");
    let (fitted, raw) = (dir.file("fit.json"), dir.file("raw.json"));
    let base =
        ["generate", "--object", "laptop", "--text", "open the laptop with both hands", "--backend", "cpu"];
    for (out, extra) in [(&fitted, None), (&raw, Some("--no-contact-fit"))] {
        let mut args: Vec<&str> =
            base.iter().copied().chain(["--steps", "5", "-o", out.to_str().unwrap()]).collect();
        args.extend(extra);
        let o = duethoi(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (fitted, raw) = (Motion::read_json(&fitted).unwrap(), Motion::read_json(&raw).unwrap());
    assert_eq!(fitted.object_states, raw.object_states, "the fit moved the object");
    assert_ne!((&fitted.left, &fitted.right), (&raw.left, &raw.right), "--no-contact-fit changed nothing");
}

#[test]
fn timings_name_every_stage_and_leave_the_output_unchanged() {
    let dir = TempDir::new("cli_generate", "timings");
    let rig = rig();
    let rig = rig.to_str().unwrap();
    let (plain, timed) = (dir.file("plain.json"), dir.file("timed.json"));
    let o = duethoi(&generate_args(rig, plain.to_str().unwrap()));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("timings on"), "timings only when asked: {stderr}");
    let mut args = generate_args(rig, timed.to_str().unwrap());
    args.extend(["--timings", "--samples", "1"]);
    let o = duethoi(&args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let line = stderr.lines().find(|l| l.contains("timings on cpu")).unwrap_or_else(|| panic!("{stderr}"));
    for stage in
        ["loading", "conditioning", "denoising", "(2 steps,", "ms/step", "refinement", "writing", "total"]
    {
        assert!(line.contains(stage), "{stage} missing from {line}");
    }
    // Each stage's seconds are numbers, and they add up to the total.
    let seconds: Vec<f64> = ["loading", "conditioning", "denoising", "refinement", "writing", "total"]
        .iter()
        .map(|stage| {
            let after = &line[line.find(&format!("{stage} ")).unwrap() + stage.len() + 1..];
            after.split(' ').next().unwrap().parse().unwrap_or_else(|_| panic!("{stage}: {line}"))
        })
        .collect();
    let sum: f64 = seconds[..5].iter().sum();
    assert!((sum - seconds[5]).abs() < 0.005, "{line}");
    assert_eq!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&timed).unwrap(),
        "--timings changed the motion"
    );
}
