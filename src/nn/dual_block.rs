//! The DualFormer block (DuetHOI §3.3): adaLN-Zero slot attention, then adaLN-Zero temporal
//! attention, then an adaLN-Zero MLP, with modulation computed per frame from the condition.

use super::{Linear, Mlp, ParamSource, SelfAttention};
use crate::backend::{Activation, AttentionAxis, Backend};
use crate::error::{Error, Result};

/// One DualFormer block over a `[batch, frames, slots, dim]` token grid.
///
/// `ada_ln` maps `SiLU(c)` for a per-frame condition `c: [batch, frames, dim]` to nine
/// `[batch, frames, dim]` chunks: (shift, scale, gate) for slot attention, temporal attention
/// and the MLP, in that order. As in adaLN-Zero, a zero-initialised `ada_ln` makes the block the
/// identity.
pub struct DualBlock<B: Backend> {
    pub ada_ln: Linear<B>,
    pub slot_attn: SelfAttention<B>,
    pub temporal_attn: SelfAttention<B>,
    pub mlp: Mlp<B>,
    pub dim: usize,
    pub eps: f32,
}

impl<B: Backend> DualBlock<B> {
    /// Loads `{prefix}.ada_ln`, `{prefix}.slot_attn`, `{prefix}.temporal_attn` and `{prefix}.mlp`.
    /// `flattened` replaces both attentions by attention over all frames · slots tokens (the
    /// paper's flattened-attention ablation).
    pub fn load(
        b: &B,
        src: &mut dyn ParamSource,
        prefix: &str,
        dim: usize,
        heads: usize,
        mlp_ratio: usize,
        flattened: bool,
    ) -> Result<Self> {
        let (slot_axis, temporal_axis) = if flattened {
            (AttentionAxis::Full, AttentionAxis::Full)
        } else {
            (AttentionAxis::Slot, AttentionAxis::Temporal)
        };
        Ok(Self {
            ada_ln: Linear::load(b, src, &format!("{prefix}.ada_ln"), dim, 9 * dim, true)?,
            slot_attn: SelfAttention::load(b, src, &format!("{prefix}.slot_attn"), dim, heads, slot_axis)?,
            temporal_attn: SelfAttention::load(
                b,
                src,
                &format!("{prefix}.temporal_attn"),
                dim,
                heads,
                temporal_axis,
            )?,
            mlp: Mlp::load(b, src, &format!("{prefix}.mlp"), dim, dim * mlp_ratio)?,
            dim,
            eps: super::LAYER_NORM_EPS,
        })
    }

    /// `x: [batch, frames, slots, dim]`, `cond: [batch, frames, dim]`, `key_mask: [batch, frames,
    /// slots]` (1 = present). Returns the updated grid.
    pub fn forward(
        &self,
        b: &B,
        x: &B::Tensor,
        cond: &B::Tensor,
        key_mask: Option<&B::Tensor>,
    ) -> Result<B::Tensor> {
        let xs = b.shape(x);
        let cs = b.shape(cond);
        if xs.len() != 4 || cs.len() != 3 || cs[..2] != xs[..2] || cs[2] != self.dim || xs[3] != self.dim {
            return Err(Error::Shape {
                op: "DualBlock",
                message: format!(
                    "x must be [b, n, s, {}] and cond [b, n, {}]; got {xs:?} and {cs:?}",
                    self.dim, self.dim
                ),
            });
        }
        // [b, n, 9·d] → (shift, scale, gate) for slot attention, temporal attention and the MLP.
        let modulation = self.ada_ln.forward(b, &b.silu(cond)?, Activation::None)?;
        let [slot, temporal, mlp] = AdaLn::split(b, &modulation, self.dim)?;
        // x ← x + gate · f(LN(x)·(1 + scale) + shift), per sub-layer (the paper's Eq. for adaLN-Zero).
        let x = slot.residual(b, x, self.eps, |h| self.slot_attn.forward(b, h, key_mask))?;
        let x = temporal.residual(b, &x, self.eps, |h| self.temporal_attn.forward(b, h, key_mask))?;
        mlp.residual(b, &x, self.eps, |h| self.mlp.forward(b, h))
    }
}

/// The adaLN-Zero modulation of one sub-layer: `shift`, `scale` and `gate`, each
/// `[batch, frames, dim]` (one row per frame for the frame's slots).
struct AdaLn<T> {
    shift: T,
    scale: T,
    gate: T,
}

impl<T> AdaLn<T> {
    /// The three sub-layers' modulations from `ada_ln`'s `[.., 9·dim]` output, in its order:
    /// slot attention, temporal attention, MLP; (shift, scale, gate) within each (the
    /// reference's `chunk(9)`).
    fn split<B: Backend<Tensor = T>>(b: &B, modulation: &T, dim: usize) -> Result<[AdaLn<T>; 3]> {
        let mut m = b.split(modulation, &[dim; 9])?.into_iter();
        let mut next = || {
            let (shift, scale, gate) = (m.next(), m.next(), m.next());
            AdaLn { shift: shift.expect("nine"), scale: scale.expect("nine"), gate: gate.expect("nine") }
        };
        Ok([next(), next(), next()])
    }

    /// `x + gate · f(LN(x)·(1 + scale) + shift)`.
    fn residual<B: Backend<Tensor = T>>(
        &self,
        b: &B,
        x: &T,
        eps: f32,
        f: impl FnOnce(&T) -> Result<T>,
    ) -> Result<T> {
        let h = b.layer_norm_modulate(x, &self.shift, &self.scale, eps)?;
        b.gated_residual(x, &self.gate, &f(&h)?)
    }
}
