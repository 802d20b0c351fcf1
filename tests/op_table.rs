//! The op table (`duethoi::backend::cases`) on every backend: each case on the GPU, with guard
//! words after every output, against the CPU reference, within the tolerance written beside the
//! case. Runs on whatever adapter `GpuBackend::headless` finds (Mesa's lavapipe in CI).

mod common;

use common::gpu;
use duethoi::backend::cases;
use duethoi::CpuBackend;

#[test]
fn every_op_case_matches_the_cpu_reference_on_the_gpu_without_writing_past_its_outputs() {
    let Some(gpu) = gpu() else { return };
    let cpu = CpuBackend::new();
    let all = cases::all();
    let mut failures = failures_on(&gpu.with_guards(), &cpu, &all);
    // Where the device has subgroups the kernels use them; the kernels for devices without
    // them must match as well.
    if gpu.uses_subgroups() {
        let plain = gpu.without_subgroups().with_guards();
        assert!(!plain.uses_subgroups());
        failures
            .extend(failures_on(&plain, &cpu, &all).into_iter().map(|f| format!("without subgroups: {f}")));
    } else {
        eprintln!("*** the adapter has no subgroups: only the kernels without them ran ***");
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        all.len(),
        failures.join("\n")
    );
}

/// What fails of `all` on `gpu` against `cpu`, one message per case.
fn failures_on(gpu: &duethoi::GpuBackend, cpu: &CpuBackend, all: &[cases::OpCase]) -> Vec<String> {
    let mut failures = Vec::new();
    for case in all {
        let want = case.run_cpu(cpu).unwrap_or_else(|e| panic!("{} on the CPU: {e}", case.name));
        match case.run_gpu(gpu) {
            Ok(got) => {
                if let Err(message) = case.compare(&got, &want) {
                    failures.push(message);
                }
            }
            Err(e) => failures.push(format!("{} on the GPU: {e}", case.name)),
        }
    }
    failures
}
