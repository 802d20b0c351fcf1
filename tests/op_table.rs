//! The op table (`duethoi::backend::cases`) on every backend: each case on the GPU, with guard
//! words after every output, against the CPU reference, within the tolerance written beside the
//! case. Runs on whatever adapter `GpuBackend::headless` finds (Mesa's lavapipe in CI).

mod common;

use common::{gpu, gpu_f16};
use duethoi::backend::cases;
use duethoi::{Backend, CpuBackend, HostTensor};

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

#[test]
fn cases_with_weights_match_the_cpu_on_the_weights_rounded_to_f16_where_the_gpu_stores_them_so() {
    let Some(gpu) = gpu_f16() else { return };
    let (gpu, cpu) = (gpu.with_guards(), CpuBackend::new());
    let with_weights: Vec<_> = cases::all().into_iter().filter(|c| !c.weights.is_empty()).collect();
    assert!(with_weights.len() > 10, "the linear cases mark their weights");
    let mut failures = Vec::new();
    for case in &with_weights {
        // The CPU reference on the values the GPU holds: each weight rounded to f16.
        let inputs: Vec<_> = case
            .inputs
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let t = if case.weights.contains(&i) {
                    let rounded = t.data().iter().map(|&v| half::f16::from_f32(v).to_f32()).collect();
                    HostTensor::new(t.shape(), rounded).unwrap()
                } else {
                    t.clone()
                };
                cpu.upload(&t).unwrap()
            })
            .collect();
        let want: Vec<HostTensor> =
            case.call_cpu(&cpu, &inputs).unwrap().iter().map(|t| cpu.to_host(t).unwrap()).collect();
        match case.run_gpu(&gpu) {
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
        with_weights.len(),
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
