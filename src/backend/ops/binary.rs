//! Elementwise `a op b` with NumPy broadcasting ([`Backend::binary`](crate::Backend::binary)).
//! Kernel: `binary` in `shaders/elementwise.wgsl` (`OP` selects the operation).
//!
//! Adding an operation: a variant of [`BinaryOp`] with its arm in `binary_row` and its code, and
//! its branch in the shader; the op table tests and benchmarks it ([`BinaryOp::ALL`]).

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::simd::multiversion;
use crate::backend::cpu::{par_build, rows_per_task, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::error::{Error, Result};
use crate::tensor::numel;

/// Elementwise binary op with NumPy broadcasting (see [`broadcast_shapes`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BinaryOp {
    Add,
    Sub,
    Mul,
}

impl BinaryOp {
    /// Every operation (the op table tests each).
    pub const ALL: [BinaryOp; 3] = [BinaryOp::Add, BinaryOp::Sub, BinaryOp::Mul];

    /// The `OP` code of `binary` in `shaders/elementwise.wgsl`.
    fn code(self) -> u32 {
        match self {
            BinaryOp::Add => 0,
            BinaryOp::Sub => 1,
            BinaryOp::Mul => 2,
        }
    }
}

/// NumPy broadcasting of two shapes (aligned at the last axis; an axis of 1 stretches).
pub fn broadcast_shapes(a: &[usize], b: &[usize]) -> Result<Vec<usize>> {
    let rank = a.len().max(b.len());
    let mut out = vec![0; rank];
    for i in 0..rank {
        let da = if i < rank - a.len() { 1 } else { a[i - (rank - a.len())] };
        let db = if i < rank - b.len() { 1 } else { b[i - (rank - b.len())] };
        out[i] = match (da, db) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => {
                return Err(Error::shape(
                    "broadcast",
                    format!("shapes {a:?} and {b:?} do not broadcast (axis {i}: {da} vs {db})"),
                ))
            }
        };
    }
    Ok(out)
}

/// Row-major strides of `shape` seen as an operand broadcast to `out` (0 on stretched axes).
pub(crate) fn broadcast_strides(shape: &[usize], out: &[usize]) -> Vec<usize> {
    let pad = out.len() - shape.len();
    let mut strides = vec![0; out.len()];
    let mut acc = 1;
    for i in (0..shape.len()).rev() {
        strides[pad + i] = if shape[i] == 1 { 0 } else { acc };
        acc *= shape[i];
    }
    strides
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn binary_cpu(op: BinaryOp, a: &CpuTensor, b: &CpuTensor) -> Result<CpuTensor> {
    let shape = broadcast_shapes(a.shape(), b.shape())?;
    let (sa, sb) = (broadcast_strides(a.shape(), &shape), broadcast_strides(b.shape(), &shape));
    // Row by row along the last axis: the index arithmetic runs once per row, and a row is one
    // vectorised loop in which each operand either advances or repeats one element.
    let (lead, width) = match shape.split_last() {
        Some((&width, lead)) => (lead, width),
        None => (&[][..], 1),
    };
    let (step_a, step_b) = (sa.last().copied().unwrap_or(0), sb.last().copied().unwrap_or(0));
    let rows_per_task = rows_per_task(width);
    let (ad, bd) = (a.data(), b.data());
    let out = par_build(numel(&shape), width * rows_per_task, |task, out| {
        for (i, out) in out.chunks_exact_mut(width).enumerate() {
            let (mut rem, mut ia, mut ib) = (task * rows_per_task + i, 0, 0);
            for ax in (0..lead.len()).rev() {
                let idx = rem % lead[ax];
                rem /= lead[ax];
                ia += idx * sa[ax];
                ib += idx * sb[ax];
            }
            binary_row(op, &ad[ia..], step_a, &bd[ib..], step_b, out);
        }
    });
    Ok(CpuTensor::new(shape, out))
}

multiversion! {
    /// `out[j] = a[j·step_a] op b[j·step_b]`, where a step of 0 repeats an operand's first element
    /// along the row (broadcasting) and a step of 1 walks its row.
    fn binary_row(op: BinaryOp, a: &[f32], step_a: usize, b: &[f32], step_b: usize, out: &mut [f32]) {
        match op {
            BinaryOp::Add => combine_row(a, step_a, b, step_b, out, |x, y| x + y),
            BinaryOp::Sub => combine_row(a, step_a, b, step_b, out, |x, y| x - y),
            BinaryOp::Mul => combine_row(a, step_a, b, step_b, out, |x, y| x * y),
        }
    }
}

/// [`binary_row`] for one operation `f`.
#[inline(always)]
fn combine_row(
    a: &[f32],
    step_a: usize,
    b: &[f32],
    step_b: usize,
    out: &mut [f32],
    f: impl Fn(f32, f32) -> f32,
) {
    match (step_a, step_b) {
        (0, 0) => out.fill(f(a[0], b[0])),
        (0, _) => out.iter_mut().zip(b).for_each(|(o, &y)| *o = f(a[0], y)),
        (_, 0) => out.iter_mut().zip(a).for_each(|(o, &x)| *o = f(x, b[0])),
        _ => out.iter_mut().zip(a).zip(b).for_each(|((o, &x), &y)| *o = f(x, y)),
    }
}

// ---------------------------------------------------------------------------------------------
// GPU

/// Largest rank the broadcasting kernel takes (`BinaryParams` in the shader).
const MAX_BROADCAST_RANK: usize = 8;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BinaryParams {
    n: u32,
    rank: u32,
    _pad: [u32; 2],
    shape: [u32; MAX_BROADCAST_RANK],
    a_strides: [u32; MAX_BROADCAST_RANK],
    b_strides: [u32; MAX_BROADCAST_RANK],
}

pub(crate) fn binary_gpu(g: &GpuBackend, op: BinaryOp, a: &GpuTensor, b: &GpuTensor) -> Result<GpuTensor> {
    let shape = broadcast_shapes(a.shape(), b.shape())?;
    if shape.len() > MAX_BROADCAST_RANK {
        return Err(Error::shape("binary", format!("rank {} exceeds {MAX_BROADCAST_RANK}", shape.len())));
    }
    let n = numel(&shape);
    let mut params = BinaryParams {
        n: u32_of("tensor size", n)?,
        rank: shape.len() as u32,
        _pad: [0; 2],
        shape: [1; MAX_BROADCAST_RANK],
        a_strides: [0; MAX_BROADCAST_RANK],
        b_strides: [0; MAX_BROADCAST_RANK],
    };
    for (i, ((&s, sa), sb)) in shape
        .iter()
        .zip(broadcast_strides(a.shape(), &shape))
        .zip(broadcast_strides(b.shape(), &shape))
        .enumerate()
    {
        params.shape[i] = s as u32;
        params.a_strides[i] = sa as u32;
        params.b_strides[i] = sb as u32;
    }
    let out = g.empty(&shape)?;
    g.launch(&Launch {
        kernel: Kernel::Elementwise,
        entry: "binary",
        constants: &[("OP", op.code())],
        bindings: &[a, b, &out],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
    })?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

struct BinaryCall(BinaryOp);

impl OpCall for BinaryCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.binary(self.0, &x[0], &x[1])?])
    }
}

pub(crate) fn cases() -> Vec<OpCase> {
    // One rounding per element: exact agreement.
    let pairs: [(&[usize], &[usize]); 7] = [
        (&[4], &[4]),
        (&[2, 3, 5, 7], &[7]),
        (&[2, 3, 5, 7], &[3, 1, 7]),
        (&[2, 1, 5, 1], &[1, 6, 1, 4]),
        (&[64, 1, 128], &[5, 128]),
        (&[1], &[3, 300]),
        (&[32, 64, 5, 128], &[32, 64, 1, 128]),
    ];
    let mut cases = Vec::new();
    for op in BinaryOp::ALL {
        for (i, (a, b)) in pairs.iter().enumerate() {
            let x = random(a, 4000 + i as u64, 2.0);
            let y = random(b, 4100 + i as u64, 2.0);
            let n = numel(&broadcast_shapes(a, b).expect("the pairs broadcast"));
            let case = OpCase::new("binary", format!("{op:?} {a:?} {b:?}"), vec![x, y], BinaryCall(op))
                .memory_bound(n);
            cases.push(if n > 1 << 20 { case.bench() } else { case });
        }
    }
    cases
}
