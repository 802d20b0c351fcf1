//! Concatenation and split along the last axis ([`Backend::concat`](crate::Backend::concat),
//! [`Backend::split`](crate::Backend::split)). On the CPU a split's pieces are views of the
//! split tensor's storage and a concatenation copies; on the GPU both copy, through
//! `copy_columns` in `shaders/elementwise.wgsl`.

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::{par_build, rows_per_task, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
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

/// `x`'s shape with its last axis `width` wide.
fn with_width(x: &[usize], width: usize) -> Vec<usize> {
    let mut shape = x.to_vec();
    *shape.last_mut().expect("checked") = width;
    shape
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

/// Copies `width` columns of each of `rows` rows from `src` to `dst`.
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
    b.launch(&Launch {
        kernel: Kernel::Elementwise,
        entry: "copy_columns",
        constants: &[],
        bindings: &[src.buffer(), dst.buffer()],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: rows * width, per_group: THREADS_PER_GROUP },
    })
}

pub(crate) fn concat_gpu(b: &GpuBackend, parts: &[&GpuTensor]) -> Result<GpuTensor> {
    let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape()).collect();
    let (shape, widths) = check_concat(&shapes)?;
    let (rows, total) = rows_cols(&shape);
    let out = b.empty(&shape)?;
    let mut offset = 0;
    for (p, &w) in parts.iter().zip(&widths) {
        let from = Columns { row_width: w, offset: 0 };
        copy_columns(b, (p, from), (&out, Columns { row_width: total, offset }), rows, w)?;
        offset += w;
    }
    Ok(out)
}

pub(crate) fn split_gpu(b: &GpuBackend, x: &GpuTensor, widths: &[usize]) -> Result<Vec<GpuTensor>> {
    check_split(x.shape(), widths)?;
    let (rows, total) = rows_cols(x.shape());
    let mut offset = 0;
    let mut outs = Vec::with_capacity(widths.len());
    for &w in widths {
        let out = b.empty(&with_width(x.shape(), w))?;
        let to = Columns { row_width: w, offset: 0 };
        copy_columns(b, (x, Columns { row_width: total, offset }), (&out, to), rows, w)?;
        outs.push(out);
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

pub(crate) fn cases() -> Vec<OpCase> {
    // Pure copies: exact.
    let layouts: [(&[usize], &[usize]); 4] = [
        (&[3], &[1, 2, 3]),
        (&[2, 64, 5], &[16, 16, 3, 3, 10]),
        (&[1], &[385]),
        (&[32, 64, 5], &[128, 128, 128]),
    ];
    let mut cases = Vec::new();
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
