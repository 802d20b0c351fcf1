//! The plain-wgpu host example (`examples/wgpu_host.rs`) end to end: it makes its own device,
//! generates with the shipped model through `GpuBackend::from_wgpu`, draws the skinned hands
//! straight from the engine's vertex buffer with its own render pipeline, and writes a PNG. The
//! picture must have the requested size and show both the hands and the object, so a pass
//! that drew nothing (or only the table) fails. Skipped without an adapter, as the other GPU
//! tests are, except in CI.

mod common;

use std::path::PathBuf;
use std::process::Command;

/// The example's binary, built by the same cargo in the test's profile and target folder
/// (`target/<profile>/examples/wgpu_host`, this test being `target/<profile>/deps/wgpu_host-…`).
/// A plain `cargo test` has built it already and this is a no-op; `cargo test --test wgpu_host`
/// selects no examples, so without this build the test would run a missing or stale binary.
fn example_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let profile_dir = exe.parent().and_then(|deps| deps.parent()).expect("target/<profile>/deps/<test>");
    let profile = profile_dir.file_name().and_then(|n| n.to_str()).expect("a profile folder").to_string();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut build = Command::new(cargo);
    build.current_dir(env!("CARGO_MANIFEST_DIR")).args(["build", "--quiet", "--example", "wgpu_host"]);
    match profile.as_str() {
        "debug" => {}
        "release" => {
            build.arg("--release");
        }
        other => {
            build.args(["--profile", other]);
        }
    }
    if let Some(target_dir) = profile_dir.parent() {
        build.arg("--target-dir").arg(target_dir);
    }
    let status = build.status().expect("cargo runs");
    assert!(status.success(), "building the example failed: {status}");
    profile_dir.join("examples").join(format!("wgpu_host{}", std::env::consts::EXE_SUFFIX))
}

#[test]
fn the_wgpu_host_example_draws_the_hands_from_the_engines_buffer_and_the_object() {
    if common::gpu().is_none() {
        return;
    }
    let binary = example_binary();
    assert!(binary.exists(), "{} is missing after the build", binary.display());
    let dir = std::env::temp_dir().join(format!("duethoi-wgpu-host-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png_path = dir.join("host.png");
    let (width, height) = (320u32, 240u32);
    let output = Command::new(&binary)
        .args(["--steps", "4", "--frame", "20", "--size", &format!("{width}x{height}"), "-o"])
        .arg(&png_path)
        .output()
        .expect("the example runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "the example failed ({}):\n{stdout}\n{stderr}", output.status);
    for said in ["adapter:", "generated 64 frames", "skinned 2 hand(s)", "rendered frame 20", "wrote"] {
        assert!(stdout.contains(said), "the example did not print {said:?}:\n{stdout}");
    }

    let (w, h, colour, rgba) = common::read_png_rgba(&png_path);
    assert_eq!((w, h), (width, height));
    assert_eq!(colour, png::ColorType::Rgba);
    let (hand, object) = common::hand_and_object_pixels(&rgba);
    let pixels = (width * height) as usize;
    eprintln!("{hand} hand and {object} object pixels of {pixels}");
    // Two hands and the laptop at this framing cover some 3 % and 5 % of the picture.
    assert!(hand * 200 >= pixels, "only {hand} of {pixels} pixels have the hands' colour");
    assert!(object * 50 >= pixels, "only {object} of {pixels} pixels have the object's colour");
    std::fs::remove_dir_all(&dir).ok();
}
