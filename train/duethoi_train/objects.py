"""Object geometry as the engine poses it (src/object): the ``duethoi.object/1`` spec (JSON joint +
one OBJ per part, docs/formats.md), the joint transform ``J(γ)``, part transforms
``R_obj · J(γ) · p + α`` (moving part) and ``R_obj · p + α`` (base), and nearest points on the posed
meshes for ProxiRefine's cues (src/geometry/proximity).

The synthetic dataset's index names each sequence's object (``object``, ``source``) but carries no
joint spec or meshes; :class:`ObjectLibrary` reads them from a folder of specs such as
``duethoi objects --write DIR`` writes for the built-ins, and from a user spec's own path.
"""
from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

import torch

from .rotation import axis_angle_to_matrix

SPEC_FORMAT = "duethoi.object/1"
_METRES = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_RADIANS = {"rad": 1.0, "deg": torch.pi / 180.0}
#: Part ids of ``point_parts``.
BASE, MOVING = 0, 1
#: Joint types by number (the batched :func:`joint_transform` takes these codes).
JOINT_KINDS = ("rigid", "revolute", "prismatic")


def joint_transform(kind, axis, pivot, lo, hi, gamma) -> tuple[torch.Tensor, torch.Tensor]:
    """``J(γ)`` of one joint per element, as the engine's ``Joint::transform``: ``kind [...]``
    (:data:`JOINT_KINDS` codes), unit ``axis [..., 3]``, ``pivot [..., 3]``, range ``lo, hi [...]``
    and ``gamma [...]`` (clamped to the range; 0 for a rigid joint) → ``(rotation [..., 3, 3],
    translation [..., 3])``. Revolute: rotation about the axis through the pivot; prismatic: a
    slide along the axis."""
    g = torch.minimum(torch.maximum(gamma, lo), hi)
    revolute, prismatic = kind == 1, kind == 2
    g = torch.where(revolute | prismatic, g, torch.zeros_like(g))
    eye = torch.eye(3, dtype=g.dtype).expand(*g.shape, 3, 3)
    rot = torch.where(revolute[..., None, None], axis_angle_to_matrix(g[..., None] * axis), eye)
    t_rev = pivot - (rot @ pivot[..., None])[..., 0]
    t = torch.where(revolute[..., None], t_rev, torch.where(prismatic[..., None], g[..., None] * axis, 0 * axis))
    return rot, t


def read_obj(path: str | Path) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertices ``[V, 3]`` (float32) and triangles ``[F, 3]`` (int64) of an OBJ file: ``v`` and
    ``f`` records (``a``, ``a/b``, ``a//c``, ``a/b/c``, negative indices), polygons fanned."""
    verts, faces = [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = []
            for ref in parts[1:]:
                i = int(ref.split("/")[0])
                idx.append(i - 1 if i > 0 else len(verts) + i)
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return torch.tensor(verts, dtype=torch.float32), torch.tensor(faces, dtype=torch.long).reshape(-1, 3)


@dataclass
class ObjectGeometry:
    """One object: its joint (``kind`` rigid, revolute or prismatic; unit ``axis``, ``pivot``,
    ``range`` in metres and radians) and its part meshes in the object frame at articulation 0."""

    name: str
    kind: str
    axis: torch.Tensor
    pivot: torch.Tensor
    range: tuple[float, float]
    base: tuple[torch.Tensor, torch.Tensor]
    moving: tuple[torch.Tensor, torch.Tensor] | None

    @staticmethod
    def load(spec_path: str | Path) -> "ObjectGeometry":
        spec_path = Path(spec_path)
        spec = json.loads(spec_path.read_text())
        if spec.get("format") != SPEC_FORMAT:
            raise ValueError(f"{spec_path}: format is {spec.get('format')!r}, not {SPEC_FORMAT!r}")
        metres = _METRES[spec.get("units", "m")]
        radians = _RADIANS[spec.get("angle_units", "rad")]
        joint = spec.get("joint") or {"type": "rigid"}
        kind = joint["type"]
        axis = torch.tensor(joint.get("axis", [1.0, 0.0, 0.0]), dtype=torch.float32)
        axis = axis / axis.norm()
        pivot = torch.tensor(joint.get("pivot", [0.0, 0.0, 0.0]), dtype=torch.float32) * metres
        lo, hi = joint.get("range", [0.0, 0.0])
        scale = radians if kind == "revolute" else metres
        folder = spec_path.parent

        def part(name):
            v, f = read_obj(folder / spec["parts"][name])
            return v * metres, f

        moving = part("moving") if spec["parts"].get("moving") else None
        return ObjectGeometry(spec["name"], kind, axis, pivot, (lo * scale, hi * scale), part("base"), moving)

    @property
    def kind_code(self) -> int:
        """The joint type as :data:`JOINT_KINDS` numbers it."""
        return JOINT_KINDS.index(self.kind)

    def joint_transform(self, gamma: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``J(γ)`` for ``gamma [...]`` (clamped to the range) as ``(rotation [..., 3, 3],
        translation [..., 3])``: a rotation about the axis through the pivot, or a slide along it."""
        shape = gamma.shape
        full = lambda v: torch.as_tensor(v, dtype=gamma.dtype).expand(*shape, *torch.as_tensor(v).shape)
        return joint_transform(full(self.kind_code), full(self.axis), full(self.pivot),
                               full(self.range[0]), full(self.range[1]), gamma)

    def pose_points(self, points, parts, rotation, gamma, translation=None) -> torch.Tensor:
        """Object-frame ``points [K, 3]`` with part ids ``parts [K]`` posed per frame: ``rotation
        [N, 3, 3]``, ``gamma [N]``, optional ``translation [N, 3]`` (none: ManiVAE's translation-free
        geometry) → ``[N, K, 3]``."""
        j_rot, j_t = self.joint_transform(gamma)
        moved = torch.einsum("nab,kb->nka", j_rot, points) + j_t[:, None, :]
        local = torch.where((parts == MOVING)[None, :, None], moved, points[None].expand_as(moved))
        world = torch.einsum("nab,nkb->nka", rotation, local)
        return world if translation is None else world + translation[:, None, :]

    def triangles(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Every part's triangles as vertex triples ``[F, 3, 3]`` (object frame, articulation 0)
        and their part ids ``[F]``."""
        tris, ids = [], []
        for pid, mesh in ((BASE, self.base), (MOVING, self.moving)):
            if mesh is None:
                continue
            v, f = mesh
            tris.append(v[f])
            ids.append(torch.full((f.shape[0],), pid, dtype=torch.long))
        return torch.cat(tris), torch.cat(ids)

    def posed_triangles(self, rotation, gamma, translation) -> torch.Tensor:
        """The meshes posed per frame (world, as ``part_transform``): ``[N, F, 3, 3]``."""
        tris, ids = self.triangles()
        flat = tris.reshape(-1, 3)
        posed = self.pose_points(flat, ids.repeat_interleave(3), rotation, gamma, translation)
        return posed.reshape(rotation.shape[0], -1, 3, 3)

    def surface_samples(self, count: int = 4096, seed: int = 0):
        """Surface points for :func:`nearest_on_mesh`: every triangle's centroid, then area-weighted
        random points up to ``count`` → ``(points [P, 3], part ids [P], triangle ids [P])``."""
        tris, ids = self.triangles()
        f = tris.shape[0]
        area = torch.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0], dim=-1).norm(dim=-1)
        g = torch.Generator().manual_seed(seed)
        extra = torch.multinomial(area / area.sum(), max(0, count - f), replacement=True, generator=g)
        which = torch.cat([torch.arange(f), extra])
        uv = torch.rand(len(which), 2, generator=g)
        flip = uv.sum(-1) > 1
        uv = torch.where(flip[:, None], 1 - uv, uv)
        bary = torch.cat([1 - uv.sum(-1, keepdim=True), uv], dim=-1)
        bary[:f] = 1.0 / 3.0
        points = torch.einsum("pk,pkc->pc", bary, tris[which])
        return points, ids[which], which

def closest_points_on_triangles(p: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """The closest point of each triangle to each query: ``p [..., Q, 3]``, ``tri [..., F, 3, 3]``
    → ``[..., Q, F, 3]`` (Ericson, Real-Time Collision Detection §5.1.5, vectorised)."""
    a, b, c = tri[..., None, :, 0, :], tri[..., None, :, 1, :], tri[..., None, :, 2, :]
    p = p[..., :, None, :]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    def safe_div(n, d):
        return n / torch.where(d.abs() > 1e-30, d, torch.full_like(d, 1e-30))

    denom = va + vb + vc
    out = a + ab * safe_div(vb, denom)[..., None] + ac * safe_div(vc, denom)[..., None]

    # Ericson's regions in reverse order of his early returns, so the first one he tests wins.
    w_bc = safe_div(d4 - d3, (d4 - d3) + (d5 - d6))
    on_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out = torch.where(on_bc[..., None], b + (c - b) * w_bc[..., None], out)
    w_ac = safe_div(d2, d2 - d6)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = torch.where(on_ac[..., None], a + ac * w_ac[..., None], out)
    out = torch.where(((d6 >= 0) & (d5 <= d6))[..., None], c.expand_as(out), out)
    v_ab = safe_div(d1, d1 - d3)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = torch.where(on_ab[..., None], a + ab * v_ab[..., None], out)
    out = torch.where(((d3 >= 0) & (d4 <= d3))[..., None], b.expand_as(out), out)
    out = torch.where(((d1 <= 0) & (d2 <= 0))[..., None], a.expand_as(out), out)
    return out


def _nearest_exhaustive(p: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """``p [L, Q, 3]``, ``tri [L, F, 3, 3]`` → the nearest point of all F triangles ``[L, Q, 3]``."""
    cand = closest_points_on_triangles(p, tri)
    best = (cand - p[..., None, :]).square().sum(-1).argmin(dim=-1)
    return torch.gather(cand, 2, best[..., None, None].expand(-1, -1, 1, 3))[:, :, 0]


def nearest_on_mesh(p: torch.Tensor, tri: torch.Tensor, samples: torch.Tensor, sample_tri: torch.Tensor,
                    candidates: int = 16) -> torch.Tensor:
    """The nearest surface point of the triangle soup ``tri [L, F, 3, 3]`` to each of ``p [L, Q,
    3]`` (L scenes, e.g. frames) → ``[L, Q, 3]``, in float64.

    ``samples [L, P, 3]`` are surface points posed like the triangles, ``sample_tri [P]`` the
    triangle of each (:meth:`ObjectGeometry.surface_samples`): the exact closest-point test runs on
    the triangles of each query's ``candidates`` nearest samples. It is exact whenever the nearest
    triangle holds one of them, which dense samples give for joints in touch (within 5 mm on the
    fixture dataset); farther out the samples can all lie on a face next to the nearest one (1–3
    cm out on the fixture: a point up to 1.3 mm off, its distance up to 0.4 mm too long), and
    beyond that it can miss by about the sample spacing."""
    p64, tri64 = p.double(), tri.double()
    near = torch.cdist(p64, samples.double()).topk(min(candidates, samples.shape[1]), dim=-1, largest=False).indices
    ids = sample_tri[near]  # [L, Q, k]
    l, q, k = ids.shape
    chosen = torch.gather(tri64, 1, ids.reshape(l, q * k, 1, 1).expand(-1, -1, 3, 3)).reshape(l, q, k, 3, 3)
    cand = closest_points_on_triangles(p64[:, :, None, :], chosen)[:, :, 0]  # [L, Q, k, 3]
    best = (cand - p64[..., None, :]).square().sum(-1).argmin(dim=-1)
    return torch.gather(cand, 2, best[..., None, None].expand(-1, -1, 1, 3))[:, :, 0].to(p.dtype)


def nearest_exhaustive(p: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """The nearest point of all F triangles: ``p [L, Q, 3]``, ``tri [L, F, 3, 3]`` → ``[L, Q, 3]``
    (float64; the reference :func:`nearest_on_mesh` is checked against)."""
    p64 = p.double()
    cand = closest_points_on_triangles(p64, tri.double())
    best = (cand - p64[..., None, :]).square().sum(-1).argmin(dim=-1)
    return torch.gather(cand, 2, best[..., None, None].expand(-1, -1, 1, 3))[:, :, 0].to(p.dtype)


class ObjectLibrary:
    """Object geometry by name: built-ins from ``folder/NAME.json`` (as ``duethoi objects --write``
    names them), user objects from the index entry's ``source`` spec path."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self._cache: dict = {}

    @staticmethod
    def write_builtins(engine: str | Path, folder: str | Path, names: list[str]) -> "ObjectLibrary":
        """Runs ``engine objects NAMES --write folder`` (articulation 0) and returns the library."""
        Path(folder).mkdir(parents=True, exist_ok=True)
        subprocess.run([str(engine), "objects", *names, "--write", str(folder)], check=True,
                       stdout=subprocess.DEVNULL)
        return ObjectLibrary(folder)

    def samples(self, entry: dict):
        """The object's :meth:`ObjectGeometry.surface_samples`, made once per object."""
        key = ("samples", entry["object"])
        if key not in self._cache:
            self._cache[key] = self.get(entry).surface_samples()
        return self._cache[key]

    def get(self, entry: dict) -> ObjectGeometry:
        """The geometry of a dataset index entry (``object``, ``source``)."""
        name = entry["object"]
        if name not in self._cache:
            source = entry.get("source", "builtin")
            path = self.folder / f"{_stem(name)}.json" if source == "builtin" else Path(source)
            if not path.exists():
                raise FileNotFoundError(f"object {name!r}: no spec at {path} (write the built-ins with "
                                        f"`duethoi objects --write {self.folder}`)")
            self._cache[name] = ObjectGeometry.load(path)
        return self._cache[name]


def _stem(name: str) -> str:
    return "".join(c if c.isascii() and (c.isalnum() or c in "-_") else "_" for c in name)
