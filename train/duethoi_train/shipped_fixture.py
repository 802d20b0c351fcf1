"""The parity case of the shipped weights: one full guided DDIM sample (50 steps, guidance 2.5, the
engine's defaults) of ``weights/duethoi-small.safetensors``'s DualFormer, computed in float64 by the
reference from the same Philox noise the engine draws, for the engine's test
(``tests/model_fixtures.rs``: ``shipped_weights_sample_matches_the_reference``).

The inputs are real: the laptop of ``tests/fixtures/synth_objects`` (1024 area-weighted surface
points at γ = 0, drawn from torch's scalar ``rand`` in float64), the MiniLM embeddings of two prompts
from ``tests/fixtures/text_embeddings.json`` (float64 reference forward), the shipped ContactVAE's
Ĉ on them (decoder at z = 0) and the shipped ArtPlanner's prior-mean plan γ̄ from γ₁ = 0. Sample 0
has both hands; sample 1 only the right one. Run from ``train/`` after the shipped file changes::

    python3 -m duethoi_train.shipped_fixture
"""
from __future__ import annotations

import argparse
import copy
import json
from pathlib import Path

import torch

from . import diffusion
from .export import load_module, metadata_json, save_tensor_file
from .models import STREAMS
from .objects import ObjectGeometry

REPO = Path(__file__).resolve().parents[2]
#: The shipped (trained) weights of the checkout.
SHIPPED = REPO / "weights" / "duethoi-small.safetensors"
OUT = REPO / "tests" / "fixtures" / "shipped" / "shipped_ddim.io.safetensors"
OBJECT = REPO / "tests" / "fixtures" / "synth_objects" / "laptop.json"
TEXTS = REPO / "tests" / "fixtures" / "text_embeddings.json"
PROMPTS = ("open the laptop with both hands", "Pick up the mug.")
SEED, STEPS, GUIDANCE, POINTS_SEED = 20261220, 50, 2.5, 5


def surface_points(geometry: ObjectGeometry, count: int, seed: int) -> torch.Tensor:
    """``count`` area-weighted points on the object's surface at γ = 0, in float64 from uniform
    draws (an inverse-CDF search over the triangle areas, then a folded barycentric pair), rounded
    once to float32."""
    tris = geometry.triangles()[0].double()
    area = torch.linalg.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0], dim=-1).norm(dim=-1)
    cdf = torch.cumsum(area, 0) / area.sum()
    g = torch.Generator().manual_seed(seed)
    u = torch.rand(count, 3, generator=g).double()
    which = torch.searchsorted(cdf, u[:, 0].contiguous()).clamp_max(len(tris) - 1)
    a, b = u[:, 1], u[:, 2]
    flip = a + b > 1
    a, b = torch.where(flip, 1 - a, a), torch.where(flip, 1 - b, b)
    t = tris[which]
    return (t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])).float()


def build(weights: Path = SHIPPED):
    """``(inputs, outputs, meta)`` of the case, as ``(name, tensor, meaning)`` rows."""
    model, config = load_module(weights)
    m = copy.deepcopy(model).double().eval()
    embeddings = {c["text"]: c["embedding"] for c in json.loads(TEXTS.read_text())["cases"]}
    text = torch.tensor([embeddings[p] for p in PROMPTS], dtype=torch.float64).float()
    points = surface_points(ObjectGeometry.load(OBJECT), config.points, POINTS_SEED)
    points = points[None].expand(len(PROMPTS), -1, -1).contiguous()
    b, n = len(PROMPTS), config.frames
    key_mask = torch.ones(b, n, len(STREAMS))
    key_mask[1, :, STREAMS.index("z_l")] = 0
    key_mask[1, :, STREAMS.index("R_l")] = 0
    with torch.no_grad():
        z = torch.zeros(b, config.contact.latent, dtype=torch.float64)
        prob = torch.sigmoid(m.contact.decoder(points.double(), z, text.double())).float()
        art_ref = m.art.plan(points.double(), prob.double(), text.double(), torch.zeros(b, dtype=torch.float64))
        art_ref = art_ref.float()
        ab = diffusion.cosine_alphas_cumprod(config.diffusion.steps)
        plan = diffusion.SamplingPlan.ddim(ab, STEPS)
        x_T = diffusion.initial_noise((b, n, m.dual.width), SEED)
        trace = m.dual.sample(x_T.double(), plan, SEED, GUIDANCE, text.double(), points.double(),
                              prob.double(), art_ref.double(), key_mask.double())
        sample = trace.x[-1]
        raw = m.dual.destandardise(sample)
    inputs = [
        ("in.text", text, f"[B, text_dim] MiniLM embeddings of {list(PROMPTS)}"),
        ("in.points", points, "[B, M, 3] the fixture laptop's surface points at γ = 0 (metres)"),
        ("in.contact_prob", prob, "[B, M] the shipped ContactVAE's Ĉ (decoder at z = 0)"),
        ("in.art_ref", art_ref, "[B, N] the shipped ArtPlanner's prior-mean γ̄ from γ₁ = 0 (radians)"),
        ("in.key_mask", key_mask, "[B, N, 5] 1 = present; sample 1 has no left hand"),
        ("in.x_T", x_T, "[B, N, width] randn(seed, stream 2^64 − 1)"),
    ]
    outputs = [
        ("out.coefficients", torch.from_numpy(plan.coefficients), "[steps, 4] plan rows [a, b, σ, 0]"),
        ("out.sample", sample, "[B, N, width] the sample, standardised"),
        ("out.sample_raw", raw, "[B, N, width] the sample de-standardised"),
    ]
    meta = {"case": "shipped_ddim", "weights": str(weights.relative_to(REPO)) if weights.is_relative_to(REPO)
            else str(weights), "seed": SEED, "guidance": GUIDANCE, "plan_steps": STEPS,
            "schedule_steps": config.diffusion.steps}
    return inputs, outputs, meta


def write(out: Path = OUT, weights: Path = SHIPPED) -> Path:
    inputs, outputs, meta = build(weights)
    save_tensor_file(out, {k: v.float() for k, v, _ in inputs + outputs}, metadata_json(meta))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=SHIPPED)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    path = write(args.out, args.weights)
    print(f"{path.stat().st_size:>9}  {path}")


if __name__ == "__main__":
    main()
