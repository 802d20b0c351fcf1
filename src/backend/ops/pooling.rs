//! Pooling a sentence's token states into one embedding: the masked mean over a sequence axis
//! and the L2 normalisation of rows ([`Backend::masked_mean`](crate::Backend::masked_mean),
//! [`Backend::l2_normalize`](crate::Backend::l2_normalize); sentence-transformers' `Pooling`
//! and `Normalize` modules). Kernels: `masked_mean` and `l2_normalize` in `shaders/norm.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, random_mask, OpCall, OpCase, TableBackend};
use crate::backend::cpu::simd::{self, multiversion};
use crate::backend::cpu::{map_rows, par_build, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols};

/// The smallest mask sum `masked_mean` divides by (sentence-transformers' clamp): a row whose
/// mask is all zero pools to zeros.
pub const MIN_MASK_SUM: f32 = 1e-9;

/// The shape rule of `masked_mean`: `x: [.., k, c]`, `mask: [.., k]` with the same leading
/// axes. Returns (groups, k, c) and the output shape `[.., c]`.
pub(crate) fn check_masked_mean(x: &[usize], mask: &[usize]) -> Result<((usize, usize, usize), Vec<usize>)> {
    let op = "masked_mean";
    if x.len() < 2 {
        return Err(Error::shape(op, format!("x must be [.., k, c], got {x:?}")));
    }
    let (lead, k, c) = (&x[..x.len() - 2], x[x.len() - 2], x[x.len() - 1]);
    if mask.len() != x.len() - 1 || mask[..lead.len()] != *lead || mask[lead.len()] != k {
        return Err(Error::shape(op, format!("the mask must be {:?}, got {mask:?}", &x[..x.len() - 1])));
    }
    let mut out = lead.to_vec();
    out.push(c);
    Ok(((numel(lead), k, c), out))
}

/// The shape rule of `l2_normalize`: a last axis to normalise over, and a positive `eps`.
pub(crate) fn check_l2(x: &[usize], eps: f32) -> Result<()> {
    if x.is_empty() {
        return Err(Error::shape("l2_normalize", "scalars have no axis to normalise"));
    }
    if !(eps > 0.0) || !eps.is_finite() {
        return Err(Error::invalid("l2_normalize", format!("eps must be finite and positive, got {eps}")));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn masked_mean_cpu(x: &CpuTensor, mask: &CpuTensor) -> Result<CpuTensor> {
    let ((groups, k, c), shape) = check_masked_mean(x.shape(), mask.shape())?;
    let (rows, m) = (x.rows(), mask.data());
    let out = par_build(groups * c, c.max(1), |g, out| {
        out.fill(0.0);
        let weights = &m[g * k..(g + 1) * k];
        for (r, &w) in weights.iter().enumerate() {
            if w != 0.0 {
                accumulate(out, rows.row(g * k + r), w);
            }
        }
        let count = simd::sum(weights).max(MIN_MASK_SUM);
        out.iter_mut().for_each(|o| *o /= count);
    });
    Ok(CpuTensor::new(shape, out))
}

pub(crate) fn l2_normalize_cpu(x: &CpuTensor, eps: f32) -> Result<CpuTensor> {
    check_l2(x.shape(), eps)?;
    let dim = rows_cols(x.shape()).1;
    Ok(map_rows(x, dim, |_, x, out| l2_rows(x, out, dim, eps)))
}

multiversion! {
    /// `out += w · row`.
    fn accumulate(out: &mut [f32], row: &[f32], w: f32) {
        out.iter_mut().zip(row).for_each(|(o, &v)| *o += w * v);
    }

    /// Each `dim`-element row of `x` over `max(‖row‖₂, eps)` into `out`.
    fn l2_rows(x: &[f32], out: &mut [f32], dim: usize, eps: f32) {
        for (x, out) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
            let norm = simd::sum_by(x, |v| v * v).sqrt().max(eps);
            out.iter_mut().zip(x).for_each(|(o, &v)| *o = v / norm);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct MaskedMeanParams {
    groups: u32,
    k: u32,
    c: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct L2Params {
    rows: u32,
    dim: u32,
    eps: f32,
    _pad: u32,
}

pub(crate) fn masked_mean_gpu(b: &GpuBackend, x: &GpuTensor, mask: &GpuTensor) -> Result<GpuTensor> {
    let ((groups, k, c), shape) = check_masked_mean(x.shape(), mask.shape())?;
    let out = b.empty(&shape)?;
    let params = MaskedMeanParams {
        groups: u32_of("groups", groups)?,
        k: u32_of("k", k)?,
        c: u32_of("c", c)?,
        _pad: 0,
    };
    b.launch(&Launch {
        kernel: Kernel::Norm,
        entry: "masked_mean",
        constants: &[],
        bindings: &[x, mask, &out],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: groups * c, per_group: THREADS_PER_GROUP },
    })?;
    Ok(out)
}

pub(crate) fn l2_normalize_gpu(b: &GpuBackend, x: &GpuTensor, eps: f32) -> Result<GpuTensor> {
    check_l2(x.shape(), eps)?;
    let (rows, dim) = rows_cols(x.shape());
    let out = b.empty(x.shape())?;
    let params = L2Params { rows: u32_of("rows", rows)?, dim: u32_of("dim", dim)?, eps, _pad: 0 };
    b.launch(&Launch {
        kernel: Kernel::Norm,
        entry: "l2_normalize",
        constants: &[],
        bindings: &[x, &out],
        params: bytemuck::bytes_of(&params),
        grid: super::norm::row_grid(rows, dim)?,
    })?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

struct MaskedMeanCall;

impl OpCall for MaskedMeanCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.masked_mean(&x[0], &x[1])?])
    }
}

struct L2Call;

impl OpCall for L2Call {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.l2_normalize(&x[0], 1e-12)?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    let mut cases = Vec::new();
    // Sums of up to 77 products in f32, in a different order on each side.
    for (i, &(lead, k, c)) in
        [(&[1usize][..], 9, 384), (&[3][..], 77, 384), (&[2, 3][..], 5, 7)].iter().enumerate()
    {
        let x_shape: Vec<usize> = lead.iter().copied().chain([k, c]).collect();
        let m_shape: Vec<usize> = lead.iter().copied().chain([k]).collect();
        let seed = 4000 + 2 * i as u64;
        let (x, mut mask) = (random(&x_shape, seed, 2.0), random_mask(&m_shape, seed + 1, 0.3));
        // One group with every token masked: it pools to zeros.
        mask.data_mut()[..k].fill(0.0);
        let n = x.numel();
        cases.push(
            OpCase::new("pooling", format!("masked_mean {x_shape:?}"), vec![x, mask], MaskedMeanCall)
                .tolerance(1e-6, 1e-5)
                .memory_bound(n),
        );
    }
    for (i, &(rows, dim)) in [(1, 1), (3, 384), (5, 1000), (2, 7)].iter().enumerate() {
        let mut x = random(&[rows, dim], 4100 + i as u64, 3.0);
        if rows > 2 {
            // A zero row stays zero (its norm is clamped to eps).
            x.data_mut()[dim..2 * dim].fill(0.0);
        }
        cases.push(
            OpCase::new("pooling", format!("l2_normalize {rows}x{dim}"), vec![x], L2Call)
                .tolerance(1e-6, 1e-5)
                .memory_bound(rows * dim),
        );
    }
    cases
}
