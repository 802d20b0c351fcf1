//! The Bevy example (`examples/bevy/`, its own crate) end to end, headless: it builds with the
//! toolchain its `rust-toolchain.toml` names (Bevy 0.20 needs a newer rustc than the core
//! crate), borrows Bevy's render device for the engine, generates with the shipped model,
//! skins the hands on that device and renders a few frames of the lit scene into an image on
//! lavapipe; the screenshot must have the requested size and show the hands and the object.
//! Skipped, loudly, without a GPU adapter or without the toolchain, except in CI.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

const EXAMPLE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/bevy");

/// The channel of the example's `rust-toolchain.toml`.
fn toolchain() -> String {
    let file = Path::new(EXAMPLE).join("rust-toolchain.toml");
    let text = std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    text.lines()
        .find_map(|l| l.trim().strip_prefix("channel = ").map(|v| v.trim_matches('"').to_string()))
        .unwrap_or_else(|| panic!("{} names no channel", file.display()))
}

/// Whether rustup has `channel` installed.
fn have_toolchain(channel: &str) -> bool {
    Command::new("rustup")
        .args(["run", channel, "rustc", "--version"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

/// Builds the example in release (a no-op when it is up to date) into the core crate's
/// `target/bevy`, and returns its binary.
fn example_binary(channel: &str) -> PathBuf {
    let target_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target").join("bevy");
    let mut build = Command::new("rustup");
    build
        .current_dir(EXAMPLE)
        .args(["run", channel, "cargo", "build", "--release", "--locked", "--quiet", "--target-dir"])
        .arg(&target_dir)
        // This test runs under the core crate's cargo, whose toolchain and target folder must not
        // leak into the example's build.
        .env_remove("RUSTUP_TOOLCHAIN")
        .env_remove("CARGO")
        .env_remove("CARGO_TARGET_DIR")
        .env_remove("RUSTC")
        .env_remove("RUSTC_WRAPPER");
    let status = build.status().expect("rustup runs cargo");
    assert!(status.success(), "building examples/bevy failed: {status}");
    target_dir.join("release").join(format!("duethoi-bevy{}", std::env::consts::EXE_SUFFIX))
}

#[test]
fn the_bevy_example_generates_on_bevys_device_and_renders_hands_and_object() {
    if common::gpu().is_none() {
        return;
    }
    let channel = toolchain();
    if !have_toolchain(&channel) {
        let why = format!(
            "rustup has no toolchain {channel} (rustup toolchain install {channel} --profile minimal)"
        );
        if std::env::var_os("CI").is_some() {
            panic!("CI must run the Bevy example: {why}");
        }
        eprintln!("\n*** SKIPPING THE BEVY EXAMPLE: {why} ***\n");
        return;
    }
    let binary = example_binary(&channel);
    assert!(binary.exists(), "{} is missing after the build", binary.display());
    let dir = std::env::temp_dir().join(format!("duethoi-bevy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let png_path = dir.join("bevy.png");
    let (width, height) = (480u32, 360u32);
    let output = Command::new(&binary)
        .args(["--steps", "4", "--frame", "40", "--size", &format!("{width}x{height}"), "--screenshot"])
        .arg(&png_path)
        .output()
        .expect("the example runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "the example failed ({}):\n{stdout}\n{stderr}", output.status);
    for said in [
        "Bevy's render device",
        "loaded on Bevy's device",
        "generated 64 frames",
        "skinned 2 hand(s)",
        "wrote",
    ] {
        assert!(stdout.contains(said), "the example did not print {said:?}:\n{stdout}\n{stderr}");
    }
    assert!(stdout.contains("(motion frame 40)"), "the screenshot is not of frame 40:\n{stdout}");

    let (w, h, _, rgba) = common::read_png_rgba(&png_path);
    assert_eq!((w, h), (width, height));
    let (hand, object) = common::hand_and_object_pixels(&rgba);
    let pixels = (width * height) as usize;
    eprintln!("{hand} hand and {object} object pixels of {pixels}\n{stdout}");
    assert!(hand * 200 >= pixels, "only {hand} of {pixels} pixels have the hands' colour");
    assert!(object * 50 >= pixels, "only {object} of {pixels} pixels have the object's colour");
    std::fs::remove_dir_all(&dir).ok();
}
