//! The platforms the engine promises beyond Linux (README, "Platforms"): the library, the CLI and
//! the examples type-check for Apple silicon (`aarch64-apple-darwin`), Windows
//! (`x86_64-pc-windows-msvc`) and the browser (`wasm32-unknown-unknown`, with wgpu's WebGPU
//! backend) with warnings denied, so a change that breaks one of them fails here. The checks run
//! `cargo check` in their own target folder (`target/platforms`), beside the test build. A
//! target that rustup has not installed is skipped with a message, except in CI (`.ci/run`
//! installs all three).

mod common;

use std::path::PathBuf;
use std::process::Command;

const TARGETS: [&str; 3] = ["aarch64-apple-darwin", "x86_64-pc-windows-msvc", "wasm32-unknown-unknown"];

/// `target/platforms`, beside the profile folder this test runs from.
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let target = exe.ancestors().nth(3).expect("target/<profile>/deps/<test>");
    target.join("platforms")
}

#[test]
fn the_library_cli_and_examples_check_on_apple_silicon_windows_and_wasm() {
    let ci = std::env::var_os("CI").is_some();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut failed = Vec::new();
    for target in TARGETS {
        if !common::rust_target_installed(target) {
            assert!(
                !ci,
                "CI must check {target}, but rustup has not installed it (rustup target add {target})"
            );
            eprintln!("\n*** SKIPPING the {target} check: rustup target add {target} ***\n");
            continue;
        }
        // `--config` adds to the target's rustflags in .cargo/config.toml (arrays are joined),
        // where RUSTFLAGS would replace them; so RUSTFLAGS is cleared for the check.
        let deny = format!("target.{target}.rustflags=[\"-Dwarnings\"]");
        let out = Command::new(&cargo)
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .env_remove("RUSTFLAGS")
            .env_remove("CARGO_ENCODED_RUSTFLAGS")
            .args(["check", "--quiet", "--lib", "--bins", "--examples", "--target", target])
            .args(["--config", &deny])
            .arg("--target-dir")
            .arg(target_dir())
            .output()
            .expect("cargo runs");
        if !out.status.success() {
            failed.push(format!("{target}:\n{}", String::from_utf8_lossy(&out.stderr)));
        }
    }
    assert!(failed.is_empty(), "cargo check failed for {} target(s):\n{}", failed.len(), failed.join("\n"));
}
