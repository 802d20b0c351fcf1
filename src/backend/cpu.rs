//! The CPU backend: the readable reference every GPU kernel is tested against, and the path for
//! machines without a GPU. Matrix products go through the `gemm` crate; row-wise ops and attention
//! are split over rayon's thread pool, and their loops are plain Rust that [`simd::multiversion!`]
//! compiles for the widest vector instructions the CPU has.

mod pool;
mod simd;

use std::sync::{Arc, OnceLock};

use rayon::prelude::*;

use super::{
    broadcast_shapes, broadcast_strides, check_affine, check_attention, check_concat, check_grouped,
    check_linear, check_same, check_sinusoidal, check_split, exp, gelu, linear_out_shape, silu, Activation,
    AttentionAxis, AttentionLayout, Backend, BinaryOp, GroupDims, LinearDims,
};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols, HostTensor};
use pool::Buffer;
use simd::multiversion;

/// Rows of `dim` elements per chunk of a row-wise op: about 32 KiB of output, enough to amortise
/// handing a chunk to a thread, and small enough to balance the threads' shares.
fn rows_per_task(dim: usize) -> usize {
    (8192 / dim.max(1)).max(1)
}

/// A CPU tensor: shared, immutable row-major storage plus a shape (cloning and reshaping are free).
#[derive(Clone, Debug)]
pub struct CpuTensor {
    shape: Vec<usize>,
    data: Arc<Buffer>,
    /// The transpose of a matrix, made the first time it is the weight of a [`Backend::linear`]
    /// and shared by the tensor's clones: gemm reads `[in, out]` with the output features
    /// contiguous as it is, where it would repack `[out, in]` for every call (64 × 512 → 512 ran
    /// 1.5× faster). The cost is a second copy of each linear layer's weight.
    transposed: Arc<OnceLock<Buffer>>,
}

impl CpuTensor {
    fn new(shape: Vec<usize>, data: Buffer) -> Self {
        debug_assert_eq!(numel(&shape), data.len());
        Self { shape, data: Arc::new(data), transposed: Arc::default() }
    }

    /// The transpose `[cols, rows]` of this `[rows, cols]` matrix, row-major.
    fn transposed(&self) -> &[f32] {
        self.transposed.get_or_init(|| {
            let (rows, cols) = rows_cols(&self.shape);
            let mut t = Buffer::uninitialised(rows * cols);
            for (c, t_row) in t.as_mut_slice().chunks_exact_mut(rows.max(1)).enumerate() {
                for (r, v) in t_row.iter_mut().enumerate() {
                    *v = self.data[r * cols + c];
                }
            }
            t
        })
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
/// `init` that a worker reuses across the chunks it takes. The buffer comes from [`pool`] with
/// stale values: `fill` must write every element of its chunk.
fn par_build_with<S>(
    len: usize,
    chunk_len: usize,
    init: impl Fn() -> S + Sync + Send,
    fill: impl Fn(&mut S, usize, &mut [f32]) + Sync + Send,
) -> Buffer {
    let mut out = Buffer::uninitialised(len);
    out.as_mut_slice()
        .par_chunks_mut(chunk_len.max(1))
        .enumerate()
        .for_each_init(init, |state, (i, chunk)| fill(state, i, chunk));
    out
}

/// [`par_build_with`] without per-worker state.
fn par_build(len: usize, chunk_len: usize, fill: impl Fn(usize, &mut [f32]) + Sync + Send) -> Buffer {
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
        format!("cpu ({} threads, {})", rayon::current_num_threads(), simd::level().name())
    }

    fn upload(&self, t: &HostTensor) -> Result<CpuTensor> {
        Ok(CpuTensor::new(t.shape().to_vec(), Buffer::copied(t.data())))
    }

    fn to_host(&self, t: &CpuTensor) -> Result<HostTensor> {
        HostTensor::new(&t.shape, t.data.to_vec())
    }

    fn shape<'a>(&self, t: &'a CpuTensor) -> &'a [usize] {
        &t.shape
    }

    fn reshape(&self, t: &CpuTensor, shape: &[usize]) -> Result<CpuTensor> {
        if numel(shape) != t.data.len() {
            return Err(Error::shape("reshape", format!("cannot view {:?} as {shape:?}", t.shape)));
        }
        // A new shape has its own transpose.
        Ok(CpuTensor { shape: shape.to_vec(), data: t.data.clone(), transposed: Arc::default() })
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
        let bias = bias.map(|b| b.data());
        let tiles = LinearTiles::new(d);
        let (row_tiles, col_tiles) = (d.rows.div_ceil(tiles.rows), d.out.div_ceil(tiles.cols));
        let len = d.rows * d.out;
        let weight_t = weight.transposed();
        let mut out = Buffer::uninitialised(len);
        let shared = SharedOutput(out.as_mut_slice().as_mut_ptr());
        (0..row_tiles * col_tiles).into_par_iter().for_each(|t| {
            let (r0, c0) = ((t / col_tiles) * tiles.rows, (t % col_tiles) * tiles.cols);
            let (rows, cols) = (tiles.rows.min(d.rows - r0), tiles.cols.min(d.out - c0));
            let tile = Strided { offset: r0 * d.out + c0, rows, cols, row_stride: d.out };
            let xm = Strided { offset: r0 * d.inp, rows, cols: d.inp, row_stride: d.inp };
            let wm = Strided { offset: c0, rows: d.inp, cols, row_stride: d.out };
            // SAFETY: `out` holds `len` elements and the tiles partition them, so no other task
            // touches this tile.
            unsafe { matmul_into(shared.ptr(), len, tile, &x.data, xm, weight_t, wm, false, 1.0) };
            let bias = bias.map(|b| &b[c0..c0 + cols]);
            for r in 0..rows {
                // SAFETY: the row lies inside `out` and belongs to this tile only.
                let row = unsafe {
                    std::slice::from_raw_parts_mut(shared.ptr().add(tile.offset + r * d.out), cols)
                };
                // While the tile is still in cache.
                bias_activation(row, cols, bias, act);
            }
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
        let (gamma, beta) = (gamma.map(|g| g.data()), beta.map(|b| b.data()));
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
        let mask = key_mask.map(|m| m.data());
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
        let mut out = Buffer::uninitialised(n * dim);
        for (row, &p) in out.as_mut_slice().chunks_exact_mut(dim).zip(positions.data.iter()) {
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

    fn ramp(&self, shape: &[usize], start: f32, step: f32) -> Result<CpuTensor> {
        crate::backend::check_ramp(start, step)?;
        const CHUNK: usize = 4096;
        let data = par_build(numel(shape), CHUNK, |i, out| {
            for (j, o) in (i * CHUNK..).zip(out) {
                *o = start + step * j as f32;
            }
        });
        Ok(CpuTensor::new(shape.to_vec(), data))
    }

    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<CpuTensor> {
        const CHUNK: usize = 4096;
        let data = par_build(numel(shape), CHUNK, |i, out| {
            for (j, o) in (i * CHUNK..).zip(out) {
                *o = crate::rng::normal(seed, stream, j as u64);
            }
        });
        Ok(CpuTensor::new(shape.to_vec(), data))
    }
}

/// How [`Backend::linear`] cuts its output `[rows, out]` into tiles of `rows × cols`, one task
/// each. A task multiplies its rows of `x` with its columns of the transposed weight, then adds
/// the bias and applies the activation while the tile is still in cache.
#[derive(Clone, Copy, Debug)]
struct LinearTiles {
    rows: usize,
    cols: usize,
}

impl LinearTiles {
    fn new(d: LinearDims) -> Self {
        // Below this many multiply-adds a tile costs more to hand to a thread than it gains.
        const MIN_TILE_MACS: usize = 1 << 20;
        // Taller tiles amortise a task's set-up; 512 rows of up to 512 outputs (1 MiB) still fit
        // a core's L2 cache for the bias pass.
        const MAX_TILE_ROWS: usize = 512;
        // With fewer rows, split the columns instead, so that each task reads only its part of
        // the weight: at 64 × 512 → 512 two column halves ran twice as fast as two row halves.
        const MIN_ROWS_FOR_ROW_TILES: usize = 128;
        // Column tiles in whole AVX-512 registers.
        const COL_ALIGN: usize = 16;
        let macs = d.rows * d.inp * d.out;
        let tasks = rayon::current_num_threads().min(macs / MIN_TILE_MACS).max(1);
        if d.rows < MIN_ROWS_FOR_ROW_TILES {
            Self { rows: d.rows.max(1), cols: d.out.div_ceil(tasks).next_multiple_of(COL_ALIGN) }
        } else {
            Self { rows: d.rows.div_ceil(tasks).min(MAX_TILE_ROWS), cols: d.out.max(1) }
        }
    }
}

/// The start of an output buffer that tasks fill in disjoint parts.
#[derive(Clone, Copy)]
struct SharedOutput(*mut f32);

// SAFETY: the pointer is only used to write parts of the output that no other task touches.
unsafe impl Send for SharedOutput {}
// SAFETY: as for `Send`.
unsafe impl Sync for SharedOutput {}

impl SharedOutput {
    /// The pointer (a method, so that closures capture the `Sync` wrapper, not the bare field).
    fn ptr(self) -> *mut f32 {
        self.0
    }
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
    // SAFETY: `c` is borrowed exclusively for the call.
    unsafe { matmul_into(c.as_mut_ptr(), c.len(), cm, a, am, b, bm, b_transposed, alpha) }
}

/// [`matmul`] into storage of `c_len` elements at `c`.
///
/// # Safety
/// `c` must be valid for writes of `c_len` elements, and no other thread may access the elements
/// that `cm` covers during the call.
#[allow(clippy::too_many_arguments)]
unsafe fn matmul_into(
    c: *mut f32,
    c_len: usize,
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
    assert!(cm.end() <= c_len && am.end() <= a.len() && bm.end() <= b.len(), "matmul out of bounds");
    // Strides of `b` as the k × n right-hand operand.
    let (b_rs, b_cs) = if b_transposed { (1, bm.row_stride) } else { (bm.row_stride, 1) };
    // SAFETY: the assertions keep every element the strides reach inside its buffer, output rows
    // do not overlap, and the caller guarantees `c`'s part is ours. With `read_dst` false gemm
    // reads nothing from `c` and writes each element `cm` covers (zeros when the inner
    // dimension is 0).
    unsafe {
        gemm::gemm(
            cm.rows,
            cm.cols,
            am.cols,
            c.add(cm.offset),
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
    // 4096 elements (16 KiB) per chunk: the copy is still in L1 when the activation reads it.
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
