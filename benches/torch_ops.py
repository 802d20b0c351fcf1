"""PyTorch twin of benches/ops.rs: the same cases on the CPU, printed as `name<TAB>seconds`.

Run by `cargo bench --bench ops` when torch is importable; on its own:
    python3 benches/torch_ops.py [--seconds S]
The block is the same DualFormer block as src/nn/dual_block.rs (adaLN-Zero slot attention ->
temporal attention -> MLP, per-frame modulation), written with torch's fused
scaled_dot_product_attention.
"""
import argparse
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F


def median_time(fn, budget):
    fn()
    samples, start = [], time.perf_counter()
    while len(samples) < 3 or (time.perf_counter() - start < budget and len(samples) < 200):
        t = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t)
    samples.sort()
    return samples[len(samples) // 2]


def grid_attention(x, qkv, proj, heads, axis):
    """Self-attention of a [b, n, s, d] grid along 'slot' (within a frame) or 'temporal' (within a slot)."""
    b, n, s, d = x.shape
    q, k, v = qkv(x).chunk(3, dim=-1)
    if axis == "temporal":
        q, k, v = (t.transpose(1, 2) for t in (q, k, v))  # [b, s, n, d]
    lead = q.shape[:2]
    q, k, v = (t.reshape(*lead, t.shape[2], heads, d // heads).transpose(2, 3) for t in (q, k, v))
    o = F.scaled_dot_product_attention(q, k, v).transpose(2, 3).reshape(*lead, -1, d)
    if axis == "temporal":
        o = o.transpose(1, 2)
    return proj(o)


class DualBlock(torch.nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.heads = heads
        self.ada_ln = torch.nn.Linear(d, 9 * d)
        self.slot_qkv, self.slot_proj = torch.nn.Linear(d, 3 * d), torch.nn.Linear(d, d)
        self.temp_qkv, self.temp_proj = torch.nn.Linear(d, 3 * d), torch.nn.Linear(d, d)
        self.fc1, self.fc2 = torch.nn.Linear(d, 4 * d), torch.nn.Linear(4 * d, d)

    def forward(self, x, c):
        m = self.ada_ln(F.silu(c)).unsqueeze(2).chunk(9, dim=-1)  # each [b, n, 1, d]
        ln = lambda t: F.layer_norm(t, t.shape[-1:], eps=1e-6)
        h = ln(x) * (1 + m[1]) + m[0]
        x = x + m[2] * grid_attention(h, self.slot_qkv, self.slot_proj, self.heads, "slot")
        h = ln(x) * (1 + m[4]) + m[3]
        x = x + m[5] * grid_attention(h, self.temp_qkv, self.temp_proj, self.heads, "temporal")
        h = ln(x) * (1 + m[7]) + m[6]
        return x + m[8] * self.fc2(F.gelu(self.fc1(h)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args()
    torch.manual_seed(0)
    b, n, s, d, h = 32, 64, 5, 128, 4
    results = {}
    with torch.inference_mode():
        for name, rows, inp, out in [("linear 10240x128 . 128x384", 10240, 128, 384), ("linear 64x512 . 512x512", 64, 512, 512)]:
            x, w, bias = torch.rand(rows, inp) - 0.5, torch.rand(out, inp) - 0.5, torch.rand(out) - 0.5
            results[name] = median_time(lambda: F.linear(x, w, bias), args.seconds)
        qkv = torch.nn.Linear(d, 3 * d)
        x = torch.rand(b, n, s, d) - 0.5
        q, k, v = (torch.rand(b, n, s, d) - 0.5 for _ in range(3))
        for name, axis in [("attention slot [32,64,5,128] h4", "slot"), ("attention temporal [32,64,5,128] h4", "temporal")]:
            def attention_only(axis=axis):
                qq, kk, vv = (t.transpose(1, 2) if axis == "temporal" else t for t in (q, k, v))
                lead = qq.shape[:2]
                qq, kk, vv = (t.reshape(*lead, t.shape[2], h, d // h).transpose(2, 3) for t in (qq, kk, vv))
                return F.scaled_dot_product_attention(qq, kk, vv)
            results[name] = median_time(attention_only, args.seconds)
        block = DualBlock(d, h)
        c = torch.rand(b, n, d) - 0.5
        results["dualformer block d128 n64 s5 b32"] = median_time(lambda: block(x, c), args.seconds)
        # One DualFormer denoising step of the PyTorch reference (train/), duethoi-small config:
        # the per-step condition (time embedding) and the network, as the engine's bench times it.
        sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "train"))
        from duethoi_train.config import ModelConfig
        from duethoi_train.models import DualFormer as ReferenceDualFormer

        cfg = ModelConfig.small()
        dual = ReferenceDualFormer(cfg).eval()
        for batch in (1, 32):
            x_t = torch.randn(batch, cfg.frames, dual.width)
            text = torch.rand(batch, cfg.text_dim) - 0.5
            obj = torch.rand(batch, cfg.pointnet.global_mlp[-1]) - 0.5
            art = torch.rand(batch, cfg.frames)
            t = torch.full((batch,), 500.0)
            step = lambda: dual.denoise(x_t, dual.condition(t, text, obj, art))
            results[f"dualformer step b{batch} (duethoi-small)"] = median_time(step, args.seconds)
    for name, secs in results.items():
        print(f"{name}\t{secs}")


if __name__ == "__main__":
    main()
