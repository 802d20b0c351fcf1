//! The command line as a user runs it: exports of objects and hands validate, pictures are
//! written, and bad arguments fail with a message and leave no file behind.

mod common;

use std::process::Command;

fn duethoi(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_duethoi")).args(args).output().expect("the binary runs")
}

#[test]
fn exports_validate_and_bad_arguments_write_nothing() {
    let dir = common::TempDir::new("cli", "exports");
    let path = |n: &str| dir.file(n).to_string_lossy().into_owned();
    for (args, file) in [
        (vec!["export-object", "laptop", "--articulation", "1.2", "-o"], "laptop.glb"),
        (vec!["export-object", "drawer", "--articulation", "0.1", "-o"], "drawer.obj"),
        (vec!["export-hand", "--pose", "fist", "--side", "left", "-o"], "fist.glb"),
        (vec!["export-hand", "--pose", "point", "--betas", "1,-0.5", "-o"], "point.obj"),
    ] {
        let out_path = path(file);
        let mut a = args.clone();
        a.push(&out_path);
        let out = duethoi(&a);
        assert!(out.status.success(), "{a:?}: {}", String::from_utf8_lossy(&out.stderr));
        let written = std::fs::read(&out_path).unwrap();
        if file.ends_with(".glb") {
            if let Some(errors) = common::gltf_validation_errors(std::path::Path::new(&out_path)) {
                assert!(errors.is_empty(), "{file}: {errors:#?}");
            }
        } else {
            let text = String::from_utf8(written).unwrap();
            assert!(text.lines().filter(|l| l.starts_with("f ")).count() > 100, "{file} has its faces");
        }
    }
    // A pose file: 16 axis-angle triples; the same file cut short, and one that is not JSON.
    let (pose, short_pose, not_json, missing) =
        (path("pose.json"), path("short.json"), path("pose.txt"), path("missing.json"));
    let mut triples = vec!["[0,0,0]"; 16];
    triples[2] = "[0.9,0,0]";
    std::fs::write(&pose, format!("[{}]", triples.join(","))).unwrap();
    std::fs::write(&short_pose, "[[0,0,0]]").unwrap();
    std::fs::write(&not_json, "rest").unwrap();
    let posed = path("posed.obj");
    let out = duethoi(&["export-hand", "--pose-file", &pose, "-o", &posed]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rest = path("rest.obj");
    assert!(duethoi(&["export-hand", "-o", &rest]).status.success());
    assert_ne!(std::fs::read(&posed).unwrap(), std::fs::read(&rest).unwrap(), "the pose file bends a finger");
    for (args, needle) in [
        (vec!["export-object", "laptop", "--articulation", "9", "-o", "x.glb"], "outside the joint range"),
        (vec!["export-object", "no_such_thing", "-o", "x.glb"], "no_such_thing"),
        (vec!["export-object", "laptop", "-o", "x.stl"], ".glb or .obj"),
        (vec!["export-hand", "--pose", "wave", "-o", "x.glb"], "unknown pose"),
        (vec!["export-hand", "--betas", "1,2,3,4,5,6,7,8,9,10,11", "-o", "x.glb"], "at most 10"),
        (vec!["export-hand", "--pose-file", &not_json, "-o", "x.glb"], "16 [x, y, z] axis-angle triples"),
        (
            vec!["export-hand", "--pose-file", &short_pose, "-o", "x.glb"],
            "1 rotations, the hand has 16 joints",
        ),
        (vec!["export-hand", "--pose-file", &missing, "-o", "x.glb"], "missing.json"),
        (vec!["render-objects", "--open", "1.5", "-o", "x.png"], "not a fraction in [0, 1]"),
    ] {
        let out = duethoi(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(needle), "{args:?}: {err}");
    }
    for left in ["x.glb", "x.stl", "x.png"] {
        assert!(!std::path::Path::new(left).exists(), "{left} written");
    }

    let png = path("objects.png");
    let out = duethoi(&["render-objects", "-o", &png]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
}

#[test]
fn a_headless_gpu_probe_prints_no_wayland_error() {
    // Where a Vulkan driver (lavapipe in CI) is installed, listing adapters without
    // XDG_RUNTIME_DIR made libwayland print an error line per probe on every run.
    let out = Command::new(env!("CARGO_BIN_EXE_duethoi"))
        .args(["embed", "open the box", "--backend", "auto"])
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("XDG_RUNTIME_DIR"), "{stderr}");
}

#[test]
fn an_object_spec_need_not_end_in_json() {
    let dir = common::TempDir::new("cli", "spec_name");
    let folder = dir.file("objects");
    let written = duethoi(&["objects", "--write", folder.to_str().unwrap(), "laptop"]);
    assert!(written.status.success(), "{}", String::from_utf8_lossy(&written.stderr));
    let spec = std::fs::read_dir(&folder)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "json"))
        .expect("a spec was written");
    let renamed = folder.join("laptop.spec");
    std::fs::rename(&spec, &renamed).unwrap();
    let listed = duethoi(&["objects", renamed.to_str().unwrap()]);
    assert!(listed.status.success(), "{}", String::from_utf8_lossy(&listed.stderr));
    assert!(String::from_utf8_lossy(&listed.stdout).contains("laptop"));
    let unknown = duethoi(&["objects", "toaster"]);
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("neither a built-in object nor an object spec"));
}
