//! Linear layers, `x · weightᵀ + bias` with an optional fused activation
//! ([`Backend::linear`](crate::Backend::linear)), and the matrix product the CPU's attention shares.
//! Kernel: `shaders/linear.wgsl` (16 × 16 threads, 64 × 64 output tiles).

use bytemuck::{Pod, Zeroable};
use rayon::prelude::*;

use super::unary::UnaryOp;
use crate::backend::cases::{random, random_size, OpCall, OpCase, TableBackend};
#[cfg(target_arch = "x86_64")]
use crate::backend::cpu::gemm_avx2;
use crate::backend::cpu::pool::Buffer;
#[cfg(target_arch = "x86_64")]
use crate::backend::cpu::simd;
use crate::backend::cpu::simd::multiversion;
use crate::backend::cpu::CpuTensor;
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, MAX_GROUPS_PER_AXIS};
use crate::error::{Error, Result};
use crate::tensor::numel;

/// Activation fused into [`Backend::linear`](crate::Backend::linear).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Activation {
    /// Identity.
    None,
    /// GELU, exact (erf) form, as `torch.nn.GELU()`.
    Gelu,
    /// SiLU (swish): `x · sigmoid(x)`.
    Silu,
}

impl Activation {
    /// The elementwise op this activation applies, if any.
    pub fn unary(self) -> Option<UnaryOp> {
        match self {
            Activation::None => None,
            Activation::Gelu => Some(UnaryOp::Gelu),
            Activation::Silu => Some(UnaryOp::Silu),
        }
    }

    /// The `ACT` override of the kernels (`activate` in `shaders/activation.wgsl`; 0 is the identity).
    pub(crate) fn code(self) -> u32 {
        self.unary().map_or(0, UnaryOp::code)
    }
}

/// Validated dimensions of a [`Backend::linear`](crate::Backend::linear) call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LinearDims {
    pub rows: usize,
    pub inp: usize,
    pub out: usize,
}

/// The shape rule of `linear`: `x: [.., in]`, `weight: [out, in]`, `bias: [out]`.
pub(crate) fn check_linear(x: &[usize], w: &[usize], b: Option<&[usize]>) -> Result<LinearDims> {
    let op = "linear";
    let Some(&inp) = x.last() else {
        return Err(Error::shape(op, "input is a scalar; it needs a feature axis"));
    };
    if w.len() != 2 || w[1] != inp {
        return Err(Error::shape(op, format!("weight must be [out, {inp}] for input {x:?}, got {w:?}")));
    }
    if let Some(b) = b {
        if b != [w[0]] {
            return Err(Error::shape(op, format!("bias must be [{}], got {b:?}", w[0])));
        }
    }
    Ok(LinearDims { rows: numel(&x[..x.len() - 1]), inp, out: w[0] })
}

/// `x`'s shape with its last axis `out` wide.
pub(crate) fn linear_out_shape(x: &[usize], out: usize) -> Vec<usize> {
    let mut s = x.to_vec();
    *s.last_mut().expect("checked") = out;
    s
}

// ---------------------------------------------------------------------------------------------
// CPU

pub(crate) fn linear_cpu(
    x: &CpuTensor,
    weight: &CpuTensor,
    bias: Option<&CpuTensor>,
    act: Activation,
) -> Result<CpuTensor> {
    let d = check_linear(x.shape(), weight.shape(), bias.map(|b| b.shape()))?;
    let bias = bias.map(|b| b.data());
    let tiles = LinearTiles::new(d);
    let (row_tiles, col_tiles) = (d.rows.div_ceil(tiles.rows), d.out.div_ceil(tiles.cols));
    let len = d.rows * d.out;
    // The product: the AVX2 kernel on its packed weight where AVX2 is the widest level, else
    // gemm on the transposed weight.
    #[cfg(target_arch = "x86_64")]
    let packed = (simd::level() == simd::Level::Avx2).then(|| weight.packed());
    #[cfg(not(target_arch = "x86_64"))]
    let packed: Option<&[f32]> = None;
    let weight_t = if packed.is_none() { weight.transposed() } else { &[] };
    let mut out = Buffer::uninitialised(len);
    let shared = SharedOutput(out.as_mut_slice().as_mut_ptr());
    // The input may be a view (a piece of a split): the product reads its rows where they lie.
    let xr = x.rows();
    (0..row_tiles * col_tiles).into_par_iter().for_each(|t| {
        let (r0, c0) = ((t / col_tiles) * tiles.rows, (t % col_tiles) * tiles.cols);
        let (rows, cols) = (tiles.rows.min(d.rows - r0), tiles.cols.min(d.out - c0));
        let tile = Strided { offset: r0 * d.out + c0, rows, cols, row_stride: d.out };
        let xm =
            Strided { offset: xr.offset + r0 * xr.row_stride, rows, cols: d.inp, row_stride: xr.row_stride };
        let wm = Strided { offset: c0, rows: d.inp, cols, row_stride: d.out };
        let bias = bias.map(|b| &b[c0..c0 + cols]);
        // Adds the bias and applies the activation to rows `lo..hi` of the tile while they are
        // still in cache.
        let finish = |lo: usize, hi: usize| {
            for r in lo..hi {
                // SAFETY: the row lies inside `out` and belongs to this tile only.
                let row = unsafe {
                    std::slice::from_raw_parts_mut(shared.ptr().add(tile.offset + r * d.out), cols)
                };
                bias_activation(row, cols, bias, act);
            }
        };
        match packed {
            #[cfg(target_arch = "x86_64")]
            Some(packed) => {
                assert!(tile.end() <= len && xm.end() <= xr.data.len(), "linear tile out of bounds");
                // Strips of rows, each finished before the next is multiplied: the strip's
                // outputs are still in L1/L2 for the bias pass, and its inputs stay there while
                // every panel of the weight passes over them.
                for lo in (0..rows).step_by(gemm_avx2::STRIP_ROWS) {
                    let n = gemm_avx2::STRIP_ROWS.min(rows - lo);
                    // SAFETY: the level is AVX2 (so the CPU has AVX2 and FMA); the assertion
                    // keeps the tile's rows inside `out` and the input's inside `x`, and the
                    // strip lies inside the tile; column tiles start at multiples of 16
                    // (`LinearTiles`), and the packed weight covers every feature. `out` holds
                    // `len` elements and the tiles partition them, so no other task touches
                    // this tile.
                    unsafe {
                        gemm_avx2::matmul_packed(
                            shared.ptr().add(tile.offset + lo * d.out),
                            d.out,
                            xr.data.as_ptr().add(xm.offset + lo * xr.row_stride),
                            xr.row_stride,
                            n,
                            d.inp,
                            packed,
                            (c0, cols),
                        )
                    }
                    finish(lo, lo + n);
                }
            }
            _ => {
                // SAFETY: `out` holds `len` elements and the tiles partition them, so no other
                // task touches this tile.
                unsafe { matmul_into(shared.ptr(), len, tile, xr.data, xm, weight_t, wm, false, 1.0) };
                finish(0, rows);
            }
        }
    });
    Ok(CpuTensor::new(linear_out_shape(x.shape(), d.out), out))
}

/// How `linear` cuts its output `[rows, out]` into tiles of `rows × cols`, one task each. A task
/// multiplies its rows of `x` with its columns of the weight (packed, or transposed for gemm),
/// then adds the bias and applies the activation while the outputs are still in cache.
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
        // Column tiles in whole AVX-512 registers, and in whole panels of the AVX2 kernel's
        // packed weight (which `matmul_packed` requires).
        const COL_ALIGN: usize = 16;
        #[cfg(target_arch = "x86_64")]
        const _: () = assert!(COL_ALIGN % gemm_avx2::PANEL == 0);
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
pub(super) struct Strided {
    pub offset: usize,
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
}

impl Strided {
    /// A dense `rows × cols` matrix at the start of its slice.
    pub(super) fn dense(rows: usize, cols: usize) -> Self {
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
#[inline(always)]
pub(super) fn matmul(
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
        if let Some(op) = act.unary() {
            op.apply_in_place(v);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct LinearParams {
    rows: u32,
    inp: u32,
    out: u32,
    /// Where the input's rows lie (a view's columns are read in place).
    x_rows: [u32; 2],
    _pad: [u32; 3],
}

/// Output rows and columns of one workgroup's tile (`TILE` in `shaders/linear.wgsl`).
const LINEAR_TILE: usize = 64;

pub(crate) fn linear_gpu(
    b: &GpuBackend,
    x: &GpuTensor,
    weight: &GpuTensor,
    bias: Option<&GpuTensor>,
    act: Activation,
) -> Result<GpuTensor> {
    let d = check_linear(x.shape(), weight.shape(), bias.map(|b| b.shape()))?;
    if x.is_half() || bias.is_some_and(|b| b.is_half()) {
        return Err(Error::invalid(
            "linear",
            "an f16 weight (Backend::upload_weight) was given as the input or the bias; only the weight may be one",
        ));
    }
    let out = b.empty(&linear_out_shape(x.shape(), d.out))?;
    let params = LinearParams {
        rows: u32_of("rows", d.rows)?,
        inp: u32_of("in features", d.inp)?,
        out: u32_of("out features", d.out)?,
        x_rows: x.row_params()?,
        _pad: [0; 3],
    };
    u32_of("tensor size", d.rows * d.inp.max(d.out))?;
    let groups = [d.out.div_ceil(LINEAR_TILE), d.rows.div_ceil(LINEAR_TILE)];
    if groups.iter().any(|&g| g > MAX_GROUPS_PER_AXIS as usize) {
        return Err(Error::invalid(
            "linear",
            format!("{} rows × {} outputs exceed the dispatch limit", d.rows, d.out),
        ));
    }
    b.launch_reading_views(
        &Launch {
            kernel: if weight.is_half() { Kernel::LinearHalf } else { Kernel::Linear },
            entry: "linear",
            constants: &[("HAS_BIAS", u32::from(bias.is_some())), ("ACT", act.code())],
            bindings: &[x, weight, bias.unwrap_or(b.unused_binding()), &out],
            params: bytemuck::bytes_of(&params),
            grid: Grid::Groups { groups: [groups[0] as u32, groups[1] as u32, 1], per_group: None },
        },
        &[0],
    )?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

struct LinearCall {
    bias: bool,
    act: Activation,
}

impl OpCall for LinearCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.linear(&x[0], &x[1], self.bias.then(|| &x[2]), self.act)?])
    }
}

/// A linear case: `x [lead.., inp]`, weight scaled so outputs are O(1), bias.
fn linear_case(
    name: String,
    lead: &[usize],
    inp: usize,
    out: usize,
    bias: bool,
    act: Activation,
    seed: u64,
) -> OpCase {
    let rows = numel(lead);
    let mut inputs = vec![
        random(&[lead, &[inp]].concat(), seed, 1.0),
        random(&[out, inp], seed + 1, 1.0 / (inp as f32).sqrt()),
    ];
    if bias {
        inputs.push(random(&[out], seed + 2, 0.5));
    }
    // Length-`inp` dot products summed in different orders: errors grow like sqrt(inp)·eps; with
    // O(1) outputs 2e-5 covers inp up to 600 with margin.
    OpCase::new("linear", name, inputs, LinearCall { bias, act })
        .weight_input(1)
        .tolerance(2e-5, 1e-5)
        .work(2.0 * (rows * inp * out) as f64, 4.0 * (rows * inp + inp * out + rows * out) as f64)
}

pub(crate) fn cases() -> Vec<OpCase> {
    let mut shapes = vec![(1, 1, 1), (1, 17, 3), (7, 64, 64), (65, 128, 65), (130, 200, 384), (64, 512, 512)];
    for s in 0..6 {
        shapes.push((
            random_size(100 + s, 1, 300),
            random_size(200 + s, 1, 300),
            random_size(300 + s, 1, 300),
        ));
    }
    let mut cases = Vec::new();
    for (i, &(rows, inp, out)) in shapes.iter().enumerate() {
        for (bias, act) in [(true, Activation::None), (false, Activation::Gelu), (true, Activation::Silu)] {
            let name = format!("linear {rows}x{inp}->{out} bias={bias} {act:?}");
            cases.push(linear_case(name, &[rows], inp, out, bias, act, i as u64 * 10));
        }
    }
    // Leading batch axes fold into rows.
    cases.push(linear_case("linear [2,3,5,33]->20".into(), &[2, 3, 5], 33, 20, false, Activation::None, 7));
    // The models' shapes: a fused qkv at the DualFormer token count (32 sequences · 64 frames ·
    // 5 slots) and the paper config's width.
    cases.push(
        linear_case("linear 10240x128 . 128x384".into(), &[10240], 128, 384, true, Activation::None, 1)
            .bench(),
    );
    cases.push(
        linear_case("linear 64x512 . 512x512".into(), &[64], 512, 512, true, Activation::None, 1).bench(),
    );
    cases
}
