//! Row-wise normalisations: layer norm with optional affine parameters, layer norm fused with
//! adaLN modulation, and softmax ([`Backend::layer_norm`](crate::Backend::layer_norm),
//! [`Backend::layer_norm_modulate`](crate::Backend::layer_norm_modulate),
//! [`Backend::softmax`](crate::Backend::softmax)). Kernel: `shaders/norm.wgsl`, one workgroup
//! of 128 threads per row.

use bytemuck::{Pod, Zeroable};

use super::modulation::{check_grouped, modulation_row, GroupDims};
use super::unary::exp;
use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::check_same;
use crate::backend::cpu::simd::{self, multiversion};
use crate::backend::cpu::{map_rows, CpuTensor, Rows};
use crate::backend::gpu::{grid_1d, u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch};
use crate::error::{Error, Result};
use crate::tensor::rows_cols;

/// The shape rule of a row op with an optional per-feature parameter `p: [dim]`.
pub(crate) fn check_affine(op: &'static str, x: &[usize], p: Option<&[usize]>) -> Result<()> {
    if x.is_empty() {
        return Err(Error::shape(op, "input is a scalar; it needs a feature axis"));
    }
    if let Some(p) = p {
        if p != [x[x.len() - 1]] {
            return Err(Error::shape(
                op,
                format!("affine parameter must be [{}], got {p:?}", x[x.len() - 1]),
            ));
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn layer_norm_cpu(
    x: &CpuTensor,
    gamma: Option<&CpuTensor>,
    beta: Option<&CpuTensor>,
    eps: f32,
) -> Result<CpuTensor> {
    check_affine("layer_norm", x.shape(), gamma.map(|g| g.shape()))?;
    check_affine("layer_norm", x.shape(), beta.map(|b| b.shape()))?;
    let dim = rows_cols(x.shape()).1;
    let (gamma, beta) = (gamma.map(|g| g.data()), beta.map(|b| b.data()));
    Ok(map_rows(x, dim, |_, x, out| layer_norm_rows(x, out, dim, gamma, beta, eps)))
}

pub(crate) fn layer_norm_modulate_cpu(
    x: &CpuTensor,
    shift: &CpuTensor,
    scale: &CpuTensor,
    eps: f32,
) -> Result<CpuTensor> {
    let g = check_grouped("layer_norm_modulate", x.shape(), shift.shape())?;
    check_same("layer_norm_modulate", shift.shape(), scale.shape())?;
    Ok(map_rows(x, g.dim, |first_row, x, out| {
        layer_norm_modulate_rows(x, out, first_row, g, shift.rows(), scale.rows(), eps)
    }))
}

pub(crate) fn softmax_cpu(x: &CpuTensor) -> Result<CpuTensor> {
    check_affine("softmax", x.shape(), None)?;
    let dim = rows_cols(x.shape()).1;
    Ok(map_rows(x, dim, |_, x, out| softmax_rows(x, out, dim)))
}

/// Mean and `1/sqrt(var + eps)` of a row, both passes in `f32`: the variance sums squared
/// deviations from the mean, which does not cancel the way `Σx² − n·mean²` would.
#[inline(always)]
fn normalisation(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = simd::sum(row) / n;
    let var = simd::sum_by(row, |x| (x - mean) * (x - mean)) / n;
    (mean, 1.0 / (var + eps).sqrt())
}

multiversion! {
    /// Layer norm of each `dim`-element row of `x` into `out`, with optional affine parameters.
    fn layer_norm_rows(
        x: &[f32],
        out: &mut [f32],
        dim: usize,
        gamma: Option<&[f32]>,
        beta: Option<&[f32]>,
        eps: f32,
    ) {
        for (x, out) in x.chunks_exact(dim).zip(out.chunks_exact_mut(dim)) {
            let (mean, inv_std) = normalisation(x, eps);
            out.iter_mut().zip(x).for_each(|(o, &x)| *o = (x - mean) * inv_std);
            if let Some(gamma) = gamma {
                out.iter_mut().zip(gamma).for_each(|(o, g)| *o *= g);
            }
            if let Some(beta) = beta {
                out.iter_mut().zip(beta).for_each(|(o, b)| *o += b);
            }
        }
    }

    /// Layer norm of each row of `x` into `out`, then `·(1 + scale) + shift` with the modulation
    /// rows of its group; `first_row` is the row number of `x`'s first row.
    fn layer_norm_modulate_rows(
        x: &[f32],
        out: &mut [f32],
        first_row: usize,
        g: GroupDims,
        shift: Rows<'_>,
        scale: Rows<'_>,
        eps: f32,
    ) {
        for (i, (x, out)) in x.chunks_exact(g.dim).zip(out.chunks_exact_mut(g.dim)).enumerate() {
            let (mean, inv_std) = normalisation(x, eps);
            let (shift, scale) = (modulation_row(&shift, g, first_row + i), modulation_row(&scale, g, first_row + i));
            for (((o, &x), &sh), &sc) in out.iter_mut().zip(x).zip(shift).zip(scale) {
                *o = (x - mean) * inv_std * (1.0 + sc) + sh;
            }
        }
    }

    /// Softmax of each `dim`-element row of `x` into `out`.
    fn softmax_rows(x: &[f32], out: &mut [f32], dim: usize) {
        out.copy_from_slice(x);
        out.chunks_exact_mut(dim).for_each(softmax_in_place);
    }
}

/// Softmax of `row`, in place (also the attention's weights).
#[inline(always)]
pub(super) fn softmax_in_place(row: &mut [f32]) {
    let max = simd::max(row);
    row.iter_mut().for_each(|s| *s = exp(*s - max));
    let denom = simd::sum(row);
    row.iter_mut().for_each(|s| *s /= denom);
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NormParams {
    rows: u32,
    dim: u32,
    rows_per_group: u32,
    eps: f32,
    /// Where `p0`'s and `p1`'s rows lie (views of the adaLN product's columns are read in place).
    p0_rows: [u32; 2],
    p1_rows: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RowsParams {
    rows: u32,
    dim: u32,
    _pad: [u32; 2],
}

/// One workgroup per row, folded onto two axes; none for empty rows.
pub(super) fn row_grid(rows: usize, dim: usize) -> Result<Grid> {
    let groups = if dim == 0 { [0, 0, 0] } else { grid_1d(rows, 1)? };
    Ok(Grid::Groups { groups, per_group: None })
}

/// The `layer_norm` entry: `MODE` 0 is the affine layer norm (`p0` gamma, `p1` beta), 1 the
/// modulated one (`p0` shift, `p1` scale, one row per `rows_per_group` rows).
fn norm_gpu(
    b: &GpuBackend,
    x: &GpuTensor,
    p0: Option<&GpuTensor>,
    p1: Option<&GpuTensor>,
    rows_per_group: usize,
    eps: f32,
    constants: &[(&'static str, u32)],
) -> Result<GpuTensor> {
    let (rows, dim) = rows_cols(x.shape());
    let out = b.empty(x.shape())?;
    let params = NormParams {
        rows: u32_of("rows", rows)?,
        dim: u32_of("dim", dim)?,
        rows_per_group: u32_of("rows", rows_per_group)?,
        eps,
        p0_rows: p0.map_or(Ok([0, 0]), |t| t.row_params())?,
        p1_rows: p1.map_or(Ok([0, 0]), |t| t.row_params())?,
    };
    let unused = b.unused_binding();
    b.launch_reading_views(
        &Launch {
            kernel: Kernel::Norm,
            entry: "layer_norm",
            constants,
            bindings: &[x, p0.unwrap_or(unused), p1.unwrap_or(unused), &out],
            params: bytemuck::bytes_of(&params),
            grid: row_grid(rows, dim)?,
        },
        &[1, 2],
    )?;
    Ok(out)
}

pub(crate) fn layer_norm_gpu(
    b: &GpuBackend,
    x: &GpuTensor,
    gamma: Option<&GpuTensor>,
    beta: Option<&GpuTensor>,
    eps: f32,
) -> Result<GpuTensor> {
    check_affine("layer_norm", x.shape(), gamma.map(|g| g.shape()))?;
    check_affine("layer_norm", x.shape(), beta.map(|b| b.shape()))?;
    let constants =
        [("MODE", 0), ("HAS_GAMMA", u32::from(gamma.is_some())), ("HAS_BETA", u32::from(beta.is_some()))];
    norm_gpu(b, x, gamma, beta, 1, eps, &constants)
}

pub(crate) fn layer_norm_modulate_gpu(
    b: &GpuBackend,
    x: &GpuTensor,
    shift: &GpuTensor,
    scale: &GpuTensor,
    eps: f32,
) -> Result<GpuTensor> {
    let g = check_grouped("layer_norm_modulate", x.shape(), shift.shape())?;
    check_same("layer_norm_modulate", shift.shape(), scale.shape())?;
    norm_gpu(b, x, Some(shift), Some(scale), g.rows_per_group, eps, &[("MODE", 1)])
}

pub(crate) fn softmax_gpu(b: &GpuBackend, x: &GpuTensor) -> Result<GpuTensor> {
    check_affine("softmax", x.shape(), None)?;
    let (rows, dim) = rows_cols(x.shape());
    let out = b.empty(x.shape())?;
    let params = RowsParams { rows: u32_of("rows", rows)?, dim: u32_of("dim", dim)?, _pad: [0; 2] };
    b.launch(&Launch {
        kernel: Kernel::Norm,
        entry: "softmax",
        constants: &[],
        bindings: &[x, &out],
        params: bytemuck::bytes_of(&params),
        grid: row_grid(rows, dim)?,
    })?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

struct LayerNormCall {
    affine: (bool, bool),
}

impl OpCall for LayerNormCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let gamma = self.affine.0.then(|| &x[1]);
        let beta = self.affine.1.then(|| &x[2]);
        Ok(vec![b.layer_norm(&x[0], gamma, beta, 1e-5)?])
    }
}

struct LayerNormModulateCall;

impl OpCall for LayerNormModulateCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.layer_norm_modulate(&x[0], &x[1], &x[2], 1e-6)?])
    }
}

struct SoftmaxCall;

impl OpCall for SoftmaxCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.softmax(&x[0])?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    let mut cases = Vec::new();
    // Both accumulate moments in f32, the CPU in two passes of lane-parallel sums, the GPU in
    // tree reductions: outputs are O(1) and agree to ~1e-6; 1e-5 leaves room for dim up to 1000
    // and an offset mean.
    for (i, &(rows, dim)) in [(1, 1), (3, 7), (10, 128), (33, 129), (5, 384), (2, 1000)].iter().enumerate() {
        let mut x = random(&[rows, dim], i as u64, 2.0);
        x.data_mut().iter_mut().for_each(|v| *v += 3.0);
        let g = random(&[dim], 50 + i as u64, 1.0);
        let b = random(&[dim], 60 + i as u64, 1.0);
        for affine in [(false, false), (true, false), (true, true), (false, true)] {
            let name = format!("layer_norm {rows}x{dim} {affine:?}");
            let inputs = vec![x.clone(), g.clone(), b.clone()];
            cases.push(
                OpCase::new("norm", name, inputs, LayerNormCall { affine })
                    .tolerance(1e-5, 1e-5)
                    .memory_bound(rows * dim),
            );
        }
    }
    // The fused adaLN norm, per-frame and global conditions (see modulation's cases).
    for (i, (x, m)) in [
        (&[2usize, 6, 5, 16][..], &[2usize, 6, 16][..]),
        (&[2, 6, 5, 16], &[2, 16]),
        (&[1, 64, 5, 130], &[1, 64, 130]),
    ]
    .into_iter()
    .enumerate()
    {
        let seed = 70 + 3 * i as u64;
        let inputs = vec![random(x, seed, 2.0), random(m, seed + 1, 0.5), random(m, seed + 2, 0.5)];
        let n = inputs[0].numel();
        cases.push(
            OpCase::new("norm", format!("layer_norm_modulate {x:?} by {m:?}"), inputs, LayerNormModulateCall)
                .tolerance(1e-5, 1e-5)
                .memory_bound(n),
        );
    }
    // exp evaluated in f32 on both sides (the CPU's polynomial, the device's own), each an ulp
    // or two off: 1e-6 absolute plus 1e-5 relative.
    for (i, shape) in super::unary::PARITY_SHAPES.iter().enumerate() {
        let x = random(shape, 3000 + i as u64, 6.0);
        let n = x.numel();
        cases.push(
            OpCase::new("norm", format!("softmax {shape:?}"), vec![x], SoftmaxCall)
                .tolerance(1e-6, 1e-5)
                .memory_bound(n),
        );
    }
    cases.push(
        OpCase::new(
            "norm",
            "layer_norm 10240x128",
            vec![random(&[10240, 128], 3, 2.0)],
            LayerNormCall { affine: (false, false) },
        )
        .tolerance(1e-5, 1e-5)
        .memory_bound(10240 * 128)
        .bench(),
    );
    cases
}
