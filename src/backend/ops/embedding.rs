//! Tensors made on the device: sinusoidal embeddings of positions and ramps `start + step·i`
//! ([`Backend::sinusoidal`](crate::Backend::sinusoidal), [`Backend::ramp`](crate::Backend::ramp)
//! with `full` and `arange` on top). Kernels: `sinusoidal` in `shaders/embedding.wgsl`, `ramp`
//! in `shaders/elementwise.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{OpCall, OpCase, TableBackend};
use crate::backend::cpu::pool::Buffer;
use crate::backend::cpu::{from_index, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::error::{Error, Result};
use crate::tensor::{numel, HostTensor};

/// The shape rule of `sinusoidal`: `positions: [n]`, `dim ≥ 2`. Returns `n`.
pub(crate) fn check_sinusoidal(positions: &[usize], dim: usize) -> Result<usize> {
    if positions.len() != 1 {
        return Err(Error::shape("sinusoidal", format!("positions must be [n], got {positions:?}")));
    }
    if dim < 2 {
        return Err(Error::invalid("sinusoidal dim", format!("{dim} is too small (at least 2)")));
    }
    Ok(positions[0])
}

/// The checks of [`Backend::ramp`](crate::Backend::ramp): a finite start and step.
pub(crate) fn check_ramp(start: f32, step: f32) -> Result<()> {
    if start.is_finite() && step.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid("ramp", format!("start {start} and step {step} must be finite")))
    }
}

/// Frequency `max_period^(-j/half)` of column `j` of a sinusoidal embedding (in `f32`, as the
/// kernel computes it).
pub(crate) fn sinusoidal_frequency(j: usize, half: usize, max_period: f32) -> f32 {
    (-max_period.ln() * j as f32 / half as f32).exp()
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn sinusoidal_cpu(positions: &CpuTensor, dim: usize, max_period: f32) -> Result<CpuTensor> {
    let n = check_sinusoidal(positions.shape(), dim)?;
    let half = dim / 2;
    let mut out = Buffer::uninitialised(n * dim);
    for (row, &p) in out.as_mut_slice().chunks_exact_mut(dim).zip(positions.data().iter()) {
        let (cos, rest) = row.split_at_mut(half);
        let (sin, odd_column) = rest.split_at_mut(half);
        for (j, (c, s)) in cos.iter_mut().zip(sin).enumerate() {
            let arg = p * sinusoidal_frequency(j, half, max_period);
            (*c, *s) = (arg.cos(), arg.sin());
        }
        odd_column.fill(0.0);
    }
    Ok(CpuTensor::new(vec![n, dim], out))
}

pub(crate) fn ramp_cpu(shape: &[usize], start: f32, step: f32) -> Result<CpuTensor> {
    check_ramp(start, step)?;
    Ok(from_index(shape, |i| start + step * i as f32))
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SinusoidalParams {
    n: u32,
    dim: u32,
    half: u32,
    ln_max_period: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RampParams {
    n: u32,
    start: f32,
    step: f32,
    _pad: u32,
}

pub(crate) fn sinusoidal_gpu(
    b: &GpuBackend,
    positions: &GpuTensor,
    dim: usize,
    max_period: f32,
) -> Result<GpuTensor> {
    let n = check_sinusoidal(positions.shape(), dim)?;
    let out = b.empty(&[n, dim])?;
    let params = SinusoidalParams {
        n: u32_of("positions", n)?,
        dim: u32_of("dim", dim)?,
        half: (dim / 2) as u32,
        ln_max_period: max_period.ln(),
    };
    u32_of("tensor size", n * dim)?;
    b.launch(&Launch {
        kernel: Kernel::Embedding,
        entry: "sinusoidal",
        constants: &[],
        bindings: &[positions, &out],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: n * dim, per_group: THREADS_PER_GROUP },
    })?;
    Ok(out)
}

pub(crate) fn ramp_gpu(b: &GpuBackend, shape: &[usize], start: f32, step: f32) -> Result<GpuTensor> {
    check_ramp(start, step)?;
    let n = numel(shape);
    let out = b.empty(shape)?;
    let params = RampParams { n: u32_of("tensor size", n)?, start, step, _pad: 0 };
    b.launch(&Launch {
        kernel: Kernel::Elementwise,
        entry: "ramp",
        constants: &[],
        bindings: &[&out],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
    })?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

struct SinusoidalCall(usize);

impl OpCall for SinusoidalCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.sinusoidal(&x[0], self.0, 10_000.0)?])
    }
}

/// `ramp`, `full` and `arange` of one shape.
struct RampCall {
    shape: Vec<usize>,
    start: f32,
    step: f32,
}

impl OpCall for RampCall {
    fn call<B: TableBackend>(&self, b: &B, _: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let (n, shape) = (numel(&self.shape), &self.shape);
        Ok(vec![b.ramp(shape, self.start, self.step)?, b.full(shape, self.start)?, b.arange(n)?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    let mut cases = Vec::new();
    // Arguments reach ~1000 rad (timestep 999 at frequency 1); a one-ulp difference in the
    // device's exp moves such an argument by ~6e-5 rad, so the bound is 2e-4 absolute.
    let frames = HostTensor::new(&[64], (0..64).map(|i| i as f32).collect()).expect("64 frames");
    let steps = HostTensor::new(&[5], vec![0.0, 1.0, 250.5, 999.0, 500.0]).expect("5 steps");
    for dim in [2, 7, 128, 384] {
        for (what, positions) in [("frames", &frames), ("steps", &steps)] {
            let n = positions.numel() * dim;
            cases.push(
                OpCase::new(
                    "embedding",
                    format!("sinusoidal {what} dim={dim}"),
                    vec![positions.clone()],
                    SinusoidalCall(dim),
                )
                .tolerance(2e-4, 0.0)
                .memory_bound(n),
            );
        }
    }
    // Integers below 2^24 and constants are exact on both; a fractional ramp may round once.
    for (shape, start, step, atol) in [
        (vec![64], 0.0, 1.0, 0.0),
        (vec![3, 7, 11], -2.5, 0.0, 0.0),
        (vec![0], 1.0, 1.0, 0.0),
        (vec![70_000], 0.25, 0.5, 0.0),
        (vec![1000], 1.0, 0.1, 1e-4),
    ] {
        let n = numel(&shape);
        let case = OpCase::new(
            "embedding",
            format!("ramp {shape:?} {start} {step}"),
            vec![],
            RampCall { shape, start, step },
        )
        .memory_bound(3 * n);
        cases.push(if atol > 0.0 { case.tolerance(atol, 0.0) } else { case });
    }
    cases
}
