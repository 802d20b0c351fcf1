"""The MANO-style hand forward in torch, for any rig in the hand format ``duethoi.hand/1`` (the
engine's ``src/hand``): shape blend shapes, joint regressor, pose correctives, forward kinematics,
linear blend skinning and fingertip vertices, differentiable for the ManiVAE and ProxiRefine losses.

A hand-format file is safetensors with the config JSON under the metadata key ``config``
(``format: "duethoi.hand/1"``, ``translation: "wrist_joint"``, ``side``, ``name``, ``source``) and
the arrays ``v_template [V, 3]``, ``shapedirs [V, 3, 10]``, ``posedirs [V, 3, 135]``,
``J_regressor [16, V]``, ``weights [V, 16]``, ``kintree_parents [16]``, ``faces [F, 3]`` and
``tip_vertex_ids [5]`` (indices as integers or floats).

The forward runs the rig as given (the canonical right hand for ManiVAE); left hands are mirrored
by the caller (DESIGN.md §3). Metres and radians; the hand state is ``T``, the world position of the
wrist joint 0, and ``P``, 16 rot6d joint rotations relative to the parent (joint 0: to the world).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import safe_open
from torch import nn

from .rotation import rot6d_to_matrix

HAND_FORMAT = "duethoi.hand/1"
TRANSLATION_CONVENTION = "wrist_joint"
#: MANO's kinematic tree: 0 wrist, 1–3 index, 4–6 middle, 7–9 pinky, 10–12 ring, 13–15 thumb.
MANO_PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
NUM_JOINTS = 16
NUM_BETAS = 10
NUM_TIPS = 5
NUM_POSE_FEATURES = 9 * (NUM_JOINTS - 1)

_FLOAT_ARRAYS = {
    "v_template": lambda v: (v, 3),
    "shapedirs": lambda v: (v, 3, NUM_BETAS),
    "posedirs": lambda v: (v, 3, NUM_POSE_FEATURES),
    "J_regressor": lambda v: (NUM_JOINTS, v),
    "weights": lambda v: (v, NUM_JOINTS),
}


@dataclass
class HandOutput:
    """A forward's result: ``vertices [..., V, 3]`` and ``joints [..., 21, 3]`` (the 16 rig joints,
    then the fingertips index, middle, pinky, ring, thumb), metres."""

    vertices: torch.Tensor
    joints: torch.Tensor


class HandLayer(nn.Module):
    """One hand rig as buffers, and its forward."""

    def __init__(self, v_template, shapedirs, posedirs, j_regressor, weights, faces, tip_vertex_ids):
        super().__init__()
        v = v_template.shape[0]
        arrays = {"v_template": v_template, "shapedirs": shapedirs, "posedirs": posedirs,
                  "J_regressor": j_regressor, "weights": weights}
        for name, shape in _FLOAT_ARRAYS.items():
            t = torch.as_tensor(arrays[name], dtype=torch.float32)
            if tuple(t.shape) != shape(v):
                raise ValueError(f"hand rig: `{name}` must be {list(shape(v))}, got {list(t.shape)}")
            self.register_buffer(name.lower(), t)
        faces = torch.as_tensor(faces).to(torch.long)
        tips = torch.as_tensor(tip_vertex_ids).to(torch.long)
        if faces.dim() != 2 or faces.shape[1] != 3 or tips.shape != (NUM_TIPS,):
            raise ValueError(f"hand rig: faces must be [F, 3] and tips [5], got {list(faces.shape)}, {list(tips.shape)}")
        for name, idx in (("faces", faces), ("tip_vertex_ids", tips)):
            if idx.numel() and (idx.min() < 0 or idx.max() >= v):
                raise ValueError(f"hand rig: `{name}` has indices outside 0..{v}")
        self.register_buffer("faces", faces)
        self.register_buffer("tip_vertex_ids", tips)

    @staticmethod
    def from_file(path: str | Path) -> "HandLayer":
        """Reads a ``duethoi.hand/1`` file; raises ``ValueError`` naming what is wrong."""
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            if "config" not in meta:
                raise ValueError(f"{path}: no `config` metadata; not a {HAND_FORMAT} file")
            config = json.loads(meta["config"])
            if config.get("format") != HAND_FORMAT:
                raise ValueError(f"{path}: format is {config.get('format')!r}, not {HAND_FORMAT!r}")
            if config.get("translation") != TRANSLATION_CONVENTION:
                raise ValueError(f"{path}: translation is {config.get('translation')!r}, not {TRANSLATION_CONVENTION!r}")
            names = set(f.keys())
            needed = [*_FLOAT_ARRAYS, "kintree_parents", "faces", "tip_vertex_ids"]
            missing = [n for n in needed if n not in names]
            if missing:
                raise ValueError(f"{path}: missing tensors {missing}")
            t = {n: f.get_tensor(n) for n in needed}
        parents = tuple(int(p) for p in t["kintree_parents"].tolist())
        if parents != MANO_PARENTS:
            raise ValueError(f"{path}: kintree_parents {parents} are not MANO's tree {MANO_PARENTS}")
        return HandLayer(t["v_template"], t["shapedirs"], t["posedirs"], t["J_regressor"], t["weights"],
                         t["faces"], t["tip_vertex_ids"])

    def forward(self, pose: torch.Tensor, wrist: torch.Tensor, betas: torch.Tensor | None = None) -> HandOutput:
        """``pose [..., 96]`` (rot6d, decoded by Gram–Schmidt), ``wrist [..., 3]`` (T, metres),
        ``betas [..., 10]`` (default zeros) → :class:`HandOutput`.

        Shape blend ``v_s = T̄ + S β``, joints ``J = 𝒥 v_s``, correctives ``v_p = v_s + P f(R)`` with
        ``f = (R_j − I)`` row-major for joints 1..15, forward kinematics ``G_0 = [R_0 | J_0]``,
        ``G_j = G_parent · [R_j | J_j − J_parent]``, skinning with ``A_j = [R^G_j | t^G_j − R^G_j J_j]``
        blended per vertex first, then everything moves by ``T − J_0`` so joint 0 lands on ``T``.
        """
        lead = pose.shape[:-1]
        dtype = pose.dtype
        rot = rot6d_to_matrix(pose.reshape(*lead, NUM_JOINTS, 6))
        if betas is None:
            betas = pose.new_zeros(*lead, NUM_BETAS)
        v_shaped = self.v_template.to(dtype) + torch.einsum("vcl,...l->...vc", self.shapedirs.to(dtype), betas)
        joints = torch.einsum("jv,...vc->...jc", self.j_regressor.to(dtype), v_shaped)
        eye = torch.eye(3, dtype=dtype, device=pose.device)
        features = (rot[..., 1:, :, :] - eye).reshape(*lead, NUM_POSE_FEATURES)
        v_posed = v_shaped + torch.einsum("vck,...k->...vc", self.posedirs.to(dtype), features)

        world_rot, world_t = [rot[..., 0, :, :]], [joints[..., 0, :]]
        for j in range(1, NUM_JOINTS):
            p = MANO_PARENTS[j]
            local = (joints[..., j, :] - joints[..., p, :])[..., None]
            world_rot.append(world_rot[p] @ rot[..., j, :, :])
            world_t.append((world_rot[p] @ local)[..., 0] + world_t[p])
        g_rot = torch.stack(world_rot, dim=-3)  # [..., 16, 3, 3]
        g_t = torch.stack(world_t, dim=-2)  # [..., 16, 3]
        a_t = g_t - (g_rot @ joints[..., None])[..., 0]
        w = self.weights.to(dtype)
        blend_rot = torch.einsum("vj,...jab->...vab", w, g_rot)
        blend_t = torch.einsum("vj,...ja->...va", w, a_t)
        vertices = (blend_rot @ v_posed[..., None])[..., 0] + blend_t
        shift = (wrist - joints[..., 0, :])[..., None, :]
        vertices = vertices + shift
        tips = vertices[..., self.tip_vertex_ids, :]
        return HandOutput(vertices, torch.cat([g_t + shift, tips], dim=-2))
