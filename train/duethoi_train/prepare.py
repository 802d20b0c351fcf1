"""What each stage sees at training time, in the frames and units the engine feeds it
(DESIGN.md §8): a dataset split as torch tensors with object-centred wrists ``R = T − O^α`` (zero
for absent hands), the left↔right mirror into canonical right-hand space, ManiVAE's per-frame
object points (FPS of the M, rotated and articulated by the frame's state, no translation), the
hand forward for either side, and the DualFormer stream statistics.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from .hand import HandLayer, HandOutput
from .objects import MOVING, ObjectLibrary, joint_transform
from .ops import farthest_point_sample
from .rotation import matrix_to_rot6d, rot6d_to_matrix
from .synth_data import SynthDataset

LEFT, RIGHT = 0, 1
#: ``M = diag(−1, 1, 1)`` as a per-coordinate sign.
_MIRROR_POINT = torch.tensor([-1.0, 1.0, 1.0])
#: The rot6d of ``M R M``: ``[c0.x −c0.y −c0.z −c1.x c1.y c1.z]`` (src/geometry/mirror.rs).
_MIRROR_ROT6D = torch.tensor([1.0, -1.0, -1.0, -1.0, 1.0, 1.0])
#: Smallest stream std (stream units: token units, metres, rot6d, radians).
STD_FLOOR = 1e-3


def mirror_points(p: torch.Tensor) -> torch.Tensor:
    """``x → −x`` for points ``[..., 3]``."""
    return p * _MIRROR_POINT.to(p)


def mirror_pose(pose: torch.Tensor) -> torch.Tensor:
    """Every rotation of a rot6d pose ``[..., 6k]`` mapped ``R → M R M``."""
    shape = pose.shape
    return (pose.reshape(*shape[:-1], -1, 6) * _MIRROR_ROT6D.to(pose)).reshape(shape)


def canonical(x: torch.Tensor, left: torch.Tensor, mirror) -> torch.Tensor:
    """``mirror(x)`` where ``left [...]`` is true (broadcast over x's trailing axes), else ``x``."""
    mask = left.reshape(*left.shape, *([1] * (x.dim() - left.dim())))
    return torch.where(mask, mirror(x), x)


def hand_forward(hand: HandLayer, pose, wrist, betas, left) -> HandOutput:
    """The hand forward of either side, as the engine's mirrored path computes a left hand:
    mirror pose and wrist into the right hand's space, run the (right) rig, mirror the result
    back. ``pose [..., 96]``, ``wrist [..., 3]``, ``betas [..., 10]``, ``left [...]`` (bool)."""
    out = hand(canonical(pose, left, mirror_pose), canonical(wrist, left, mirror_points), betas)
    return HandOutput(canonical(out.vertices, left, mirror_points), canonical(out.joints, left, mirror_points))


def joint_rig(hand: HandLayer) -> HandLayer:
    """A rig whose forward gives the same 21 joints as ``hand`` for any pose, wrist and β, with
    only 21 vertices: the 16 rest joints as virtual vertices (``J(β) = 𝒥T̄ + (𝒥S)β`` is linear in
    β) read by an identity regressor, and the 5 fingertip vertices. Its vertices beyond the tips
    mean nothing; it is for losses on joints (ProxiRefine's contact term)."""
    reg = hand.j_regressor.double()
    tips = hand.tip_vertex_ids
    v_template = torch.cat([reg @ hand.v_template.double(), hand.v_template.double()[tips]])
    shapedirs = torch.cat([torch.einsum("jv,vcl->jcl", reg, hand.shapedirs.double()), hand.shapedirs.double()[tips]])
    posedirs = torch.cat([torch.zeros(16, 3, hand.posedirs.shape[-1], dtype=torch.float64), hand.posedirs.double()[tips]])
    regressor = torch.cat([torch.eye(16, dtype=torch.float64), torch.zeros(16, 5, dtype=torch.float64)], dim=1)
    weights = torch.cat([torch.eye(16, dtype=torch.float64), hand.weights.double()[tips]])
    faces = torch.tensor([[16, 17, 18]])
    return HandLayer(v_template, shapedirs, posedirs, regressor, weights, faces, torch.arange(16, 21))


@dataclass
class Split:
    """One split as tensors (S sequences, N frames, M points). Hands: 0 left, 1 right."""

    entries: list
    obj: torch.Tensor  # [S, N, 10]
    wrist: torch.Tensor  # [S, N, 2, 3]
    pose: torch.Tensor  # [S, N, 2, 96]
    joints: torch.Tensor  # [S, N, 2, 21, 3]
    betas: torch.Tensor  # [S, 2, 10]
    present: torch.Tensor  # [S, 2] bool
    points: torch.Tensor  # [S, M, 3]
    parts: torch.Tensor  # [S, M] int64
    contact: torch.Tensor  # [S, M] float (0/1)
    text: torch.Tensor  # [S, D]
    joint_kind: torch.Tensor  # [S] JOINT_KINDS code
    joint_axis: torch.Tensor  # [S, 3]
    joint_pivot: torch.Tensor  # [S, 3]
    joint_lo: torch.Tensor  # [S]
    joint_hi: torch.Tensor  # [S]
    mani_idx: torch.Tensor  # [S, K] FPS of the M points

    def __len__(self) -> int:
        return self.obj.shape[0]

    @cached_property
    def r(self) -> torch.Tensor:
        """Object-centred wrists ``T − O^α`` ``[S, N, 2, 3]``, zero for absent hands."""
        r = self.wrist - self.obj[:, :, None, :3]
        return r * self.present[:, None, :, None].to(r.dtype)

    @property
    def gamma(self) -> torch.Tensor:
        """Articulation ``[S, N]``."""
        return self.obj[..., 9]

    @property
    def articulated(self) -> torch.Tensor:
        """``[S]`` bool: the object has a joint."""
        return self.joint_kind != 0

    def object_rotation(self, seq, frame) -> torch.Tensor:
        """Gram–Schmidt rotation of the object state of ``(seq, frame)`` pairs → ``[..., 3, 3]``."""
        return rot6d_to_matrix(self.obj[seq, frame, 3:9])

    def posed_points(self, seq, obj_state, which: torch.Tensor | None = None) -> torch.Tensor:
        """Object points of sequences ``seq [B]`` posed by ``obj_state [B, 10]`` without
        translation (rotated, articulated; γ clamped to the joint range as the engine does).
        ``which [B, K]`` picks points (default: ManiVAE's FPS subset) → ``[B, K, 3]``."""
        which = self.mani_idx[seq] if which is None else which
        pts = torch.gather(self.points[seq], 1, which[..., None].expand(-1, -1, 3))
        parts = torch.gather(self.parts[seq], 1, which)
        j_rot, j_t = joint_transform(self.joint_kind[seq], self.joint_axis[seq], self.joint_pivot[seq],
                                     self.joint_lo[seq], self.joint_hi[seq], obj_state[:, 9])
        moved = torch.einsum("bij,bkj->bki", j_rot, pts) + j_t[:, None, :]
        local = torch.where((parts == MOVING)[..., None], moved, pts)
        return torch.einsum("bij,bkj->bki", rot6d_to_matrix(obj_state[:, 3:9]), local)

    def mani_inputs(self, seq, frame, hand, obj_state=None, r=None):
        """ManiVAE's canonical inputs for ``(seq, frame, hand)`` triples ``[B]``: ``(pose [B, 96],
        R [B, 3], points [B, K, 3])``, left hands mirrored. ``obj_state [B, 10]`` and ``r [B, 3]``
        default to the ground truth."""
        obj_state = self.obj[seq, frame] if obj_state is None else obj_state
        r = self.r[seq, frame, hand] if r is None else r
        left = hand == LEFT
        pts = canonical(self.posed_points(seq, obj_state), left, mirror_points)
        pose = canonical(self.pose[seq, frame, hand], left, mirror_pose)
        return pose, canonical(r, left, mirror_points), pts


def _fps_cached(points: np.ndarray, k: int, cache: dict) -> torch.Tensor:
    key = points.tobytes()
    if key not in cache:
        cache[key] = farthest_point_sample(torch.from_numpy(points)[None], min(k, points.shape[0]))[0]
    return cache[key]


def load_split(data: SynthDataset, name: str, library: ObjectLibrary, mani_points: int,
               limit: int | None = None) -> Split:
    """Split ``name`` of ``data`` (its first ``limit`` sequences if given) with each sequence's
    joint from ``library`` and ManiVAE's FPS indices (computed once per distinct point set, as the
    engine does once per request)."""
    raw = data.split(name)
    if limit is not None:
        raw = {k: v[:limit] for k, v in raw.items()}
    entries = raw["entries"]
    geoms = [library.get(e) for e in entries]
    cache: dict = {}
    k = min(mani_points, data.points)
    mani_idx = torch.stack([_fps_cached(raw["points"][i], k, cache) for i in range(len(entries))]) \
        if entries else torch.zeros(0, k, dtype=torch.long)
    f = lambda a: torch.from_numpy(np.ascontiguousarray(a))
    vec = lambda attr: torch.stack([getattr(g, attr) for g in geoms]) if geoms else torch.zeros(0, 3)
    return Split(
        entries=entries,
        obj=f(raw["object_state"]),
        wrist=f(raw["hand_wrist"]),
        pose=f(raw["hand_pose"]),
        joints=f(raw["hand_joints"]),
        betas=f(raw["hand_betas"]),
        present=f(raw["hand_present"]).bool(),
        points=f(raw["points"]),
        parts=f(raw["point_parts"]).long(),
        contact=f(raw["contact"]).float(),
        text=f(raw["text_embedding"]),
        joint_kind=torch.tensor([g.kind_code for g in geoms], dtype=torch.long),
        joint_axis=vec("axis"),
        joint_pivot=vec("pivot"),
        joint_lo=torch.tensor([g.range[0] for g in geoms], dtype=torch.float32),
        joint_hi=torch.tensor([g.range[1] for g in geoms], dtype=torch.float32),
        mani_idx=mani_idx,
    )


def masked_stats(x: torch.Tensor, present: torch.Tensor, floor: float = STD_FLOOR):
    """Mean and std (population, floored) over the rows of ``x [..., C]`` where ``present [...]``
    is true: absent entries never count."""
    rows = x[present.bool()]
    if rows.shape[0] == 0:
        return torch.zeros(x.shape[-1]), torch.ones(x.shape[-1])
    rows = rows.double()
    mean = rows.mean(0)
    std = (rows - mean).square().mean(0).sqrt().clamp_min(floor)
    return mean.float(), std.float()


def rot6d_of(pose: torch.Tensor) -> torch.Tensor:
    """The rot6d of the Gram–Schmidt-decoded rotations of ``pose [..., 6k]`` (what the engine
    hands ProxiRefine as ``P``)."""
    shape = pose.shape
    return matrix_to_rot6d(rot6d_to_matrix(pose.reshape(*shape[:-1], -1, 6))).reshape(shape)
