"""Diffusion as src/diffusion computes it: the cosine schedule, the DDPM and DDIM sampling plans as
one update per step ``x_prev = a·x̂0 + b·x_t + σ·z``, the forward process for training, and the
reverse loop of an x0-predicting model with classifier-free guidance and the engine's Philox noise.

Coefficients are computed in float64 and rounded to float32, as the engine's plan table holds them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from . import rng

#: The cosine schedule's offset s (Nichol & Dhariwal 2021).
COSINE_OFFSET = 0.008
#: The largest β_t of the cosine schedule.
MAX_BETA = 0.999


def cosine_alphas_cumprod(steps: int) -> np.ndarray:
    """ᾱ_t of the cosine schedule for t = 0..T−1 (float64), each β_t clipped at 0.999."""
    if steps < 1:
        raise ValueError("the schedule needs at least one step")

    def f(t: float) -> float:
        c = math.cos(((t / steps) + COSINE_OFFSET) / (1.0 + COSINE_OFFSET) * (math.pi / 2))
        return c * c

    out, acc = np.empty(steps), 1.0
    for t in range(steps):
        beta = min(1.0 - f(t + 1.0) / f(float(t)), MAX_BETA)
        acc *= 1.0 - beta
        out[t] = acc
    return out


def ddim_timesteps(steps: int, k: int) -> list[int]:
    """The DDIM timesteps from T−1 down to 0, ``k`` of them spaced evenly (rounded half away from
    zero; one step: T−1 only), consecutive duplicates removed."""
    if not 1 <= k <= steps:
        raise ValueError(f"DDIM needs 1 to {steps} steps, got {k}")
    if k == 1:
        return [steps - 1]
    ts = [int(math.floor((steps - 1) * (k - 1 - i) / (k - 1) + 0.5)) for i in range(k)]
    return [t for i, t in enumerate(ts) if i == 0 or t != ts[i - 1]]


@dataclass(frozen=True)
class SamplingPlan:
    """The steps of one reverse run, timesteps descending, with ``[a, b, σ, 0]`` per step
    (float32): ``x_prev = a·x̂0 + b·x_t + σ·z``."""

    timesteps: tuple[int, ...]
    coefficients: np.ndarray  # [steps, 4] float32

    @staticmethod
    def ddpm(alphas_cumprod: np.ndarray) -> "SamplingPlan":
        """Ancestral sampling over every step with the posterior variance β̃_t."""
        ts = list(range(len(alphas_cumprod) - 1, -1, -1))
        rows = []
        for i, t in enumerate(ts):
            ab, ab_prev = _alpha_bars(alphas_cumprod, ts, i)
            beta = 1.0 - ab / ab_prev
            a = beta * math.sqrt(ab_prev) / (1.0 - ab)
            b = (1.0 - ab_prev) * math.sqrt(1.0 - beta) / (1.0 - ab)
            var = beta * (1.0 - ab_prev) / (1.0 - ab)
            rows.append([a, b, math.sqrt(var), 0.0])
        return SamplingPlan(tuple(ts), np.array(rows, dtype=np.float64).astype(np.float32))

    @staticmethod
    def ddim(alphas_cumprod: np.ndarray, k: int) -> "SamplingPlan":
        """Deterministic DDIM (η = 0) over ``k`` timesteps (:func:`ddim_timesteps`)."""
        return SamplingPlan.ddim_over(alphas_cumprod, ddim_timesteps(len(alphas_cumprod), k))

    @staticmethod
    def ddim_over(alphas_cumprod: np.ndarray, timesteps: list[int]) -> "SamplingPlan":
        """Deterministic DDIM (η = 0) over the given descending ``timesteps`` (e.g. a partial run
        from a moderate t down to 0)."""
        ts = list(timesteps)
        rows = []
        for i in range(len(ts)):
            ab, ab_prev = _alpha_bars(alphas_cumprod, ts, i)
            c = math.sqrt((1.0 - ab_prev) / (1.0 - ab))
            rows.append([math.sqrt(ab_prev) - c * math.sqrt(ab), c, 0.0, 0.0])
        return SamplingPlan(tuple(ts), np.array(rows, dtype=np.float64).astype(np.float32))

    def __len__(self) -> int:
        return len(self.timesteps)


def _alpha_bars(alphas_cumprod: np.ndarray, ts: list[int], i: int) -> tuple[float, float]:
    """(ᾱ at step i's timestep, ᾱ at the next step's timestep or 1 after the last)."""
    prev = float(alphas_cumprod[ts[i + 1]]) if i + 1 < len(ts) else 1.0
    return float(alphas_cumprod[ts[i]]), prev


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, alphas_cumprod: np.ndarray) -> torch.Tensor:
    """The forward process ``x_t = √ᾱ_t·x0 + √(1−ᾱ_t)·ε`` for ``x0: [B, ...]``, timesteps
    ``t: [B]`` (int64) and ``noise`` shaped like ``x0``."""
    ab = torch.as_tensor(alphas_cumprod, dtype=x0.dtype, device=x0.device)[t]
    ab = ab.reshape(-1, *([1] * (x0.dim() - 1)))
    return ab.sqrt() * x0 + (1 - ab).sqrt() * noise


def step_noise(shape, seed: int, step: int) -> torch.Tensor:
    """The noise z of step ``step`` (its index in the plan, not its timestep): the engine's
    ``randn(shape, seed, stream = step)``."""
    return rng.randn(shape, seed, step)


def initial_noise(shape, seed: int) -> torch.Tensor:
    """x_T: the engine's ``randn(shape, seed, stream = 2^64 − 1)``."""
    return rng.randn(shape, seed, rng.INITIAL_NOISE_STREAM)


def diffusion_step(x_t: torch.Tensor, x0: torch.Tensor, coefficients: np.ndarray, noise: torch.Tensor | None) -> torch.Tensor:
    """``a·x0 + b·x_t + σ·z`` for one plan row ``[a, b, σ, _]``; no noise is drawn where σ = 0."""
    a, b, sigma = (float(c) for c in coefficients[:3])
    out = a * x0 + b * x_t
    if sigma != 0.0:
        out = out + sigma * noise.to(out.dtype)
    return out


@dataclass
class SamplingTrace:
    """A reverse run: ``x0_hat[i]`` is the (guided) model output at step i, ``x[i]`` the state
    after step i; ``x[-1]`` is the sample."""

    x0_hat: list[torch.Tensor]
    x: list[torch.Tensor]


def guided(x0_cond: torch.Tensor, x0_uncond: torch.Tensor, guidance: float) -> torch.Tensor:
    """Classifier-free guidance on the x0 estimate: ``x̂0_u + g·(x̂0_c − x̂0_u)``."""
    return x0_uncond + guidance * (x0_cond - x0_uncond)


def sample(
    denoise: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    x_T: torch.Tensor,
    plan: SamplingPlan,
    seed: int,
) -> SamplingTrace:
    """Runs ``plan`` from ``x_T`` with ``denoise(x_t, t) → x̂0`` (``t: [B]`` float timesteps; any
    guidance lives inside ``denoise``). Step i's noise is the engine's stream i under ``seed``."""
    x = x_T
    trace = SamplingTrace([], [])
    for i, t in enumerate(plan.timesteps):
        ts = torch.full((x.shape[0],), float(t), dtype=x.dtype, device=x.device)
        x0 = denoise(x, ts)
        noise = step_noise(tuple(x.shape), seed, i) if plan.coefficients[i][2] != 0 else None
        x = diffusion_step(x, x0, plan.coefficients[i], noise)
        trace.x0_hat.append(x0)
        trace.x.append(x)
    return trace
