"""Train DuetHOI on a ``duethoi synth`` dataset, stage by stage (DESIGN.md §8), and export the
whole model in the engine's format:

    python3 -m duethoi_train.train --data /tmp/ds2000 --out runs/small --stage all --minutes 60

Stages run in the order ``contact, mani, art, dual, refine`` (``--stage all`` runs those not
done yet, then exports ``OUT/duethoi-small.safetensors``). A run that survives a session:
``--minutes`` is this invocation's budget; every few minutes (``--checkpoint-minutes``) and when
the budget ends the stage's state is written atomically to ``OUT/checkpoints/STAGE.pt`` (model,
optimizer, EMA, RNG, data order, loss history), and the same command resumes it exactly. A
finished stage stores its module as ``OUT/weights/STAGE.safetensors`` (float32, small: commit
these, not the checkpoints). Progress goes to stderr; losses to ``OUT/losses/STAGE.csv`` (train
and validation) and ``OUT/losses/STAGE.png``.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from . import export
from .config import ABLATIONS, ModelConfig, with_ablations
from .hand import HandLayer
from .models import DuetHOI
from .objects import ObjectLibrary
from .prepare import load_split
from .stages import STAGES, Context, needs, trained_stages
from .synth_data import SynthDataset

REPO = Path(__file__).resolve().parents[2]
DEFAULT_RIG = REPO / "weights" / "hand" / "duethoi_right.safetensors"
CONFIGS = {"small": ModelConfig.small, "tiny": ModelConfig.tiny, "paper": ModelConfig.paper}
ORDER = tuple(STAGES)


@dataclass
class Settings:
    """One stage's schedule: target steps, batch, peak learning rate, warmup, how often it logs
    (train rows are means over ``log_every`` steps) and validates."""

    steps: int
    batch: int
    lr: float
    warmup: int = 100
    log_every: int = 20
    val_every: int = 200


DEFAULTS = {
    "contact": Settings(steps=1500, batch=32, lr=1e-3),
    "mani": Settings(steps=3000, batch=256, lr=1e-3),
    "art": Settings(steps=750, batch=32, lr=1e-3),
    "dual": Settings(steps=8000, batch=32, lr=3e-4, warmup=500, log_every=25, val_every=500),
    "refine": Settings(steps=1500, batch=16, lr=3e-4),
}


def lr_factor(step: int, s: Settings) -> float:
    """Linear warmup, then cosine decay to 10 % at the target step."""
    if step < s.warmup:
        return (step + 1) / s.warmup
    progress = min(1.0, (step - s.warmup) / max(1, s.steps - s.warmup))
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress))


class Order:
    """The data order: a permutation per epoch from ``(seed, stage, epoch)``; the position is
    state (``epoch``, ``pos``), so a resumed run draws the same batches."""

    def __init__(self, n: int, seed: int, stage: str):
        self.n, self.seed, self.salt = n, seed, ORDER.index(stage)
        self.epoch, self.pos = 0, 0

    def _perm(self):
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.salt * 10_007 + self.epoch)
        return torch.randperm(self.n, generator=g)

    def next(self, batch: int) -> torch.Tensor:
        out, perm = [], self._perm()
        while sum(len(o) for o in out) < batch:
            take = perm[self.pos:self.pos + batch - sum(len(o) for o in out)]
            out.append(take)
            self.pos += len(take)
            if self.pos >= self.n:
                self.epoch, self.pos = self.epoch + 1, 0
                perm = self._perm()
        return torch.cat(out)


def save_atomic(obj, path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def log(msg: str):
    print(msg, file=sys.stderr, flush=True)


def write_losses(out: Path, stage: str, history: list[dict], plot: bool = True):
    """``losses/STAGE.csv`` (one row per logged step and split) and, if ``plot``,
    ``losses/STAGE.png``."""
    folder = out / "losses"
    folder.mkdir(parents=True, exist_ok=True)
    keys = ["step", "split"] + sorted({k for row in history for k in row} - {"step", "split"})
    tmp = folder / f".{stage}.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for row in history:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    os.replace(tmp, folder / f"{stage}.csv")
    if plot:
        plot_losses(folder / f"{stage}.png", stage, history)


def plot_losses(path: Path, stage: str, history: list[dict]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    for split, style in (("train", "-"), ("val", "o-")):
        rows = [r for r in history if r["split"] == split and "total" in r]
        if rows:
            ax.plot([r["step"] for r in rows], [r["total"] for r in rows], style, label=f"{split} total", ms=3)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if all(r.get("total", 1) > 0 for r in history):
        ax.set_yscale("log")
    ax.set_title(f"{stage}")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    os.replace(tmp, path)


def fmt_time(seconds: float) -> str:
    seconds = int(max(0, seconds))
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


class Trainer:
    """Runs stages with checkpoints under ``out``; ``deadline`` is the wall-clock end of this
    invocation's budget (``time.time()`` seconds)."""

    def __init__(self, ctx: Context, out: Path, seed: int, settings: dict[str, Settings], deadline: float,
                 checkpoint_seconds: float = 180.0, stop_after: int | None = None):
        self.ctx, self.out, self.seed, self.settings = ctx, out, seed, settings
        self.deadline, self.checkpoint_seconds, self.stop_after = deadline, checkpoint_seconds, stop_after

    def weights_path(self, stage: str) -> Path:
        return self.out / "weights" / f"{stage}.safetensors"

    def checkpoint_path(self, stage: str) -> Path:
        return self.out / "checkpoints" / f"{stage}.pt"

    def load_done(self, stage: str) -> bool:
        """Loads a finished stage's module into the context; False if it is not finished."""
        path = self.weights_path(stage)
        if not path.exists():
            return False
        module, _ = export.load_module(path)
        self.ctx.modules[stage] = module.eval()
        return True

    def trained_steps(self, stage: str) -> int | None:
        """The steps a finished stage's weight file records (None when it has no record)."""
        _, meta = export.load_tensor_file(self.weights_path(stage))
        return json.loads(meta.get("training", "{}")).get("steps")

    def run(self, name: str) -> bool:
        """Trains stage ``name`` until its target steps or the budget; True when it finished.

        A finished stage whose weights record fewer steps than the target now asked for is
        extended: it resumes from its checkpoint (the optimizer, RNG and data order where they
        were) under the schedule of the new target, and its weights are rewritten at the end."""
        if self.load_done(name):
            done = self.trained_steps(name)
            target = self.settings[name].steps
            if done is None or done >= target or not self.checkpoint_path(name).exists():
                log(f"[{name}] already trained: {self.weights_path(name)}")
                return True
            log(f"[{name}] trained for {done} steps; extending to {target} from {self.checkpoint_path(name)}")
        for need in needs(name, self.ctx.config):
            if not self.load_done(need):
                raise RuntimeError(f"stage {name} needs {need} trained first (no {self.weights_path(need)})")
        s = self.settings[name]
        torch.manual_seed(self.seed)  # module initialisation
        stage = STAGES[name](self.ctx)
        t0 = time.time()
        stage.setup()
        log(f"[{name}] setup {time.time() - t0:.1f}s, {stage.items()} training items, "
            f"{sum(p.numel() for p in stage.parameters())} trained parameters")
        opt = torch.optim.AdamW(stage.parameters(), lr=s.lr, weight_decay=0.0)
        gen = torch.Generator().manual_seed(self.seed + 1 + ORDER.index(name))
        order = Order(stage.items(), self.seed, name)
        step, history, elapsed = 0, [], 0.0
        ckpt = self.checkpoint_path(name)
        if ckpt.exists():
            state = torch.load(ckpt, weights_only=False)
            stage.module.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            gen.set_state(state["rng"])
            order.epoch, order.pos = state["order"]
            step, history, elapsed = state["step"], state["history"], state["elapsed"]
            if hasattr(stage, "load_extra_state"):
                stage.load_extra_state(state["extra"])
            log(f"[{name}] resumed at step {step}/{s.steps}")

        def checkpoint():
            save_atomic({
                "step": step, "model": stage.module.state_dict(), "optimizer": opt.state_dict(),
                "rng": gen.get_state(), "order": (order.epoch, order.pos), "history": history,
                "elapsed": elapsed, "extra": stage.extra_state() if hasattr(stage, "extra_state") else None,
            }, ckpt)

        def validate():
            if self.ctx.val is None or len(self.ctx.val) == 0:
                return
            stage.module.eval()
            terms = stage.validate()
            stage.module.train()
            if terms:
                history.append({"step": step, "split": "val", **terms})
                log(f"[{name}] step {step} val " + " ".join(f"{k} {v:.4g}" for k, v in terms.items() if ":" not in k))

        stage.module.train()
        last_ckpt, run_steps, window, run_start = time.time(), 0, [], time.time()
        if step == 0 and not history:
            validate()
        while step < s.steps:
            t_step = time.time()
            for g in opt.param_groups:
                g["lr"] = s.lr * lr_factor(step, s)
            idx = order.next(s.batch)
            terms = stage.loss(idx, gen)
            opt.zero_grad(set_to_none=True)
            terms["total"].backward()
            torch.nn.utils.clip_grad_norm_(stage.parameters(), 1.0)
            opt.step()
            stage.after_step()
            step += 1
            run_steps += 1
            elapsed += time.time() - t_step
            window.append({k: float(v.detach()) for k, v in terms.items()})
            if step % s.log_every == 0 or step == s.steps:
                row = {k: sum(w[k] for w in window) / len(window) for k in window[0]}
                history.append({"step": step, "split": "train", **row})
                window = []
                rate = run_steps / max(1e-9, time.time() - run_start)
                log(f"[{name}] step {step}/{s.steps} loss {row['total']:.4f} {rate:.2f} steps/s "
                    f"ETA {fmt_time((s.steps - step) / max(rate, 1e-9))} budget left {fmt_time(self.deadline - time.time())}")
                validating = step % s.val_every == 0 or step == s.steps
                if validating:
                    validate()
                stop = self.stop_after is not None and run_steps >= self.stop_after
                ending = step < s.steps and (stop or time.time() >= self.deadline)
                write_losses(self.out, name, history, plot=validating or ending)
                if ending:
                    checkpoint()
                    log(f"[{name}] budget spent at step {step}/{s.steps}; checkpoint {ckpt} "
                        "(run the same command to resume)")
                    return False
                if time.time() - last_ckpt >= self.checkpoint_seconds:
                    checkpoint()
                    last_ckpt = time.time()
        checkpoint()
        history_meta = {"steps": step, "batch": s.batch, "minutes": round(elapsed / 60, 2)}
        meta = {export.CONFIG_KEY: self.ctx.config.to_json(), export.MODULE_KEY: name,
                "training": json.dumps(history_meta)}
        tensors = {f"{name}.{k}": v for k, v in stage.trained().state_dict().items()}
        export.save_tensor_file(self.weights_path(name), tensors, meta)
        self.ctx.modules[name] = stage.trained().eval()
        write_losses(self.out, name, history)
        log(f"[{name}] done: {step} steps in {fmt_time(elapsed)}; {self.weights_path(name)}")
        return True


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def export_model(out: Path, ctx: Context, data: SynthDataset, path: Path) -> dict:
    """Assembles the finished stages into one whole-model file (float16) with provenance."""
    config = ctx.config
    model = DuetHOI(config)
    stages = {}
    for name, module in model.named_children():
        file = out / "weights" / f"{name}.safetensors"
        trained, _ = export.load_module(file)
        module.load_state_dict(trained.state_dict())
        _, meta = export.load_tensor_file(file)
        stages[name] = json.loads(meta.get("training", "{}"))
    provenance = {
        "data": {"generator": data.index.get("generator"), "seed": data.index.get("seed"),
                 "sequences": len(data.sequences), "splits": data.index.get("splits"),
                 "frames": data.frames, "points": data.points, "train_sequences_used": len(ctx.train),
                 "val_sequences_used": len(ctx.val) if ctx.val is not None else 0},
        "stages": stages,
        "training_minutes": round(sum(s.get("minutes", 0) for s in stages.values()), 2),
        "commit": git_commit(),
        "torch": torch.__version__,
        "trainer": "python3 -m duethoi_train.train",
    }
    meta = {export.CONFIG_KEY: config.to_json(), export.MODULE_KEY: export.WHOLE_MODEL,
            "provenance": json.dumps(provenance, sort_keys=True)}
    export.save_tensor_file(path, model.state_dict(), meta, dtype="F16")
    return provenance


def model_config(name: str, data: SynthDataset, ablations=()) -> ModelConfig:
    """The named config with the dataset's frames, fps, points and text width, and the named
    ablations switched on."""
    config = dataclasses.replace(CONFIGS[name](), frames=data.frames, fps=int(round(float(data.index["fps"]))),
                                 points=data.points, text_dim=data.text_dim)
    return with_ablations(config, ablations)


def check_run_record(out: Path, config_name: str, ablations: list[str]):
    """A run folder trains one model: ``OUT/run.json`` records the config and ablations of the
    first invocation, and a later one that asks for others is refused (its stages would be mixed
    with stages trained for another model)."""
    path = out / "run.json"
    want = {"config": config_name, "ablations": sorted(ablations)}
    if path.exists():
        have = json.loads(path.read_text())
        if have != want:
            raise SystemExit(f"error: {out} is a run of --config {have['config']} with ablations "
                             f"{have['ablations'] or 'none'}; this invocation asks for --config {config_name} "
                             f"with ablations {want['ablations'] or 'none'}. Use another --out, or the same "
                             f"--config and --ablation options.")
        return
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(want, indent=1) + "\n")
    tmp.replace(path)


def find_engine(given: str | None) -> Path:
    for p in ([given] if given else []) + [str(REPO / "target" / "release" / "duethoi")]:
        if p and Path(p).exists():
            return Path(p)
    raise FileNotFoundError("no duethoi binary: build it (cargo build --release) or pass --engine PATH")


def object_library(args, data: SynthDataset, out: Path) -> ObjectLibrary:
    """``--objects DIR``, else the dataset's ``objects/`` folder, else the built-ins written by
    the engine into ``OUT/objects`` (``duethoi objects NAMES --write``)."""
    if args.objects:
        return ObjectLibrary(args.objects)
    if (data.folder / "objects").is_dir():
        return ObjectLibrary(data.folder / "objects")
    names = sorted({e["object"] for e in data.sequences if e.get("source", "builtin") == "builtin"})
    folder = out / "objects"
    if all((folder / f"{n}.json").exists() for n in names):
        return ObjectLibrary(folder)
    return ObjectLibrary.write_builtins(find_engine(args.engine), folder, names)


def build_context(args, out: Path) -> tuple[Context, SynthDataset]:
    data = SynthDataset(args.data)
    config = model_config(args.config, data, args.ablation)
    library = object_library(args, data, out)
    train = load_split(data, "train", library, config.mani.points, args.limit_train)
    val = load_split(data, args.val_split, library, config.mani.points, args.limit_val) \
        if args.val_split != "none" else None
    if val is not None and len(val) == 0:
        log(f"note: the {args.val_split} split is empty; no validation")
        val = None
    hand = HandLayer.from_file(args.rig)
    ctx = Context(config, train, val, hand, library, out / "cache", {}, object_features=args.object_features,
                  compile=args.compile)
    return ctx, data


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python3 -m duethoi_train.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a `duethoi synth` dataset folder")
    p.add_argument("--out", required=True, help="run folder (checkpoints, stage weights, losses)")
    p.add_argument("--stage", default="all", choices=(*ORDER, "all", "export"))
    p.add_argument("--minutes", type=float, default=60.0, help="this invocation's time budget")
    p.add_argument("--config", default="small", choices=tuple(CONFIGS))
    p.add_argument("--ablation", action="append", default=[], choices=ABLATIONS,
                   help="train the paper's ablation (repeatable; docs/models.md, \"Ablations\"): the run "
                        "trains what the engine runs under it, and the export leaves out what it removes")
    p.add_argument("--steps", type=int, help="target steps of the stage(s) run (default: per stage)")
    p.add_argument("--batch", type=int, help="batch size of the stage(s) run (default: per stage)")
    p.add_argument("--lr", type=float, help="peak learning rate of the stage(s) run")
    p.add_argument("--warmup", type=int, help="warmup steps of the stage(s) run")
    p.add_argument("--log-every", type=int)
    p.add_argument("--val-every", type=int)
    p.add_argument("--val-split", default="val", choices=("val", "test", "none"))
    p.add_argument("--limit-train", type=int, help="use only the first N training sequences (smoke runs)")
    p.add_argument("--limit-val", type=int, help="use only the first N validation sequences")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch.set_num_threads (1: on a shared 2-core machine 2 threads were far slower)")
    p.add_argument("--checkpoint-minutes", type=float, default=3.0)
    p.add_argument("--object-features", default="frozen", choices=("frozen", "trained"),
                   help="DualFormer's PointNet++: ArtPlanner's, frozen and precomputed, or trained in the step")
    p.add_argument("--compile", action="store_true", help="torch.compile DualFormer's denoiser in the training step")
    p.add_argument("--objects", help="folder of object specs (default: DATA/objects or written by the engine)")
    p.add_argument("--engine", help="the duethoi binary (to write the built-in objects)")
    p.add_argument("--rig", default=str(DEFAULT_RIG), help="hand rig (duethoi.hand/1)")
    p.add_argument("--export", dest="export_path", help="whole-model file (default OUT/CONFIG_NAME.safetensors)")
    p.add_argument("--stop-after", type=int, help=argparse.SUPPRESS)  # tests: end the budget after N steps
    return p.parse_args(argv)


def stage_settings(args, names) -> dict[str, Settings]:
    out = dict(DEFAULTS)
    overrides = {k: getattr(args, k) for k in ("steps", "batch", "lr", "warmup", "log_every", "val_every")
                 if getattr(args, k) is not None}
    for n in names:
        out[n] = dataclasses.replace(out[n], **overrides)
    return out


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    start = time.time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    check_run_record(out, args.config, args.ablation)
    ctx, data = build_context(args, out)
    trained = trained_stages(ctx.config)
    if args.stage in ORDER and args.stage not in trained:
        raise SystemExit(f"error: stage {args.stage} is not trained under ablations {args.ablation}: "
                         f"the model has no such module")
    names = trained if args.stage in ("all", "export") else [args.stage]
    trainer = Trainer(ctx, out, args.seed, stage_settings(args, names), start + 60 * args.minutes,
                      checkpoint_seconds=60 * args.checkpoint_minutes, stop_after=args.stop_after)
    if args.stage != "export":
        for n in names:
            if not trainer.run(n):
                return 0
    if args.stage in ("all", "export"):
        path = Path(args.export_path) if args.export_path else out / f"{ctx.config.name}.safetensors"
        prov = export_model(out, ctx, data, path)
        log(f"exported {path} (float16): {json.dumps(prov['stages'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
