//! adaLN modulation `x·(1+scale)+shift` and the gated residual `x + gate·y` of adaLN-Zero
//! ([`Backend::modulate`](crate::Backend::modulate),
//! [`Backend::gated_residual`](crate::Backend::gated_residual)), where one modulation row
//! applies to a group of trailing token axes. Kernels: `modulate` and `gated_residual` in
//! `shaders/elementwise.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::check_same;
use crate::backend::cpu::simd::multiversion;
use crate::backend::cpu::{map_rows, CpuTensor, Rows};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::error::{Error, Result};
use crate::tensor::numel;

/// Validated grouping of a modulation: each modulation row of `dim` applies to `rows_per_group`
/// consecutive rows of `x`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GroupDims {
    pub rows_per_group: usize,
    pub dim: usize,
}

/// The shape rule of a modulation `m` of `x`: `m` is a leading prefix of `x`'s axes followed
/// by its last axis.
pub(crate) fn check_grouped(op: &'static str, x: &[usize], m: &[usize]) -> Result<GroupDims> {
    let bad = || {
        Error::shape(
            op,
            format!("modulation shape {m:?} must be a leading prefix of {x:?} followed by its last axis"),
        )
    };
    let (Some(&dim), Some(&mdim)) = (x.last(), m.last()) else {
        return Err(bad());
    };
    if mdim != dim || m.len() > x.len() || m[..m.len() - 1] != x[..m.len() - 1] {
        return Err(bad());
    }
    let groups = numel(&m[..m.len() - 1]);
    let rows = numel(&x[..x.len() - 1]);
    Ok(GroupDims { rows_per_group: if groups == 0 { 0 } else { rows / groups }, dim })
}

/// The modulation row (see [`GroupDims`]) that applies to row `row` of `x` (`m` may be a
/// view, a piece of the adaLN projection's split).
#[inline(always)]
pub(super) fn modulation_row<'a>(m: &Rows<'a>, g: GroupDims, row: usize) -> &'a [f32] {
    m.row(row.checked_div(g.rows_per_group).unwrap_or(0))
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn modulate_cpu(x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
    let g = check_grouped("modulate", x.shape(), shift.shape())?;
    check_same("modulate", shift.shape(), scale.shape())?;
    Ok(map_rows(x, g.dim, |first_row, x, out| {
        modulate_rows(x, out, first_row, g, shift.rows(), scale.rows())
    }))
}

pub(crate) fn gated_residual_cpu(x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
    let g = check_grouped("gated_residual", x.shape(), gate.shape())?;
    check_same("gated_residual", x.shape(), y.shape())?;
    Ok(map_rows(x, g.dim, |first_row, x, out| {
        let y = &y.data()[first_row * g.dim..][..x.len()];
        gated_residual_rows(x, y, out, first_row, g, gate.rows())
    }))
}

multiversion! {
    /// `x·(1 + scale) + shift` row by row, with the modulation rows of each row's group;
    /// `first_row` is the row number of `x`'s first row.
    fn modulate_rows(x: &[f32], out: &mut [f32], first_row: usize, g: GroupDims, shift: Rows<'_>, scale: Rows<'_>) {
        for (i, (x, out)) in x.chunks_exact(g.dim).zip(out.chunks_exact_mut(g.dim)).enumerate() {
            let (shift, scale) = (modulation_row(&shift, g, first_row + i), modulation_row(&scale, g, first_row + i));
            for (((o, &x), &sh), &sc) in out.iter_mut().zip(x).zip(shift).zip(scale) {
                *o = x * (1.0 + sc) + sh;
            }
        }
    }

    /// `x + gate·y` row by row, with the gate row of each row's group.
    fn gated_residual_rows(x: &[f32], y: &[f32], out: &mut [f32], first_row: usize, g: GroupDims, gate: Rows<'_>) {
        let rows = x.chunks_exact(g.dim).zip(y.chunks_exact(g.dim)).zip(out.chunks_exact_mut(g.dim));
        for (i, ((x, y), out)) in rows.enumerate() {
            let gate = modulation_row(&gate, g, first_row + i);
            for (((o, &x), &y), &gt) in out.iter_mut().zip(x).zip(y).zip(gate) {
                *o = x + gt * y;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GroupParams {
    n: u32,
    dim: u32,
    rows_per_group: u32,
    _pad: u32,
    /// Where `a0`'s and `a1`'s modulation rows lie (views of the adaLN product's columns are
    /// read in place); `[0, 0]` for an operand shaped as `x`, read densely.
    a0_rows: [u32; 2],
    a1_rows: [u32; 2],
}

/// One thread per element of `x`, with the two operands `a`, `b` bound after it; `a1_grouped`
/// says whether `a1` is a modulation (one row per group, read where its rows lie) or shaped as
/// `x` (read densely).
fn grouped_gpu(
    b: &GpuBackend,
    entry: &'static str,
    x: &GpuTensor,
    g: GroupDims,
    a0: &GpuTensor,
    (a1, a1_grouped): (&GpuTensor, bool),
) -> Result<GpuTensor> {
    let out = b.empty(x.shape())?;
    let n = numel(x.shape());
    let params = GroupParams {
        n: u32_of("tensor size", n)?,
        dim: u32_of("dim", g.dim)?,
        rows_per_group: u32_of("rows", g.rows_per_group)?,
        _pad: 0,
        a0_rows: a0.row_params()?,
        a1_rows: if a1_grouped { a1.row_params()? } else { [0, 0] },
    };
    let strided: &[usize] = if a1_grouped { &[1, 2] } else { &[1] };
    b.launch_reading_views(
        &Launch {
            kernel: Kernel::Elementwise,
            entry,
            constants: &[],
            bindings: &[x, a0, a1, &out],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
        },
        strided,
    )?;
    Ok(out)
}

pub(crate) fn modulate_gpu(
    b: &GpuBackend,
    x: &GpuTensor,
    shift: &GpuTensor,
    scale: &GpuTensor,
) -> Result<GpuTensor> {
    let g = check_grouped("modulate", x.shape(), shift.shape())?;
    check_same("modulate", shift.shape(), scale.shape())?;
    grouped_gpu(b, "modulate", x, g, shift, (scale, true))
}

pub(crate) fn gated_residual_gpu(
    b: &GpuBackend,
    x: &GpuTensor,
    gate: &GpuTensor,
    y: &GpuTensor,
) -> Result<GpuTensor> {
    let g = check_grouped("gated_residual", x.shape(), gate.shape())?;
    check_same("gated_residual", x.shape(), y.shape())?;
    grouped_gpu(b, "gated_residual", x, g, gate, (y, false))
}

// ---------------------------------------------------------------------------------------------
// Cases

struct ModulateCall;

impl OpCall for ModulateCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.modulate(&x[0], &x[1], &x[2])?])
    }
}

struct GatedResidualCall;

impl OpCall for GatedResidualCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.gated_residual(&x[0], &x[1], &x[2])?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    // Elementwise multiply-adds of O(1) values: agreement to float rounding.
    let shapes: [(&[usize], &[usize]); 5] = [
        (&[2, 6, 5, 16], &[2, 6, 16]), // per-frame condition, broadcast over slots
        (&[2, 6, 5, 16], &[2, 16]),    // global condition, broadcast over frames and slots
        (&[3, 7, 33], &[3, 7, 33]),    // one row per row
        (&[1, 64, 5, 130], &[1, 64, 130]),
        (&[32, 64, 5, 128], &[32, 64, 128]), // the DualFormer grid at batch 32
    ];
    let mut cases = Vec::new();
    for (i, (xs, ms)) in shapes.iter().enumerate() {
        let seed = 1000 + i as u64 * 10;
        let x = random(xs, seed, 1.5);
        let (shift, scale, y) =
            (random(ms, seed + 1, 1.0), random(ms, seed + 2, 1.0), random(xs, seed + 3, 1.0));
        let n = x.numel();
        let big = n > 1 << 20;
        let modulate = OpCase::new(
            "modulation",
            format!("modulate {xs:?} by {ms:?}"),
            vec![x.clone(), shift.clone(), scale],
            ModulateCall,
        )
        .tolerance(1e-5, 1e-5)
        .memory_bound(n);
        let gated = OpCase::new(
            "modulation",
            format!("gated_residual {xs:?} by {ms:?}"),
            vec![x, shift, y],
            GatedResidualCall,
        )
        .tolerance(1e-5, 1e-5)
        .memory_bound(n);
        if big {
            cases.extend([modulate.bench(), gated.bench()]);
        } else {
            cases.extend([modulate, gated]);
        }
    }
    cases
}
