"""The DuetHOI modules exactly as docs/models.md defines them: PointNet2, ContactVAE, ArtPlanner,
ManiVAE, DualFormer and ProxiRefine. Attribute names are the ``state_dict`` names of the contract,
so ``module.state_dict()`` is the engine's weight file (``export.py``).

Units: metres and radians. Hand poses ``P`` are 96 rot6d numbers (16 joints, global orient first),
object states ``O = [α (3), β rot6d (6), γ (1)]``, object-centred wrist positions ``R = T − O^α``.
VAE heads return ``(μ, log σ²)``: the first half of the output is μ, the second log σ².
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from . import diffusion
from .config import ModelConfig, PointNetConfig, SetAbstraction
from .ops import (
    FULL,
    LAYER_NORM_EPS,
    DualBlock,
    LinearStack,
    SelfAttention,
    ball_query,
    farthest_point_sample,
    gather_rows,
    layer_norm,
    max_pool,
    modulate,
    sinusoidal_embedding,
)

#: Numbers in a rot6d hand pose P.
POSE_DIM = 96
#: Numbers in an object state O.
OBJECT_DIM = 10
#: Joints of a hand forward's output (16 rig joints, 5 fingertips).
HAND_JOINTS = 21
#: Proximity cue numbers per hand and frame: ``[joint − nearest (3), d, exp(−η d)]`` per joint.
CUE_DIM = 5 * HAND_JOINTS
#: Per-point features the object encoders read (the contact probability).
CONTACT_FEATURES = 1
#: DualFormer slots, in order.
STREAMS = ("z_l", "z_r", "R_l", "R_r", "O")
#: Std of the learned slot and role embeddings at initialisation.
EMBED_INIT_STD = 0.02


def split_gaussian(params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A VAE head's ``[..., 2L]`` output as ``(μ, log σ²)``, each ``[..., L]``."""
    return params.chunk(2, dim=-1)


def reparameterize(mu: torch.Tensor, logvar: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """``z = μ + σ·ε`` with ``σ = exp(log σ² / 2)``."""
    return mu + torch.exp(0.5 * logvar) * eps


def angle_features(gamma: torch.Tensor) -> torch.Tensor:
    """``[γ, sin γ, cos γ]`` of articulation values ``[...]`` → ``[..., 3]``."""
    return torch.stack([gamma, torch.sin(gamma), torch.cos(gamma)], dim=-1)


def frame_encoding(frames: int, dim: int, like: torch.Tensor) -> torch.Tensor:
    """Sinusoidal encoding of frame indices 0..N−1: ``[N, dim]`` in ``like``'s dtype and device."""
    return sinusoidal_embedding(torch.arange(frames, dtype=like.dtype, device=like.device), dim)


@dataclass
class SetAbstractionOutput:
    """One PointNet++ level's result for ``[B]`` clouds: ``centre_idx [B, m]`` (into the level's
    input points), ``neighbour_idx [B, m, k]`` (−1 for none), ``centres [B, m, 3]`` and pooled
    ``features [B, m, C_out]``."""

    centre_idx: torch.Tensor
    neighbour_idx: torch.Tensor
    centres: torch.Tensor
    features: torch.Tensor


class SetAbstractionLevel(nn.Module):
    """One PointNet++ level (``sa{ℓ}``): FPS centres, ball-query groups, ``mlp`` on
    ``[xyz − centre, features]`` with GELU after every layer, max over each group."""

    def __init__(self, level: SetAbstraction, in_features: int):
        super().__init__()
        self.level = level
        self.mlp = LinearStack([3 + in_features, *level.widths], act_after_last=True)

    def forward(self, points: torch.Tensor, features: torch.Tensor) -> SetAbstractionOutput:
        """``points: [B, n, 3]``, ``features: [B, n, C_in]``."""
        centre_idx = farthest_point_sample(points, min(self.level.centres, points.shape[1]))
        centres = gather_rows(points, centre_idx)
        neighbours = ball_query(points, centres, self.level.radius, self.level.k)
        relative = gather_rows(points, neighbours) - centres[:, :, None, :]
        grouped = torch.cat([relative, gather_rows(features, neighbours)], dim=-1)
        return SetAbstractionOutput(centre_idx, neighbours, centres, max_pool(self.mlp(grouped)))


class PointNet2(nn.Module):
    """PointNet++ object encoder: ``sa1 … saL`` then ``global_mlp`` (GELU after every layer) on
    ``[xyz, features]`` of the last centres and a max over them. ``features`` extra channels per
    input point (1, the contact probability, wherever the models use it)."""

    def __init__(self, config: PointNetConfig, features: int = CONTACT_FEATURES):
        super().__init__()
        channels = features
        self.level_names = []
        for i, level in enumerate(config.sa, start=1):
            self.add_module(f"sa{i}", SetAbstractionLevel(level, channels))
            self.level_names.append(f"sa{i}")
            channels = level.widths[-1]
        self.global_mlp = LinearStack([3 + channels, *config.global_mlp], act_after_last=True)

    def levels(self, points: torch.Tensor, features: torch.Tensor) -> list[SetAbstractionOutput]:
        """Every level's output for ``points: [B, M, 3]`` (metres), ``features: [B, M, F]``."""
        out = []
        for name in self.level_names:
            level = getattr(self, name)(points, features)
            out.append(level)
            points, features = level.centres, level.features
        return out

    def forward(self, points: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        """``points: [B, M, 3]``, ``features: [B, M, F]`` → global feature ``[B, out_dim]``."""
        last = self.levels(points, features)[-1]
        return max_pool(self.global_mlp(torch.cat([last.centres, last.features], dim=-1)))


class ContactEncoder(nn.Module):
    """``q(z_C | C, O, T)``: ``point_mlp`` on ``[xyz, C_m]`` (GELU after each layer), max over
    points, then ``head`` on ``[pooled, text]``."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config.contact
        self.point_mlp = LinearStack([3 + 1, c.point_hidden, c.hidden], act_after_last=True)
        self.head = LinearStack([c.hidden + config.text_dim, c.hidden, 2 * c.latent])

    def forward(self, points: torch.Tensor, contact: torch.Tensor, text: torch.Tensor):
        """``points: [B, M, 3]``, ``contact: [B, M]`` (0/1 labels), ``text: [B, text_dim]`` →
        ``(μ, log σ²)``, each ``[B, latent]``."""
        pooled = max_pool(self.point_mlp(torch.cat([points, contact[..., None]], dim=-1)))
        return split_gaussian(self.head(torch.cat([pooled, text], dim=-1)))


class ContactDecoder(nn.Module):
    """``D_C(z; O, T)``: per point ``mlp`` on ``[xyz, z, text_proj(text)]`` → contact logit."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        c = config.contact
        self.text_proj = nn.Linear(config.text_dim, c.text_proj)
        self.mlp = LinearStack([3 + c.latent + c.text_proj, c.hidden, c.hidden, 1])

    def forward(self, points: torch.Tensor, z: torch.Tensor, text: torch.Tensor) -> torch.Tensor:
        """``points: [B, M, 3]``, ``z: [B, latent]``, ``text: [B, text_dim]`` → logits ``[B, M]``."""
        m = points.shape[1]
        per_point = [z[:, None, :].expand(-1, m, -1), self.text_proj(text)[:, None, :].expand(-1, m, -1)]
        return self.mlp(torch.cat([points, *per_point], dim=-1))[..., 0]


class ContactVAE(nn.Module):
    """ContactVAE (``contact``): per-point contact probabilities ``Ĉ = sigmoid(logit)`` of the
    object's M points from the instruction."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.encoder = ContactEncoder(config)
        self.decoder = ContactDecoder(config)

    def forward(self, points, contact, text, eps):
        """Training pass: ``(logits [B, M], μ, log σ²)`` with ``z = μ + σ·eps``, ``eps: [B, latent]``."""
        mu, logvar = self.encoder(points, contact, text)
        return self.decoder(points, reparameterize(mu, logvar, eps), text), mu, logvar


class ArtPlanner(nn.Module):
    """ArtPlanner (``art``): a conditional VAE with a conditional prior over the articulation
    trajectory ``γ_{1:N}`` (radians or metres)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        a, n = config.art, config.frames
        self.object_encoder = PointNet2(config.pointnet)
        self.cond = LinearStack([config.pointnet.out_dim + config.text_dim + 3, a.hidden, a.hidden])
        self.posterior = LinearStack([n + a.hidden, a.hidden, 2 * a.latent])
        self.prior = LinearStack([a.hidden, a.hidden, 2 * a.latent])
        self.decoder = LinearStack([a.latent + a.hidden, a.hidden, n])

    def condition(self, points, contact_prob, text, gamma1) -> torch.Tensor:
        """``c``: ``points [B, M, 3]``, ``contact_prob [B, M]``, ``text [B, text_dim]``, initial
        articulation ``gamma1 [B]`` → ``[B, hidden]``."""
        geometry = self.object_encoder(points, contact_prob[..., None])
        return self.cond(torch.cat([geometry, text, angle_features(gamma1)], dim=-1))

    def posterior_params(self, gamma: torch.Tensor, c: torch.Tensor):
        """``q(z_A | γ_{1:N}, c)``: ``gamma [B, N]`` → ``(μ, log σ²)`` ``[B, latent]``."""
        return split_gaussian(self.posterior(torch.cat([gamma, c], dim=-1)))

    def prior_params(self, c: torch.Tensor):
        """``p(z_A | c)`` → ``(μ, log σ²)`` ``[B, latent]``."""
        return split_gaussian(self.prior(c))

    def decode(self, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """``γ̄_{1:N} = D_A(z; c)``: ``z [B, latent]`` → ``[B, N]``."""
        return self.decoder(torch.cat([z, c], dim=-1))

    def forward(self, points, contact_prob, text, gamma, eps):
        """Training pass on ground truth ``gamma [B, N]``: ``(γ̄ [B, N], (μ_q, log σ²_q), (μ_p,
        log σ²_p))`` with the posterior sample ``z = μ_q + σ_q·eps``."""
        c = self.condition(points, contact_prob, text, gamma[:, 0])
        q = self.posterior_params(gamma, c)
        return self.decode(reparameterize(*q, eps), c), q, self.prior_params(c)

    def plan(self, points, contact_prob, text, gamma1, eps=None) -> torch.Tensor:
        """Inference: decode the prior mean, or the prior sample ``μ_p + σ_p·eps`` when ``eps
        [B, latent]`` is given (the engine draws it on stream 2^64 − 3) → ``γ̄ [B, N]``."""
        c = self.condition(points, contact_prob, text, gamma1)
        mu, logvar = self.prior_params(c)
        return self.decode(mu if eps is None else reparameterize(mu, logvar, eps), c)


class ManiVAE(nn.Module):
    """ManiVAE (``mani``): one hand pose per (frame, hand) as a token, in canonical right-hand
    space, conditioned on the wrist position ``R`` and the object points at that frame."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        m = config.mani
        self.point_encoder = LinearStack([3, m.point_hidden, m.point_feat], act_after_last=True)
        self.encoder = LinearStack([POSE_DIM + 3 + m.point_feat, m.hidden, m.hidden, 2 * m.latent])
        self.decoder = LinearStack([m.latent + 3 + m.point_feat, m.hidden, m.hidden, POSE_DIM])

    def object_feature(self, points: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
        """``g``: object points rotated and articulated for the frame, not translated, ``[..., K, 3]``,
        and the object-centred wrist ``r [..., 3]`` → ``[..., point_feat]`` (the points are taken
        relative to the wrist first)."""
        return max_pool(self.point_encoder(points - r[..., None, :]))

    def encode(self, pose: torch.Tensor, r: torch.Tensor, points: torch.Tensor):
        """``q(z | P, R, O_i)``: ``pose [..., 96]`` → ``(μ, log σ²)`` ``[..., latent]``."""
        g = self.object_feature(points, r)
        return split_gaussian(self.encoder(torch.cat([pose, r, g], dim=-1)))

    def decode(self, z: torch.Tensor, r: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``P̂ = D_M(z, R, O_i)``: ``z [..., latent]`` → rot6d ``[..., 96]`` (not orthonormalised)."""
        g = self.object_feature(points, r)
        return self.decoder(torch.cat([z, r, g], dim=-1))

    def forward(self, pose, r, points, eps):
        """Training pass: ``(P̂, μ, log σ²)`` with ``z = μ + σ·eps``."""
        mu, logvar = self.encode(pose, r, points)
        return self.decode(reparameterize(mu, logvar, eps), r, points), mu, logvar


class StreamStats(nn.Module):
    """Training statistics of one DualFormer stream: buffers ``mean`` and ``std``, ``[dim_a]``."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))


class DualFormer(nn.Module):
    """DualFormer (``dual``): the x0-predicting denoiser over the ``[B, N, 5, d]`` token grid of
    the streams ``z_l, z_r, R_l, R_r, O``.

    The network works in standardised units: ``x`` is the five streams concatenated in slot order,
    ``[B, N, 2·latent + 16]``, each standardised with ``stats``. Key masks ``[B, N, 5]`` (1 =
    present) mark absent hands; absent entries of ``x_t`` are replaced by zeros before the
    network reads them and absent entries of ``x̂0`` are zeros.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        d, cfg = config.dual.dim, config.dual
        self.dims = config.stream_dims
        self.slot_restricted_heads = cfg.slot_restricted_heads
        self.stats = nn.Module()
        for a, dim_a in self.dims.items():
            self.stats.add_module(a, StreamStats(dim_a))
        self.in_proj = nn.ModuleDict({a: nn.Linear(dim_a, d) for a, dim_a in self.dims.items()})
        self.slot_embed = nn.Parameter(torch.randn(len(STREAMS), d) * EMBED_INIT_STD)
        self.text_proj = nn.Linear(config.text_dim, d)
        self.object_encoder = PointNet2(config.pointnet)
        self.object_proj = nn.Linear(config.pointnet.out_dim, d)
        self.time_mlp = LinearStack([d, d, d])
        self.art_proj = nn.Linear(3, d)
        self.blocks = nn.ModuleList(
            DualBlock(d, cfg.heads, cfg.mlp_ratio, flattened=cfg.flattened) for _ in range(cfg.blocks)
        )
        self.final_ada = nn.Linear(d, 2 * d)
        head_in = d if cfg.slot_restricted_heads else len(STREAMS) * d
        self.out_proj = nn.ModuleDict({a: nn.Linear(head_in, dim_a) for a, dim_a in self.dims.items()})
        for layer in (self.final_ada, *self.out_proj.values()):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    @property
    def width(self) -> int:
        """Width of the packed streams ``x``."""
        return sum(self.dims.values())

    def split_streams(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``[..., width]`` → one tensor per stream, in slot order."""
        return dict(zip(STREAMS, x.split(list(self.dims.values()), dim=-1)))

    def stream_mask(self, key_mask: torch.Tensor) -> torch.Tensor:
        """Key mask ``[B, N, 5]`` → presence of every entry of ``x``, ``[B, N, width]`` (bool)."""
        widths = torch.tensor(list(self.dims.values()), device=key_mask.device)
        return torch.repeat_interleave(key_mask != 0, widths, dim=-1)

    def _stat(self, name: str) -> torch.Tensor:
        return torch.cat([getattr(getattr(self.stats, a), name) for a in STREAMS])

    def standardise(self, x_raw: torch.Tensor) -> torch.Tensor:
        """Raw streams (metres, radians, token units) → standardised units: ``(x − mean)/std``."""
        return (x_raw - self._stat("mean").to(x_raw)) / self._stat("std").to(x_raw)

    def destandardise(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised units → raw streams: ``x·std + mean``."""
        return x * self._stat("std").to(x) + self._stat("mean").to(x)

    def encode_object(self, points: torch.Tensor, contact_prob: torch.Tensor) -> torch.Tensor:
        """``object_encoder`` on ``points [B, M, 3]`` and ``Ĉ [B, M]`` → ``[B, pointnet out]``
        (constant over the sampling steps)."""
        return self.object_encoder(points, contact_prob[..., None])

    def condition(self, t, text, object_feature, art_ref) -> torch.Tensor:
        """``c_i``: timesteps ``t [B]``, ``text [B, text_dim]`` (zeros = the null condition),
        ``object_feature [B, F]``, ArtPlanner reference ``art_ref [B, N]`` → ``[B, N, d]``."""
        d = self.text_proj.out_features
        time = self.time_mlp(sinusoidal_embedding(t.to(text.dtype), d))
        global_part = self.text_proj(text) + self.object_proj(object_feature) + time
        return global_part[:, None, :] + self.art_proj(angle_features(art_ref))

    def denoise(self, x_t: torch.Tensor, cond: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """The network under a condition: ``x_t [B, N, width]`` (standardised), ``cond [B, N, d]``,
        ``key_mask [B, N, 5]`` → ``x̂0 [B, N, width]`` (standardised)."""
        b, n, _ = x_t.shape
        if key_mask is None:
            key_mask = x_t.new_ones(b, n, len(STREAMS))
        present = self.stream_mask(key_mask)
        x = torch.where(present, x_t, torch.zeros_like(x_t))
        tokens = torch.stack([self.in_proj[a](xa) for a, xa in self.split_streams(x).items()], dim=2)
        d = tokens.shape[-1]
        tokens = tokens + frame_encoding(n, d, tokens)[None, :, None, :] + self.slot_embed[None, None]
        for block in self.blocks:
            tokens = block(tokens, cond, key_mask)
        shift, scale = self.final_ada(F.silu(cond)).chunk(2, dim=-1)
        h = modulate(layer_norm(tokens), shift, scale)
        if self.slot_restricted_heads:
            outs = [self.out_proj[a](h[:, :, i]) for i, a in enumerate(STREAMS)]
        else:
            flat = h.reshape(b, n, len(STREAMS) * d)
            outs = [self.out_proj[a](flat) for a in STREAMS]
        x0 = torch.cat(outs, dim=-1)
        return torch.where(present, x0, torch.zeros_like(x0))

    def forward(self, x_t, t, text, points, contact_prob, art_ref, key_mask=None) -> torch.Tensor:
        """``x̂0 = D_θ(x_t, c_D)``: ``x_t [B, N, width]``, ``t [B]``, ``text [B, text_dim]``,
        ``points [B, M, 3]``, ``contact_prob [B, M]``, ``art_ref [B, N]``, ``key_mask [B, N, 5]``."""
        cond = self.condition(t, text, self.encode_object(points, contact_prob), art_ref)
        return self.denoise(x_t, cond, key_mask)

    def sample(self, x_T, plan, seed, guidance, text, points, contact_prob, art_ref, key_mask=None):
        """A reverse run (``diffusion.sample``) with classifier-free guidance ``g``: the
        unconditional branch has zero text; with ``g = 1`` only the conditional one runs.
        Returns the :class:`diffusion.SamplingTrace` in standardised units."""
        object_feature = self.encode_object(points, contact_prob)

        def denoise(x, t):
            x0_c = self.denoise(x, self.condition(t, text, object_feature, art_ref), key_mask)
            if guidance == 1.0:
                return x0_c
            uncond = self.condition(t, torch.zeros_like(text), object_feature, art_ref)
            return diffusion.guided(x0_c, self.denoise(x, uncond, key_mask), guidance)

        return diffusion.sample(denoise, x_T, plan, seed)


class RefineBlock(nn.Module):
    """A pre-LN transformer block of ProxiRefine: ``x + attn(norm1(x))``, then ``x + mlp(norm2(x))``,
    attention over all 2N hand tokens of a sequence."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.attn = SelfAttention(dim, heads, FULL)
        self.norm2 = nn.LayerNorm(dim, eps=LAYER_NORM_EPS)
        self.mlp = LinearStack([dim, mlp_ratio * dim, dim])

    def forward(self, x: torch.Tensor, presence: torch.Tensor | None) -> torch.Tensor:
        """``x: [B, N, 2, d]``, ``presence: [B, N, 2]`` → ``[B, N, 2, d]``."""
        x = x + self.attn(self.norm1(x), presence)
        return x + self.mlp(self.norm2(x))


class ProxiRefine(nn.Module):
    """ProxiRefine (``refine``): residuals ΔR and Δrot6d for both hands from the generated motion
    and joint-level proximity cues, the object track fixed. World space; hand-role slots 0 = left,
    1 = right."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        r = config.refine
        self.in_proj = nn.Linear(3 + POSE_DIM + CUE_DIM + OBJECT_DIM, r.dim)
        self.role_embed = nn.Parameter(torch.randn(2, r.dim) * EMBED_INIT_STD)
        self.blocks = nn.ModuleList(RefineBlock(r.dim, r.heads, r.mlp_ratio) for _ in range(r.blocks))
        self.head_r = nn.Linear(r.dim, 3)
        self.head_p = nn.Linear(r.dim, POSE_DIM)
        for head in (self.head_r, self.head_p):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def forward(self, r, pose, cue, obj, presence=None):
        """``r [B, N, 2, 3]`` (object-centred wrists), ``pose [B, N, 2, 96]``, ``cue [B, N, 2, 105]``,
        ``obj [B, N, 10]``, ``presence [B, N, 2]`` (1 = hand present) → refined ``(R [B, N, 2, 3],
        P [B, N, 2, 96])``; the refined pose is decoded by Gram–Schmidt downstream."""
        obj2 = obj[:, :, None, :].expand(-1, -1, 2, -1)
        x = self.in_proj(torch.cat([r, pose, cue, obj2], dim=-1))
        n, d = x.shape[1], x.shape[-1]
        x = x + frame_encoding(n, d, x)[None, :, None, :] + self.role_embed[None, None]
        for block in self.blocks:
            x = block(x, presence)
        return r + self.head_r(x), pose + self.head_p(x)


def proximity_cues(joints: torch.Tensor, nearest: torch.Tensor, eta: float, mask_distance: float):
    """Joint-level proximity cues: ``joints [..., 21, 3]`` and their nearest object-surface points
    ``nearest [..., 21, 3]`` (metres) → ``(cue [..., 105], mask [..., 21])``. Per joint the cue is
    ``[joint − nearest (3), d, exp(−η d)]`` with ``d = |joint − nearest|``; the mask (bool) is
    ``d < mask_distance``."""
    offset = joints - nearest
    d = offset.norm(dim=-1, keepdim=True)
    cue = torch.cat([offset, d, torch.exp(-eta * d)], dim=-1)
    return cue.flatten(-2), d[..., 0] < mask_distance


#: The modules of a DuetHOI model by state_dict prefix.
MODULES = {
    "contact": ContactVAE,
    "art": ArtPlanner,
    "mani": ManiVAE,
    "dual": DualFormer,
    "refine": ProxiRefine,
}


def build_module(name: str, config: ModelConfig) -> nn.Module:
    """The module ``name`` (a key of :data:`MODULES`, or ``pointnet2`` for a stand-alone object
    encoder with one feature channel) under ``config``."""
    if name == "pointnet2":
        return PointNet2(config.pointnet)
    if name not in MODULES:
        raise ValueError(f"unknown module {name!r}; known: pointnet2, {', '.join(MODULES)}")
    return MODULES[name](config)


class DuetHOI(nn.Module):
    """The whole model as one weight file: ``contact``, ``art``, ``mani``, ``dual`` and ``refine``,
    less the modules the ablation switches remove (``no_contact``, ``no_art``, ``no_refine``)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        ab = config.ablation
        removed = {"contact": ab.no_contact, "art": ab.no_art, "refine": ab.no_refine}
        for name, cls in MODULES.items():
            if not removed.get(name, False):
                self.add_module(name, cls(config))
