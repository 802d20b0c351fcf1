//! Concatenation and split along the last axis ([`Backend::concat`](crate::Backend::concat),
//! [`Backend::split`](crate::Backend::split)). On both backends a split's pieces are views of
//! the split tensor's storage and a concatenation copies; on the GPU the copies (of the
//! concatenation, and of a view some kernel needs dense) are `copy_columns` in
//! `shaders/elementwise.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, random_mask, OpCall, OpCase, TableBackend};
use crate::backend::cpu::{par_build, rows_per_task, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::backend::{Activation, AttentionAxis};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols, HostTensor};

/// The shape rule of `concat`: the same leading axes. Returns the output shape and the widths.
pub(crate) fn check_concat(parts: &[&[usize]]) -> Result<(Vec<usize>, Vec<usize>)> {
    let op = "concat";
    let Some(first) = parts.first() else {
        return Err(Error::shape(op, "nothing to concatenate"));
    };
    if first.is_empty() {
        return Err(Error::shape(op, "scalars have no feature axis"));
    }
    let lead = &first[..first.len() - 1];
    let mut widths = Vec::with_capacity(parts.len());
    for p in parts {
        if p.len() != first.len() || &p[..p.len() - 1] != lead {
            return Err(Error::shape(op, format!("leading axes differ: {first:?} vs {p:?}")));
        }
        widths.push(p[p.len() - 1]);
    }
    let mut out = lead.to_vec();
    out.push(widths.iter().sum());
    Ok((out, widths))
}

/// The shape rule of `split`: the widths sum to the last axis.
pub(crate) fn check_split(x: &[usize], widths: &[usize]) -> Result<()> {
    let total: usize = widths.iter().sum();
    match x.last() {
        Some(&d) if d == total => Ok(()),
        _ => Err(Error::shape("split", format!("widths {widths:?} must sum to the last axis of {x:?}"))),
    }
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn concat_cpu(parts: &[&CpuTensor]) -> Result<CpuTensor> {
    let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape()).collect();
    let (shape, widths) = check_concat(&shapes)?;
    let total = rows_cols(&shape).1;
    let rows = rows_per_task(total);
    let sources: Vec<_> = parts.iter().map(|p| p.rows()).collect();
    let out = par_build(numel(&shape), total * rows, |task, out| {
        for (i, out) in out.chunks_exact_mut(total).enumerate() {
            let row = task * rows + i;
            let mut col = 0;
            for (p, &w) in sources.iter().zip(&widths) {
                out[col..col + w].copy_from_slice(p.row(row));
                col += w;
            }
        }
    });
    Ok(CpuTensor::new(shape, out))
}

/// The pieces are views of `x`'s storage ([`CpuTensor`]): nothing is copied until an op that
/// reads its operand row-major asks for one's elements.
pub(crate) fn split_cpu(x: &CpuTensor, widths: &[usize]) -> Result<Vec<CpuTensor>> {
    check_split(x.shape(), widths)?;
    if let [_] = widths {
        return Ok(vec![x.clone()]);
    }
    let mut offset = 0;
    let mut outs = Vec::with_capacity(widths.len());
    for &w in widths {
        outs.push(x.columns(offset, w));
        offset += w;
    }
    Ok(outs)
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CopyParams {
    rows: u32,
    width: u32,
    src_width: u32,
    src_offset: u32,
    dst_width: u32,
    dst_offset: u32,
    _pad: [u32; 2],
}

/// Where a block of columns is copied from and to: `width` columns starting at `offset` of
/// rows `row_width` wide.
#[derive(Clone, Copy)]
struct Columns {
    row_width: usize,
    offset: usize,
}

/// Copies `width` columns of each of `rows` rows from `src` (a view read where it lies) to
/// `dst`.
fn copy_columns(
    b: &GpuBackend,
    (src, from): (&GpuTensor, Columns),
    (dst, to): (&GpuTensor, Columns),
    rows: usize,
    width: usize,
) -> Result<()> {
    let params = CopyParams {
        rows: u32_of("rows", rows)?,
        width: u32_of("width", width)?,
        src_width: u32_of("width", from.row_width)?,
        src_offset: u32_of("offset", from.offset)?,
        dst_width: u32_of("width", to.row_width)?,
        dst_offset: u32_of("offset", to.offset)?,
        _pad: [0; 2],
    };
    u32_of("tensor size", rows * width)?;
    b.launch_reading_views(
        &Launch {
            kernel: Kernel::Elementwise,
            entry: "copy_columns",
            constants: &[],
            bindings: &[src, dst],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Threads { threads: rows * width, per_group: THREADS_PER_GROUP },
        },
        &[0],
    )
}

/// Where `t`'s rows lie, as the source of a copy.
fn source(t: &GpuTensor) -> Columns {
    let rows = t.row_layout();
    Columns { row_width: rows.stride, offset: rows.offset }
}

/// A view's elements row-major in a new tensor ([`GpuBackend::contiguous`]).
pub(crate) fn dense_copy(b: &GpuBackend, t: &GpuTensor) -> Result<GpuTensor> {
    if t.is_half() {
        return Err(Error::invalid("split", "an f16 weight (Backend::upload_weight) cannot be split"));
    }
    let (rows, width) = rows_cols(t.shape());
    let out = b.empty(t.shape())?;
    copy_columns(b, (t, source(t)), (&out, Columns { row_width: width, offset: 0 }), rows, width)?;
    Ok(out)
}

pub(crate) fn concat_gpu(b: &GpuBackend, parts: &[&GpuTensor]) -> Result<GpuTensor> {
    let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape()).collect();
    let (shape, widths) = check_concat(&shapes)?;
    let (rows, total) = rows_cols(&shape);
    let out = b.empty(&shape)?;
    let mut offset = 0;
    for (p, &w) in parts.iter().zip(&widths) {
        copy_columns(b, (p, source(p)), (&out, Columns { row_width: total, offset }), rows, w)?;
        offset += w;
    }
    Ok(out)
}

/// The pieces are views of `x`'s storage ([`GpuTensor`]): nothing is recorded until a kernel
/// that cannot read a view needs one dense.
pub(crate) fn split_gpu(x: &GpuTensor, widths: &[usize]) -> Result<Vec<GpuTensor>> {
    check_split(x.shape(), widths)?;
    if let [_] = widths {
        return Ok(vec![x.clone()]);
    }
    let mut offset = 0;
    let mut outs = Vec::with_capacity(widths.len());
    for &w in widths {
        outs.push(x.columns(offset, w));
        offset += w;
    }
    Ok(outs)
}

// ---------------------------------------------------------------------------------------------
// Cases

/// Joins the inputs, then splits the result into the given widths; returns the pieces and the
/// joined tensor.
struct ConcatSplitCall(Vec<usize>);

impl OpCall for ConcatSplitCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let refs: Vec<&B::Tensor> = x.iter().collect();
        let joined = b.concat(&refs)?;
        let mut outs = b.split(&joined, &self.0)?;
        outs.push(joined);
        Ok(outs)
    }
}

/// The ops that read a split's pieces where they lie, each given views: `x[0]` is split into
/// equal pieces (`split` of them) and the op reads some of them.
#[derive(Clone, Copy)]
enum ViewCall {
    /// `linear(piece 1, x[1], x[2])`.
    Linear,
    /// `attention(pieces 0, 1, 2)` with the mask `x[1]`.
    Attention { heads: usize, axis: AttentionAxis },
    /// `layer_norm_modulate(x[1], piece 0, piece 2)`.
    LayerNormModulate,
    /// `modulate(x[1], piece 2, piece 1)`.
    Modulate,
    /// `gated_residual(x[1], piece 1, x[2])`.
    GatedResidual,
    /// Ops that cannot read a view (they get its dense copy): `silu(piece 1)`, `piece 0`
    /// reshaped to another last axis, the concatenation of pieces 2 and 0, and `piece 1`
    /// itself (read back).
    Dense,
}

struct ViewCase {
    pieces: usize,
    op: ViewCall,
}

impl OpCall for ViewCase {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        let width = b.shape(&x[0]).last().copied().unwrap_or(0) / self.pieces;
        let p = b.split(&x[0], &vec![width; self.pieces])?;
        Ok(match self.op {
            ViewCall::Linear => vec![b.linear(&p[1], &x[1], Some(&x[2]), Activation::None)?],
            ViewCall::Attention { heads, axis } => {
                vec![b.attention(&p[0], &p[1], &p[2], heads, axis, Some(&x[1]))?]
            }
            ViewCall::LayerNormModulate => vec![b.layer_norm_modulate(&x[1], &p[0], &p[2], 1e-6)?],
            ViewCall::Modulate => vec![b.modulate(&x[1], &p[2], &p[1])?],
            ViewCall::GatedResidual => vec![b.gated_residual(&x[1], &p[1], &x[2])?],
            ViewCall::Dense => {
                let n = numel(b.shape(&p[0]));
                vec![b.silu(&p[1])?, b.reshape(&p[0], &[n / 2, 2])?, b.concat(&[&p[2], &p[0]])?, p[1].clone()]
            }
        })
    }
}

/// The view cases: every op that reads a view in place, on pieces whose rows are strided.
fn view_cases() -> Vec<OpCase> {
    let grid = [2, 9, 5, 24];
    let d = grid[3];
    let qkv = random(&[2, 9, 5, 3 * d], 5100, 1.0);
    let mask = random_mask(&[2, 9, 5], 5101, 0.3);
    let mut cases = vec![OpCase::new(
        "layout",
        "linear of a view [37, 3x40] -> 24",
        vec![random(&[37, 120], 5102, 1.0), random(&[24, 40], 5103, 0.3), random(&[24], 5104, 0.3)],
        ViewCase { pieces: 3, op: ViewCall::Linear },
    )
    .tolerance(2e-5, 1e-5)];
    for axis in [AttentionAxis::Slot, AttentionAxis::Temporal] {
        cases.push(
            OpCase::new(
                "layout",
                format!("attention of views {grid:?} {axis:?} h4"),
                vec![qkv.clone(), mask.clone()],
                ViewCase { pieces: 3, op: ViewCall::Attention { heads: 4, axis } },
            )
            .tolerance(2e-5, 1e-5),
        );
    }
    let x = random(&grid, 5105, 1.5);
    let modulation = random(&[2, 9, 3 * d], 5106, 1.0);
    let calls = [
        ("layer_norm_modulate", ViewCall::LayerNormModulate),
        ("modulate", ViewCall::Modulate),
        ("gated_residual", ViewCall::GatedResidual),
    ];
    for (name, op) in calls {
        cases.push(
            OpCase::new(
                "layout",
                format!("{name} by views {grid:?}"),
                vec![modulation.clone(), x.clone(), random(&grid, 5107, 1.0)],
                ViewCase { pieces: 3, op },
            )
            .tolerance(1e-5, 1e-5),
        );
    }
    cases.push(
        OpCase::new(
            "layout",
            "dense copies of views [3, 7, 3x6]",
            vec![random(&[3, 7, 18], 5108, 2.0)],
            ViewCase { pieces: 3, op: ViewCall::Dense },
        )
        .tolerance(1e-6, 1e-6),
    );
    cases
}

pub(crate) fn cases() -> Vec<OpCase> {
    let mut cases = view_cases();
    // Pure copies: exact.
    let layouts: [(&[usize], &[usize]); 4] = [
        (&[3], &[1, 2, 3]),
        (&[2, 64, 5], &[16, 16, 3, 3, 10]),
        (&[1], &[385]),
        (&[32, 64, 5], &[128, 128, 128]),
    ];
    for (i, (lead, widths)) in layouts.iter().enumerate() {
        let parts: Vec<HostTensor> = widths
            .iter()
            .enumerate()
            .map(|(j, &w)| random(&[lead, &[w][..]].concat(), 5000 + (i * 10 + j) as u64, 1.0))
            .collect();
        // Split into different widths than were joined, to cross part boundaries.
        let total: usize = widths.iter().sum();
        let resplit = vec![total / 3, total - total / 3];
        let n = numel(lead) * total;
        let case = OpCase::new(
            "layout",
            format!("concat/split {lead:?} {widths:?}"),
            parts,
            ConcatSplitCall(resplit),
        )
        .memory_bound(2 * n);
        cases.push(if n > 1 << 20 { case.bench() } else { case });
    }
    cases
}
