"""Parity fixtures for the engine's model tests: for the small config ``ModelConfig.tiny()`` and fixed
seeds, each module's weights and its inputs with the expected outputs.

Run from ``train/``::

    python3 -m duethoi_train.fixtures --out ../tests/fixtures/models

Every parameter (the zero-initialised adaLN, output heads and residual heads included) is drawn at
random so no path is trivially zero. Expected outputs are computed in float64 from the float32
weights and inputs stored in the files, so they carry no float32 rounding of their own; index
decisions (FPS, ball query) are made on float32 distances as in the engine, and the point clouds
are drawn so that no distance lies within 1e-4 (relative) of a decision boundary.

The files must come out the same on every CPU (AVX-512, AVX2, or neither): torch's vectorised
float32 kernels (``exp``, norms, ``randn``'s Box–Muller, ``linspace``) round differently per SIMD
path. So the only draws are torch's uniform ``rand`` (a scalar Mersenne Twister, identical
everywhere), and every value derived from them (normals, unit vectors, rotations, cues, ranges,
affine maps) is computed in float64 and rounded once to float32 (:func:`_f32`). A float64 result
that differs in its last bit between CPUs then moves the float32 value only when it lies within
2^-29 of a rounding boundary, and by one ulp: :data:`INPUT_RTOL` allows that.

The file layout is written to ``README.md`` beside the files, from the same case list.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from torch import nn

from . import diffusion, rng
from .config import DualConfig, ModelConfig
from .export import metadata_json, save_module, save_tensor_file
from .models import (
    CUE_DIM,
    POSE_DIM,
    STREAMS,
    ArtPlanner,
    ContactVAE,
    DualFormer,
    ManiVAE,
    PointNet2,
    ProxiRefine,
    StreamStats,
    proximity_cues,
)
from .ops import squared_distances
from .rotation import axis_angle_to_matrix, matrix_to_rot6d

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "models"
BATCH = 2
#: Half the side of the cube (metres) the object points are drawn in.
OBJECT_HALF_SIZE = 0.1
#: How far (relative) every distance an index decision reads stays from its boundary.
DECISION_MARGIN = 1e-4
#: Scale of the values placed in absent hands' entries, which must not change any output.
ABSENT_VALUE_SCALE = 50.0
DDIM_STEPS = 4
DDIM_GUIDANCE = 2.0
DDIM_SEED = 20260101
DDPM_SCHEDULE_STEPS = 3
DDPM_GUIDANCE = 1.5
DDPM_SEED = 7
ART_SEED = 11
#: Tolerance (relative, one float32 ulp) for comparing regenerated inputs and weights with the
#: committed ones: their float64 derivations can differ in the last float64 bit between CPUs.
INPUT_RTOL = 2.0**-23


@dataclass
class Case:
    """One io file: ``{name}.io.safetensors`` with ``in.*`` and ``out.*`` tensors (float32), run
    against ``{weights}.weights.safetensors``."""

    name: str
    weights: str
    description: str
    inputs: list[tuple[str, torch.Tensor, str]]
    outputs: list[tuple[str, torch.Tensor, str]]
    meta: dict = field(default_factory=dict)


def randomize_(module: nn.Module, gen: torch.Generator) -> nn.Module:
    """Draws every parameter and statistic of ``module`` in place: ``Linear`` weights uniform in
    ±√(3/fan_in) (unit gain, so activations keep their scale through the stacks), biases in ±0.2,
    layer norms around (1, 0) by ±0.2, embeddings uniform in ±0.5, stream
    statistics with means in ±0.5 and stds in [0.5, 1.5]. Fails if a parameter is left untouched."""

    def uniform(t, lo, hi):
        with torch.no_grad():
            t.copy_(_f32(rand64(gen, t.shape) * (hi - lo) + lo))

    touched = set()
    for sub in module.modules():
        if isinstance(sub, nn.Linear):
            bound = math.sqrt(3.0 / sub.in_features)
            uniform(sub.weight, -bound, bound)
            uniform(sub.bias, -0.2, 0.2)
            touched |= {id(sub.weight), id(sub.bias)}
        elif isinstance(sub, nn.LayerNorm):
            uniform(sub.weight, 0.8, 1.2)
            uniform(sub.bias, -0.2, 0.2)
            touched |= {id(sub.weight), id(sub.bias)}
        elif isinstance(sub, StreamStats):
            uniform(sub.mean, -0.5, 0.5)
            uniform(sub.std, 0.5, 1.5)
        for name, p in sub.named_parameters(recurse=False):
            if id(p) not in touched:
                uniform(p, -0.5, 0.5)
                touched.add(id(p))
    left = [n for n, p in module.named_parameters() if id(p) not in touched]
    if left:
        raise RuntimeError(f"parameters left at their initial values: {left}")
    return module


def _f64(x):
    return x.to(torch.float64) if torch.is_tensor(x) and x.is_floating_point() else x


def _f32(x: torch.Tensor) -> torch.Tensor:
    """A float64 value rounded once to float32."""
    return x.to(torch.float32)


def rand64(gen: torch.Generator, *shape) -> torch.Tensor:
    """Uniform ``[0, 1)`` draws (torch's float32 ``rand``, exact on every CPU) widened to float64."""
    return torch.rand(*shape, generator=gen).to(torch.float64)


def randn64(gen: torch.Generator, *shape) -> torch.Tensor:
    """Standard normals in float64 by Box–Muller from two uniform draws per value
    (``sqrt(−2 ln(1 − u1))·cos(2π u2)``), instead of torch's SIMD-dependent ``randn``."""
    u1, u2 = rand64(gen, *shape), rand64(gen, *shape)
    return torch.sqrt(-2.0 * torch.log1p(-u1)) * torch.cos(2.0 * math.pi * u2)


def reference(module: nn.Module, method: str, *args, **kwargs):
    """``module.method(*args)`` in float64 (a copy of the module and the arguments)."""
    m64 = copy.deepcopy(module).double()
    return getattr(m64, method)(*(_f64(a) for a in args), **{k: _f64(v) for k, v in kwargs.items()})


def unit_text(gen: torch.Generator, dim: int) -> torch.Tensor:
    """``[BATCH, dim]`` random unit vectors standing in for text embeddings."""
    t = randn64(gen, BATCH, dim)
    return _f32(t / t.norm(dim=-1, keepdim=True))


def _margins_ok(points: torch.Tensor, config: ModelConfig) -> bool:
    """Whether every FPS choice and ball-query comparison PointNet++ makes on ``points`` is
    decided by more than :data:`DECISION_MARGIN`."""
    p = points.to(torch.float64)
    for level in config.pointnet.sa:
        batch, n, _ = p.shape
        m = min(level.centres, n)
        nearest = torch.full((batch, n), math.inf, dtype=torch.float64)
        last = torch.zeros(batch, dtype=torch.long)
        chosen = [last]
        for _ in range(1, m):
            d = ((p - p[torch.arange(batch), last][:, None]) ** 2).sum(-1)
            nearest = torch.minimum(nearest, d)
            top = nearest.topk(2, dim=1).values
            if ((top[:, 0] - top[:, 1]) <= DECISION_MARGIN * top[:, 0]).any():
                return False
            last = nearest.argmax(dim=1)
            chosen.append(last)
        centres = torch.gather(p, 1, torch.stack(chosen, 1)[..., None].expand(-1, -1, 3))
        r2 = level.radius**2
        if ((squared_distances(centres, p).double() - r2).abs() <= DECISION_MARGIN * r2).any():
            return False
        p = centres
    return True


def object_points(gen: torch.Generator, config: ModelConfig) -> torch.Tensor:
    """``[BATCH, M, 3]`` points in a 20 cm cube whose PointNet++ decisions have clear margins."""
    for _ in range(100):
        pts = _f32((rand64(gen, BATCH, config.points, 3) * 2 - 1) * OBJECT_HALF_SIZE)
        if _margins_ok(pts, config):
            return pts
    raise RuntimeError("no well-separated point cloud found in 100 draws")


def random_rot6d(gen: torch.Generator, shape, max_angle: float) -> torch.Tensor:
    """rot6d of random rotations ``[*shape, 6]`` with angles up to ``max_angle`` radians (float64;
    round with :func:`_f32`)."""
    axis = randn64(gen, *shape, 3)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = rand64(gen, *shape, 1) * max_angle
    return matrix_to_rot6d(axis_angle_to_matrix(axis * angle))


def object_states(gen: torch.Generator, frames: int) -> torch.Tensor:
    """``[BATCH, N, 10]`` object states: translation within 30 cm, a rotation, γ in [0, 1.5] rad."""
    alpha = (rand64(gen, BATCH, frames, 3) * 2 - 1) * 0.3
    beta = random_rot6d(gen, (BATCH, frames), math.pi)
    gamma = rand64(gen, BATCH, frames, 1) * 1.5
    return _f32(torch.cat([alpha, beta, gamma], dim=-1))


def pointnet_case(gen, config):
    """Random PointNet++ (one feature channel) and its per-level and global outputs on one cloud pair."""
    module = randomize_(PointNet2(config.pointnet), gen)
    points = object_points(gen, config)
    features = torch.rand(BATCH, config.points, 1, generator=gen)
    levels = reference(module, "levels", points, features)
    glob = reference(module, "forward", points, features)
    outputs = []
    for i, lv in enumerate(levels, start=1):
        outputs += [
            (f"out.sa{i}.centre_idx", lv.centre_idx, f"[B, m_{i}] FPS indices into level {i}'s input points"),
            (f"out.sa{i}.neighbour_idx", lv.neighbour_idx, f"[B, m_{i}, k_{i}] ball-query indices (−1: none)"),
            (f"out.sa{i}.features", lv.features, f"[B, m_{i}, C_{i}] pooled features of level {i}"),
        ]
    outputs.append(("out.global", glob, "[B, out_dim] the global feature"))
    case = Case(
        "pointnet2",
        "pointnet2",
        "PointNet++ forward with one feature channel (module `pointnet2`, names `pointnet2.sa{l}.mlp.layers.{i}`, "
        "`pointnet2.global_mlp.layers.{i}`); indices are stored as floats.",
        [("in.points", points, "[B, M, 3] metres"), ("in.features", features, "[B, M, 1]")],
        outputs,
    )
    return module, case


def contact_case(gen, config):
    """Random ContactVAE: encoder on 0/1 labels, decoder on a given z."""
    module = randomize_(ContactVAE(config), gen)
    points = object_points(gen, config)
    labels = (torch.rand(BATCH, config.points, generator=gen) < 0.2).float()
    text = unit_text(gen, config.text_dim)
    z = _f32(randn64(gen, BATCH, config.contact.latent))
    mu, logvar = reference(module.encoder, "forward", points, labels, text)
    logits = reference(module.decoder, "forward", points, z, text)
    case = Case(
        "contact",
        "contact",
        "ContactVAE encoder on labels and decoder given z (module `contact`).",
        [
            ("in.points", points, "[B, M, 3] metres"),
            ("in.contact", labels, "[B, M] 0/1 contact labels (encoder input)"),
            ("in.text", text, "[B, text_dim] unit text embeddings"),
            ("in.z", z, "[B, latent] latent given to the decoder"),
        ],
        [
            ("out.mu", mu, "[B, latent] posterior mean"),
            ("out.logvar", logvar, "[B, latent] posterior log variance"),
            ("out.logits", logits, "[B, M] decoder logits for in.z"),
            ("out.prob", torch.sigmoid(logits), "[B, M] Ĉ = sigmoid(logits)"),
        ],
    )
    return module, case


def art_case(gen, config):
    """Random ArtPlanner: condition, prior, posterior and the three decodes."""
    module = randomize_(ArtPlanner(config), gen)
    points = object_points(gen, config)
    prob = torch.rand(BATCH, config.points, generator=gen)
    text = unit_text(gen, config.text_dim)
    ramp = torch.arange(config.frames, dtype=torch.float64) / max(config.frames - 1, 1)
    gamma = _f32(rand64(gen, BATCH, 1) * 0.5 + ramp * rand64(gen, BATCH, 1) * 1.5)
    z = _f32(randn64(gen, BATCH, config.art.latent))
    eps = rng.randn((BATCH, config.art.latent), ART_SEED, rng.ART_STREAM)
    c = reference(module, "condition", points, prob, text, gamma[:, 0])
    prior = reference(module, "prior_params", c)
    posterior = reference(module, "posterior_params", gamma, c)
    case = Case(
        "art",
        "art",
        "ArtPlanner condition, prior and posterior, decodes of the prior mean, of a prior sample with "
        f"ε = randn([B, latent], seed {ART_SEED}, stream 2^64 − 3), and of a given z (module `art`). "
        "γ_1 is in.gamma[:, 0].",
        [
            ("in.points", points, "[B, M, 3] metres"),
            ("in.contact_prob", prob, "[B, M] Ĉ"),
            ("in.text", text, "[B, text_dim]"),
            ("in.gamma", gamma, "[B, N] ground-truth trajectory (radians) for the posterior"),
            ("in.z", z, "[B, latent] latent for out.gamma_from_z"),
        ],
        [
            ("out.cond", c, "[B, hidden] c"),
            ("out.prior_mu", prior[0], "[B, latent]"),
            ("out.prior_logvar", prior[1], "[B, latent]"),
            ("out.posterior_mu", posterior[0], "[B, latent]"),
            ("out.posterior_logvar", posterior[1], "[B, latent]"),
            ("out.gamma_prior_mean", reference(module, "plan", points, prob, text, gamma[:, 0]),
             "[B, N] γ̄ decoded from the prior mean (the engine's default)"),
            ("out.prior_eps", eps, "[B, latent] the engine's ε for the stochastic plan"),
            ("out.gamma_prior_sample", reference(module, "plan", points, prob, text, gamma[:, 0], eps),
             "[B, N] γ̄ decoded from μ_p + σ_p·ε"),
            ("out.gamma_from_z", reference(module, "decode", z, c), "[B, N] γ̄ decoded from in.z"),
        ],
        {"art_seed": ART_SEED},
    )
    return module, case


def mani_case(gen, config):
    """Random ManiVAE on 5 (frame, hand) samples: object feature, posterior, decode of a given z."""
    module = randomize_(ManiVAE(config), gen)
    samples, k = 5, config.mani.points
    pose = _f32(random_rot6d(gen, (samples, POSE_DIM // 6), 1.0).reshape(samples, POSE_DIM))
    r = _f32((rand64(gen, samples, 3) * 2 - 1) * 0.15)
    points = _f32((rand64(gen, samples, k, 3) * 2 - 1) * OBJECT_HALF_SIZE)
    z = _f32(randn64(gen, samples, config.mani.latent))
    mu, logvar = reference(module, "encode", pose, r, points)
    case = Case(
        "mani",
        "mani",
        "ManiVAE encoder and decoder for S = 5 (frame, hand) samples (module `mani`).",
        [
            ("in.pose", pose, "[S, 96] rot6d hand poses P"),
            ("in.r", r, "[S, 3] object-centred wrist positions R (metres)"),
            ("in.points", points, "[S, K, 3] object points of the frame, rotated and articulated, not translated"),
            ("in.z", z, "[S, latent] token for out.pose_hat"),
        ],
        [
            ("out.g", reference(module, "object_feature", points, r), "[S, point_feat] object feature g"),
            ("out.mu", mu, "[S, latent]"),
            ("out.logvar", logvar, "[S, latent]"),
            ("out.pose_hat", reference(module, "decode", z, r, points), "[S, 96] P̂ decoded from in.z"),
        ],
    )
    return module, case


@dataclass
class DualInputs:
    """Conditions of the DualFormer cases (float32)."""

    text: torch.Tensor
    points: torch.Tensor
    contact_prob: torch.Tensor
    art_ref: torch.Tensor
    key_mask: torch.Tensor

    def listed(self):
        """``(name, tensor, meaning)`` rows of the io file."""
        return [
            ("in.text", self.text, "[B, text_dim]"),
            ("in.points", self.points, "[B, M, 3] metres"),
            ("in.contact_prob", self.contact_prob, "[B, M] Ĉ"),
            ("in.art_ref", self.art_ref, "[B, N] ArtPlanner reference γ̄ (radians)"),
            ("in.key_mask", self.key_mask, "[B, N, 5] 1 = present; sample 1 has no left hand (slots z_l, R_l)"),
        ]


def dual_inputs(gen, config) -> DualInputs:
    """Conditions for batch 2 under ``config``; sample 1 lacks its left hand."""
    key_mask = torch.ones(BATCH, config.frames, len(STREAMS))
    key_mask[1, :, STREAMS.index("z_l")] = 0
    key_mask[1, :, STREAMS.index("R_l")] = 0
    return DualInputs(
        unit_text(gen, config.text_dim),
        object_points(gen, config),
        torch.rand(BATCH, config.points, generator=gen),
        _f32(rand64(gen, BATCH, config.frames) * 1.5),
        key_mask,
    )


def dual_forward_case(gen, config, name, weights, description):
    """Random DualFormer under ``config`` and one forward (timesteps 999, 371) with absent entries
    of ``x_t`` set to large values."""
    module = randomize_(DualFormer(config), gen)
    inp = dual_inputs(gen, config)
    x_t = randn64(gen, BATCH, config.frames, module.width)
    absent = ~module.stream_mask(inp.key_mask)
    x_t = _f32(torch.where(absent, ABSENT_VALUE_SCALE * randn64(gen, *x_t.shape), x_t))
    t = torch.tensor([999.0, 371.0])
    obj = reference(module, "encode_object", inp.points, inp.contact_prob)
    cond = reference(module, "condition", t, inp.text, obj, inp.art_ref)
    x0 = reference(module, "denoise", x_t, cond, inp.key_mask)
    case = Case(
        name,
        weights,
        description,
        [
            ("in.x_t", x_t, f"[B, N, {module.width}] standardised streams z_l, z_r, R_l, R_r, O; absent "
             f"entries hold values of scale {ABSENT_VALUE_SCALE:g} that must not matter"),
            ("in.t", t, "[B] diffusion timesteps"),
            *inp.listed(),
        ],
        [
            ("out.object_feature", obj, "[B, pointnet out] object_encoder(points, Ĉ)"),
            ("out.cond", cond, "[B, N, d] condition c_i"),
            ("out.x0_hat", x0, f"[B, N, {module.width}] x̂0 (standardised; absent entries 0)"),
        ],
    )
    return module, case


def sampling_case(module, gen, config, name, alphas_cumprod, plan, seed, guidance, description):
    """A whole reverse run of ``module`` under ``plan`` from the engine's x_T, in float64."""
    inp = dual_inputs(gen, config)
    x_T = diffusion.initial_noise((BATCH, config.frames, module.width), seed)
    m64 = copy.deepcopy(module).double()
    trace = m64.sample(
        x_T.double(), plan, seed, guidance,
        inp.text.double(), inp.points.double(), inp.contact_prob.double(), inp.art_ref.double(), inp.key_mask,
    )
    noise = torch.stack([diffusion.step_noise(tuple(x_T.shape), seed, i) for i in range(len(plan))])
    inputs = [("in.x_T", x_T, "[B, N, width] randn(seed, stream 2^64 − 1)"), *inp.listed()]
    if any(c[2] != 0 for c in plan.coefficients):
        inputs.append(("in.noise", noise, "[steps, B, N, width] randn(seed, stream = step index); "
                                          "used only where σ ≠ 0"))
    outputs = [
        ("out.alphas_cumprod", torch.tensor(alphas_cumprod), "[T] ᾱ_t of the cosine schedule"),
        ("out.timesteps", torch.tensor(plan.timesteps, dtype=torch.float32), "[steps] timesteps, descending"),
        ("out.coefficients", torch.from_numpy(plan.coefficients), "[steps, 4] plan rows [a, b, σ, 0]"),
        ("out.x0_hat", torch.stack(trace.x0_hat), "[steps, B, N, width] guided x̂0 per step"),
        ("out.x", torch.stack(trace.x), "[steps, B, N, width] state after each step"),
        ("out.sample", trace.x[-1], "[B, N, width] the sample, standardised"),
        ("out.sample_raw", m64.destandardise(trace.x[-1]), "[B, N, width] the sample de-standardised"),
    ]
    meta = {"seed": seed, "guidance": guidance, "schedule_steps": len(alphas_cumprod), "plan_steps": len(plan)}
    return Case(name, "dual", description, inputs, outputs, meta)


def refine_case(gen, config):
    """Random ProxiRefine on cues built from random joints and nearest points; sample 1 lacks its
    right hand."""
    module = randomize_(ProxiRefine(config), gen)
    n = config.frames
    r = _f32((rand64(gen, BATCH, n, 2, 3) * 2 - 1) * 0.15)
    pose = _f32(random_rot6d(gen, (BATCH, n, 2, POSE_DIM // 6), 1.0).reshape(BATCH, n, 2, POSE_DIM))
    joints = (rand64(gen, BATCH, n, 2, 21, 3) * 2 - 1) * 0.1
    nearest = joints + randn64(gen, BATCH, n, 2, 21, 3) * 0.02
    cue = _f32(proximity_cues(joints, nearest, config.refine.eta, config.refine.mask_distance)[0])
    obj = object_states(gen, n)
    presence = torch.ones(BATCH, n, 2)
    presence[1, :, 1] = 0
    r_ref, p_ref = reference(module, "forward", r, pose, cue, obj, presence)
    case = Case(
        "refine",
        "refine",
        "ProxiRefine forward on given cues (module `refine`); sample 1 has no right hand.",
        [
            ("in.r", r, "[B, N, 2, 3] object-centred wrists (slot 0 left, 1 right), metres"),
            ("in.pose", pose, "[B, N, 2, 96] rot6d poses"),
            ("in.cue", cue, f"[B, N, 2, {CUE_DIM}] proximity cues [offset (3), d, exp(−η d)] per joint"),
            ("in.obj", obj, "[B, N, 10] object states"),
            ("in.presence", presence, "[B, N, 2] 1 = hand present"),
        ],
        [
            ("out.r_ref", r_ref, "[B, N, 2, 3] refined R"),
            ("out.pose_ref", p_ref, "[B, N, 2, 96] refined rot6d (before Gram–Schmidt)"),
        ],
    )
    return module, case


def build_fixtures(seed: int = 0):
    """Every fixture: ``(weights, cases)`` with ``weights`` mapping a file stem to (module, config,
    module name). Deterministic given ``seed``."""
    gen = torch.Generator().manual_seed(seed)
    tiny = ModelConfig.tiny()
    weights, cases = {}, []
    for name, make in (("pointnet2", pointnet_case), ("contact", contact_case), ("art", art_case),
                       ("mani", mani_case), ("refine", refine_case)):
        module, case = make(gen, tiny)
        weights[name] = (module, tiny, name)
        cases.append(case)

    dual, case = dual_forward_case(
        gen, tiny, "dual", "dual",
        "DualFormer forward, batch 2, timesteps 999 and 371 (module `dual`).",
    )
    weights["dual"] = (dual, tiny, "dual")
    cases.append(case)
    for variant, dual_cfg in (
        ("dual_flattened", DualConfig(dim=16, blocks=1, heads=2, mlp_ratio=2, flattened=True)),
        ("dual_slot_heads", DualConfig(dim=16, blocks=1, heads=2, mlp_ratio=2, slot_restricted_heads=True)),
    ):
        cfg = replace(tiny, dual=dual_cfg)
        module, case = dual_forward_case(
            gen, cfg, variant, variant,
            f"DualFormer forward under the ablation config of {variant}.weights.safetensors "
            f"(`dual` = `{json.dumps(dataclasses.asdict(dual_cfg))}`).",
        )
        weights[variant] = (module, cfg, "dual")
        cases.append(case)

    ab = diffusion.cosine_alphas_cumprod(tiny.diffusion.steps)
    cases.append(sampling_case(
        dual, gen, tiny, "dual_ddim", ab, diffusion.SamplingPlan.ddim(ab, DDIM_STEPS), DDIM_SEED, DDIM_GUIDANCE,
        f"DDIM with k = {DDIM_STEPS} over T = {tiny.diffusion.steps}, guidance {DDIM_GUIDANCE} (unconditional "
        f"branch: zero text), x_T = randn(seed {DDIM_SEED}, stream 2^64 − 1), weights dual.",
    ))
    ab3 = diffusion.cosine_alphas_cumprod(DDPM_SCHEDULE_STEPS)
    cases.append(sampling_case(
        dual, gen, tiny, "dual_ddpm", ab3, diffusion.SamplingPlan.ddpm(ab3), DDPM_SEED, DDPM_GUIDANCE,
        f"DDPM over a cosine schedule of T = {DDPM_SCHEDULE_STEPS} steps, guidance {DDPM_GUIDANCE}, seed "
        f"{DDPM_SEED}: step i adds σ_i·randn(seed, stream i), weights dual.",
    ))
    return weights, cases


def _shape(t: torch.Tensor) -> str:
    return "[" + ", ".join(str(s) for s in t.shape) + "]"


def readme(weights, cases) -> str:
    """The fixture directory's README: how it was made and every file's tensors."""
    lines = [
        "# Model parity fixtures",
        "",
        "Written by `train/duethoi_train/fixtures.py` (from `train/`: `python3 -m duethoi_train.fixtures "
        "--out ../tests/fixtures/models`); do not edit by hand. The module definitions are those of "
        "`docs/models.md`.",
        "",
        "- `{stem}.weights.safetensors`: a module's state_dict, float32, each name prefixed by the module "
        "(`dual.blocks.0.ada_ln.weight`, `pointnet2.sa1.mlp.layers.0.weight`), with the model config JSON "
        "under the metadata key `config` and the module under `module`. All parameters are random (the "
        "zero-initialised ones too).",
        "- `{case}.io.safetensors`: inputs `in.*` and expected outputs `out.*`, float32 (indices and masks "
        "as floats). The metadata key `config` holds a JSON object: `case`, `weights` (the weights stem) "
        "and the case's scalars (seed, guidance, …).",
        "- Expected outputs are computed in float64 from the stored float32 weights and inputs, so a "
        "float32 engine differs only by its own rounding. FPS and ball-query decisions have margins of "
        f"at least {DECISION_MARGIN:g} relative.",
        "- The files come out the same on every CPU: the only random draws are torch's uniform `rand` "
        "(identical everywhere), and every value derived from them (normals by Box–Muller, unit vectors, "
        "rotations, cues) is computed in float64 and rounded once to float32, so torch's SIMD paths "
        "(AVX-512, AVX2, none) agree to one float32 ulp at most (`train/tests/test_fixtures.py` "
        "regenerates them under each).",
        "- B = 2 (ManiVAE: S = 5 samples). The weights config is `duethoi-tiny` (`ModelConfig.tiny()`, "
        "below), or its ablation variant for `dual_flattened` and `dual_slot_heads`.",
        "- Sampling runs: step i evaluates the model at `out.timesteps[i]` (a float) on the state before "
        "it, guides, and applies `x_prev = a·x̂0 + b·x_t + σ·z` with row i of `out.coefficients`. Absent "
        "entries of `out.x` hold whatever that update leaves (the model ignores them); those of the "
        "final `out.sample` are 0 and those of `out.sample_raw` the stream means.",
        "",
        "`duethoi-tiny`:",
        "",
        "```json",
        ModelConfig.tiny().to_json(),
        "```",
        "",
        "## Weights",
        "",
        "| file | module | parameters |",
        "|---|---|---|",
    ]
    for stem, (module, _, name) in weights.items():
        lines.append(f"| `{stem}.weights.safetensors` | `{name}` | {sum(p.numel() for p in module.parameters())} |")
    for case in cases:
        lines += ["", f"## `{case.name}.io.safetensors` (weights `{case.weights}`)", "", case.description, ""]
        if case.meta:
            lines += ["Metadata: " + ", ".join(f"`{k}` = {v}" for k, v in case.meta.items()) + ".", ""]
        lines += ["| tensor | shape | meaning |", "|---|---|---|"]
        for name, t, meaning in case.inputs + case.outputs:
            lines.append(f"| `{name}` | {_shape(t)} | {meaning} |")
    return "\n".join(lines) + "\n"


def write_fixtures(out: Path, seed: int = 0) -> list[Path]:
    """Writes every fixture file and the README into ``out``; returns the paths written."""
    weights, cases = build_fixtures(seed)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, (module, config, name) in weights.items():
        path = out / f"{stem}.weights.safetensors"
        save_module(module, config, name, path)
        written.append(path)
    for case in cases:
        path = out / f"{case.name}.io.safetensors"
        tensors = {name: t for name, t, _ in case.inputs + case.outputs}
        save_tensor_file(path, tensors, metadata_json({"case": case.name, "weights": case.weights, **case.meta}))
        written.append(path)
    readme_path = out / "README.md"
    readme_path.write_text(readme(weights, cases))
    written.append(readme_path)
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    ap.add_argument("--seed", type=int, default=0, help="seed of the weights and inputs")
    args = ap.parse_args()
    paths = write_fixtures(args.out, args.seed)
    total = sum(p.stat().st_size for p in paths)
    for p in paths:
        print(f"{p.stat().st_size:>9}  {p}")
    print(f"{total:>9}  bytes in {len(paths)} files")


if __name__ == "__main__":
    main()
