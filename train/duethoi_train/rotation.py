"""Rotations as DESIGN.md §3 fixes them: ``rot6d`` is the first two columns of the rotation matrix,
``[c0.x c0.y c0.z c1.x c1.y c1.z]``, decoded by Gram–Schmidt (src/geometry/rotation.rs)."""
from __future__ import annotations

import torch
import torch.nn.functional as F

#: Norm below which a column counts as zero in the differentiable decode.
_NORM_EPS = 1e-8
#: How far the geodesic cosine stays inside [−1, 1], so arccos keeps a finite gradient.
_COS_MARGIN = 1e-6


def rot6d_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """``[..., 6] → [..., 3, 3]``: Gram–Schmidt on the two columns, the third their cross product."""
    a, b = r[..., 0:3], r[..., 3:6]
    c0 = F.normalize(a, dim=-1, eps=_NORM_EPS)
    c1 = F.normalize(b - (c0 * b).sum(-1, keepdim=True) * c0, dim=-1, eps=_NORM_EPS)
    c2 = torch.cross(c0, c1, dim=-1)
    return torch.stack([c0, c1, c2], dim=-1)


def matrix_to_rot6d(m: torch.Tensor) -> torch.Tensor:
    """``[..., 3, 3] → [..., 6]``: the first two columns."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: axis·angle (radians) ``[..., 3] → [..., 3, 3]``."""
    angle = v.norm(dim=-1, keepdim=True)
    axis = v / angle.clamp_min(_NORM_EPS)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*v.shape[:-1], 3, 3)
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand_as(k)
    return eye + s * k + (1 - c) * (k @ k)


def geodesic_angle(r_hat: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """The rotation angle (radians) between ``R̂`` and ``R``, ``arccos((tr(R̂ᵀR) − 1)/2)``, for
    matrices ``[..., 3, 3]`` → ``[...]``."""
    cos = ((r_hat * r).sum(dim=(-1, -2)) - 1) / 2
    return torch.arccos(cos.clamp(-1 + _COS_MARGIN, 1 - _COS_MARGIN))
