//! ProxiRefine (DuetHOI §3.5, docs/models.md): with the object track fixed, a small transformer over
//! both hands' frames reads hand states, object states and joint-to-surface proximity cues and
//! predicts residuals of the object-centred wrist positions and the rot6d poses.

use super::ModelConfig;
use super::{OBJECT_DIM, POSE_DIM};
use crate::backend::{Activation, AttentionAxis, Backend};
use crate::error::{Error, Result};
use crate::nn::{LayerNorm, Linear, LinearStack, ParamSource, SelfAttention};

/// Width of a hand's proximity cue: 21 joints × `[offset (3), d, exp(−η d)]`
/// ([`crate::geometry::proximity::JOINT_CUE_WIDTH`] per joint), 105.
pub const HAND_CUE_WIDTH: usize =
    crate::hand::NUM_OUTPUT_JOINTS * crate::geometry::proximity::JOINT_CUE_WIDTH;

struct RefineBlock<B: Backend> {
    norm1: LayerNorm<B>,
    attn: SelfAttention<B>,
    norm2: LayerNorm<B>,
    mlp: LinearStack<B>,
}

/// ProxiRefine.
pub struct ProxiRefine<B: Backend> {
    in_proj: Linear<B>,
    role_embed: B::Tensor,
    blocks: Vec<RefineBlock<B>>,
    head_r: Linear<B>,
    head_p: Linear<B>,
    dim: usize,
}

/// Refined hands: `r: [batch, frames, 2, 3]` (metres, object-centred) and `pose: [batch, frames,
/// 2, 96]` (rot6d before Gram–Schmidt); slot 0 is the left hand, 1 the right.
pub struct Refined<B: Backend> {
    pub r: B::Tensor,
    pub pose: B::Tensor,
}

impl<B: Backend> ProxiRefine<B> {
    /// Loads `{prefix}.in_proj`, `.role_embed`, `.blocks.{k}` and the heads.
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, model: &ModelConfig) -> Result<Self> {
        let c = &model.refine;
        let d = c.dim;
        if d == 0 || c.heads == 0 || d % c.heads != 0 {
            return Err(Error::invalid("ProxiRefine config", format!("dim {d} with {} heads", c.heads)));
        }
        let p = |n: &str| format!("{prefix}.{n}");
        let blocks = (0..c.blocks)
            .map(|k| {
                let q = |n: &str| p(&format!("blocks.{k}.{n}"));
                Ok(RefineBlock {
                    norm1: LayerNorm::load(b, src, &q("norm1"), d, crate::nn::LAYER_NORM_EPS)?,
                    attn: SelfAttention::load(b, src, &q("attn"), d, c.heads, AttentionAxis::Full)?,
                    norm2: LayerNorm::load(b, src, &q("norm2"), d, crate::nn::LAYER_NORM_EPS)?,
                    mlp: LinearStack::load(
                        b,
                        src,
                        &q("mlp"),
                        &[d, c.mlp_ratio * d, d],
                        Activation::Gelu,
                        false,
                    )?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            in_proj: Linear::load(
                b,
                src,
                &p("in_proj"),
                3 + POSE_DIM + HAND_CUE_WIDTH + OBJECT_DIM,
                d,
                true,
            )?,
            role_embed: b.upload(&src.param(&p("role_embed"), &[2, d])?)?,
            blocks,
            head_r: Linear::load(b, src, &p("head_r"), d, 3, true)?,
            head_p: Linear::load(b, src, &p("head_p"), d, POSE_DIM, true)?,
            dim: d,
        })
    }

    /// Refines `r: [batch, frames, 2, 3]`, `pose: [batch, frames, 2, 96]` given the cues `cue:
    /// [batch, frames, 2, 105]` (joint-major), the object states `object: [batch, frames, 10]` and
    /// `presence: [batch, frames, 2]` (1 = the hand exists; absent hands are masked keys).
    pub fn forward(
        &self,
        b: &B,
        r: &B::Tensor,
        pose: &B::Tensor,
        cue: &B::Tensor,
        object: &B::Tensor,
        presence: &B::Tensor,
    ) -> Result<Refined<B>> {
        let rs = b.shape(r).to_vec();
        if rs.len() != 4 || rs[2] != 2 || rs[3] != 3 {
            return Err(Error::shape("ProxiRefine", format!("r must be [batch, frames, 2, 3], got {rs:?}")));
        }
        let (batch, frames, d) = (rs[0], rs[1], self.dim);
        let os = b.shape(object).to_vec();
        if os != [batch, frames, OBJECT_DIM] {
            return Err(Error::shape(
                "ProxiRefine",
                format!("object states must be [{batch}, {frames}, {OBJECT_DIM}], got {os:?}"),
            ));
        }
        // The object state is the same for both hands of a frame.
        let object_per_hand = b.add(
            &b.full(&[batch, frames, 2, OBJECT_DIM], 0.0)?,
            &b.reshape(object, &[batch, frames, 1, OBJECT_DIM])?,
        )?;
        let tokens =
            self.in_proj.forward(b, &b.concat(&[r, pose, cue, &object_per_hand])?, Activation::None)?;
        let mut x = b.add(&b.add(&tokens, &crate::nn::frame_encoding(b, frames, d)?)?, &self.role_embed)?;
        for block in &self.blocks {
            let h = block.attn.forward(b, &block.norm1.forward(b, &x)?, Some(presence))?;
            x = b.add(&x, &h)?;
            let h = block.mlp.forward(b, &block.norm2.forward(b, &x)?)?;
            x = b.add(&x, &h)?;
        }
        Ok(Refined {
            r: b.add(r, &self.head_r.forward(b, &x, Activation::None)?)?,
            pose: b.add(pose, &self.head_p.forward(b, &x, Activation::None)?)?,
        })
    }
}
