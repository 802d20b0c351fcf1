"""Time one DualFormer training step (forward, loss, backward, AdamW) of a config on random
inputs shaped like the synthetic data, for the choices the trainer makes:

    python3 -m duethoi_train.bench --config small --batch 32 --threads 1 --object-features frozen
    python3 -m duethoi_train.bench --config small --batch 32 --threads 2 --object-features trained
    python3 -m duethoi_train.bench --config small --batch 32 --compile

``frozen``: the PointNet++ feature is precomputed (the trainer's default); ``trained``: PointNet++
runs inside the step. Prints the median and spread of ``--steps`` timed steps after ``--warmup``.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from . import diffusion, losses
from .config import ModelConfig
from .models import DualFormer

CONFIGS = {"small": ModelConfig.small, "tiny": ModelConfig.tiny, "paper": ModelConfig.paper}


def step_times(config: ModelConfig, batch: int, object_features: str, steps: int, warmup: int,
               compile_model: bool = False, dtype: str = "fp32") -> list[float]:
    torch.manual_seed(0)
    model = DualFormer(config)
    model.object_encoder.requires_grad_(object_features == "trained")
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    alphas = diffusion.cosine_alphas_cumprod(config.diffusion.steps)
    n, m = config.frames, config.points
    x0 = torch.randn(batch, n, model.width)
    key_mask = torch.ones(batch, n, 5)
    key_mask[: batch // 2, :, 0::2][:, :, :2] = 0  # half the batch single-handed
    text = torch.randn(batch, config.text_dim)
    points = torch.rand(batch, m, 3) * 0.3
    contact = torch.rand(batch, m)
    feature = torch.randn(batch, config.pointnet.out_dim)
    art_ref = torch.rand(batch, n)
    denoise = torch.compile(model.denoise) if compile_model else model.denoise
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if dtype == "bf16" else torch.autocast("cpu", enabled=False)
    times = []
    for i in range(warmup + steps):
        t0 = time.perf_counter()
        t = torch.randint(0, config.diffusion.steps, (batch,))
        x_t = diffusion.q_sample(x0, t, torch.randn_like(x0), alphas)
        with autocast:
            f = model.encode_object(points, contact) if object_features == "trained" else feature
            cond = model.condition(t, text, f, art_ref)
            out = denoise(x_t, cond, key_mask)
        loss = losses.dual_loss(model, out.float(), x0, key_mask, config.loss)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i >= warmup:
            times.append(time.perf_counter() - t0)
    return times


def main(argv=None):
    p = argparse.ArgumentParser(prog="python3 -m duethoi_train.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="small", choices=tuple(CONFIGS))
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--object-features", default="frozen", choices=("frozen", "trained"))
    p.add_argument("--compile", action="store_true", help="torch.compile the denoiser")
    p.add_argument("--dtype", default="fp32", choices=("fp32", "bf16"))
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    times = step_times(CONFIGS[args.config](), args.batch, args.object_features, args.steps, args.warmup,
                       args.compile, args.dtype)
    print(f"config={args.config} batch={args.batch} threads={args.threads} object_features={args.object_features} "
          f"compile={args.compile} dtype={args.dtype}: median {statistics.median(times):.3f} s/step "
          f"(min {min(times):.3f}, max {max(times):.3f}, {len(times)} steps)", flush=True)


if __name__ == "__main__":
    main()
