"""The model config (docs/models.md, "Config"): frozen dataclasses that round-trip through the JSON
document stored under the metadata key ``config`` of every weight file.

``ModelConfig.small()`` is ``duethoi-small`` (the engine's default), ``ModelConfig.paper()`` the
paper's setting, ``ModelConfig.tiny()`` the parity-fixture config. Reading JSON is strict: a missing
field, an unknown field or a value of the wrong type raises ``ValueError`` naming the field's path.
"""
from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field


@dataclass(frozen=True)
class SetAbstraction:
    """One PointNet++ level: ``centres`` picked by FPS, at most ``k`` neighbours within ``radius``
    metres, and the MLP widths after the ``3 + C_in`` input."""

    centres: int
    radius: float
    k: int
    widths: tuple[int, ...]


@dataclass(frozen=True)
class PointNetConfig:
    """PointNet++ levels and the global MLP widths (after the ``3 + C`` input)."""

    sa: tuple[SetAbstraction, ...]
    global_mlp: tuple[int, ...]

    @property
    def out_dim(self) -> int:
        """Width of the global feature."""
        return self.global_mlp[-1]


@dataclass(frozen=True)
class ContactConfig:
    """ContactVAE widths: latent z_C, hidden width, the point MLP's first width, text projection."""

    latent: int = 32
    hidden: int = 256
    point_hidden: int = 128
    text_proj: int = 64


@dataclass(frozen=True)
class ArtConfig:
    """ArtPlanner widths: latent z_A and hidden width."""

    latent: int = 16
    hidden: int = 256


@dataclass(frozen=True)
class ManiConfig:
    """ManiVAE widths: token size, hidden width, object points given to it (FPS of the M), the
    point encoder's first width and its output width."""

    latent: int = 16
    hidden: int = 256
    points: int = 256
    point_hidden: int = 64
    point_feat: int = 128


@dataclass(frozen=True)
class DualConfig:
    """DualFormer: width d, blocks, heads, MLP ratio and the two architecture ablations."""

    dim: int = 128
    blocks: int = 4
    heads: int = 4
    mlp_ratio: int = 4
    flattened: bool = False
    slot_restricted_heads: bool = False


@dataclass(frozen=True)
class RefineConfig:
    """ProxiRefine: width, blocks, heads, MLP ratio, cue decay ``eta`` (1/m) and the proximity-mask
    distance (m)."""

    dim: int = 128
    blocks: int = 2
    heads: int = 4
    mlp_ratio: int = 4
    eta: float = 100.0
    mask_distance: float = 0.02


@dataclass(frozen=True)
class DiffusionConfig:
    """Diffusion steps T (cosine schedule) and the condition-dropout rate for guidance."""

    steps: int = 1000
    cond_drop: float = 0.1


@dataclass(frozen=True)
class AblationConfig:
    """Pipeline ablations (docs/models.md, "Ablations")."""

    no_contact: bool = False
    no_art: bool = False
    no_refine: bool = False


#: The paper's ablations a run can train (``--ablation`` of the trainer): the DualFormer
#: architecture switch ``flattened`` and the pipeline switches of ``AblationConfig``.
ABLATIONS = ("flattened", "no_contact", "no_art", "no_refine")


def with_ablations(config: "ModelConfig", names) -> "ModelConfig":
    """``config`` with the named ablations (``ABLATIONS``) switched on; raises ``ValueError``
    naming an unknown one."""
    names = list(names)
    unknown = [n for n in names if n not in ABLATIONS]
    if unknown:
        raise ValueError(f"unknown ablation(s) {unknown}; known: {list(ABLATIONS)}")
    dual = dataclasses.replace(config.dual, flattened=config.dual.flattened or "flattened" in names)
    ab = config.ablation
    ablation = AblationConfig(no_contact=ab.no_contact or "no_contact" in names,
                              no_art=ab.no_art or "no_art" in names,
                              no_refine=ab.no_refine or "no_refine" in names)
    return dataclasses.replace(config, dual=dual, ablation=ablation)


def ablation_names(config: "ModelConfig") -> list[str]:
    """The ablations switched on in ``config``, in ``ABLATIONS`` order."""
    on = {"flattened": config.dual.flattened, "no_contact": config.ablation.no_contact,
          "no_art": config.ablation.no_art, "no_refine": config.ablation.no_refine}
    return [n for n in ABLATIONS if on[n]]


@dataclass(frozen=True)
class LossConfig:
    """Loss weights of the paper's objectives (training only; the engine ignores them)."""

    contact_kl: float = 1e-3
    dice_eps: float = 1.0
    art_kl: float = 1e-3
    mani_kl: float = 1e-4
    rot: float = 0.1
    refine_r: float = 1.0
    refine_p: float = 1.0
    refine_contact: float = 0.5


def _small_pointnet() -> PointNetConfig:
    return PointNetConfig(
        sa=(
            SetAbstraction(256, 0.04, 32, (64, 64, 128)),
            SetAbstraction(64, 0.08, 32, (128, 128, 256)),
        ),
        global_mlp=(256, 512),
    )


@dataclass(frozen=True)
class ModelConfig:
    """The whole DuetHOI config. Frame counts are N, ``points`` is M, ``text_dim`` the text
    embedding width."""

    name: str = "duethoi-small"
    frames: int = 64
    fps: int = 20
    points: int = 1024
    text_dim: int = 384
    pointnet: PointNetConfig = field(default_factory=_small_pointnet)
    contact: ContactConfig = field(default_factory=ContactConfig)
    art: ArtConfig = field(default_factory=ArtConfig)
    mani: ManiConfig = field(default_factory=ManiConfig)
    dual: DualConfig = field(default_factory=DualConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    ablation: AblationConfig = field(default_factory=AblationConfig)
    loss: LossConfig = field(default_factory=LossConfig)

    @staticmethod
    def small() -> "ModelConfig":
        """``duethoi-small``, the engine's default."""
        return ModelConfig()

    @staticmethod
    def paper() -> "ModelConfig":
        """The paper's setting: d = 512, 8 blocks, 8 heads, N = 150 frames at 30 fps, M = 1024."""
        return ModelConfig(
            name="paper", frames=150, fps=30, points=1024, dual=DualConfig(dim=512, blocks=8, heads=8)
        )

    @staticmethod
    def tiny() -> "ModelConfig":
        """The parity-fixture config: every width small, N = 8, M = 64, a 24-wide text embedding."""
        return ModelConfig(
            name="duethoi-tiny",
            frames=8,
            fps=20,
            points=64,
            text_dim=24,
            pointnet=PointNetConfig(
                sa=(SetAbstraction(16, 0.05, 8, (16, 16)), SetAbstraction(4, 0.1, 8, (16, 32))),
                global_mlp=(32, 48),
            ),
            contact=ContactConfig(latent=8, hidden=32, point_hidden=16, text_proj=8),
            art=ArtConfig(latent=4, hidden=32),
            mani=ManiConfig(latent=6, hidden=32, points=16, point_hidden=8, point_feat=16),
            dual=DualConfig(dim=32, blocks=2, heads=2, mlp_ratio=4),
            refine=RefineConfig(dim=32, blocks=2, heads=2, mlp_ratio=4),
        )

    @property
    def stream_dims(self) -> dict[str, int]:
        """Width of each DualFormer stream, in slot order ``z_l, z_r, R_l, R_r, O``."""
        z = self.mani.latent
        return {"z_l": z, "z_r": z, "R_l": 3, "R_r": 3, "O": 10}

    def to_dict(self) -> dict:
        """The config as the JSON object of docs/models.md (tuples become lists)."""
        return _to_plain(self)

    def to_json(self) -> str:
        """The config as a compact JSON string, the value of the ``config`` metadata entry."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @staticmethod
    def from_dict(data: dict) -> "ModelConfig":
        """A config from its JSON object; raises ``ValueError`` naming the first bad field."""
        return _from_plain(ModelConfig, data, "config")

    @staticmethod
    def from_json(text: str) -> "ModelConfig":
        """A config from its JSON string."""
        return ModelConfig.from_dict(json.loads(text))


def _to_plain(value):
    if dataclasses.is_dataclass(value):
        return {f.name: _to_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_to_plain(v) for v in value]
    return value


def _from_plain(cls, data, path: str):
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"{path}: unknown field(s) {unknown}; known: {names}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ValueError(f"{path}: missing field(s) {missing}")
    return cls(**{n: _convert(hints[n], data[n], f"{path}.{n}") for n in names})


def _convert(hint, value, path: str):
    origin = typing.get_origin(hint)
    if origin is tuple:
        item = typing.get_args(hint)[0]
        if not isinstance(value, list):
            raise ValueError(f"{path}: expected a list, got {value!r}")
        return tuple(_convert(item, v, f"{path}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(hint):
        return _from_plain(hint, value, path)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{path}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{path}: expected a string, got {value!r}")
        return value
    raise TypeError(f"{path}: unsupported config type {hint}")
