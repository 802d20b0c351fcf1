//! What the three VAEs share: Gaussian heads split into `(μ, log σ²)` and the reparameterised
//! sample, drawn on the host from the engine RNG (latents are a few numbers per request, and
//! sampling happens once, before the diffusion loop).

use crate::backend::Backend;
use crate::error::Result;
use crate::tensor::HostTensor;

/// A diagonal Gaussian over latents: mean and log-variance, each `[batch, latent]`.
pub struct Gaussian<B: Backend> {
    pub mean: B::Tensor,
    pub log_var: B::Tensor,
}

impl<B: Backend> Gaussian<B> {
    /// Splits a head's `[.., 2·latent]` output: the first `latent` are μ, the rest log σ².
    pub fn from_head(b: &B, stats: &B::Tensor, latent: usize) -> Result<Self> {
        let mut parts = b.split(stats, &[latent, latent])?;
        let log_var = parts.pop().expect("two parts");
        let mean = parts.pop().expect("two parts");
        Ok(Self { mean, log_var })
    }

    /// `μ + exp(log σ² / 2)·ε` with `ε[i] = rng::normal(seed, stream, i)`.
    pub async fn sample(&self, b: &B, seed: u64, stream: u64) -> Result<B::Tensor> {
        let mean = b.to_host_async(&self.mean).await?;
        let log_var = b.to_host_async(&self.log_var).await?;
        let z = mean
            .data()
            .iter()
            .zip(log_var.data())
            .enumerate()
            .map(|(i, (m, lv))| m + (0.5 * lv).exp() * crate::rng::normal(seed, stream, i as u64))
            .collect();
        b.upload(&HostTensor::new(mean.shape(), z)?)
    }
}

/// `sigmoid(x)` elementwise on the host (contact probabilities from logits, once per request).
pub fn sigmoid(x: &HostTensor) -> HostTensor {
    let data = x.data().iter().map(|&v| 1.0 / (1.0 + (-v).exp())).collect();
    HostTensor::new(x.shape(), data).expect("same shape")
}
