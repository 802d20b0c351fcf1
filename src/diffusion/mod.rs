//! Diffusion (DESIGN.md §5): the cosine noise schedule over T steps, and reverse sampling for an
//! x0-predicting model with DDPM (ancestral, posterior variance: the paper's setting) or DDIM
//! (deterministic, k steps).
//!
//! Both samplers reduce to one update per step, `x_prev = a·x̂0 + b·x_t + σ·z`, with `z` drawn from
//! the counter-based RNG keyed by (seed, step index, element). A [`SamplingPlan`] holds the
//! per-step `(t, a, b, σ)`; [`DiffusionOps::diffusion_step`] applies one step on a backend (on the
//! GPU the coefficients live in a device table and the step index in a uniform, so nothing is read
//! back inside the sampling loop).

pub mod ops;

pub use ops::DiffusionOps;

use crate::error::{Error, Result};
use crate::tensor::HostTensor;

/// The cumulative signal level ᾱ_t of the cosine schedule (Nichol & Dhariwal 2021) for
/// t = 0..T−1, with offset s = 0.008 and each β_t clipped at 0.999.
#[derive(Clone, Debug, PartialEq)]
pub struct Schedule {
    pub alphas_cumprod: Vec<f64>,
}

impl Schedule {
    /// The cosine schedule with `steps` (T) diffusion steps.
    pub fn cosine(steps: usize) -> Result<Self> {
        if steps == 0 {
            return Err(Error::invalid("diffusion steps", "the schedule needs at least one step"));
        }
        crate::limits::check(
            "diffusion steps",
            steps,
            crate::limits::MAX_DIFFUSION_STEPS,
            "MAX_DIFFUSION_STEPS",
        )?;
        let s = 0.008f64;
        let f = |t: f64| (((t / steps as f64) + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2).cos().powi(2);
        let mut alphas_cumprod = Vec::with_capacity(steps);
        let mut acc = 1.0f64;
        for t in 0..steps {
            let beta = (1.0 - f(t as f64 + 1.0) / f(t as f64)).min(0.999);
            acc *= 1.0 - beta;
            alphas_cumprod.push(acc);
        }
        Ok(Self { alphas_cumprod })
    }

    /// Number of diffusion steps T.
    pub fn len(&self) -> usize {
        self.alphas_cumprod.len()
    }

    /// Whether the schedule has no steps (never true for one built by [`Schedule::cosine`]).
    pub fn is_empty(&self) -> bool {
        self.alphas_cumprod.is_empty()
    }

    /// ᾱ at timestep `t`, with ᾱ_{−1} = 1 (the clean signal).
    fn alpha_bar(&self, t: Option<usize>) -> f64 {
        t.map_or(1.0, |t| self.alphas_cumprod[t])
    }
}

/// How to run the reverse process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampler {
    /// Ancestral sampling over every one of the T steps with the posterior variance β̃_t.
    Ddpm,
    /// Deterministic DDIM (η = 0) over `steps` timesteps spaced evenly from T−1 down to 0 (one
    /// step: T−1 only).
    Ddim { steps: usize },
}

/// The steps of one reverse run, in the order they are taken (timesteps descending).
#[derive(Clone, Debug, PartialEq)]
pub struct SamplingPlan {
    /// Diffusion timestep the model is evaluated at, per step.
    pub timesteps: Vec<usize>,
    /// `[a, b, σ, 0]` per step: `x_prev = a·x̂0 + b·x_t + σ·z`.
    pub coefficients: Vec<[f32; 4]>,
}

impl SamplingPlan {
    /// The plan of `sampler` under `schedule`.
    pub fn new(schedule: &Schedule, sampler: Sampler) -> Result<Self> {
        let big_t = schedule.len();
        let timesteps: Vec<usize> = match sampler {
            Sampler::Ddpm => (0..big_t).rev().collect(),
            Sampler::Ddim { steps } => {
                if steps == 0 || steps > big_t {
                    return Err(Error::invalid(
                        "sampler steps",
                        format!("DDIM needs 1 to {big_t} steps, got {steps}"),
                    ));
                }
                // From T−1 down to 0 inclusive; a single step jumps from T−1 straight to x̂0.
                let mut ts: Vec<usize> = if steps == 1 {
                    vec![big_t - 1]
                } else {
                    (0..steps)
                        .map(|i| {
                            ((big_t - 1) as f64 * (steps - 1 - i) as f64 / (steps - 1) as f64).round()
                                as usize
                        })
                        .collect()
                };
                ts.dedup();
                ts
            }
        };
        let coefficients = timesteps
            .iter()
            .enumerate()
            .map(|(i, &t)| {
                let prev = timesteps.get(i + 1).copied();
                let (ab, ab_prev) = (schedule.alpha_bar(Some(t)), schedule.alpha_bar(prev));
                match sampler {
                    Sampler::Ddpm => {
                        // Posterior q(x_{t-1} | x_t, x0) of the forward process.
                        let beta = 1.0 - ab / ab_prev;
                        let a = beta * ab_prev.sqrt() / (1.0 - ab);
                        let b = (1.0 - ab_prev) * (1.0 - beta).sqrt() / (1.0 - ab);
                        let var = beta * (1.0 - ab_prev) / (1.0 - ab);
                        [a as f32, b as f32, var.sqrt() as f32, 0.0]
                    }
                    Sampler::Ddim { .. } => {
                        // x_prev = √ᾱ_prev·x̂0 + √(1−ᾱ_prev)·ε̂ with ε̂ = (x_t − √ᾱ_t·x̂0)/√(1−ᾱ_t).
                        let k = ((1.0 - ab_prev) / (1.0 - ab)).sqrt();
                        [(ab_prev.sqrt() - k * ab.sqrt()) as f32, k as f32, 0.0, 0.0]
                    }
                }
            })
            .collect();
        Ok(Self { timesteps, coefficients })
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.timesteps.len()
    }

    /// Whether the plan has no steps.
    pub fn is_empty(&self) -> bool {
        self.timesteps.is_empty()
    }

    /// The coefficient table `[steps, 4]` to upload once per run.
    pub fn table(&self) -> HostTensor {
        let data = self.coefficients.iter().flatten().copied().collect();
        HostTensor::new(&[self.len(), 4], data).expect("four coefficients per step")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_schedule_runs_from_signal_to_noise() {
        let s = Schedule::cosine(1000).unwrap();
        assert_eq!(s.len(), 1000);
        assert!(s.alphas_cumprod[0] > 0.9999 && s.alphas_cumprod[0] < 1.0);
        assert!(s.alphas_cumprod[999] < 1e-4);
        assert!(s.alphas_cumprod.windows(2).all(|w| w[1] < w[0]));
        assert!(Schedule::cosine(0).is_err());
    }

    #[test]
    fn plans_end_on_the_clean_estimate() {
        let s = Schedule::cosine(1000).unwrap();
        for sampler in [Sampler::Ddpm, Sampler::Ddim { steps: 50 }, Sampler::Ddim { steps: 1 }] {
            let p = SamplingPlan::new(&s, sampler).unwrap();
            assert_eq!(*p.timesteps.last().unwrap(), if p.len() > 1 { 0 } else { 999 });
            assert_eq!(p.timesteps[0], 999);
            assert!(p.timesteps.windows(2).all(|w| w[1] < w[0]));
            // The last step returns the model's x0: a = 1, b = 0, σ = 0.
            let last = p.coefficients.last().unwrap();
            assert!(
                (last[0] - 1.0).abs() < 1e-6 && last[1].abs() < 1e-6 && last[2] == 0.0,
                "{sampler:?}: {last:?}"
            );
        }
        assert_eq!(SamplingPlan::new(&s, Sampler::Ddpm).unwrap().len(), 1000);
        assert_eq!(SamplingPlan::new(&s, Sampler::Ddim { steps: 50 }).unwrap().len(), 50);
        assert!(SamplingPlan::new(&s, Sampler::Ddim { steps: 0 }).is_err());
        assert!(SamplingPlan::new(&s, Sampler::Ddim { steps: 1001 }).is_err());
    }

    #[test]
    fn ddpm_coefficients_match_the_posterior_of_the_forward_process() {
        // For x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε the posterior mean is unbiased in x0: with x_t built from
        // a known x0 and ε = 0, E[x_{t-1}] = √ᾱ_{t-1} x0.
        let s = Schedule::cosine(1000).unwrap();
        let p = SamplingPlan::new(&s, Sampler::Ddpm).unwrap();
        for i in [0usize, 500, 998] {
            let t = p.timesteps[i];
            let [a, b, _, _] = p.coefficients[i];
            let xt = s.alphas_cumprod[t].sqrt();
            let mean = f64::from(a) + f64::from(b) * xt;
            let want = s.alphas_cumprod[t - 1].sqrt();
            assert!((mean - want).abs() < 1e-5, "step {i}: {mean} vs {want}");
        }
    }
}
