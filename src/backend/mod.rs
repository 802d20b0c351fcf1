//! The op interface every model is written against, and its two implementations: [`cpu::CpuBackend`]
//! (the readable reference) and [`gpu::GpuBackend`] (hand-written WGSL kernels through wgpu).
//!
//! Model code is generic over [`Backend`], so one definition runs on both. Shape rules are checked
//! once, here, by the `check_*` functions both backends call, so the two can never disagree on what
//! an op accepts.

pub mod cpu;
pub mod gpu;

use crate::error::{Error, Result};
use crate::tensor::{numel, HostTensor};

/// Activation fused into [`Backend::linear`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Activation {
    /// Identity.
    None,
    /// GELU, exact (erf) form, as `torch.nn.GELU()`.
    Gelu,
    /// SiLU (swish): `x · sigmoid(x)`.
    Silu,
}

/// Elementwise binary op with NumPy broadcasting (see [`broadcast_shapes`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BinaryOp {
    Add,
    Sub,
    Mul,
}

/// Which tokens of a `[batch, frames, slots, dim]` grid attend to each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum AttentionAxis {
    /// Within one frame: the `slots` tokens of each (batch, frame) attend to each other.
    Slot,
    /// Within one slot: the `frames` tokens of each (batch, slot) attend to each other.
    Temporal,
    /// All `frames · slots` tokens of one batch element attend to each other (the flattened variant).
    Full,
}

/// The sequences an [`AttentionAxis`] cuts out of a `[batch, frames, slots, dim]` grid, in token
/// units: sequence `g` starts at token `(g / inner_count) · outer_stride + (g % inner_count) ·
/// inner_stride`, and its positions are `pos_stride` tokens apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionLayout {
    pub sequences: usize,
    pub len: usize,
    pub pos_stride: usize,
    pub inner_count: usize,
    pub inner_stride: usize,
    pub outer_stride: usize,
    pub heads: usize,
    pub head_dim: usize,
}

impl AttentionLayout {
    /// Token index of position `pos` of sequence `seq`.
    pub fn token(&self, seq: usize, pos: usize) -> usize {
        (seq / self.inner_count) * self.outer_stride
            + (seq % self.inner_count) * self.inner_stride
            + pos * self.pos_stride
    }
}

/// The op set the models need. Tensors are row-major `f32`; "rows" means all axes but the last.
///
/// Every op validates its shapes and returns [`Error::Shape`] rather than panicking.
pub trait Backend {
    /// The backend's tensor handle. Cloning it is cheap (shared storage); ops never write into
    /// their inputs.
    type Tensor: Clone + std::fmt::Debug;

    /// Human-readable name of the backend and device, e.g. `cpu (2 threads)`.
    fn name(&self) -> String;

    /// Copies a host tensor to the backend.
    fn upload(&self, t: &HostTensor) -> Result<Self::Tensor>;

    /// Copies a tensor back to the host (waits for pending work on the GPU).
    fn to_host(&self, t: &Self::Tensor) -> Result<HostTensor>;

    /// The tensor's shape.
    fn shape<'a>(&self, t: &'a Self::Tensor) -> &'a [usize];

    /// The same storage viewed under another shape with the same element count (no copy).
    fn reshape(&self, t: &Self::Tensor, shape: &[usize]) -> Result<Self::Tensor>;

    /// Submits recorded work and waits for it (a no-op on the CPU).
    fn sync(&self) -> Result<()>;

    /// `x · weightᵀ + bias`, then `act`. `x: [.., in]`, `weight: [out, in]` (PyTorch layout),
    /// `bias: [out]`; returns `[.., out]`.
    fn linear(
        &self,
        x: &Self::Tensor,
        weight: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        act: Activation,
    ) -> Result<Self::Tensor>;

    /// Layer norm over the last axis with optional affine `gamma`, `beta` (each `[dim]`).
    fn layer_norm(
        &self,
        x: &Self::Tensor,
        gamma: Option<&Self::Tensor>,
        beta: Option<&Self::Tensor>,
        eps: f32,
    ) -> Result<Self::Tensor>;

    /// Layer norm (no affine) followed by adaLN modulation `y·(1+scale)+shift`, fused. See
    /// [`Backend::modulate`] for how `shift`/`scale` broadcast.
    fn layer_norm_modulate(
        &self,
        x: &Self::Tensor,
        shift: &Self::Tensor,
        scale: &Self::Tensor,
        eps: f32,
    ) -> Result<Self::Tensor>;

    /// adaLN modulation `x·(1+scale)+shift`. `shift` and `scale` have shape `x.shape[..k] ++ [dim]`
    /// for some `k`: one modulation row per group of trailing token axes. For a token grid
    /// `[batch, frames, slots, dim]` a per-frame condition `[batch, frames, dim]` broadcasts over
    /// slots, a global one `[batch, dim]` over frames and slots.
    fn modulate(&self, x: &Self::Tensor, shift: &Self::Tensor, scale: &Self::Tensor) -> Result<Self::Tensor>;

    /// Gated residual `x + gate·y` (adaLN-Zero); `x`, `y` same shape, `gate` broadcasts as in
    /// [`Backend::modulate`].
    fn gated_residual(&self, x: &Self::Tensor, gate: &Self::Tensor, y: &Self::Tensor)
        -> Result<Self::Tensor>;

    /// Multi-head scaled dot-product attention over the sequences that `axis` cuts out of a
    /// `[batch, frames, slots, dim]` grid. `q`, `k`, `v` share that shape; `dim` splits into `heads`
    /// heads of `dim / heads`; the scale is `1/sqrt(dim / heads)`. `key_mask: [batch, frames, slots]`
    /// holds 1 for a key that may be attended and 0 for one that may not (an absent hand); a query
    /// whose keys are all masked gets zeros. Returns the per-head outputs, concatenated: `[b, n, s, dim]`.
    fn attention(
        &self,
        q: &Self::Tensor,
        k: &Self::Tensor,
        v: &Self::Tensor,
        heads: usize,
        axis: AttentionAxis,
        key_mask: Option<&Self::Tensor>,
    ) -> Result<Self::Tensor>;

    /// Softmax over the last axis.
    fn softmax(&self, x: &Self::Tensor) -> Result<Self::Tensor>;

    /// GELU (erf form), elementwise.
    fn gelu(&self, x: &Self::Tensor) -> Result<Self::Tensor>;

    /// SiLU, elementwise.
    fn silu(&self, x: &Self::Tensor) -> Result<Self::Tensor>;

    /// Elementwise `a op b` with NumPy broadcasting.
    fn binary(&self, op: BinaryOp, a: &Self::Tensor, b: &Self::Tensor) -> Result<Self::Tensor>;

    /// `a + b` with broadcasting.
    fn add(&self, a: &Self::Tensor, b: &Self::Tensor) -> Result<Self::Tensor> {
        self.binary(BinaryOp::Add, a, b)
    }

    /// `a · b` with broadcasting.
    fn mul(&self, a: &Self::Tensor, b: &Self::Tensor) -> Result<Self::Tensor> {
        self.binary(BinaryOp::Mul, a, b)
    }

    /// Concatenation along the last axis; all leading axes must match.
    fn concat(&self, parts: &[&Self::Tensor]) -> Result<Self::Tensor>;

    /// Splits the last axis into consecutive pieces of the given widths (which must sum to it).
    fn split(&self, x: &Self::Tensor, widths: &[usize]) -> Result<Vec<Self::Tensor>>;

    /// Sinusoidal embedding of `positions: [n]` (timesteps or frame indices) into `[n, dim]`:
    /// `[cos(p·f_0) .. cos(p·f_{h-1}), sin(p·f_0) .. sin(p·f_{h-1})]` with `h = dim/2` and
    /// `f_j = max_period^(-j/h)`; an odd `dim` gets a zero last column (the DiT convention).
    fn sinusoidal(&self, positions: &Self::Tensor, dim: usize, max_period: f32) -> Result<Self::Tensor>;

    /// Standard normal samples from the counter-based RNG of [`crate::rng`]: element `i` of the
    /// result is `crate::rng::normal(seed, stream, i)`, the same on every backend.
    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<Self::Tensor>;

    /// `start + step · i` at flat index `i` of `shape`, made on the device (no host upload).
    /// Exact, and the same on every backend, where every value is an integer below 2²⁴ or `step`
    /// is 0 ([`Self::full`], [`Self::arange`]).
    fn ramp(&self, shape: &[usize], start: f32, step: f32) -> Result<Self::Tensor>;

    /// A tensor of `shape` holding `value` everywhere (`torch.full`).
    fn full(&self, shape: &[usize], value: f32) -> Result<Self::Tensor> {
        self.ramp(shape, value, 0.0)
    }

    /// `[0, 1, …, n − 1]` (`torch.arange(n)`).
    fn arange(&self, n: usize) -> Result<Self::Tensor> {
        self.ramp(&[n], 0.0, 1.0)
    }
}

/// The checks of [`Backend::ramp`]: a finite start and step.
pub(crate) fn check_ramp(start: f32, step: f32) -> Result<()> {
    if start.is_finite() && step.is_finite() {
        Ok(())
    } else {
        Err(Error::invalid("ramp", format!("start {start} and step {step} must be finite")))
    }
}

/// Validated dimensions of a [`Backend::linear`] call.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LinearDims {
    pub rows: usize,
    pub inp: usize,
    pub out: usize,
}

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

pub(crate) fn linear_out_shape(x: &[usize], out: usize) -> Vec<usize> {
    let mut s = x.to_vec();
    *s.last_mut().expect("checked") = out;
    s
}

pub(crate) fn check_affine(op: &'static str, x: &[usize], p: Option<&[usize]>) -> Result<()> {
    if x.is_empty() {
        return Err(Error::shape(op, "input is a scalar; it needs a feature axis"));
    }
    if let Some(p) = p {
        if p != [x[x.len() - 1]] {
            return Err(Error::shape(
                op,
                format!("affine parameter must be [{}], got {p:?}", x[x.len() - 1]),
            ));
        }
    }
    Ok(())
}

/// Validated grouping of a modulation: each modulation row of `dim` applies to `rows_per_group`
/// consecutive rows of `x`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GroupDims {
    pub rows_per_group: usize,
    pub dim: usize,
}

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

pub(crate) fn check_same(op: &'static str, a: &[usize], b: &[usize]) -> Result<()> {
    if a != b {
        return Err(Error::shape(op, format!("shapes must match: {a:?} vs {b:?}")));
    }
    Ok(())
}

pub(crate) fn check_attention(
    q: &[usize],
    k: &[usize],
    v: &[usize],
    heads: usize,
    axis: AttentionAxis,
    mask: Option<&[usize]>,
) -> Result<AttentionLayout> {
    let op = "attention";
    if q.len() != 4 {
        return Err(Error::shape(op, format!("q must be [batch, frames, slots, dim], got {q:?}")));
    }
    check_same(op, q, k)?;
    check_same(op, q, v)?;
    let (b, n, s, d) = (q[0], q[1], q[2], q[3]);
    if heads == 0 || d % heads != 0 {
        return Err(Error::invalid("attention heads", format!("{heads} heads do not divide dim {d}")));
    }
    if let Some(m) = mask {
        if m != [b, n, s] {
            return Err(Error::shape(op, format!("key mask must be [{b}, {n}, {s}], got {m:?}")));
        }
    }
    let (sequences, len, pos_stride, inner_count, inner_stride, outer_stride) = match axis {
        AttentionAxis::Slot => (b * n, s, 1, 1, 0, s),
        AttentionAxis::Temporal => (b * s, n, s, s, 1, n * s),
        AttentionAxis::Full => (b, n * s, 1, 1, 0, n * s),
    };
    Ok(AttentionLayout {
        sequences,
        len,
        pos_stride,
        inner_count: inner_count.max(1),
        inner_stride,
        outer_stride,
        heads,
        head_dim: d / heads,
    })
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

pub(crate) fn check_split(x: &[usize], widths: &[usize]) -> Result<()> {
    let total: usize = widths.iter().sum();
    match x.last() {
        Some(&d) if d == total => Ok(()),
        _ => Err(Error::shape("split", format!("widths {widths:?} must sum to the last axis of {x:?}"))),
    }
}

pub(crate) fn check_sinusoidal(positions: &[usize], dim: usize) -> Result<usize> {
    if positions.len() != 1 {
        return Err(Error::shape("sinusoidal", format!("positions must be [n], got {positions:?}")));
    }
    if dim < 2 {
        return Err(Error::invalid("sinusoidal dim", format!("{dim} is too small (at least 2)")));
    }
    Ok(positions[0])
}

/// The exact GELU, `x·Φ(x)`, with Φ through [`erf`]. Shared by the CPU backend and mirrored in
/// `shaders/activation.wgsl`.
#[inline(always)]
pub fn gelu(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// SiLU, `x·sigmoid(x)`.
#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + exp(-x))
}

/// The error function to about 1.2e-7 (Numerical Recipes' `erfc` Chebyshev fit); the same
/// polynomial is in `shaders/activation.wgsl` so both backends agree to float rounding.
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_2
        + t * (1.000_023_7
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let erfc = t * exp(poly);
    if x >= 0.0 {
        1.0 - erfc
    } else {
        erfc - 1.0
    }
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
