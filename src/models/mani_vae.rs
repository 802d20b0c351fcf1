//! ManiVAE (DuetHOI §3.3, docs/models.md): one VAE for both hands in canonical right-hand space
//! that encodes a hand pose `P` (16 rot6d) into a compact token, conditioned on the object-centred
//! wrist position `R` and the object's points at that frame.

use super::vae::Gaussian;
use super::ModelConfig;
use super::POSE_DIM;
use crate::backend::{Activation, BinaryOp};
use crate::error::{Error, Result};
use crate::nn::{LinearStack, ParamSource};
use crate::pointnet::PointCloudOps;

/// ManiVAE over `S` (frame, hand) samples at a time.
pub struct ManiVae<B: PointCloudOps> {
    point_encoder: LinearStack<B>,
    encoder: LinearStack<B>,
    decoder: LinearStack<B>,
    latent: usize,
}

impl<B: PointCloudOps> ManiVae<B> {
    /// Loads `{prefix}.point_encoder`, `.encoder` and `.decoder`.
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, model: &ModelConfig) -> Result<Self> {
        let m = &model.mani;
        let p = |n: &str| format!("{prefix}.{n}");
        let act = Activation::Gelu;
        Ok(Self {
            point_encoder: LinearStack::load(
                b,
                src,
                &p("point_encoder"),
                &[3, m.point_hidden, m.point_feat],
                act,
                true,
            )?,
            encoder: LinearStack::load(
                b,
                src,
                &p("encoder"),
                &[POSE_DIM + 3 + m.point_feat, m.hidden, m.hidden, 2 * m.latent],
                act,
                false,
            )?,
            decoder: LinearStack::load(
                b,
                src,
                &p("decoder"),
                &[m.latent + 3 + m.point_feat, m.hidden, m.hidden, POSE_DIM],
                act,
                false,
            )?,
            latent: m.latent,
        })
    }

    /// The object feature `g: [S, point_feat]` from the frame's object points `points: [S, K, 3]`
    /// (rotated and articulated, not translated; canonical space) seen from the wrist `r: [S, 3]`.
    pub fn object_feature(&self, b: &B, points: &B::Tensor, r: &B::Tensor) -> Result<B::Tensor> {
        let rs = b.shape(r).to_vec();
        if rs.len() != 2 || rs[1] != 3 {
            return Err(Error::shape("ManiVAE", format!("wrist positions must be [S, 3], got {rs:?}")));
        }
        let relative = b.binary(BinaryOp::Sub, points, &b.reshape(r, &[rs[0], 1, 3])?)?;
        b.max_pool(&self.point_encoder.forward(b, &relative)?)
    }

    /// The posterior over tokens for poses `pose: [S, 96]` (rot6d).
    pub fn encode(&self, b: &B, pose: &B::Tensor, r: &B::Tensor, g: &B::Tensor) -> Result<Gaussian<B>> {
        Gaussian::from_head(b, &self.encoder.forward(b, &b.concat(&[pose, r, g])?)?, self.latent)
    }

    /// Poses `P̂: [S, 96]` (rot6d, not yet orthonormalised) from tokens `z: [S, latent]`.
    pub fn decode(&self, b: &B, z: &B::Tensor, r: &B::Tensor, g: &B::Tensor) -> Result<B::Tensor> {
        self.decoder.forward(b, &b.concat(&[z, r, g])?)
    }
}
