//! [`Backend`] for [`GpuBackend`]: each op's shape check, parameters and launch are in its
//! family's module of `backend/ops/`.

use super::{GpuBackend, GpuTensor};
use crate::backend::ops::{
    attention, binary, embedding, layout, linear, modulation, norm, pooling, random, unary,
};
use crate::backend::{Activation, AttentionAxis, Backend, BinaryOp, UnaryOp};
use crate::error::{Error, Result};
use crate::tensor::{numel, HostTensor};

impl Backend for GpuBackend {
    type Tensor = GpuTensor;

    fn name(&self) -> String {
        // Weights in f16 change the results a little (docs/engine.md), so the name says so.
        let f16 = if self.uses_f16() { ", f16 weights" } else { "" };
        format!("gpu: {}{f16}", self.description())
    }

    fn upload(&self, t: &HostTensor) -> Result<GpuTensor> {
        self.upload_host(t)
    }

    fn upload_weight(&self, t: &HostTensor) -> Result<GpuTensor> {
        self.upload_weight_host(t)
    }

    fn to_host(&self, t: &GpuTensor) -> Result<HostTensor> {
        self.download(t)
    }

    fn to_host_async(&self, t: &GpuTensor) -> impl std::future::Future<Output = Result<HostTensor>> {
        self.download_async(t)
    }

    fn to_host_all_async(
        &self,
        ts: &[&GpuTensor],
    ) -> impl std::future::Future<Output = Result<Vec<HostTensor>>> {
        self.download_all_async(ts)
    }

    fn shape<'a>(&self, t: &'a GpuTensor) -> &'a [usize] {
        &t.shape
    }

    fn reshape(&self, t: &GpuTensor, shape: &[usize]) -> Result<GpuTensor> {
        if numel(shape) != numel(&t.shape) {
            return Err(Error::shape("reshape", format!("cannot view {:?} as {shape:?}", t.shape)));
        }
        self.view(t, shape)
    }

    fn contiguous(&self, t: &GpuTensor) -> Result<GpuTensor> {
        GpuBackend::contiguous(self, t)
    }

    fn sync(&self) -> Result<()> {
        self.submit_and_wait()
    }

    fn submit(&self) {
        self.flush();
    }

    fn linear(
        &self,
        x: &GpuTensor,
        weight: &GpuTensor,
        bias: Option<&GpuTensor>,
        act: Activation,
    ) -> Result<GpuTensor> {
        linear::linear_gpu(self, x, weight, bias, act)
    }

    fn layer_norm(
        &self,
        x: &GpuTensor,
        gamma: Option<&GpuTensor>,
        beta: Option<&GpuTensor>,
        eps: f32,
    ) -> Result<GpuTensor> {
        norm::layer_norm_gpu(self, x, gamma, beta, eps)
    }

    fn layer_norm_modulate(
        &self,
        x: &GpuTensor,
        shift: &GpuTensor,
        scale: &GpuTensor,
        eps: f32,
    ) -> Result<GpuTensor> {
        norm::layer_norm_modulate_gpu(self, x, shift, scale, eps)
    }

    fn modulate(&self, x: &GpuTensor, shift: &GpuTensor, scale: &GpuTensor) -> Result<GpuTensor> {
        modulation::modulate_gpu(self, x, shift, scale)
    }

    fn gated_residual(&self, x: &GpuTensor, gate: &GpuTensor, y: &GpuTensor) -> Result<GpuTensor> {
        modulation::gated_residual_gpu(self, x, gate, y)
    }

    fn attention(
        &self,
        q: &GpuTensor,
        k: &GpuTensor,
        v: &GpuTensor,
        heads: usize,
        axis: AttentionAxis,
        key_mask: Option<&GpuTensor>,
    ) -> Result<GpuTensor> {
        attention::attention_gpu(self, q, k, v, heads, axis, key_mask)
    }

    fn softmax(&self, x: &GpuTensor) -> Result<GpuTensor> {
        norm::softmax_gpu(self, x)
    }

    fn masked_mean(&self, x: &GpuTensor, mask: &GpuTensor) -> Result<GpuTensor> {
        pooling::masked_mean_gpu(self, x, mask)
    }

    fn l2_normalize(&self, x: &GpuTensor, eps: f32) -> Result<GpuTensor> {
        pooling::l2_normalize_gpu(self, x, eps)
    }

    fn unary(&self, op: UnaryOp, x: &GpuTensor) -> Result<GpuTensor> {
        unary::unary_gpu(self, op, x)
    }

    fn binary(&self, op: BinaryOp, a: &GpuTensor, b: &GpuTensor) -> Result<GpuTensor> {
        binary::binary_gpu(self, op, a, b)
    }

    fn concat(&self, parts: &[&GpuTensor]) -> Result<GpuTensor> {
        layout::concat_gpu(self, parts)
    }

    fn split(&self, x: &GpuTensor, widths: &[usize]) -> Result<Vec<GpuTensor>> {
        layout::split_gpu(x, widths)
    }

    fn sinusoidal(&self, positions: &GpuTensor, dim: usize, max_period: f32) -> Result<GpuTensor> {
        embedding::sinusoidal_gpu(self, positions, dim, max_period)
    }

    fn ramp(&self, shape: &[usize], start: f32, step: f32) -> Result<GpuTensor> {
        embedding::ramp_gpu(self, shape, start, step)
    }

    fn randn(&self, shape: &[usize], seed: u64, stream: u64) -> Result<GpuTensor> {
        random::randn_gpu(self, shape, seed, stream)
    }
}
