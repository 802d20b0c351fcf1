//! The CPU backend on a 64-bit ARM CPU, for real: the CPU suites that check the backend's
//! vectorised kernels (`cpu_reference`: the ops against naive f64 formulas; `nn_blocks`,
//! `diffusion`, `pointnet`, `hand`; `model_fixtures`: every module and the shipped model's
//! 50-step sample against the PyTorch reference) are cross-built for `aarch64-unknown-linux-gnu`
//! and run under `qemu-aarch64`. On AArch64 the backend's one copy of each loop is the baseline,
//! which has NEON (the compiler vectorises it 4 lanes wide), and `gemm` picks its own NEON
//! kernels. The linker and the runner are set in `.cargo/config.toml`. The GPU tests are not part
//! of the emulated run (`CI` is cleared for it, so they skip). Skipped with a message where the
//! cross tools are missing (`rustup target add aarch64-unknown-linux-gnu`, Debian's
//! `gcc-aarch64-linux-gnu` and `qemu-user`), except in CI, where `.ci/run` installs them.

mod common;

use std::process::Command;

const TARGET: &str = "aarch64-unknown-linux-gnu";
const SUITES: [&str; 6] = ["cpu_reference", "nn_blocks", "diffusion", "pointnet", "hand", "model_fixtures"];

/// What is missing to cross-build and emulate, if anything.
fn missing_tools() -> Vec<String> {
    let runs =
        |cmd: &str, args: &[&str]| Command::new(cmd).args(args).output().is_ok_and(|o| o.status.success());
    let mut missing = Vec::new();
    if !common::rust_target_installed(TARGET) {
        missing.push(format!("the {TARGET} target (rustup target add {TARGET})"));
    }
    if !runs("aarch64-linux-gnu-gcc", &["--version"]) {
        missing.push("aarch64-linux-gnu-gcc (apt-get install gcc-aarch64-linux-gnu)".into());
    }
    if !runs("qemu-aarch64", &["--version"]) {
        missing.push("qemu-aarch64 (apt-get install qemu-user)".into());
    }
    missing
}

#[test]
fn the_cpu_suites_pass_on_aarch64_under_qemu() {
    let missing = missing_tools();
    if !missing.is_empty() {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must run the aarch64 tests, but lacks {}",
            missing.join(", ")
        );
        eprintln!("\n*** SKIPPING the aarch64 tests: no {} ***\n", missing.join(", no "));
        return;
    }
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(env!("CARGO_MANIFEST_DIR"))
        .env_remove("CI")
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .args(["test", "--release", "--target", TARGET]);
    for suite in SUITES {
        cmd.args(["--test", suite]);
    }
    let started = std::time::Instant::now();
    let out = cmd.output().expect("cargo runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the {TARGET} suites failed under qemu:\n{stdout}\n{stderr}");
    let results: Vec<&str> = stdout.lines().filter(|l| l.starts_with("test result")).collect();
    assert_eq!(results.len(), SUITES.len(), "expected a result per suite:\n{stdout}");
    eprintln!("{TARGET} under qemu, {} suites in {:.0} s:", SUITES.len(), started.elapsed().as_secs_f64());
    for result in results {
        eprintln!("  {result}");
    }
}
