"""Seed-initialised weights: every module of a config as the reference initialises it from a
fixed seed, untrained (what training starts from; ``weights/duethoi-small.safetensors`` was this
file until trained weights shipped). The motion they give is well-formed and deterministic but
meaningless, which makes them the baseline the trained file is measured against. The
initialisation is the modules' own (PyTorch's default ``nn.Linear`` init, embeddings at std 0.02,
the zero-initialised adaLN, final modulation and output heads of DualFormer and ProxiRefine left at
zero as docs/models.md says) and the DualFormer stream statistics are mean 0, std 1.

The file is one whole-model file (docs/models.md, "Weight files": names ``{module}.{name}``,
metadata ``config`` and ``module = duethoi``), stored as float16, laid out deterministically, so
the same seed and torch version give the same bytes.

    cd train && python3 -m duethoi_train.default_weights --out PATH [--seed S]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from .config import ModelConfig
from .export import WHOLE_MODEL, save_module
from .models import DuetHOI

#: The seed of the shipped file.
DEFAULT_SEED = 0
#: Stored dtype of the shipped file (the engine widens F16 to f32 on load).
DTYPE = "F16"


def build(config: ModelConfig, seed: int = DEFAULT_SEED) -> DuetHOI:
    """The whole model under ``config``, initialised by its own constructors from ``seed``.
    The global torch RNG is used inside a fork, so callers' random state is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return DuetHOI(config)


def write(path: str | Path, config: ModelConfig, seed: int = DEFAULT_SEED) -> DuetHOI:
    """Writes the seed-initialised whole model to ``path`` (float16, atomically) and returns it."""
    model = build(config, seed)
    save_module(model, config, WHOLE_MODEL, path, DTYPE)
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output file")
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED, help="seed of the initialisation")
    args = ap.parse_args()
    model = write(args.out, ModelConfig.small(), args.seed)
    params = sum(p.numel() for p in model.parameters())
    print(f"{args.out}: {params} parameters, {args.out.stat().st_size} bytes ({DTYPE})")


if __name__ == "__main__":
    main()
