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
    let guarded = gpu.with_guards();
    let cpu = CpuBackend::new();
    let mut failures = Vec::new();
    let all = cases::all();
    for case in &all {
        let want = case.run_cpu(&cpu).unwrap_or_else(|e| panic!("{} on the CPU: {e}", case.name));
        match case.run_gpu(&guarded) {
            Ok(got) => {
                if let Err(message) = case.compare(&got, &want) {
                    failures.push(message);
                }
            }
            Err(e) => failures.push(format!("{} on the GPU: {e}", case.name)),
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        all.len(),
        failures.join("\n")
    );
}
