//! The per-step update on each backend.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::{CpuBackend, CpuTensor};
use crate::backend::gpu::{GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::backend::{check_same, Backend};
use crate::error::{Error, Result};
use crate::tensor::HostTensor;

/// One reverse-diffusion step as a backend op.
pub trait DiffusionOps: Backend {
    /// `x_prev = a·x0 + b·x_t + σ·z` with `[a, b, σ, _]` row `step` of `table` (a
    /// [`super::SamplingPlan::table`] uploaded once), and `z[i] = rng::normal(seed, step, i)`.
    /// `x_t` and `x0` share a shape; the result has it too.
    fn diffusion_step(
        &self,
        x_t: &Self::Tensor,
        x0: &Self::Tensor,
        table: &Self::Tensor,
        step: usize,
        seed: u64,
    ) -> Result<Self::Tensor>;
}

fn check_step(x_t: &[usize], x0: &[usize], table: &[usize], step: usize) -> Result<()> {
    check_same("diffusion_step", x_t, x0)?;
    if table.len() != 2 || table[1] != 4 || step >= table[0] {
        return Err(Error::shape(
            "diffusion_step",
            format!("step {step} needs a coefficient table [steps > {step}, 4], got {table:?}"),
        ));
    }
    Ok(())
}

impl DiffusionOps for CpuBackend {
    fn diffusion_step(
        &self,
        x_t: &CpuTensor,
        x0: &CpuTensor,
        table: &CpuTensor,
        step: usize,
        seed: u64,
    ) -> Result<CpuTensor> {
        check_step(x_t.shape(), x0.shape(), table.shape(), step)?;
        let c = &table.data()[step * 4..step * 4 + 4];
        let data = x_t
            .data()
            .iter()
            .zip(x0.data())
            .enumerate()
            .map(|(i, (&xt, &x0))| {
                let noise =
                    if c[2] == 0.0 { 0.0 } else { c[2] * crate::rng::normal(seed, step as u64, i as u64) };
                c[0] * x0 + c[1] * xt + noise
            })
            .collect();
        self.upload(&HostTensor::new(x_t.shape(), data)?)
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct StepParams {
    n: u32,
    step: u32,
    seed_lo: u32,
    seed_hi: u32,
}

impl DiffusionOps for GpuBackend {
    fn diffusion_step(
        &self,
        x_t: &GpuTensor,
        x0: &GpuTensor,
        table: &GpuTensor,
        step: usize,
        seed: u64,
    ) -> Result<GpuTensor> {
        check_step(x_t.shape(), x0.shape(), table.shape(), step)?;
        let n = x_t.shape().iter().product::<usize>();
        let params = StepParams {
            n: u32::try_from(n)
                .map_err(|_| Error::invalid("diffusion_step", "tensor too large for the GPU kernel"))?,
            step: step as u32,
            seed_lo: seed as u32,
            seed_hi: (seed >> 32) as u32,
        };
        let out = self.empty(x_t.shape())?;
        self.launch(&Launch {
            kernel: Kernel::Diffusion,
            entry: "diffusion_step",
            constants: &[],
            bindings: &[x_t, x0, table, &out],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        })?;
        Ok(out)
    }
}

// ---------------------------------------------------------------------------------------------
// Cases

/// A step of a DDPM plan's table (`x[2]`) on `x_t = x[0]`, `x0 = x[1]`.
struct StepCall {
    step: usize,
}

impl OpCall for StepCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.diffusion_step(&x[0], &x[1], &x[2], self.step, 11)?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    let plan =
        super::SamplingPlan::new(&super::Schedule::cosine(1000).expect("1000 steps"), super::Sampler::Ddpm)
            .expect("a DDPM plan");
    let mut cases = Vec::new();
    for (shape, steps) in
        [(&[3usize, 64, 5, 7][..], &[0usize, 1, 500, 998, 999][..]), (&[32, 64, 224], &[500])]
    {
        let (xt, x0) = (random(shape, 2, 1.0), random(shape, 3, 1.0));
        for &step in steps {
            let n = xt.numel();
            // Same Philox integers; the device's log/cos in Box–Muller round differently (as in
            // randn's cases), scaled by σ ≤ 1.
            let case = OpCase::new(
                "diffusion",
                format!("diffusion_step {shape:?} step {step}"),
                vec![xt.clone(), x0.clone(), plan.table()],
                StepCall { step },
            )
            .tolerance(1e-5, 1e-5)
            .work(4.0 * n as f64, 12.0 * n as f64);
            cases.push(if n > 100_000 { case.bench() } else { case });
        }
    }
    cases
}
