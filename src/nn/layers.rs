//! Linear, layer norm, MLP and grid self-attention layers.

use super::{upload_param, ParamSource};
use crate::backend::{Activation, AttentionAxis, Backend};
use crate::error::Result;

/// `nn.Linear`: `weight [out, in]`, optional `bias [out]`.
pub struct Linear<B: Backend> {
    /// Uploaded by [`Backend::upload_weight`]: pass it only to [`Backend::linear`].
    pub weight: B::Tensor,
    pub bias: Option<B::Tensor>,
}

impl<B: Backend> Linear<B> {
    /// Loads `{prefix}.weight` (and `{prefix}.bias` when `bias`).
    pub fn load(
        b: &B,
        src: &mut dyn ParamSource,
        prefix: &str,
        inp: usize,
        out: usize,
        bias: bool,
    ) -> Result<Self> {
        // Only `linear` reads it, so the backend may keep it at lower precision.
        let weight = b.upload_weight(&src.param(&format!("{prefix}.weight"), &[out, inp])?)?;
        let bias = if bias { Some(upload_param(b, src, &format!("{prefix}.bias"), &[out])?) } else { None };
        Ok(Self { weight, bias })
    }

    /// `act(x · weightᵀ + bias)` for `x: [.., in]`.
    pub fn forward(&self, b: &B, x: &B::Tensor, act: Activation) -> Result<B::Tensor> {
        b.linear(x, &self.weight, self.bias.as_ref(), act)
    }
}

/// `nn.LayerNorm(dim)` with affine parameters.
pub struct LayerNorm<B: Backend> {
    pub weight: B::Tensor,
    pub bias: B::Tensor,
    pub eps: f32,
}

impl<B: Backend> LayerNorm<B> {
    /// Loads `{prefix}.weight` and `{prefix}.bias`, both `[dim]`.
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, dim: usize, eps: f32) -> Result<Self> {
        Ok(Self {
            weight: upload_param(b, src, &format!("{prefix}.weight"), &[dim])?,
            bias: upload_param(b, src, &format!("{prefix}.bias"), &[dim])?,
            eps,
        })
    }

    /// Normalises the last axis.
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        b.layer_norm(x, Some(&self.weight), Some(&self.bias), self.eps)
    }
}

/// Two-layer MLP `fc2(GELU(fc1(x)))`, hidden width `dim · ratio`.
pub struct Mlp<B: Backend> {
    pub fc1: Linear<B>,
    pub fc2: Linear<B>,
}

impl<B: Backend> Mlp<B> {
    /// Loads `{prefix}.fc1` (`dim → hidden`) and `{prefix}.fc2` (`hidden → dim`).
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, dim: usize, hidden: usize) -> Result<Self> {
        Ok(Self {
            fc1: Linear::load(b, src, &format!("{prefix}.fc1"), dim, hidden, true)?,
            fc2: Linear::load(b, src, &format!("{prefix}.fc2"), hidden, dim, true)?,
        })
    }

    /// `[.., dim] → [.., dim]`.
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let h = self.fc1.forward(b, x, Activation::Gelu)?;
        self.fc2.forward(b, &h, Activation::None)
    }
}

/// A stack of linear layers `{prefix}.layers.{i}` with the activation after every layer (or
/// after every layer but the last): the MLPs of docs/models.md.
pub struct LinearStack<B: Backend> {
    pub layers: Vec<Linear<B>>,
    pub act: Activation,
    pub act_after_last: bool,
}

impl<B: Backend> LinearStack<B> {
    /// Loads `widths.len() − 1` layers mapping `widths[i] → widths[i + 1]`.
    pub fn load(
        b: &B,
        src: &mut dyn ParamSource,
        prefix: &str,
        widths: &[usize],
        act: Activation,
        act_after_last: bool,
    ) -> Result<Self> {
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::load(b, src, &format!("{prefix}.layers.{i}"), w[0], w[1], true))
            .collect::<Result<_>>()?;
        Ok(Self { layers, act, act_after_last })
    }

    /// `[.., widths[0]] → [.., widths[last]]`.
    pub fn forward(&self, b: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let mut h = x.clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let last = i + 1 == self.layers.len();
            h = layer.forward(
                b,
                &h,
                if last && !self.act_after_last { Activation::None } else { self.act },
            )?;
        }
        Ok(h)
    }
}

/// Multi-head self-attention over one axis of a `[batch, frames, slots, dim]` token grid: a fused
/// `qkv` projection (`dim → 3·dim`, q then k then v, as `timm`'s `Attention`), attention, and an
/// output projection `proj`.
pub struct SelfAttention<B: Backend> {
    pub qkv: Linear<B>,
    pub proj: Linear<B>,
    pub heads: usize,
    pub axis: AttentionAxis,
}

impl<B: Backend> SelfAttention<B> {
    /// Loads `{prefix}.qkv` and `{prefix}.proj`.
    pub fn load(
        b: &B,
        src: &mut dyn ParamSource,
        prefix: &str,
        dim: usize,
        heads: usize,
        axis: AttentionAxis,
    ) -> Result<Self> {
        Ok(Self {
            qkv: Linear::load(b, src, &format!("{prefix}.qkv"), dim, 3 * dim, true)?,
            proj: Linear::load(b, src, &format!("{prefix}.proj"), dim, dim, true)?,
            heads,
            axis,
        })
    }

    /// `x: [batch, frames, slots, dim]`; `key_mask: [batch, frames, slots]` (1 = attend).
    pub fn forward(&self, b: &B, x: &B::Tensor, key_mask: Option<&B::Tensor>) -> Result<B::Tensor> {
        let dim = *b.shape(x).last().unwrap_or(&0);
        let qkv = self.qkv.forward(b, x, Activation::None)?;
        let parts = b.split(&qkv, &[dim, dim, dim])?;
        let attended = b.attention(&parts[0], &parts[1], &parts[2], self.heads, self.axis, key_mask)?;
        self.proj.forward(b, &attended, Activation::None)
    }
}
