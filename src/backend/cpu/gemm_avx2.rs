//! The linear layer's matrix product on CPUs whose widest vectors are AVX2 + FMA (no AVX-512).
//!
//! `gemm`'s AVX2 kernels reached 58–61 % of one core's FMA peak on the 2-core AMD EPYC of
//! docs/benchmarks.md, where PyTorch's ran up to 1.3× faster. This kernel keeps a 6 × 16 block
//! of the output in twelve `ymm` accumulators and streams the weight from a panel-packed copy
//! ([`pack`]: 16 output features at a time, contiguous over the inputs, zero past the last
//! feature), made once per weight. Each step over the inputs loads two weight vectors, broadcasts
//! six inputs and issues twelve FMAs. Sums run over the inputs in order, one FMA each, so a
//! result differs from `gemm`'s (which blocks the inner dimension) only by rounding.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

use super::pool::Buffer;

/// Output features per packed panel (two `ymm` vectors).
pub(crate) const PANEL: usize = 16;
/// Output rows per register block.
const ROWS: usize = 6;
/// Rows a caller should multiply at a time before using their outputs (four register blocks):
/// the strip's inputs (24 × 512 floats at most in the model, 48 KiB) stay in a core's L2 while
/// every weight panel passes over them, and its outputs are still there afterwards. On the AVX2
/// EPYC of docs/benchmarks.md, strips of 24 rows ran 10240 × 128 → 384 and → 512 5–10 % faster
/// than 512-row tiles, and the other model shapes as fast.
pub(crate) const STRIP_ROWS: usize = 24;

/// `weight: [out, inp]` row-major packed by panels of [`PANEL`] output features: element
/// `(k, j)` of panel `p` (input `k`, feature `16p + j`) at `(p · inp + k) · 16 + j`, zero where
/// the feature is past `out`.
pub(crate) fn pack(weight: &[f32], out: usize, inp: usize) -> Buffer {
    let panels = out.div_ceil(PANEL);
    let mut packed = Buffer::uninitialised(panels * inp * PANEL);
    let dst = packed.as_mut_slice();
    for p in 0..panels {
        for j in 0..PANEL {
            let feature = p * PANEL + j;
            for k in 0..inp {
                dst[(p * inp + k) * PANEL + j] = if feature < out { weight[feature * inp + k] } else { 0.0 };
            }
        }
    }
    packed
}

/// `c[r, j] = Σ_k a[r, k] · w[c0 + j, k]` for `r < rows`, `j < cols`, with `w` packed by [`pack`]
/// (`inp` inputs). Row `r` of `a` starts at `a + r · a_stride`, of `c` at `c + r · c_stride`.
///
/// # Safety
/// The CPU must have AVX2 and FMA. `a` must be readable for `rows` rows of `inp` elements at its
/// stride, `c` writable for `rows` rows of `cols` elements at its stride (written, never read),
/// `c0` a multiple of [`PANEL`], and `packed` must cover features `c0..c0 + cols`.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn matmul_packed(
    c: *mut f32,
    c_stride: usize,
    a: *const f32,
    a_stride: usize,
    rows: usize,
    inp: usize,
    packed: &[f32],
    (c0, cols): (usize, usize),
) {
    debug_assert_eq!(c0 % PANEL, 0);
    let first = c0 / PANEL;
    let panels = cols.div_ceil(PANEL);
    assert!((first + panels) * inp * PANEL <= packed.len(), "packed weight too small");
    for p in 0..panels {
        let b = packed.as_ptr().add((first + p) * inp * PANEL);
        let width = (cols - p * PANEL).min(PANEL);
        let c = c.add(p * PANEL);
        let mut r = 0;
        while r + ROWS <= rows {
            block::<ROWS>(inp, a.add(r * a_stride), a_stride, b, c.add(r * c_stride), c_stride, width);
            r += ROWS;
        }
        let (a, c) = (a.add(r * a_stride), c.add(r * c_stride));
        match rows - r {
            0 => {}
            1 => block::<1>(inp, a, a_stride, b, c, c_stride, width),
            2 => block::<2>(inp, a, a_stride, b, c, c_stride, width),
            3 => block::<3>(inp, a, a_stride, b, c, c_stride, width),
            4 => block::<4>(inp, a, a_stride, b, c, c_stride, width),
            _ => block::<5>(inp, a, a_stride, b, c, c_stride, width),
        }
    }
}

/// One `M × 16` output block over all `k` inputs; the first `width` columns are stored.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn block<const M: usize>(
    k: usize,
    a: *const f32,
    a_stride: usize,
    b: *const f32,
    c: *mut f32,
    c_stride: usize,
    width: usize,
) {
    let mut lo = [_mm256_setzero_ps(); M];
    let mut hi = [_mm256_setzero_ps(); M];
    for kk in 0..k {
        let b0 = _mm256_loadu_ps(b.add(kk * PANEL));
        let b1 = _mm256_loadu_ps(b.add(kk * PANEL + 8));
        for i in 0..M {
            let x = _mm256_broadcast_ss(&*a.add(i * a_stride + kk));
            lo[i] = _mm256_fmadd_ps(x, b0, lo[i]);
            hi[i] = _mm256_fmadd_ps(x, b1, hi[i]);
        }
    }
    for i in 0..M {
        let row = c.add(i * c_stride);
        if width == PANEL {
            _mm256_storeu_ps(row, lo[i]);
            _mm256_storeu_ps(row.add(8), hi[i]);
        } else {
            let mut tmp = [0.0f32; PANEL];
            _mm256_storeu_ps(tmp.as_mut_ptr(), lo[i]);
            _mm256_storeu_ps(tmp.as_mut_ptr().add(8), hi[i]);
            std::ptr::copy_nonoverlapping(tmp.as_ptr(), row, width);
        }
    }
}
