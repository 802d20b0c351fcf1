//! ArtPlanner (DuetHOI §3.2, docs/models.md): a conditional VAE with a learned conditional prior
//! that plans the articulation trajectory γ̄_{1:N} from text, object geometry with contact
//! probabilities, and the initial articulation γ_1.

use super::vae::Gaussian;
use super::{ModelConfig, PointNet2};
use crate::backend::Activation;
use crate::error::{Error, Result};
use crate::nn::{LinearStack, ParamSource};
use crate::pointnet::PointCloudOps;
use crate::tensor::HostTensor;

/// The RNG stream of ArtPlanner's stochastic prior sample.
pub const ART_PRIOR_STREAM: u64 = u64::MAX - 2;

/// ArtPlanner with its own PointNet++ object encoder.
pub struct ArtPlanner<B: PointCloudOps> {
    object_encoder: PointNet2<B>,
    cond: LinearStack<B>,
    posterior: LinearStack<B>,
    prior: LinearStack<B>,
    decoder: LinearStack<B>,
    latent: usize,
    frames: usize,
}

impl<B: PointCloudOps> ArtPlanner<B> {
    /// Loads `{prefix}.object_encoder`, `.cond`, `.posterior`, `.prior` and `.decoder`.
    pub fn load(b: &B, src: &mut dyn ParamSource, prefix: &str, model: &ModelConfig) -> Result<Self> {
        let (pointnet, text_dim, frames) = (&model.pointnet, model.text_dim, model.frames);
        let (hidden, latent) = (model.art.hidden, model.art.latent);
        let p = |n: &str| format!("{prefix}.{n}");
        let object_encoder = PointNet2::load(b, src, &p("object_encoder"), pointnet, 1)?;
        let cond_in = pointnet.out_dim() + text_dim + 3;
        let act = Activation::Gelu;
        Ok(Self {
            object_encoder,
            cond: LinearStack::load(b, src, &p("cond"), &[cond_in, hidden, hidden], act, false)?,
            posterior: LinearStack::load(
                b,
                src,
                &p("posterior"),
                &[frames + hidden, hidden, 2 * latent],
                act,
                false,
            )?,
            prior: LinearStack::load(b, src, &p("prior"), &[hidden, hidden, 2 * latent], act, false)?,
            decoder: LinearStack::load(
                b,
                src,
                &p("decoder"),
                &[latent + hidden, hidden, frames],
                act,
                false,
            )?,
            latent,
            frames,
        })
    }

    /// The condition `c_A` `[batch, hidden]` from object points `[batch, M, 3]` (metres, object
    /// frame), contact probabilities `[batch, M, 1]`, the text embedding `[batch, text_dim]` and
    /// the initial articulation `γ_1` per batch element (radians or metres).
    pub fn condition(
        &self,
        b: &B,
        points: &B::Tensor,
        contact: &B::Tensor,
        text: &B::Tensor,
        gamma_1: &[f32],
    ) -> Result<B::Tensor> {
        let object = self.object_encoder.forward(b, points, contact)?;
        let g = b.upload(&HostTensor::new(&[gamma_1.len()], gamma_1.to_vec())?)?;
        let g = crate::nn::angle_features(b, &g)?;
        self.cond.forward(b, &b.concat(&[&object, text, &g])?)
    }

    /// The conditional prior `p(z_A | c_A)`.
    pub fn prior(&self, b: &B, cond: &B::Tensor) -> Result<Gaussian<B>> {
        Gaussian::from_head(b, &self.prior.forward(b, cond)?, self.latent)
    }

    /// The posterior `q(z_A | γ_{1:N}, c_A)` for `gamma: [batch, frames]`.
    pub fn posterior(&self, b: &B, gamma: &B::Tensor, cond: &B::Tensor) -> Result<Gaussian<B>> {
        let gs = b.shape(gamma);
        if gs.len() != 2 || gs[1] != self.frames {
            return Err(Error::shape(
                "ArtPlanner",
                format!("γ must be [batch, {}], got {gs:?}", self.frames),
            ));
        }
        Gaussian::from_head(b, &self.posterior.forward(b, &b.concat(&[gamma, cond])?)?, self.latent)
    }

    /// The trajectory `γ̄: [batch, frames]` decoded from `z: [batch, latent]`.
    pub fn decode(&self, b: &B, z: &B::Tensor, cond: &B::Tensor) -> Result<B::Tensor> {
        self.decoder.forward(b, &b.concat(&[z, cond])?)
    }

    /// The articulation reference of inference: the decoded prior mean, or with `seed` a decoded
    /// prior sample `μ + exp(½ log σ²)·ε` (ε from stream [`ART_PRIOR_STREAM`]).
    pub fn plan(&self, b: &B, cond: &B::Tensor, seed: Option<u64>) -> Result<B::Tensor> {
        let prior = self.prior(b, cond)?;
        let z = match seed {
            None => prior.mean,
            Some(seed) => prior.sample(b, seed, ART_PRIOR_STREAM)?,
        };
        self.decode(b, &z, cond)
    }
}
