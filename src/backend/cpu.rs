//! The CPU backend: the readable reference every GPU kernel is tested against, and the path for
//! machines without a GPU. Its tensors, storage pool and the helpers that split work over
//! rayon's thread pool are here; each op's code is in its family's module of `backend/ops/`.
//! Matrix products go through the `gemm` crate; the other loops are plain Rust that
//! [`simd::multiversion!`] compiles for the widest vector instructions the CPU has.

#[cfg(target_arch = "x86_64")]
pub(crate) mod gemm_avx2;
pub(crate) mod pool;
pub(crate) mod simd;

use std::sync::{Arc, OnceLock};

use rayon::prelude::*;

use super::ops::{attention, binary, embedding, layout, linear, modulation, norm, pooling, random, unary};
use super::{Activation, AttentionAxis, Backend, BinaryOp, UnaryOp};
use crate::error::{Error, Result};
use crate::tensor::{numel, rows_cols, HostTensor};
use pool::Buffer;

/// Rows of `dim` elements per chunk of a row-wise op: about 32 KiB of output, enough to amortise
/// handing a chunk to a thread, and small enough to balance the threads' shares.
pub(crate) fn rows_per_task(dim: usize) -> usize {
    (8192 / dim.max(1)).max(1)
}

/// A CPU tensor: shared, immutable row-major storage plus a shape (cloning and reshaping are free).
///
/// A piece of [`Backend::split`] is a view: its rows are columns of the split tensor's rows, in
/// the same storage, so splitting copies nothing. The ops that read their operands a row at a
/// time (the linear layer's input, attention's q, k and v, the adaLN modulations) read a view
/// where it lies ([`CpuTensor::rows`]); any other op gets its elements row-major from
/// [`CpuTensor::data`], which copies a view once, the first time it is asked.
#[derive(Clone, Debug)]
pub struct CpuTensor {
    shape: Vec<usize>,
    data: Arc<Buffer>,
    /// Where a view's rows lie in `data`; `None` when `data` holds the elements row-major.
    view: Option<ColumnView>,
    /// A view's elements row-major, copied the first time [`CpuTensor::data`] is called.
    dense: Arc<OnceLock<Buffer>>,
    /// The transpose of a matrix, made the first time it is the weight of a [`Backend::linear`]
    /// and shared by the tensor's clones: gemm reads `[in, out]` with the output features
    /// contiguous as it is, where it would repack `[out, in]` for every call (64 × 512 → 512 ran
    /// 1.5× faster). The cost is a second copy of each linear layer's weight.
    transposed: Arc<OnceLock<Buffer>>,
    /// The matrix packed for the AVX2 product ([`gemm_avx2::pack`]), made the first time it is
    /// the weight of a [`Backend::linear`] on a CPU whose widest vectors are AVX2, instead of
    /// [`CpuTensor::transposed`].
    #[cfg(target_arch = "x86_64")]
    packed: Arc<OnceLock<Buffer>>,
}

/// A view's place in its storage: row `r` starts at `offset + r · row_stride`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct ColumnView {
    offset: usize,
    row_stride: usize,
}

/// A tensor's rows where they lie: row `r` (of `width` elements, the last axis) is
/// `data[offset + r · row_stride..][..width]`. Dense tensors have `offset` 0 and `row_stride`
/// `width`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Rows<'a> {
    pub data: &'a [f32],
    pub offset: usize,
    pub row_stride: usize,
    pub width: usize,
}

impl<'a> Rows<'a> {
    /// Row `r`.
    #[inline(always)]
    pub fn row(&self, r: usize) -> &'a [f32] {
        &self.data[self.offset + r * self.row_stride..][..self.width]
    }
}

impl CpuTensor {
    pub(crate) fn new(shape: Vec<usize>, data: Buffer) -> Self {
        debug_assert_eq!(numel(&shape), data.len());
        Self {
            shape,
            data: Arc::new(data),
            view: None,
            dense: Arc::default(),
            transposed: Arc::default(),
            #[cfg(target_arch = "x86_64")]
            packed: Arc::default(),
        }
    }

    /// This `[out, inp]` matrix packed for [`gemm_avx2::matmul_packed`].
    #[cfg(target_arch = "x86_64")]
    pub(crate) fn packed(&self) -> &[f32] {
        self.packed.get_or_init(|| {
            let (out, inp) = rows_cols(&self.shape);
            gemm_avx2::pack(self.data(), out, inp)
        })
    }

    /// The transpose `[cols, rows]` of this `[rows, cols]` matrix, row-major.
    pub(crate) fn transposed(&self) -> &[f32] {
        self.transposed.get_or_init(|| {
            let data = self.data();
            let (rows, cols) = rows_cols(&self.shape);
            let mut t = Buffer::uninitialised(rows * cols);
            for (c, t_row) in t.as_mut_slice().chunks_exact_mut(rows.max(1)).enumerate() {
                for (r, v) in t_row.iter_mut().enumerate() {
                    *v = data[r * cols + c];
                }
            }
            t
        })
    }

    /// The row-major elements (a view's copied on the first call, see [`CpuTensor`]).
    pub fn data(&self) -> &[f32] {
        match self.view {
            None => &self.data,
            Some(_) => self.dense.get_or_init(|| {
                let rows = self.rows();
                let (count, width) = rows_cols(&self.shape);
                let per_task = rows_per_task(width);
                par_build(count * width, width * per_task, |task, out| {
                    for (i, out) in out.chunks_exact_mut(width.max(1)).enumerate() {
                        out.copy_from_slice(rows.row(task * per_task + i));
                    }
                })
            }),
        }
    }

    /// The rows where they lie, without copying a view.
    pub(crate) fn rows(&self) -> Rows<'_> {
        let width = rows_cols(&self.shape).1;
        match self.view {
            None => Rows { data: &self.data, offset: 0, row_stride: width, width },
            Some(v) => Rows { data: &self.data, offset: v.offset, row_stride: v.row_stride, width },
        }
    }

    /// Whether the tensor is a view ([`Backend::split`]) rather than row-major storage of its own.
    pub fn is_view(&self) -> bool {
        self.view.is_some()
    }

    /// Columns `start..start + width` of every row, as a view of the same storage.
    pub(crate) fn columns(&self, start: usize, width: usize) -> Self {
        let rows = self.rows();
        let mut shape = self.shape.clone();
        *shape.last_mut().expect("a split tensor has an axis") = width;
        Self {
            shape,
            data: self.data.clone(),
            view: Some(ColumnView { offset: rows.offset + start, row_stride: rows.row_stride }),
            dense: Arc::default(),
            transposed: Arc::default(),
            #[cfg(target_arch = "x86_64")]
            packed: Arc::default(),
        }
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
pub(crate) fn par_build_with<S>(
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
pub(crate) fn par_build(
    len: usize,
    chunk_len: usize,
    fill: impl Fn(usize, &mut [f32]) + Sync + Send,
) -> Buffer {
    par_build_with(len, chunk_len, || (), |_, i, chunk| fill(i, chunk))
}

/// A tensor of `shape` whose element at flat index `i` is `value(i)`, built on rayon's pool.
pub(crate) fn from_index(shape: &[usize], value: impl Fn(usize) -> f32 + Sync + Send) -> CpuTensor {
    const CHUNK: usize = 4096;
    let data = par_build(numel(shape), CHUNK, |i, out| {
        for (j, o) in (i * CHUNK..).zip(out) {
            *o = value(j);
        }
    });
    CpuTensor::new(shape.to_vec(), data)
}

/// `x` through `kernel(first_row, x_rows, out_rows)` on rayon's pool, [`rows_per_task`] rows of
/// `dim` elements at a time; `first_row` numbers the task's first row within `x`.
pub(crate) fn map_rows(
    x: &CpuTensor,
    dim: usize,
    kernel: impl Fn(usize, &[f32], &mut [f32]) + Sync + Send,
) -> CpuTensor {
    let rows = rows_per_task(dim);
    let data = x.data();
    let out = par_build(data.len(), dim * rows, |task, out| {
        kernel(task * rows, &data[task * rows * dim..][..out.len()], out);
    });
    CpuTensor::new(x.shape.clone(), out)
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
        HostTensor::new(&t.shape, t.data().to_vec())
    }

    fn shape<'a>(&self, t: &'a CpuTensor) -> &'a [usize] {
        &t.shape
    }

    fn reshape(&self, t: &CpuTensor, shape: &[usize]) -> Result<CpuTensor> {
        if numel(shape) != numel(&t.shape) {
            return Err(Error::shape("reshape", format!("cannot view {:?} as {shape:?}", t.shape)));
        }
        // A view stays one while its rows stay rows; another last axis needs the elements
        // row-major. A new shape has its own transpose.
        let (data, view, dense) = match t.view {
            Some(_) if shape.last() != t.shape.last() => {
                (Arc::new(Buffer::copied(t.data())), None, Arc::default())
            }
            _ => (t.data.clone(), t.view, t.dense.clone()),
        };
        Ok(CpuTensor {
            shape: shape.to_vec(),
            data,
            view,
            dense,
            transposed: Arc::default(),
            #[cfg(target_arch = "x86_64")]
            packed: Arc::default(),
        })
    }

    fn contiguous(&self, t: &CpuTensor) -> Result<CpuTensor> {
        Ok(match t.view {
            None => t.clone(),
            Some(_) => CpuTensor::new(t.shape.clone(), Buffer::copied(t.data())),
        })
    }

    fn sync(&self) -> Result<()> {
        Ok(())
    }

    // The ops: each family's CPU code is in its module of `backend/ops/`.

    fn linear(
        &self,
        x: &CpuTensor,
        weight: &CpuTensor,
        bias: Option<&CpuTensor>,
        act: Activation,
    ) -> Result<CpuTensor> {
        linear::linear_cpu(x, weight, bias, act)
    }

    fn layer_norm(
        &self,
        x: &CpuTensor,
        gamma: Option<&CpuTensor>,
        beta: Option<&CpuTensor>,
        eps: f32,
    ) -> Result<CpuTensor> {
        norm::layer_norm_cpu(x, gamma, beta, eps)
    }

    fn layer_norm_modulate(
        &self,
        x: &CpuTensor,
        shift: &CpuTensor,
        scale: &CpuTensor,
        eps: f32,
    ) -> Result<CpuTensor> {
        norm::layer_norm_modulate_cpu(x, shift, scale, eps)
    }

    fn modulate(&self, x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
        modulation::modulate_cpu(x, shift, scale)
    }

    fn gated_residual(&self, x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
        modulation::gated_residual_cpu(x, gate, y)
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
        attention::attention_cpu(q, k, v, heads, axis, key_mask)
    }

    fn softmax(&self, x: &CpuTensor) -> Result<CpuTensor> {
        norm::softmax_cpu(x)
    }

    fn masked_mean(&self, x: &CpuTensor, mask: &CpuTensor) -> Result<CpuTensor> {
        pooling::masked_mean_cpu(x, mask)
    }

    fn l2_normalize(&self, x: &CpuTensor, eps: f32) -> Result<CpuTensor> {
        pooling::l2_normalize_cpu(x, eps)
    }

    fn unary(&self, op: UnaryOp, x: &CpuTensor) -> Result<CpuTensor> {
        unary::unary_cpu(op, x)
    }

    fn binary(&self, op: BinaryOp, a: &CpuTensor, b: &CpuTensor) -> Result<CpuTensor> {
        binary::binary_cpu(op, a, b)
    }

    fn concat(&self, parts: &[&CpuTensor]) -> Result<CpuTensor> {
        layout::concat_cpu(parts)
    }

    fn split(&self, x: &CpuTensor, widths: &[usize]) -> Result<Vec<CpuTensor>> {
        layout::split_cpu(x, widths)
    }

    fn sinusoidal(&self, positions: &CpuTensor, dim: usize, max_period: f32) -> Result<CpuTensor> {
        embedding::sinusoidal_cpu(positions, dim, max_period)
    }

    fn ramp(&self, shape: &[usize], start: f32, step: f32) -> Result<CpuTensor> {
        embedding::ramp_cpu(shape, start, step)
    }

    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<CpuTensor> {
        random::randn_cpu(shape, seed, stream)
    }
}
