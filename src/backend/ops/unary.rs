//! Elementwise functions of one tensor ([`Backend::unary`](crate::Backend::unary)) and the
//! scalar math behind them, shared by every CPU kernel that applies them. Kernel: `unary` in
//! `shaders/elementwise.wgsl`, which calls `activate` in `shaders/activation.wgsl` (also fused
//! into `linear`).
//!
//! Adding an elementwise function: a variant of [`UnaryOp`] (with its scalar function, its
//! code, and its arm in [`UnaryOp::apply_in_place`]) and its branch in `activate`. The op table
//! then tests it on every backend and benchmarks it ([`cases`] iterates over [`UnaryOp::ALL`]).

use bytemuck::{Pod, Zeroable};

use crate::backend::cases::{random, OpCall, OpCase, TableBackend};
use crate::backend::cpu::pool::Buffer;
use crate::backend::cpu::simd::multiversion;
use crate::backend::cpu::{par_build, CpuTensor};
use crate::backend::gpu::{u32_of, GpuBackend, GpuTensor, Grid, Kernel, Launch, THREADS_PER_GROUP};
use crate::error::Result;
use crate::tensor::numel;

/// An elementwise function.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum UnaryOp {
    /// GELU, exact (erf) form, as `torch.nn.GELU()`.
    Gelu,
    /// SiLU (swish): `x · sigmoid(x)`.
    Silu,
    /// The logistic sigmoid `1 / (1 + e^−x)` (contact probabilities from logits).
    Sigmoid,
    /// `e^x` (a Gaussian's standard deviation from its log-variance).
    Exp,
    /// `sin x` (articulation features).
    Sin,
    /// `cos x` (articulation features).
    Cos,
}

impl UnaryOp {
    /// Every elementwise function (the op table tests each).
    pub const ALL: [UnaryOp; 6] =
        [UnaryOp::Gelu, UnaryOp::Silu, UnaryOp::Sigmoid, UnaryOp::Exp, UnaryOp::Sin, UnaryOp::Cos];

    /// The function at one value.
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            UnaryOp::Gelu => gelu(x),
            UnaryOp::Silu => silu(x),
            UnaryOp::Sigmoid => sigmoid(x),
            UnaryOp::Exp => exp(x),
            UnaryOp::Sin => x.sin(),
            UnaryOp::Cos => x.cos(),
        }
    }

    /// The function over `v` in place, one vectorisable loop per function.
    #[inline(always)]
    pub(crate) fn apply_in_place(self, v: &mut [f32]) {
        match self {
            UnaryOp::Gelu => v.iter_mut().for_each(|x| *x = gelu(*x)),
            UnaryOp::Silu => v.iter_mut().for_each(|x| *x = silu(*x)),
            UnaryOp::Sigmoid => v.iter_mut().for_each(|x| *x = sigmoid(*x)),
            UnaryOp::Exp => v.iter_mut().for_each(|x| *x = exp(*x)),
            UnaryOp::Sin => v.iter_mut().for_each(|x| *x = x.sin()),
            UnaryOp::Cos => v.iter_mut().for_each(|x| *x = x.cos()),
        }
    }

    /// The `ACT` code of `activate` in `shaders/activation.wgsl` (0 is the identity).
    pub(crate) fn code(self) -> u32 {
        match self {
            UnaryOp::Gelu => 1,
            UnaryOp::Silu => 2,
            UnaryOp::Sigmoid => 3,
            UnaryOp::Exp => 4,
            UnaryOp::Sin => 5,
            UnaryOp::Cos => 6,
        }
    }
}

/// The exact GELU, `x·Φ(x)`, with Φ through [`erf`]. Mirrored in `shaders/activation.wgsl`.
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// SiLU, `x·sigmoid(x)`.
#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + exp(-x))
}

/// The logistic sigmoid, `1 / (1 + e^−x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// The error function to within 4.5e-7 (4.4e-7 at its worst, near ±3.2): Eigen's rational
/// minimax fit on [−4, 4], an odd degree-13 numerator over an even degree-8 denominator in
/// `x²`, clamped to ±1 (beyond ±4, `erf` is 1 in `f32` to 1.6e-8). Branch-free, one division
/// and no `exp`, so GELU loops run at full vector width; the same formula is in
/// `shaders/activation.wgsl` so both backends agree to float rounding.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let c = x.clamp(-4.0, 4.0);
    let c2 = c * c;
    let mut p = -2.726_142_4e-10;
    for a in [2.770_681_5e-8, -2.101_024e-6, -5.692_506_2e-5, -7.349_906_4e-4, -2.954_6e-3, -1.609_603_3e-2] {
        p = p * c2 + a;
    }
    let mut q = -1.456_607_15e-5;
    for b in [-2.133_740_5e-4, -1.682_827e-3, -7.373_329_3e-3, -1.426_473_9e-2] {
        q = q * c2 + b;
    }
    (c * p / q).clamp(-1.0, 1.0)
}

/// `e^x` in `f32`, within 1 ulp of the exact value for results in the normal range, like a
/// device's `exp`. Results below the smallest normal float (x < −87.34) are 0 and x > 88.37 gives
/// +∞ (the true overflow is at 88.72); NaN stays NaN.
///
/// The library `expf` is a call the compiler cannot vectorise; this one is branch-free, so the
/// CPU backend's loops over GELU, SiLU and softmax run at full vector width. Cephes' `expf`:
/// `x = n·ln 2 + r` with `|r| ≤ ln 2 / 2`, a degree-7 polynomial for `e^r`, and `2^n` built in
/// the exponent bits.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    // Adding 1.5·2²³ rounds to an integer and leaves it in the low bits of the mantissa.
    const ROUND: f32 = 12_582_912.0;
    const ROUND_BITS: i32 = 0x4B40_0000;
    // ln 2 split so that n·LN2_HI is exact for |n| < 2⁹ and x − n·LN2_HI loses nothing.
    const LN2_HI: f32 = 355.0 / 512.0;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r
        + 0.166_666_65)
        * r
        + 0.5;
    let e_r = p * (r * r) + r + 1.0;
    let two_n = f32::from_bits(((shifted.to_bits() as i32 - ROUND_BITS + 127) << 23) as u32);
    // Beyond these bounds `n` leaves the exponent's range; NaN fails both tests and stays NaN.
    if x > 88.376 {
        f32::INFINITY
    } else if x < -87.336_55 {
        0.0
    } else {
        e_r * two_n
    }
}

// ---------------------------------------------------------------------------------------------
// CPU

multiversion! {
    /// `op` over `v` in place at the widest vector width.
    fn apply_rows(op: UnaryOp, v: &mut [f32]) {
        op.apply_in_place(v);
    }
}

pub(crate) fn unary_cpu(op: UnaryOp, x: &CpuTensor) -> Result<CpuTensor> {
    // 4096 elements (16 KiB) per chunk: the copy is still in L1 when the function reads it.
    const CHUNK: usize = 4096;
    let data = x.data();
    let out: Buffer = par_build(data.len(), CHUNK, |i, out| {
        out.copy_from_slice(&data[i * CHUNK..][..out.len()]);
        apply_rows(op, out);
    });
    Ok(CpuTensor::new(x.shape().to_vec(), out))
}

// ---------------------------------------------------------------------------------------------
// GPU

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CountParams {
    n: u32,
    _pad: [u32; 3],
}

pub(crate) fn unary_gpu(b: &GpuBackend, op: UnaryOp, x: &GpuTensor) -> Result<GpuTensor> {
    let out = b.empty(x.shape())?;
    let n = numel(x.shape());
    let params = CountParams { n: u32_of("tensor size", n)?, _pad: [0; 3] };
    b.launch(&Launch {
        kernel: Kernel::Elementwise,
        entry: "unary",
        constants: &[("ACT", op.code())],
        bindings: &[x, &out],
        params: bytemuck::bytes_of(&params),
        grid: Grid::Threads { threads: n, per_group: THREADS_PER_GROUP },
    })?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Cases

struct UnaryCall(UnaryOp);

impl OpCall for UnaryCall {
    fn call<B: TableBackend>(&self, b: &B, x: &[B::Tensor]) -> Result<Vec<B::Tensor>> {
        Ok(vec![b.unary(self.0, &x[0])?])
    }
}

/// Shapes of the parity cases (the last over the 1-D grid's fold).
pub(super) const PARITY_SHAPES: [&[usize]; 5] = [&[1], &[7, 3], &[5, 129], &[3, 2, 1000], &[70_001]];

pub(crate) fn cases() -> Vec<OpCase> {
    let mut cases = Vec::new();
    for op in UnaryOp::ALL {
        // exp/erf polynomials evaluated in f32 on both sides; the CPU's polynomial exp and the
        // device's exp may each be an ulp or two off, so 1e-6 absolute plus 1e-5 relative.
        // Vulkan lets a device's sin and cos be 2⁻¹¹ off in absolute terms within [−π, π]
        // (lavapipe is far closer); the cases' inputs reach ±6.
        let (atol, rtol) = match op {
            UnaryOp::Sin | UnaryOp::Cos => (1e-3, 0.0),
            _ => (1e-6, 1e-5),
        };
        for (i, shape) in PARITY_SHAPES.iter().enumerate() {
            let x = random(shape, 3000 + i as u64, 6.0);
            let n = x.numel();
            cases.push(
                OpCase::new("unary", format!("{op:?} {shape:?}"), vec![x], UnaryCall(op))
                    .tolerance(atol, rtol)
                    .memory_bound(n),
            );
        }
        let x = random(&[10240, 512], 1, 6.0);
        cases.push(
            OpCase::new("unary", format!("{op:?} [10240, 512]"), vec![x], UnaryCall(op))
                .tolerance(atol, rtol)
                .memory_bound(10240 * 512)
                .bench(),
        );
    }
    cases
}

#[cfg(test)]
mod tests {
    use super::exp;

    /// Distance of `got` from `want` in units of the last place of `want` rounded to f32.
    fn ulps(got: f32, want: f64) -> f64 {
        let w = want as f32;
        let ulp = f64::from(f32::from_bits(w.to_bits() + 1) - w);
        (f64::from(got) - want).abs() / ulp
    }

    #[test]
    fn exp_is_within_one_ulp_over_the_normal_range() {
        let mut worst = (0.0f64, 0.0f32);
        // Every 251st float from -87.3 to 88.3 (about 9·10⁶ arguments, all exponents).
        let mut bits = (-87.3f32).to_bits();
        while bits > 0x8000_0000 {
            let x = f32::from_bits(bits);
            let u = ulps(exp(x), f64::from(x).exp());
            if u > worst.0 {
                worst = (u, x);
            }
            bits -= 251.min(bits - 0x8000_0000);
        }
        let mut x = 0.0f32;
        while x < 88.3 {
            let u = ulps(exp(x), f64::from(x).exp());
            if u > worst.0 {
                worst = (u, x);
            }
            x = f32::from_bits(x.to_bits() + 251);
        }
        assert!(worst.0 <= 1.0, "exp({}) is {} ulps off", worst.1, worst.0);
    }

    #[test]
    fn exp_saturates_and_keeps_nan() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-100.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(100.0), f32::INFINITY);
        assert_eq!(exp(f32::INFINITY), f32::INFINITY);
        assert!(exp(f32::NAN).is_nan());
    }
}
