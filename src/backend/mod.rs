//! The op interface every model is written against, and its two implementations: [`cpu::CpuBackend`]
//! (the readable reference) and [`gpu::GpuBackend`] (hand-written WGSL kernels through wgpu).
//!
//! Model code is generic over [`Backend`], so one definition runs on both. Each op family lives in
//! one module of [`ops`]: its shape rules (which both backends call, so the two can never
//! disagree on what an op accepts), its CPU code, its GPU launch and its cases in the op table
//! ([`cases`]).

pub mod cases;
pub mod cpu;
pub mod gpu;
pub mod ops;

pub use ops::attention::{AttentionAxis, AttentionLayout};
pub use ops::binary::{broadcast_shapes, BinaryOp};
pub use ops::linear::Activation;
pub use ops::unary::{erf, exp, gelu, sigmoid, silu, UnaryOp};

use std::future::Future;

use crate::error::{Error, Result};
use crate::tensor::HostTensor;

/// Runs one of the engine's futures (a read-back, a model stage, a whole generation) to the
/// end. Natively it waits as long as the device takes (`pollster`). On wasm32 there is nothing
/// to wait with: the future must be ready at its first poll (everything on the CPU backend
/// is); one that is not fails with [`Error::Gpu`], which names the async API to use instead.
pub fn block_on<T>(future: impl Future<Output = Result<T>>) -> Result<T> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        pollster::block_on(future)
    }
    #[cfg(target_arch = "wasm32")]
    {
        use std::task::{Context, Poll, Waker};
        match std::pin::pin!(future).poll(&mut Context::from_waker(Waker::noop())) {
            Poll::Ready(out) => out,
            Poll::Pending => Err(Error::Gpu(
                "a browser page cannot wait for the GPU: use the async API (Model::generate_async, Backend::to_host_async)"
                    .into(),
            )),
        }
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

    /// Copies a weight matrix to the backend for use only as [`Backend::linear`]'s `weight`;
    /// a backend may store it at lower precision. The GPU backend keeps it in f16 where the
    /// device has `shader-f16` ([`crate::backend::gpu::GpuBackend::uses_f16`]): half the bytes
    /// to read, values rounded to about three significant digits, products and sums still f32.
    /// Any other op given such a tensor reads it wrongly; [`Backend::to_host`] gives its values.
    /// The CPU backend stores it as [`Backend::upload`] does.
    fn upload_weight(&self, t: &HostTensor) -> Result<Self::Tensor> {
        self.upload(t)
    }

    /// Copies a tensor back to the host (waits for pending work on the GPU). In a browser
    /// page the GPU backend cannot wait and fails; use [`Backend::to_host_async`] there.
    fn to_host(&self, t: &Self::Tensor) -> Result<HostTensor>;

    /// [`Backend::to_host`] as a future: ready at once on the CPU; on the GPU it resolves when
    /// the device has copied the tensor out (natively it waits for the device inside the first
    /// poll; in a browser the page's event loop completes it). The pipeline reads back only
    /// through this, so the same code runs natively ([`block_on`]) and in a page.
    fn to_host_async(&self, t: &Self::Tensor) -> impl Future<Output = Result<HostTensor>> {
        std::future::ready(self.to_host(t))
    }

    /// Several tensors back to the host at once, in order: on the GPU one copy into one
    /// buffer and one wait for all of them (one read-back), where one [`Backend::to_host_async`]
    /// each would wait for the device once per tensor.
    fn to_host_all_async(&self, ts: &[&Self::Tensor]) -> impl Future<Output = Result<Vec<HostTensor>>> {
        std::future::ready(ts.iter().map(|t| self.to_host(t)).collect())
    }

    /// The tensor's shape.
    fn shape<'a>(&self, t: &'a Self::Tensor) -> &'a [usize];

    /// The same storage viewed under another shape with the same element count (no copy).
    fn reshape(&self, t: &Self::Tensor, shape: &[usize]) -> Result<Self::Tensor>;

    /// `t` with its elements row-major from the start of its storage: `t` itself, or a copy of
    /// a view ([`Backend::split`]'s pieces view the split tensor's storage). For hosts that
    /// read a tensor's storage in place ([`crate::GpuTensor::buffer`]).
    fn contiguous(&self, t: &Self::Tensor) -> Result<Self::Tensor>;

    /// Submits recorded work and waits for it (a no-op on the CPU).
    fn sync(&self) -> Result<()>;

    /// Submits recorded work without waiting for it (a no-op on the CPU): work a host submits
    /// to the same queue afterwards sees its results.
    fn submit(&self) {}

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

    /// The mean over the second-to-last axis of the rows that `mask` weights: `x: [.., k, c]`,
    /// `mask: [.., k]` → `Σ_r mask_r · x_r / max(Σ_r mask_r, 1e-9)`, `[.., c]`; a group whose
    /// mask is all zero gives zeros (sentence-transformers' mean pooling).
    fn masked_mean(&self, x: &Self::Tensor, mask: &Self::Tensor) -> Result<Self::Tensor>;

    /// Each row over its Euclidean length, `x / max(‖x‖₂, eps)` over the last axis
    /// (`torch.nn.functional.normalize`).
    fn l2_normalize(&self, x: &Self::Tensor, eps: f32) -> Result<Self::Tensor>;

    /// The elementwise function `op` of every element.
    fn unary(&self, op: UnaryOp, x: &Self::Tensor) -> Result<Self::Tensor>;

    /// GELU (erf form), elementwise.
    fn gelu(&self, x: &Self::Tensor) -> Result<Self::Tensor> {
        self.unary(UnaryOp::Gelu, x)
    }

    /// SiLU, elementwise.
    fn silu(&self, x: &Self::Tensor) -> Result<Self::Tensor> {
        self.unary(UnaryOp::Silu, x)
    }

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

/// The shape rule of ops whose operands share one shape.
pub(crate) fn check_same(op: &'static str, a: &[usize], b: &[usize]) -> Result<()> {
    if a != b {
        return Err(Error::shape(op, format!("shapes must match: {a:?} vs {b:?}")));
    }
    Ok(())
}
