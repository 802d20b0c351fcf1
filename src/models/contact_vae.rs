//! ContactVAE (DuetHOI §3.1, docs/models.md): per-point MLPs that encode a static contact map
//! `C ∈ {0,1}^M` with the text into `z_C`, and decode per-point contact logits from `z_C`, the
//! text and each point's position.

use super::vae::Gaussian;
use super::ModelConfig;
use crate::backend::Activation;
use crate::backend::UnaryOp;
use crate::error::{Error, Result};
use crate::nn::{Linear, LinearStack, ParamSource};
use crate::pointnet::PointCloudOps;

/// The RNG stream of the contact latent at inference.
pub const CONTACT_LATENT_STREAM: u64 = u64::MAX - 1;

/// ContactVAE.
pub struct ContactVae<B: PointCloudOps> {
    point_mlp: LinearStack<B>,
    head: LinearStack<B>,
    text_proj: Linear<B>,
    decoder: LinearStack<B>,
    latent: usize,
}

impl<B: PointCloudOps> ContactVae<B> {
    /// Loads `{prefix}.encoder.point_mlp`, `.encoder.head`, `.decoder.text_proj`, `.decoder.mlp`.
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, model: &ModelConfig) -> Result<Self> {
        let c = &model.contact;
        let p = |n: &str| format!("{prefix}.{n}");
        let act = Activation::Gelu;
        Ok(Self {
            point_mlp: LinearStack::load(
                b,
                src,
                &p("encoder.point_mlp"),
                &[4, c.point_hidden, c.hidden],
                act,
                true,
            )?,
            head: LinearStack::load(
                b,
                src,
                &p("encoder.head"),
                &[c.hidden + model.text_dim, c.hidden, 2 * c.latent],
                act,
                false,
            )?,
            text_proj: Linear::load(b, src, &p("decoder.text_proj"), model.text_dim, c.text_proj, true)?,
            decoder: LinearStack::load(
                b,
                src,
                &p("decoder.mlp"),
                &[3 + c.latent + c.text_proj, c.hidden, c.hidden, 1],
                act,
                false,
            )?,
            latent: c.latent,
        })
    }

    /// The posterior `q(z_C | C, O, T)` from `points: [batch, M, 3]`, the contact map
    /// `contact: [batch, M, 1]` (0/1) and `text: [batch, text_dim]`.
    pub fn encode(
        &self,
        b: &B,
        points: &B::Tensor,
        contact: &B::Tensor,
        text: &B::Tensor,
    ) -> Result<Gaussian<B>> {
        let per_point = self.point_mlp.forward(b, &b.concat(&[points, contact])?)?;
        let pooled = b.max_pool(&per_point)?;
        Gaussian::from_head(b, &self.head.forward(b, &b.concat(&[&pooled, text])?)?, self.latent)
    }

    /// Contact logits `[batch, M]` at `points: [batch, M, 3]` for latents `z: [batch, latent]`.
    pub fn decode_logits(
        &self,
        b: &B,
        points: &B::Tensor,
        z: &B::Tensor,
        text: &B::Tensor,
    ) -> Result<B::Tensor> {
        let ps = b.shape(points).to_vec();
        if ps.len() != 3 || ps[2] != 3 {
            return Err(Error::shape("ContactVAE", format!("points must be [batch, M, 3], got {ps:?}")));
        }
        let (batch, m) = (ps[0], ps[1]);
        // Per-point copies of the per-sample inputs, by broadcasting onto zeros.
        let spread = |t: &B::Tensor, width: usize| -> Result<B::Tensor> {
            let zeros = b.full(&[batch, m, width], 0.0)?;
            b.add(&zeros, &b.reshape(t, &[batch, 1, width])?)
        };
        let tp = self.text_proj.forward(b, text, Activation::None)?;
        let tp_width = *b.shape(&tp).last().unwrap_or(&0);
        let input = b.concat(&[points, &spread(z, self.latent)?, &spread(&tp, tp_width)?])?;
        b.reshape(&self.decoder.forward(b, &input)?, &[batch, m])
    }

    /// Contact probabilities `Ĉ = sigmoid(logits)`, `[batch, M]`.
    pub fn probabilities(&self, b: &B, logits: &B::Tensor) -> Result<B::Tensor> {
        b.unary(UnaryOp::Sigmoid, logits)
    }

    /// Inference: `z ~ N(0, I)` (stream [`CONTACT_LATENT_STREAM`]) decoded to probabilities
    /// `[batch, M]`, on the backend.
    pub fn sample(&self, b: &B, points: &B::Tensor, text: &B::Tensor, seed: u64) -> Result<B::Tensor> {
        let batch = b.shape(points).first().copied().unwrap_or(0);
        let z = b.randn(&[batch, self.latent], seed, CONTACT_LATENT_STREAM)?;
        self.probabilities(b, &self.decode_logits(b, points, &z, text)?)
    }
}
