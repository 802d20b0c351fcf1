"""The paper's objectives (docs/models.md, "Losses"), one function per module, each returning a dict
of its terms and ``total``.

Reductions: a squared L2 norm ``‖a − b‖²`` is summed over the coordinates of one item (a pose
vector, a vertex, a joint, a wrist position) and averaged over items (samples, frames, hands,
vertices); "MSE" averages over every entry; KL terms are summed over latent dimensions and averaged
over samples.
"""
from __future__ import annotations

from typing import Callable

import torch
import torch.nn.functional as F

from .config import LossConfig
from .hand import HandOutput
from .models import STREAMS, DualFormer
from .rotation import geodesic_angle, rot6d_to_matrix


def kl_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """``KL(N(μ, σ²) ‖ N(0, I)) = ½ Σ (μ² + σ² − 1 − log σ²)`` over the last axis → ``[...]``."""
    return 0.5 * (mu.square() + logvar.exp() - 1 - logvar).sum(-1)


def kl_gaussians(mu_q, logvar_q, mu_p, logvar_p) -> torch.Tensor:
    """``KL(q ‖ p)`` of diagonal Gaussians, ``½ Σ (log σ²_p − log σ²_q + (σ²_q + (μ_q − μ_p)²)/σ²_p − 1)``
    over the last axis → ``[...]``."""
    return 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p).square()) / logvar_p.exp() - 1).sum(-1)


def dice_loss(prob: torch.Tensor, target: torch.Tensor, eps: float) -> torch.Tensor:
    """``1 − (2 Σ Ĉ C + ε)/(Σ Ĉ + Σ C + ε)`` over the last axis (points) → ``[...]``."""
    return 1 - (2 * (prob * target).sum(-1) + eps) / (prob.sum(-1) + target.sum(-1) + eps)


def contact_loss(logits, target, mu, logvar, weights: LossConfig) -> dict[str, torch.Tensor]:
    """ContactVAE: ``BCE + Dice + β_C·KL`` for ``logits, target: [B, M]`` (target 0/1) and the
    posterior ``(μ, log σ²)``. BCE is averaged over points, Dice taken per sample."""
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none").mean(-1).mean()
    dice = dice_loss(torch.sigmoid(logits), target, weights.dice_eps).mean()
    kl = kl_standard_normal(mu, logvar).mean()
    return {"bce": bce, "dice": dice, "kl": kl, "total": bce + dice + weights.contact_kl * kl}


def art_loss(gamma_bar, gamma, posterior, prior, weights: LossConfig) -> dict[str, torch.Tensor]:
    """ArtPlanner: ``L1(γ̄, γ) + β_A·KL(q ‖ p)`` for ``gamma_bar, gamma: [B, N]`` and the
    ``(μ, log σ²)`` pairs of posterior and prior."""
    traj = (gamma_bar - gamma).abs().mean()
    kl = kl_gaussians(*posterior, *prior).mean()
    return {"traj": traj, "kl": kl, "total": traj + weights.art_kl * kl}


def mani_loss(
    pose_hat: torch.Tensor,
    pose: torch.Tensor,
    mu: torch.Tensor,
    logvar: torch.Tensor,
    hand_forward: Callable[[torch.Tensor], HandOutput],
    weights: LossConfig,
) -> dict[str, torch.Tensor]:
    """ManiVAE: ``‖P − P̂‖² + ‖V(P̂) − V(P)‖² + ‖J(P̂) − J(P)‖² + β_M·KL`` for rot6d poses
    ``[S, 96]``. ``hand_forward(pose [S, 96])`` returns the hand's vertices and 21 joints for a pose
    (the caller fixes shape and wrist, e.g. ``lambda p: hand(p, zeros, betas)``)."""
    param = (pose_hat - pose).square().sum(-1).mean()
    out_hat, out = hand_forward(pose_hat), hand_forward(pose)
    vertex = (out_hat.vertices - out.vertices).square().sum(-1).mean()
    joint = (out_hat.joints - out.joints).square().sum(-1).mean()
    kl = kl_standard_normal(mu, logvar).mean()
    return {"param": param, "vertex": vertex, "joint": joint, "kl": kl,
            "total": param + vertex + joint + weights.mani_kl * kl}


def dual_loss(model: DualFormer, x0_hat, x0, key_mask, weights: LossConfig) -> dict[str, torch.Tensor]:
    """DualFormer: per-stream MSE in standardised units over present entries, summed over the five
    streams, plus ``λ_rot`` × the geodesic angle (radians, averaged over present frames) between the
    de-standardised object rotations. ``x0_hat, x0: [B, N, width]``, ``key_mask: [B, N, 5]``."""
    present = model.stream_mask(key_mask).to(x0.dtype)
    sq = (x0_hat - x0).square() * present
    terms = {}
    for a, err, mask in zip(STREAMS, model.split_streams(sq).values(), model.split_streams(present).values()):
        terms[a] = err.sum() / mask.sum().clamp_min(1)
    rot_hat = rot6d_to_matrix(model.split_streams(model.destandardise(x0_hat))["O"][..., 3:9])
    rot = rot6d_to_matrix(model.split_streams(model.destandardise(x0))["O"][..., 3:9])
    o_present = key_mask[..., STREAMS.index("O")].to(x0.dtype)
    terms["rot"] = (geodesic_angle(rot_hat, rot) * o_present).sum() / o_present.sum().clamp_min(1)
    stream = sum(terms[a] for a in STREAMS)
    return {**terms, "stream": stream, "total": stream + weights.rot * terms["rot"]}


def refine_loss(
    r_ref, r, pose_ref, pose, joints_ref, surface_targets, proximity_mask, presence, weights: LossConfig
) -> dict[str, torch.Tensor]:
    """ProxiRefine: ``λ_R·‖R_ref − R‖² + λ_P·‖P_ref − P‖² + λ_contact·L_contact``.

    ``r_ref, r: [B, N, 2, 3]``; ``pose_ref, pose: [B, N, 2, 96]``; ``joints_ref: [B, N, 2, 21, 3]``
    (joints of the refined hands); ``surface_targets: [B, N, 2, 21, 3]`` (nearest surface points of
    the DualFormer output's joints); ``proximity_mask: [B, N, 2, 21]`` (those joints' ``d <
    mask_distance``); ``presence: [B, N, 2]``. ``L_contact`` is the L1 distance of each selected
    joint of a present hand, summed and divided by ``max(|K|, 1)``.
    """
    hands = presence.to(r.dtype)
    count = hands.sum().clamp_min(1)
    loss_r = ((r_ref - r).square().sum(-1) * hands).sum() / count
    loss_p = ((pose_ref - pose).square().sum(-1) * hands).sum() / count
    selected = proximity_mask.to(r.dtype) * hands[..., None]
    l1 = (joints_ref - surface_targets).abs().sum(-1)
    contact = (l1 * selected).sum() / selected.sum().clamp_min(1)
    total = weights.refine_r * loss_r + weights.refine_p * loss_p + weights.refine_contact * contact
    return {"r": loss_r, "p": loss_p, "contact": contact, "total": total}
