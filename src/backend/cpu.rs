//! The CPU backend: the readable reference every GPU kernel is tested against, and the path for
//! machines without a GPU. Matrix products go through the `gemm` crate; row-wise ops and attention
//! are split over rayon's thread pool, and their loops are plain Rust that [`simd::multiversion!`]
//! compiles for the widest vector instructions the CPU has.

mod simd;

use std::mem::MaybeUninit;
use std::sync::Arc;

use rayon::prelude::*;

use super::{
    broadcast_shapes, broadcast_strides, check_affine, check_attention, check_concat, check_grouped,
    check_linear, check_same, check_sinusoidal, check_split, exp, gelu, linear_out_shape, silu, Activation,
    AttentionAxis, AttentionLayout, Backend, BinaryOp, GroupDims,
};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols, HostTensor};
use simd::multiversion;

/// Rows of `dim` elements per rayon task in row-wise ops: about 32 KiB of output, small enough to
/// balance and to stay in L1 between zeroing and filling, large enough to amortise a task.
fn rows_per_task(dim: usize) -> usize {
    (8192 / dim.max(1)).max(1)
}

/// A CPU tensor: shared, immutable row-major storage plus a shape (cloning and reshaping are free).
#[derive(Clone, Debug)]
pub struct CpuTensor {
    shape: Vec<usize>,
    data: Arc<Vec<f32>>,
}

impl CpuTensor {
    fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        debug_assert_eq!(numel(&shape), data.len());
        Self { shape, data: Arc::new(data) }
    }

    /// The row-major elements.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
}

/// The CPU backend. Threads come from rayon's global pool (`RAYON_NUM_THREADS` sets their number).
#[derive(Clone, Debug, Default)]
pub struct CpuBackend;

impl CpuBackend {
    /// A CPU backend on rayon's global thread pool.
    pub fn new() -> Self {
        CpuBackend
    }
}

/// A buffer of `len` elements built on rayon's pool: `fill(state, index, chunk)` gets it in
/// `chunk_len`-element chunks (the last may be shorter), numbered from 0, with a `state` from
/// `init` that a worker reuses across the chunks it takes.
///
/// Each chunk is zeroed just before `fill` gets it, while it is in cache. Zeroing the whole buffer
/// up front (`vec![0.0; len]`) is a separate pass over memory that costs as much as a simple op.
fn par_build_with<S>(
    len: usize,
    chunk_len: usize,
    init: impl Fn() -> S + Sync + Send,
    fill: impl Fn(&mut S, usize, &mut [f32]) + Sync + Send,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(len);
    out.spare_capacity_mut()[..len].par_chunks_mut(chunk_len.max(1)).enumerate().for_each_init(
        init,
        |state, (i, chunk)| {
            chunk.fill(MaybeUninit::new(0.0));
            // SAFETY: every element of `chunk` was just initialised, and `MaybeUninit<f32>` has
            // the layout of `f32`.
            let chunk = unsafe { &mut *(chunk as *mut [MaybeUninit<f32>] as *mut [f32]) };
            fill(state, i, chunk);
        },
    );
    // SAFETY: the chunks cover the first `len` elements, and each chunk was initialised above
    // (had `fill` panicked, the panic would have propagated before this point).
    unsafe { out.set_len(len) };
    out
}

/// [`par_build_with`] without per-worker state.
fn par_build(len: usize, chunk_len: usize, fill: impl Fn(usize, &mut [f32]) + Sync + Send) -> Vec<f32> {
    par_build_with(len, chunk_len, || (), |_, i, chunk| fill(i, chunk))
}

/// `x` through `kernel(first_row, x_rows, out_rows)` on rayon's pool, [`rows_per_task`] rows of
/// `dim` elements at a time; `first_row` numbers the task's first row within `x`.
fn map_rows(
    x: &CpuTensor,
    dim: usize,
    kernel: impl Fn(usize, &[f32], &mut [f32]) + Sync + Send,
) -> CpuTensor {
    let rows = rows_per_task(dim);
    let out = par_build(x.data.len(), dim * rows, |task, out| {
        kernel(task * rows, &x.data[task * rows * dim..][..out.len()], out);
    });
    CpuTensor::new(x.shape.clone(), out)
}

/// The modulation row (see [`GroupDims`]) that applies to row `row` of `x`.
fn modulation_row(m: &[f32], g: GroupDims, row: usize) -> &[f32] {
    let group = row.checked_div(g.rows_per_group).unwrap_or(0);
    &m[group * g.dim..(group + 1) * g.dim]
}

impl Backend for CpuBackend {
    type Tensor = CpuTensor;

    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn upload(&self, t: &HostTensor) -> Result<CpuTensor> {
        Ok(CpuTensor::new(t.shape().to_vec(), t.data().to_vec()))
    }

    fn to_host(&self, t: &CpuTensor) -> Result<HostTensor> {
        HostTensor::new(&t.shape, t.data.as_ref().clone())
    }

    fn shape<'a>(&self, t: &'a CpuTensor) -> &'a [usize] {
        &t.shape
    }

    fn reshape(&self, t: &CpuTensor, shape: &[usize]) -> Result<CpuTensor> {
        if numel(shape) != t.data.len() {
            return Err(Error::shape("reshape", format!("cannot view {:?} as {shape:?}", t.shape)));
        }
        Ok(CpuTensor { shape: shape.to_vec(), data: t.data.clone() })
    }

    fn sync(&self) -> Result<()> {
        Ok(())
    }

    fn linear(
        &self,
        x: &CpuTensor,
        weight: &CpuTensor,
        bias: Option<&CpuTensor>,
        act: Activation,
    ) -> Result<CpuTensor> {
        let d = check_linear(&x.shape, &weight.shape, bias.map(|b| b.shape.as_slice()))?;
        let bias = bias.map(|b| b.data.as_slice());
        let block = linear_block_rows(d.rows, d.inp, d.out);
        let out = par_build(d.rows * d.out, block * d.out, |i, out_block| {
            let rows = out_block.len() / d.out;
            let x_block = &x.data[i * block * d.inp..][..rows * d.inp];
            let (xm, wm) = (Strided::dense(rows, d.inp), Strided::dense(d.out, d.inp));
            matmul(out_block, Strided::dense(rows, d.out), x_block, xm, &weight.data, wm, true, 1.0);
            // While the block is still in cache.
            bias_activation(out_block, d.out, bias, act);
        });
        Ok(CpuTensor::new(linear_out_shape(&x.shape, d.out), out))
    }

    fn layer_norm(
        &self,
        x: &CpuTensor,
        gamma: Option<&CpuTensor>,
        beta: Option<&CpuTensor>,
        eps: f32,
    ) -> Result<CpuTensor> {
        check_affine("layer_norm", &x.shape, gamma.map(|g| g.shape.as_slice()))?;
        check_affine("layer_norm", &x.shape, beta.map(|b| b.shape.as_slice()))?;
        let dim = rows_cols(&x.shape).1;
        let (gamma, beta) = (gamma.map(|g| g.data.as_slice()), beta.map(|b| b.data.as_slice()));
        Ok(map_rows(x, dim, |_, x, out| layer_norm_rows(x, out, dim, gamma, beta, eps)))
    }

    fn layer_norm_modulate(
        &self,
        x: &CpuTensor,
        shift: &CpuTensor,
        scale: &CpuTensor,
        eps: f32,
    ) -> Result<CpuTensor> {
        let g = check_grouped("layer_norm_modulate", &x.shape, &shift.shape)?;
        check_same("layer_norm_modulate", &shift.shape, &scale.shape)?;
        Ok(map_rows(x, g.dim, |first_row, x, out| {
            layer_norm_modulate_rows(x, out, first_row, g, &shift.data, &scale.data, eps)
        }))
    }

    fn modulate(&self, x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
        let g = check_grouped("modulate", &x.shape, &shift.shape)?;
        check_same("modulate", &shift.shape, &scale.shape)?;
        Ok(map_rows(x, g.dim, |first_row, x, out| {
            modulate_rows(x, out, first_row, g, &shift.data, &scale.data)
        }))
    }

    fn gated_residual(&self, x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
        let g = check_grouped("gated_residual", &x.shape, &gate.shape)?;
        check_same("gated_residual", &x.shape, &y.shape)?;
        Ok(map_rows(x, g.dim, |first_row, x, out| {
            let y = &y.data[first_row * g.dim..][..x.len()];
            gated_residual_rows(x, y, out, first_row, g, &gate.data)
        }))
    }

    fn attention(
        &self,
        q: &CpuTensor,
        k: &CpuTensor,
        v: &CpuTensor,
        heads: usize,
        axis: AttentionAxis,
        key_mask: Option<&CpuTensor>,
    ) -> Result<CpuTensor> {
        let l =
            check_attention(&q.shape, &k.shape, &v.shape, heads, axis, key_mask.map(|m| m.shape.as_slice()))?;
        // Tasks own whole blocks of `outer_stride` tokens (a frame for slot attention, a batch
        // element otherwise), so each writes its sequences' outputs straight into its own block.
        let block = l.outer_stride * l.heads * l.head_dim;
        let mask = key_mask.map(|m| m.data.as_slice());
        let out = par_build_with(q.data.len(), block, AttentionScratch::default, |scratch, b, out| {
            for seq in b * l.inner_count..(b + 1) * l.inner_count {
                attend_sequence(&q.data, &k.data, &v.data, mask, l, seq, scratch, out);
            }
        });
        Ok(CpuTensor::new(q.shape.clone(), out))
    }

    fn softmax(&self, x: &CpuTensor) -> Result<CpuTensor> {
        check_affine("softmax", &x.shape, None)?;
        let dim = rows_cols(&x.shape).1;
        Ok(map_rows(x, dim, |_, x, out| softmax_rows(x, out, dim)))
    }

    fn gelu(&self, x: &CpuTensor) -> Result<CpuTensor> {
        Ok(activated(x, Activation::Gelu))
    }

    fn silu(&self, x: &CpuTensor) -> Result<CpuTensor> {
        Ok(activated(x, Activation::Silu))
    }

    fn binary(&self, op: BinaryOp, a: &CpuTensor, b: &CpuTensor) -> Result<CpuTensor> {
        let shape = broadcast_shapes(&a.shape, &b.shape)?;
        let (sa, sb) = (broadcast_strides(&a.shape, &shape), broadcast_strides(&b.shape, &shape));
        // Row by row along the last axis: the index arithmetic runs once per row, and a row is
        // one vectorised loop in which each operand either advances or repeats one element.
        let (lead, width) = match shape.split_last() {
            Some((&width, lead)) => (lead, width),
            None => (&[][..], 1),
        };
        let (step_a, step_b) = (sa.last().copied().unwrap_or(0), sb.last().copied().unwrap_or(0));
        let rows_per_task = rows_per_task(width);
        let out = par_build(numel(&shape), width * rows_per_task, |task, out| {
            for (i, out) in out.chunks_exact_mut(width).enumerate() {
                let (mut rem, mut ia, mut ib) = (task * rows_per_task + i, 0, 0);
                for ax in (0..lead.len()).rev() {
                    let idx = rem % lead[ax];
                    rem /= lead[ax];
                    ia += idx * sa[ax];
                    ib += idx * sb[ax];
                }
                binary_row(op, &a.data[ia..], step_a, &b.data[ib..], step_b, out);
            }
        });
        Ok(CpuTensor::new(shape, out))
    }

    fn concat(&self, parts: &[&CpuTensor]) -> Result<CpuTensor> {
        let shapes: Vec<&[usize]> = parts.iter().map(|p| p.shape.as_slice()).collect();
        let (shape, widths) = check_concat(&shapes)?;
        let total = rows_cols(&shape).1;
        let rows = rows_per_task(total);
        let out = par_build(numel(&shape), total * rows, |task, out| {
            for (i, out) in out.chunks_exact_mut(total).enumerate() {
                let row = task * rows + i;
                let mut col = 0;
                for (p, &w) in parts.iter().zip(&widths) {
                    out[col..col + w].copy_from_slice(&p.data[row * w..(row + 1) * w]);
                    col += w;
                }
            }
        });
        Ok(CpuTensor::new(shape, out))
    }

    fn split(&self, x: &CpuTensor, widths: &[usize]) -> Result<Vec<CpuTensor>> {
        check_split(&x.shape, widths)?;
        let (rows, total) = rows_cols(&x.shape);
        let mut offset = 0;
        let mut outs = Vec::with_capacity(widths.len());
        for &w in widths {
            let rows_per_task = rows_per_task(w);
            let data = par_build(rows * w, w * rows_per_task, |task, out| {
                for (i, out) in out.chunks_exact_mut(w).enumerate() {
                    let start = (task * rows_per_task + i) * total + offset;
                    out.copy_from_slice(&x.data[start..start + w]);
                }
            });
            let mut shape = x.shape.clone();
            *shape.last_mut().expect("checked") = w;
            outs.push(CpuTensor::new(shape, data));
            offset += w;
        }
        Ok(outs)
    }

    fn sinusoidal(&self, positions: &CpuTensor, dim: usize, max_period: f32) -> Result<CpuTensor> {
        let n = check_sinusoidal(&positions.shape, dim)?;
        let half = dim / 2;
        let mut out = vec![0.0f32; n * dim];
        for (i, &p) in positions.data.iter().enumerate() {
            for j in 0..half {
                let arg = p * sinusoidal_frequency(j, half, max_period);
                out[i * dim + j] = arg.cos();
                out[i * dim + half + j] = arg.sin();
            }
        }
        Ok(CpuTensor::new(vec![n, dim], out))
    }

    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<CpuTensor> {
        let n = numel(shape);
        let data = (0..n as u64).into_par_iter().map(|i| crate::rng::normal(seed, stream, i)).collect();
        Ok(CpuTensor::new(shape.to_vec(), data))
    }
}

/// Rows per task of [`Backend::linear`]. A task multiplies its block of rows with the whole weight
/// and then adds the bias and applies the activation while the block's output is still in cache.
fn linear_block_rows(rows: usize, inp: usize, out: usize) -> usize {
    // Below this many multiply-adds per task, splitting costs more than it gains.
    const MIN_TASK_MACS: usize = 1 << 20;
    // 256 rows of up to 512 outputs (512 KiB) stay in a core's L2 cache.
    const MAX_BLOCK_ROWS: usize = 256;
    let threads = rayon::current_num_threads();
    let macs_per_row = (inp * out).max(1);
    let min_rows = MIN_TASK_MACS.div_ceil(macs_per_row);
    rows.div_ceil(threads).max(min_rows).clamp(1, MAX_BLOCK_ROWS)
}

/// A matrix stored row-major in part of a slice: element `(r, c)` at `offset + r·row_stride + c`.
#[derive(Clone, Copy, Debug)]
struct Strided {
    offset: usize,
    rows: usize,
    cols: usize,
    row_stride: usize,
}

impl Strided {
    /// A dense `rows × cols` matrix at the start of its slice.
    fn dense(rows: usize, cols: usize) -> Self {
        Self { offset: 0, rows, cols, row_stride: cols }
    }

    /// One past the last element the matrix covers.
    fn end(&self) -> usize {
        if self.rows == 0 || self.cols == 0 {
            self.offset
        } else {
            self.offset + (self.rows - 1) * self.row_stride + self.cols
        }
    }
}

/// `c = alpha · a · b`, or `alpha · a · bᵀ` with `b_transposed`, through `gemm` on the calling
/// thread. Every element of `c` is written; none is read.
#[allow(clippy::too_many_arguments)]
fn matmul(
    c: &mut [f32],
    cm: Strided,
    a: &[f32],
    am: Strided,
    b: &[f32],
    bm: Strided,
    b_transposed: bool,
    alpha: f32,
) {
    let (b_rows, b_cols) = if b_transposed { (bm.cols, bm.rows) } else { (bm.rows, bm.cols) };
    assert!(am.rows == cm.rows && am.cols == b_rows && b_cols == cm.cols, "matmul shapes");
    assert!(cm.row_stride >= cm.cols, "matmul output rows overlap");
    assert!(cm.end() <= c.len() && am.end() <= a.len() && bm.end() <= b.len(), "matmul out of bounds");
    // Strides of `b` as the k × n right-hand operand.
    let (b_rs, b_cs) = if b_transposed { (1, bm.row_stride) } else { (bm.row_stride, 1) };
    // SAFETY: the assertions above keep every element the strides reach inside its slice, and
    // output rows do not overlap. With `read_dst` false gemm reads nothing from `c` and writes
    // each of its elements (zeros when the inner dimension is 0).
    unsafe {
        gemm::gemm(
            cm.rows,
            cm.cols,
            am.cols,
            c.as_mut_ptr().add(cm.offset),
            1,
            cm.row_stride as isize,
            false,
            a.as_ptr().add(am.offset),
            1,
            am.row_stride as isize,
            b.as_ptr().add(bm.offset),
            b_cs as isize,
            b_rs as isize,
            0.0,
            alpha,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

multiversion! {
    /// Adds `bias` to every `width`-element row of `v`, then applies `act`.
    fn bias_activation(v: &mut [f32], width: usize, bias: Option<&[f32]>, act: Activation) {
        if let Some(b) = bias {
            for row in v.chunks_exact_mut(width) {
                row.iter_mut().zip(b).for_each(|(v, b)| *v += b);
            }
        }
        match act {
            Activation::None => {}
            Activation::Gelu => v.iter_mut().for_each(|x| *x = gelu(*x)),
            Activation::Silu => v.iter_mut().for_each(|x| *x = silu(*x)),
        }
    }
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

/// `x` with `act` applied to every element (GELU and SiLU as ops of their own).
fn activated(x: &CpuTensor, act: Activation) -> CpuTensor {
    // 4096 elements (16 KiB) per task: the copy is still in L1 when `activate` reads it back.
    const CHUNK: usize = 4096;
    let out = par_build(x.data.len(), CHUNK, |i, out| {
        out.copy_from_slice(&x.data[i * CHUNK..][..out.len()]);
        bias_activation(out, out.len(), None, act);
    });
    CpuTensor::new(x.shape.clone(), out)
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
        shift: &[f32],
        scale: &[f32],
        eps: f32,
    ) {
        for (i, (x, out)) in x.chunks_exact(g.dim).zip(out.chunks_exact_mut(g.dim)).enumerate() {
            let (mean, inv_std) = normalisation(x, eps);
            let (shift, scale) = (modulation_row(shift, g, first_row + i), modulation_row(scale, g, first_row + i));
            for (((o, &x), &sh), &sc) in out.iter_mut().zip(x).zip(shift).zip(scale) {
                *o = (x - mean) * inv_std * (1.0 + sc) + sh;
            }
        }
    }

    /// `x·(1 + scale) + shift` row by row, as [`layer_norm_modulate_rows`] without the norm.
    fn modulate_rows(x: &[f32], out: &mut [f32], first_row: usize, g: GroupDims, shift: &[f32], scale: &[f32]) {
        for (i, (x, out)) in x.chunks_exact(g.dim).zip(out.chunks_exact_mut(g.dim)).enumerate() {
            let (shift, scale) = (modulation_row(shift, g, first_row + i), modulation_row(scale, g, first_row + i));
            for (((o, &x), &sh), &sc) in out.iter_mut().zip(x).zip(shift).zip(scale) {
                *o = x * (1.0 + sc) + sh;
            }
        }
    }

    /// `x + gate·y` row by row, with the gate row of each row's group.
    fn gated_residual_rows(x: &[f32], y: &[f32], out: &mut [f32], first_row: usize, g: GroupDims, gate: &[f32]) {
        let rows = x.chunks_exact(g.dim).zip(y.chunks_exact(g.dim)).zip(out.chunks_exact_mut(g.dim));
        for (i, ((x, y), out)) in rows.enumerate() {
            let gate = modulation_row(gate, g, first_row + i);
            for (((o, &x), &y), &gt) in out.iter_mut().zip(x).zip(y).zip(gate) {
                *o = x + gt * y;
            }
        }
    }

    /// Softmax of each `dim`-element row of `x` into `out`.
    fn softmax_rows(x: &[f32], out: &mut [f32], dim: usize) {
        out.copy_from_slice(x);
        out.chunks_exact_mut(dim).for_each(softmax_in_place);
    }
}

/// Per-task buffers of [`attend_sequence`], kept across the sequences a task handles.
#[derive(Default)]
struct AttentionScratch {
    /// Token indices of the sequence's keys that may be attended.
    keys: Vec<usize>,
    /// One head's keys and values, `[keys, head_dim]` each, gathered when some keys are masked.
    gathered_k: Vec<f32>,
    gathered_v: Vec<f32>,
    /// Scores, then softmax weights: `[queries, keys]` (one query's at a time for short sequences).
    scores: Vec<f32>,
}

/// From this many keys on, a sequence's scores and outputs are two matrix products per head
/// through `gemm`; below it, one query at a time with dot products, where `gemm`'s set-up per
/// call would cost more than the products.
const MIN_KEYS_MATMUL: usize = 16;

multiversion! {
    /// Attention of sequence `seq` of layout `l`, all heads, into `out`: the block of
    /// `l.outer_stride` tokens that holds the sequence. Masked keys are left out, not scored.
    #[allow(clippy::too_many_arguments)]
    fn attend_sequence(
        q: &[f32],
        k: &[f32],
        v: &[f32],
        mask: Option<&[f32]>,
        l: AttentionLayout,
        seq: usize,
        scratch: &mut AttentionScratch,
        out: &mut [f32],
    ) {
        let (hd, dim) = (l.head_dim, l.heads * l.head_dim);
        let block_start = (seq / l.inner_count) * l.outer_stride;
        let scale = 1.0 / (hd as f32).sqrt();
        let AttentionScratch { keys, gathered_k, gathered_v, scores } = scratch;
        keys.clear();
        keys.extend((0..l.len).map(|p| l.token(seq, p)).filter(|&t| mask.is_none_or(|m| m[t] != 0.0)));
        let n_keys = keys.len();
        // The sequence's tokens, one head's slice of each, as a matrix in `q`, `k`, `v` or `out`.
        let tokens = |head: usize, first_token: usize| Strided {
            offset: first_token * dim + head * hd,
            rows: l.len,
            cols: hd,
            row_stride: l.pos_stride * dim,
        };
        if n_keys >= MIN_KEYS_MATMUL {
            scores.resize(l.len * n_keys, 0.0);
            let sm = Strided::dense(l.len, n_keys);
            for head in 0..l.heads {
                let qm = tokens(head, l.token(seq, 0));
                let (km, vm) = if n_keys == l.len {
                    (qm, qm)
                } else {
                    gathered_k.clear();
                    gathered_v.clear();
                    for &key in keys.iter() {
                        gathered_k.extend_from_slice(&k[key * dim + head * hd..][..hd]);
                        gathered_v.extend_from_slice(&v[key * dim + head * hd..][..hd]);
                    }
                    (Strided::dense(n_keys, hd), Strided::dense(n_keys, hd))
                };
                let (k, v) = if n_keys == l.len { (k, v) } else { (&gathered_k[..], &gathered_v[..]) };
                matmul(scores, sm, q, qm, k, km, true, scale);
                for row in scores.chunks_exact_mut(n_keys) {
                    softmax_in_place(row);
                }
                matmul(out, tokens(head, l.token(seq, 0) - block_start), scores, sm, v, vm, false, 1.0);
            }
            return;
        }
        scores.resize(n_keys, 0.0);
        for head in 0..l.heads {
            let at = |token: usize| token * dim + head * hd;
            for p in 0..l.len {
                let token = l.token(seq, p);
                let o = &mut out[at(token - block_start)..][..hd];
                if n_keys == 0 {
                    o.fill(0.0);
                    continue;
                }
                let query = &q[at(token)..][..hd];
                for (s, &key) in scores.iter_mut().zip(keys.iter()) {
                    *s = simd::dot(query, &k[at(key)..][..hd]) * scale;
                }
                softmax_in_place(scores);
                simd::weighted_row_sum(o, scores, |j| &v[at(keys[j])..][..hd]);
            }
        }
    }
}

/// Softmax of `row`, in place.
#[inline(always)]
fn softmax_in_place(row: &mut [f32]) {
    let max = simd::max(row);
    row.iter_mut().for_each(|s| *s = exp(*s - max));
    let denom = simd::sum(row);
    row.iter_mut().for_each(|s| *s /= denom);
}

/// Frequency `max_period^(-j/half)` of column `j` of a sinusoidal embedding (in `f32`, as the
/// kernel computes it).
pub(crate) fn sinusoidal_frequency(j: usize, half: usize, max_period: f32) -> f32 {
    (-max_period.ln() * j as f32 / half as f32).exp()
}
