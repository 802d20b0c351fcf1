//! What the three VAEs share: Gaussian heads split into `(μ, log σ²)` and the reparameterised
//! sample, drawn on the backend from the engine RNG (the same noise on every backend).

use crate::backend::{Backend, UnaryOp};
use crate::error::Result;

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

    /// `μ + exp(log σ² / 2)·ε` with `ε[i] = rng::normal(seed, stream, i)`, on the backend.
    pub fn sample(&self, b: &B, seed: u64, stream: u64) -> Result<B::Tensor> {
        let shape = b.shape(&self.mean).to_vec();
        let half = b.full(&[1], 0.5)?;
        let std = b.unary(UnaryOp::Exp, &b.mul(&self.log_var, &half)?)?;
        b.add(&self.mean, &b.mul(&std, &b.randn(&shape, seed, stream)?)?)
    }
}
