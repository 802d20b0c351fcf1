"""The engine's op semantics in torch (src/backend, src/nn, src/pointnet): grid attention with
skipped key masks, the sinusoidal embedding, adaLN modulation, the layers and the DualFormer block,
and the PointNet++ point-cloud ops. Every function here computes what the engine's op of the same
name computes; the models in ``models.py`` are built from nothing else.

Token grids are ``[batch, frames, slots, dim]``; key masks ``[batch, frames, slots]`` hold 1 for a
token that may be attended and 0 for one that may not (an absent hand).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

#: Epsilon of every layer norm in the DuetHOI modules (src/nn/dual_block.rs).
LAYER_NORM_EPS = 1e-6

#: Attention within one frame: the ``slots`` tokens of each (batch, frame).
SLOT = "slot"
#: Attention within one slot: the ``frames`` tokens of each (batch, slot).
TEMPORAL = "temporal"
#: Attention over all ``frames · slots`` tokens of one batch element (the flattened ablation).
FULL = "full"

#: Max period of every sinusoidal embedding (timesteps and frame indices).
MAX_PERIOD = 10_000.0


def _to_sequences(t: torch.Tensor, axis: str) -> torch.Tensor:
    """``[b, n, s, ...] → [sequences, len, ...]`` for ``axis``."""
    b, n, s = t.shape[:3]
    rest = t.shape[3:]
    if axis == SLOT:
        return t.reshape(b * n, s, *rest)
    if axis == TEMPORAL:
        return t.transpose(1, 2).reshape(b * s, n, *rest)
    if axis == FULL:
        return t.reshape(b, n * s, *rest)
    raise ValueError(f"attention axis must be {SLOT!r}, {TEMPORAL!r} or {FULL!r}, got {axis!r}")


def _from_sequences(t: torch.Tensor, axis: str, b: int, n: int, s: int) -> torch.Tensor:
    """Inverse of :func:`_to_sequences`."""
    rest = t.shape[2:]
    if axis == TEMPORAL:
        return t.reshape(b, s, n, *rest).transpose(1, 2)
    return t.reshape(b, n, s, *rest)


def grid_attention(
    q: torch.Tensor,
    k: torch.Tensor,
    v: torch.Tensor,
    heads: int,
    axis: str,
    key_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Multi-head scaled dot-product attention over the sequences ``axis`` cuts out of a grid.

    ``q, k, v: [b, n, s, dim]``; ``dim`` splits into ``heads`` consecutive blocks; the scale is
    ``1/sqrt(dim/heads)``. Masked keys are skipped, so whatever values they hold (NaN included)
    cannot reach another token; a query whose keys are all masked gets zeros. Returns the
    concatenated per-head outputs ``[b, n, s, dim]``.
    """
    b, n, s, dim = q.shape
    if dim % heads:
        raise ValueError(f"{heads} heads do not divide dim {dim}")
    hd = dim // heads

    def split_heads(t):
        seq = _to_sequences(t, axis)
        return seq.reshape(seq.shape[0], seq.shape[1], heads, hd).transpose(1, 2)

    qs, ks, vs = split_heads(q), split_heads(k), split_heads(v)
    scores = (qs @ ks.transpose(-1, -2)) * (1.0 / math.sqrt(hd))
    if key_mask is None:
        weights = torch.softmax(scores, dim=-1)
    else:
        valid = _to_sequences(key_mask, axis) != 0  # [sequences, len]
        any_valid = valid.any(dim=-1)[:, None, None, None]
        keep = valid[:, None, None, :]
        scores = torch.where(keep, scores, float("-inf"))
        # A fully masked row would be all -inf; give it finite scores, then zero its weights.
        scores = torch.where(any_valid, scores, torch.zeros_like(scores))
        weights = torch.where(any_valid, torch.softmax(scores, dim=-1), torch.zeros_like(scores))
        vs = torch.where(valid[:, None, :, None], vs, torch.zeros_like(vs))
    out = (weights @ vs).transpose(1, 2)  # [sequences, len, heads, hd]
    out = out.reshape(out.shape[0], out.shape[1], dim)
    return _from_sequences(out, axis, b, n, s)


def sinusoidal_embedding(positions: torch.Tensor, dim: int, max_period: float = MAX_PERIOD) -> torch.Tensor:
    """Sinusoidal embedding of ``positions: [n]`` (timesteps or frame indices) into ``[n, dim]``.

    The row is ``[cos(p·f_0) … cos(p·f_{h−1}), sin(p·f_0) … sin(p·f_{h−1})]`` with ``h = dim/2``
    and ``f_j = exp(−ln(max_period)·j/h)``; an odd ``dim`` ends in a zero column. The frequencies
    and the arguments ``p·f_j`` are rounded to float32 exactly as the engine computes them; cos and
    sin are then evaluated in the dtype of ``positions`` (a float64 reference stays exact past that
    point).
    """
    if positions.dim() != 1:
        raise ValueError(f"positions must be [n], got {tuple(positions.shape)}")
    if dim < 2:
        raise ValueError(f"sinusoidal dim {dim} is too small (at least 2)")
    half = dim // 2
    dtype = positions.dtype if positions.dtype.is_floating_point else torch.float32
    ln = torch.tensor(np.float32(np.log(np.float32(max_period))), dtype=torch.float32)
    j = torch.arange(half, dtype=torch.float32, device=positions.device)
    freqs = torch.exp((-ln * j) / np.float32(half))
    args = (positions.to(torch.float32)[:, None] * freqs[None, :]).to(dtype)
    out = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        out = torch.cat([out, torch.zeros_like(out[:, :1])], dim=-1)
    return out


def layer_norm(x: torch.Tensor, eps: float = LAYER_NORM_EPS) -> torch.Tensor:
    """Layer norm over the last axis without affine parameters."""
    return F.layer_norm(x, x.shape[-1:], eps=eps)


def _per_group(m: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """A modulation ``x.shape[..k] ++ [dim]`` viewed so it broadcasts over ``x``'s trailing token axes."""
    return m.reshape(*m.shape[:-1], *([1] * (x.dim() - m.dim())), m.shape[-1])


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """adaLN modulation ``x·(1+scale)+shift``; ``shift, scale: x.shape[..k] ++ [dim]``."""
    return x * (1 + _per_group(scale, x)) + _per_group(shift, x)


def gated_residual(x: torch.Tensor, gate: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """adaLN-Zero gated residual ``x + gate·y``; ``gate`` broadcasts as in :func:`modulate`."""
    return x + _per_group(gate, x) * y


class LinearStack(nn.Module):
    """``MLP(w_0 → w_1 → … → w_L)`` of docs/models.md: ``layers.{i}`` are ``Linear(w_i, w_{i+1})``
    with GELU between layers, and after the last one too when ``act_after_last``."""

    def __init__(self, widths: list[int] | tuple[int, ...], act_after_last: bool = False):
        super().__init__()
        if len(widths) < 2:
            raise ValueError(f"an MLP needs at least two widths, got {list(widths)}")
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:]))
        self.act_after_last = act_after_last

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[.., w_0] → [.., w_L]``."""
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if self.act_after_last or i + 1 < len(self.layers):
                x = F.gelu(x)
        return x


class Mlp(nn.Module):
    """The transformer MLP of src/nn/layers.rs: ``fc2(GELU(fc1(x)))``, ``dim → hidden → dim``."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[.., dim] → [.., dim]``."""
        return self.fc2(F.gelu(self.fc1(x)))


class SelfAttention(nn.Module):
    """Self-attention along ``axis`` of a ``[b, n, s, dim]`` grid: fused ``qkv`` (``dim → 3·dim``,
    q then k then v), :func:`grid_attention`, output projection ``proj``."""

    def __init__(self, dim: int, heads: int, axis: str):
        super().__init__()
        if dim % heads:
            raise ValueError(f"{heads} heads do not divide dim {dim}")
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.heads = heads
        self.axis = axis

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """``x: [b, n, s, dim]``, ``key_mask: [b, n, s]`` → ``[b, n, s, dim]``."""
        q, k, v = self.qkv(x).chunk(3, dim=-1)
        return self.proj(grid_attention(q, k, v, self.heads, self.axis, key_mask))


class DualBlock(nn.Module):
    """The DualFormer block (src/nn/dual_block.rs): adaLN-Zero slot attention, then temporal
    attention, then MLP, modulated per frame.

    ``ada_ln`` maps ``SiLU(c)`` to nine chunks, (shift, scale, gate) × (slot attention, temporal
    attention, MLP). It starts at zero, which makes the block the identity. ``flattened`` makes
    both attentions run over all ``frames · slots`` tokens (the paper's ablation).
    """

    def __init__(self, dim: int, heads: int, mlp_ratio: int, flattened: bool = False):
        super().__init__()
        slot_axis, temporal_axis = (FULL, FULL) if flattened else (SLOT, TEMPORAL)
        self.ada_ln = nn.Linear(dim, 9 * dim)
        self.slot_attn = SelfAttention(dim, heads, slot_axis)
        self.temporal_attn = SelfAttention(dim, heads, temporal_axis)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        nn.init.zeros_(self.ada_ln.weight)
        nn.init.zeros_(self.ada_ln.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """``x: [b, n, s, d]``, ``cond: [b, n, d]`` (per frame), ``key_mask: [b, n, s]`` → ``[b, n, s, d]``."""
        (
            shift_slot, scale_slot, gate_slot,
            shift_temporal, scale_temporal, gate_temporal,
            shift_mlp, scale_mlp, gate_mlp,
        ) = self.ada_ln(F.silu(cond)).chunk(9, dim=-1)  # fmt: skip
        x = gated_residual(x, gate_slot, self.slot_attn(modulate(layer_norm(x), shift_slot, scale_slot), key_mask))
        h = modulate(layer_norm(x), shift_temporal, scale_temporal)
        x = gated_residual(x, gate_temporal, self.temporal_attn(h, key_mask))
        return gated_residual(x, gate_mlp, self.mlp(modulate(layer_norm(x), shift_mlp, scale_mlp)))


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``|a_i − b_j|²`` for ``a: [batch, p, 3]``, ``b: [batch, q, 3]`` → ``[batch, p, q]``, in
    float32 and summed x, y, z in that order, as the engine's point-cloud kernels do (so index
    decisions agree whatever dtype the model runs in)."""
    d = a.to(torch.float32)[:, :, None, :] - b.to(torch.float32)[:, None, :, :]
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def farthest_point_sample(points: torch.Tensor, m: int) -> torch.Tensor:
    """Farthest point sampling of ``points: [batch, n, 3]``: ``[batch, m]`` indices (int64). It
    starts at point 0; each next point is the one farthest from those chosen, ties to the lowest
    index."""
    batch, n, _ = points.shape
    if not 0 < m <= n:
        raise ValueError(f"cannot pick {m} of {n} points")
    p = points.to(torch.float32)
    nearest = torch.full((batch, n), float("inf"), dtype=torch.float32, device=points.device)
    chosen = torch.zeros(batch, m, dtype=torch.long, device=points.device)
    last = torch.zeros(batch, dtype=torch.long, device=points.device)
    rows = torch.arange(batch, device=points.device)
    for i in range(1, m):
        d = squared_distances(p, p[rows, last][:, None, :])[..., 0]
        nearest = torch.minimum(nearest, d)
        last = torch.argmax(nearest, dim=1)  # the first maximum: ties go to the lowest index
        chosen[:, i] = last
    return chosen


def ball_query(points: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """For each centre ``[batch, m, 3]``, the first ``k`` indices (in index order) of ``points:
    [batch, n, 3]`` within ``radius`` metres (inclusive; compared as float32 squared distances),
    padded with the first one found, or ``-1`` everywhere when none is within reach:
    ``[batch, m, k]`` (int64)."""
    n = points.shape[1]
    r = np.float32(radius)
    within = squared_distances(centres, points) <= torch.tensor(r * r, dtype=torch.float32)
    index = torch.arange(n, device=points.device).expand_as(within)
    candidates = torch.where(within, index, torch.full_like(index, n)).sort(dim=-1).values
    if candidates.shape[-1] < k:
        candidates = torch.cat([candidates, candidates.new_full((*candidates.shape[:-1], k - n), n)], dim=-1)
    found = candidates[..., :k]
    first = found[..., :1]
    padded = torch.where(found == n, first, found)
    return torch.where(first == n, torch.full_like(padded, -1), padded)


def gather_rows(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Rows of ``x: [batch, n, c]`` picked by ``index: [batch, ...]`` per batch element →
    ``[batch, ..., c]``; an index outside ``0..n`` (ball query's ``-1``) gives a row of zeros."""
    batch, n, c = x.shape
    flat = index.reshape(batch, -1)
    inside = (flat >= 0) & (flat < n)
    rows = torch.gather(x, 1, flat.clamp(0, n - 1)[..., None].expand(-1, -1, c))
    rows = torch.where(inside[..., None], rows, torch.zeros_like(rows))
    return rows.reshape(*index.shape, c)


def max_pool(x: torch.Tensor) -> torch.Tensor:
    """Maximum over the second-to-last axis: ``[.., k, c] → [.., c]``."""
    return x.max(dim=-2).values
