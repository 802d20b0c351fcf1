//! Reverse diffusion: the step op on both backends, and full sampling runs with an oracle model.

mod common;

use common::{assert_close, gpu, rand_tensor};
use duethoi::diffusion::{DiffusionOps, Sampler, SamplingPlan, Schedule};
use duethoi::{Backend, CpuBackend, HostTensor};

/// Runs a whole reverse process from seeded noise with a "model" that always predicts `target`
/// as x0, returning the final sample.
fn sample_with_oracle<B: DiffusionOps>(
    b: &B,
    sampler: Sampler,
    target: &HostTensor,
    seed: u64,
) -> HostTensor {
    let plan = SamplingPlan::new(&Schedule::cosine(1000).unwrap(), sampler).unwrap();
    let table = b.upload(&plan.table()).unwrap();
    let x0 = b.upload(target).unwrap();
    let mut x = b.randn(target.shape(), seed, u64::MAX).unwrap();
    for step in 0..plan.len() {
        x = b.diffusion_step(&x, &x0, &table, step, seed).unwrap();
    }
    b.to_host(&x).unwrap()
}

#[test]
fn sampling_with_a_perfect_model_recovers_its_prediction() {
    let c = CpuBackend::new();
    let target = rand_tensor(&[2, 64, 10], 1, 1.5);
    for sampler in [Sampler::Ddpm, Sampler::Ddim { steps: 50 }, Sampler::Ddim { steps: 1 }] {
        let out = sample_with_oracle(&c, sampler, &target, 7);
        // The last step is x0 itself (a = 1, b ≈ 0, σ = 0), up to the f32 rounding of b·x_t.
        assert_close(&format!("{sampler:?}"), &out, &target, 1e-5, 1e-5);
    }
}

#[test]
fn diffusion_steps_match_cpu_on_gpu() {
    let Some(g) = gpu() else { return };
    let c = CpuBackend::new();
    let plan = SamplingPlan::new(&Schedule::cosine(1000).unwrap(), Sampler::Ddpm).unwrap();
    let xt = rand_tensor(&[3, 64, 5, 7], 2, 1.0);
    let x0 = rand_tensor(&[3, 64, 5, 7], 3, 1.0);
    for step in [0usize, 1, 500, 998, 999] {
        let run = |b: &dyn Fn(usize) -> HostTensor| b(step);
        let on_cpu = run(&|s| {
            let t = c.upload(&plan.table()).unwrap();
            c.to_host(&c.diffusion_step(&c.upload(&xt).unwrap(), &c.upload(&x0).unwrap(), &t, s, 11).unwrap())
                .unwrap()
        });
        let on_gpu = run(&|s| {
            let t = g.upload(&plan.table()).unwrap();
            g.to_host(&g.diffusion_step(&g.upload(&xt).unwrap(), &g.upload(&x0).unwrap(), &t, s, 11).unwrap())
                .unwrap()
        });
        // Same Philox integers; the device's log/cos in Box–Muller round differently (as in
        // randn's parity test), scaled by σ ≤ 1.
        assert_close(&format!("DDPM step {step}"), &on_gpu, &on_cpu, 1e-5, 1e-5);
    }
    let target = rand_tensor(&[1, 64, 10], 4, 1.0);
    for sampler in [Sampler::Ddpm, Sampler::Ddim { steps: 20 }] {
        let a = sample_with_oracle(&c, sampler, &target, 3);
        let b = sample_with_oracle(g, sampler, &target, 3);
        assert_close(&format!("{sampler:?} run"), &b, &a, 1e-5, 1e-5);
    }
}

#[test]
fn the_noise_depends_on_seed_and_step_only() {
    let c = CpuBackend::new();
    let plan = SamplingPlan::new(&Schedule::cosine(1000).unwrap(), Sampler::Ddpm).unwrap();
    let table = c.upload(&plan.table()).unwrap();
    let xt = c.upload(&HostTensor::zeros(&[100])).unwrap();
    let x0 = c.upload(&HostTensor::zeros(&[100])).unwrap();
    let step = |s, seed| c.to_host(&c.diffusion_step(&xt, &x0, &table, s, seed).unwrap()).unwrap();
    assert_eq!(step(10, 1), step(10, 1));
    assert_ne!(step(10, 1), step(10, 2));
    assert_ne!(step(10, 1), step(11, 1));
    // The final DDPM step adds no noise.
    assert!(step(999, 1).data().iter().all(|&v| v == 0.0));
}

#[test]
fn bad_step_arguments_are_refused() {
    let c = CpuBackend::new();
    let plan = SamplingPlan::new(&Schedule::cosine(10).unwrap(), Sampler::Ddim { steps: 5 }).unwrap();
    let table = c.upload(&plan.table()).unwrap();
    let x = c.upload(&HostTensor::zeros(&[4])).unwrap();
    let y = c.upload(&HostTensor::zeros(&[5])).unwrap();
    assert!(c.diffusion_step(&x, &y, &table, 0, 0).is_err());
    assert!(c.diffusion_step(&x, &x, &table, 5, 0).is_err());
    assert!(c.diffusion_step(&x, &x, &x, 0, 0).is_err());
}

// The suite again under DUETHOI_CPU_SIMD=avx2 and =baseline (tests/common: on_every_cpu_simd_level).
crate::on_every_cpu_simd_level!();
