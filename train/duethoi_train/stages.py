"""The five training stages (DESIGN.md §8): what each one trains, the batch it draws, its loss
and its validation, plus the inputs precomputed once from earlier stages (condition banks,
DualFormer targets, ProxiRefine's denoised samples).

Conditions (DESIGN.md §8, "Conditions"): ArtPlanner and DualFormer train on a mix. Each example
draws one of ``CONDITION_SAMPLES + 1`` condition sets for its sequence: ``CONDITION_SAMPLES``
predicted ones (ContactVAE's soft Ĉ from a prior sample z ~ N(0, I), and ArtPlanner's prior-mean
γ̄ planned on that Ĉ from the true γ₁) or the ground truth (binary C, true γ). The predicted sets
are drawn once, from fixed seeds, after the stage that makes them is trained.

Object features: DualFormer's PointNet++ is ArtPlanner's trained encoder, copied and frozen (the
paper's encoders of text and geometry are frozen), so its features of every condition set are
computed once and the step runs without PointNet++ (``object_features="frozen"``); ``"trained"``
runs it inside the step instead.

Scales: ManiVAE's vertex and joint terms and ProxiRefine's R and contact terms take positions in
centimetres (``GEOMETRY_SCALE``), so a 1 cm error weighs about as much as the pose terms' typical
error; in metres they would be 1e-4 of them and do nothing.
"""
from __future__ import annotations

import abc
import copy
import hashlib
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from . import diffusion, losses
from .config import ModelConfig, ablation_names
from .hand import HandLayer, HandOutput
from .models import ArtPlanner, ContactVAE, DualFormer, ManiVAE, ProxiRefine, angle_features, proximity_cues
from .objects import ObjectLibrary, nearest_on_mesh
from .prepare import LEFT, Split, canonical, hand_forward, joint_rig, masked_stats, mirror_pose, rot6d_of
from .rotation import rot6d_to_matrix

#: Positions enter the metre-valued loss terms in this unit (centimetres).
GEOMETRY_SCALE = 100.0
#: Predicted condition sets per sequence (besides the ground truth).
CONDITION_SAMPLES = 2
#: ProxiRefine's inputs: the ground truth noised to this timestep, then denoised by DDIM.
REFINE_NOISE_T = 300
REFINE_DDIM_STEPS = 10
#: Fixed seeds of the draws made once (condition banks, refine inputs, validation).
BANK_SEED, REFINE_SEED, VAL_SEED = 11, 12, 13
#: Largest number of ManiVAE items a validation pass reads.
MANI_VAL_ITEMS = 4096


@dataclass
class Context:
    """What every stage reads: config, the train and validation splits, the hand rig, the
    object library and a cache folder for the precomputed inputs."""

    config: ModelConfig
    train: Split
    val: Split | None
    hand: HandLayer
    library: ObjectLibrary
    cache: Path
    modules: dict  # stage name -> trained module (float32), filled as stages finish
    object_features: str = "frozen"
    compile: bool = False  # torch.compile DualFormer's denoiser in its training step

    def __post_init__(self):
        self.joints_hand = joint_rig(self.hand)

    def splits(self):
        """``(name, split)`` of the train split and, if there is one, the validation split."""
        return [(n, s) for n, s in (("train", self.train), ("val", self.val)) if s is not None]


def randn(shape, gen) -> torch.Tensor:
    return torch.randn(shape, generator=gen)


def chunks(n: int, size: int):
    for start in range(0, n, size):
        yield torch.arange(start, min(n, start + size))


def module_key(*modules: nn.Module | None) -> str:
    """A digest of the modules' weights (names the cached inputs made from them); ``None`` (a
    module an ablation removes) is skipped."""
    h = hashlib.sha256()
    for m in modules:
        if m is None:
            continue
        for k, v in sorted(m.state_dict().items()):
            h.update(k.encode())
            h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def cached(ctx: Context, name: str, key: str, make):
    """``make()`` once per ``key``, kept in ``ctx.cache/name.pt``."""
    path = ctx.cache / f"{name}.pt"
    if path.exists():
        stored = torch.load(path, weights_only=False)
        if stored.get("key") == key:
            return stored["value"]
    value = make()
    ctx.cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save({"key": key, "value": value}, tmp)
    tmp.replace(path)
    return value


def mean_terms(rows: list[dict]) -> dict:
    """Item-weighted mean of per-chunk term dicts ``{"n": count, term: value}``."""
    total = sum(r["n"] for r in rows)
    keys = [k for k in rows[0] if k != "n"]
    return {k: sum(float(r[k]) * r["n"] for r in rows) / total for k in keys}


class Stage(abc.ABC):
    """One stage: ``module`` is trained by ``loss(batch_idx, gen)`` over ``items()`` examples.
    Each of the five stages below implements ``items`` and ``loss``."""

    name: str
    lr: float = 1e-3

    def __init__(self, ctx: Context):
        self.ctx = ctx
        self.config = ctx.config

    def setup(self):
        """Precompute inputs from the earlier stages (called once, before any step)."""

    @abc.abstractmethod
    def items(self) -> int:
        """How many training examples the stage draws batches from."""

    @abc.abstractmethod
    def loss(self, idx: torch.Tensor, gen: torch.Generator) -> dict:
        """The loss terms (``total`` among them) of the examples ``idx``."""

    def validate(self) -> dict | None:
        return None

    def trained(self) -> nn.Module:
        """The module to store when the stage ends (DualFormer: its EMA)."""
        return self.module

    def parameters(self):
        return [p for p in self.module.parameters() if p.requires_grad]

    def after_step(self):
        pass


# ---------------------------------------------------------------- ContactVAE


class ContactStage(Stage):
    name = "contact"

    def __init__(self, ctx):
        super().__init__(ctx)
        self.module = ContactVAE(self.config)

    def items(self):
        return len(self.ctx.train)

    def _terms(self, split, idx, eps):
        logits, mu, logvar = self.module(split.points[idx], split.contact[idx], split.text[idx], eps)
        return losses.contact_loss(logits, split.contact[idx], mu, logvar, self.config.loss)

    def loss(self, idx, gen):
        return self._terms(self.ctx.train, idx, randn((len(idx), self.config.contact.latent), gen))

    @torch.no_grad()
    def validate(self):
        """Reconstruction from the posterior mean, and what inference sees: the decoder on a
        prior sample z ~ N(0, I) (``prior_*``: BCE, Dice, and F1 of Ĉ > 0.5)."""
        split, gen = self.ctx.val, torch.Generator().manual_seed(VAL_SEED)
        rows, dice = [], []
        for idx in chunks(len(split), 64):
            recon = self._terms(split, idx, torch.zeros(len(idx), self.config.contact.latent))
            z = randn((len(idx), self.config.contact.latent), gen)
            logits = self.module.decoder(split.points[idx], z, split.text[idx])
            prior = losses.contact_loss(logits, split.contact[idx], z, torch.zeros_like(z), self.config.loss)
            pred, target = (logits > 0).float(), split.contact[idx]
            f1 = 2 * (pred * target).sum(-1) / (pred.sum(-1) + target.sum(-1)).clamp_min(1)
            dice.append(losses.dice_loss(torch.sigmoid(logits), target, self.config.loss.dice_eps))
            rows.append({"n": len(idx), **recon, "prior_bce": prior["bce"], "prior_dice": prior["dice"],
                         "prior_f1": f1.mean()})
        # Sparse maps (drawer, microwave, oven: a few of M points) make Dice noisy: per object too.
        dice = torch.cat(dice)
        per_object = {}
        for e, d in zip(split.entries, dice.tolist()):
            per_object.setdefault(e["object"], []).append(d)
        return mean_terms(rows) | {f"prior_dice:{k}": sum(v) / len(v) for k, v in sorted(per_object.items())}


# ---------------------------------------------------------------- ManiVAE


def present_items(split: Split) -> torch.Tensor:
    """Every present ``(sequence, frame, hand)`` of a split, ``[P, 3]`` (int64)."""
    s, h = torch.nonzero(split.present, as_tuple=True)
    n = split.obj.shape[1]
    frames = torch.arange(n).repeat(len(s))
    return torch.stack([s.repeat_interleave(n), frames, h.repeat_interleave(n)], dim=1)


class ManiStage(Stage):
    name = "mani"

    def __init__(self, ctx):
        super().__init__(ctx)
        self.module = ManiVAE(self.config)
        self.train_items = present_items(ctx.train)

    def items(self):
        return len(self.train_items)

    def _forward(self, split: Split, seq, hand_idx):
        """The canonical right hand's forward (wrist at the origin, the hand's β), positions in
        centimetres."""
        betas = split.betas[seq, hand_idx]

        def forward(pose):
            out = self.ctx.hand(pose, torch.zeros(*pose.shape[:-1], 3), betas)
            return HandOutput(out.vertices * GEOMETRY_SCALE, out.joints * GEOMETRY_SCALE)

        return forward

    def _terms(self, split, items, eps):
        seq, frame, hand_idx = items.unbind(1)
        pose, r, pts = split.mani_inputs(seq, frame, hand_idx)
        pose_hat, mu, logvar = self.module(pose, r, pts, eps)
        return losses.mani_loss(pose_hat, pose, mu, logvar, self._forward(split, seq, hand_idx), self.config.loss)

    def loss(self, idx, gen):
        return self._terms(self.ctx.train, self.train_items[idx], randn((len(idx), self.config.mani.latent), gen))

    @torch.no_grad()
    def validate(self):
        """Posterior-mean reconstruction on a fixed subset; ``joint_mm`` is the mean joint error."""
        items = present_items(self.ctx.val)
        pick = torch.randperm(len(items), generator=torch.Generator().manual_seed(VAL_SEED))[:MANI_VAL_ITEMS]
        items = items[pick]
        rows = []
        for idx in chunks(len(items), 512):
            it = items[idx]
            terms = self._terms(self.ctx.val, it, torch.zeros(len(it), self.config.mani.latent))
            seq, frame, hand_idx = it.unbind(1)
            pose, r, pts = self.ctx.val.mani_inputs(seq, frame, hand_idx)
            mu, _ = self.module.encode(pose, r, pts)
            fwd = self._forward(self.ctx.val, seq, hand_idx)
            err = (fwd(self.module.decode(mu, r, pts)).joints - fwd(pose).joints).norm(dim=-1).mean()
            rows.append({"n": len(it), **terms, "joint_mm": err * 10.0})
        return mean_terms(rows)


# ---------------------------------------------------------------- condition banks


def contact_bank(ctx: Context, split: Split, contact: ContactVAE) -> torch.Tensor:
    """``[S, CONDITION_SAMPLES, M]``: ContactVAE's Ĉ from prior samples (fixed seed)."""
    gen = torch.Generator().manual_seed(BANK_SEED)
    out = []
    with torch.no_grad():
        for idx in chunks(len(split), 32):
            maps = []
            for _ in range(CONDITION_SAMPLES):
                z = randn((len(idx), ctx.config.contact.latent), gen)
                maps.append(torch.sigmoid(contact.decoder(split.points[idx], z, split.text[idx])))
            out.append(torch.stack(maps, dim=1))
    return torch.cat(out) if out else torch.zeros(0, CONDITION_SAMPLES, ctx.config.points)


def condition_sets(split: Split, bank: torch.Tensor) -> torch.Tensor:
    """Contact maps of every condition set ``[S, K + 1, M]``: the bank's, then the true C."""
    return torch.cat([bank, split.contact[:, None]], dim=1)


def contact_maps(ctx: Context, name: str, split: Split) -> torch.Tensor:
    """The contact maps of split ``name``'s condition sets ``[S, K + 1, M]`` (cached per
    ContactVAE); all zero under ``no_contact``, as the engine then reads Ĉ = 0."""
    if ctx.config.ablation.no_contact:
        return torch.zeros(len(split), CONDITION_SAMPLES + 1, ctx.config.points)
    contact = ctx.modules["contact"]
    return cached(ctx, f"contact_bank_{name}", module_key(contact),
                  lambda: condition_sets(split, contact_bank(ctx, split, contact)))


def ablation_tag(config: ModelConfig) -> str:
    """The ablations in a cache key (empty without any, so the full model's keys are unchanged)."""
    return "".join(f"-{n}" for n in ablation_names(config))


def art_bank(ctx: Context, split: Split, art: ArtPlanner, maps: torch.Tensor):
    """For every condition set's map: ArtPlanner's PointNet++ feature ``[S, K + 1, F]`` and the
    articulation reference ``[S, K + 1, N]`` (prior mean on predicted maps, the truth on the last
    set; zeros for rigid objects, as the engine skips ArtPlanner for them). Under ``no_art`` every
    set's reference is γ₁ in every frame, as the engine's is without ArtPlanner; the PointNet++
    is still ArtPlanner's (DualFormer's frozen object encoder, which its file carries)."""
    no_art = ctx.config.ablation.no_art
    feats, refs = [], []
    with torch.no_grad():
        for idx in chunks(len(split), 32):
            f_sets, r_sets = [], []
            for k in range(maps.shape[1]):
                feature = art.object_encoder(split.points[idx], maps[idx, k][..., None])
                if no_art:
                    ref = split.gamma[idx, :1].expand_as(split.gamma[idx])
                elif k == maps.shape[1] - 1:
                    ref = split.gamma[idx]
                else:
                    c = art.cond(torch.cat([feature, split.text[idx], angle_features(split.gamma[idx, 0])], dim=-1))
                    ref = art.decode(art.prior_params(c)[0], c)
                f_sets.append(feature)
                r_sets.append(ref * split.articulated[idx, None].float())
            feats.append(torch.stack(f_sets, dim=1))
            refs.append(torch.stack(r_sets, dim=1))
    return torch.cat(feats), torch.cat(refs)


def pick_sets(gen, count: int, sets: int) -> torch.Tensor:
    """A condition set per example, uniformly among ``sets``."""
    return torch.randint(0, sets, (count,), generator=gen)


# ---------------------------------------------------------------- ArtPlanner


class ArtStage(Stage):
    """Trained on every sequence (rigid ones with γ = 0), so that its PointNet++, which DualFormer
    reuses frozen, sees every object; validated on articulated sequences."""

    name = "art"

    def __init__(self, ctx):
        super().__init__(ctx)
        self.module = ArtPlanner(self.config)

    def setup(self):
        self.maps = {name: contact_maps(self.ctx, name, split) for name, split in self.ctx.splits()}

    def items(self):
        return len(self.ctx.train)

    def _terms(self, split, maps, idx, eps):
        gamma = split.gamma[idx]
        gamma_bar, q, p = self.module(split.points[idx], maps, split.text[idx], gamma, eps)
        return losses.art_loss(gamma_bar, gamma, q, p, self.config.loss)

    def loss(self, idx, gen):
        k = pick_sets(gen, len(idx), self.maps["train"].shape[1])
        maps = self.maps["train"][idx, k]
        return self._terms(self.ctx.train, maps, idx, randn((len(idx), self.config.art.latent), gen))

    @torch.no_grad()
    def validate(self):
        """On articulated sequences with a predicted Ĉ: posterior reconstruction, and the prior
        mean (what inference decodes) as ``prior_l1``; ``prior_l1_deg`` is its error in degrees
        on revolute joints."""
        split = self.ctx.val
        arts = torch.nonzero(split.articulated)[:, 0]
        if len(arts) == 0:
            return None
        rows = []
        for part in chunks(len(arts), 64):
            idx = arts[part]
            maps = self.maps["val"][idx, 0]
            terms = self._terms(split, maps, idx, torch.zeros(len(idx), self.config.art.latent))
            plan = self.module.plan(split.points[idx], maps, split.text[idx], split.gamma[idx, 0])
            err = (plan - split.gamma[idx]).abs()
            revolute = split.joint_kind[idx] == 1
            deg = err[revolute].mean() * 180 / torch.pi if revolute.any() else torch.tensor(0.0)
            rows.append({"n": len(idx), **terms, "prior_l1": err.mean(), "prior_l1_deg": deg})
        return mean_terms(rows)


# ---------------------------------------------------------------- DualFormer


def mani_tokens(ctx: Context, split: Split, mani: ManiVAE) -> torch.Tensor:
    """ManiVAE posterior means of every (frame, hand) ``[S, N, 2, latent]`` (zeros where absent)."""
    s, n = len(split), split.obj.shape[1]
    z = torch.zeros(s, n, 2, ctx.config.mani.latent)
    items = present_items(split)
    with torch.no_grad():
        for idx in chunks(len(items), 2048):
            seq, frame, hand_idx = items[idx].unbind(1)
            mu, _ = mani.encode(*split.mani_inputs(seq, frame, hand_idx))
            z[seq, frame, hand_idx] = mu
    return z


def dual_targets(ctx: Context, split: Split, mani: ManiVAE):
    """Raw x0 ``[S, N, width]`` (streams z_l, z_r, R_l, R_r, O) and key masks ``[S, N, 5]``."""
    z = mani_tokens(ctx, split, mani)
    r = split.r
    x0 = torch.cat([z[:, :, 0], z[:, :, 1], r[:, :, 0], r[:, :, 1], split.obj], dim=-1)
    n = split.obj.shape[1]
    hands = split.present[:, None, :].expand(-1, n, -1).float()
    key_mask = torch.cat([hands, hands, torch.ones(len(split), n, 1)], dim=-1)
    return x0, key_mask


def stream_stats(model: DualFormer, x0: torch.Tensor, key_mask: torch.Tensor):
    """Sets ``model.stats`` from the present entries of the train split's targets."""
    for i, (a, xa) in enumerate(model.split_streams(x0).items()):
        mean, std = masked_stats(xa, key_mask[..., i] > 0)
        getattr(model.stats, a).mean.copy_(mean)
        getattr(model.stats, a).std.copy_(std)


def dual_data(ctx: Context, name: str, split: Split) -> dict:
    """DualFormer's inputs of a split, made once from the trained ContactVAE, ManiVAE and
    ArtPlanner: raw targets, key masks, and the condition sets' maps, PointNet++ features and
    articulation references (as the config's ablations make them)."""
    mani, art, contact = ctx.modules["mani"], ctx.modules["art"], ctx.modules.get("contact")

    def make():
        x0, key_mask = dual_targets(ctx, split, mani)
        maps = contact_maps(ctx, name, split)
        feats, refs = art_bank(ctx, split, art, maps)
        return {"x0": x0, "key_mask": key_mask, "maps": maps, "features": feats, "refs": refs}

    return cached(ctx, f"dual_{name}", module_key(mani, art, contact) + ablation_tag(ctx.config), make)


class DualStage(Stage):
    name = "dual"
    lr = 3e-4
    ema_decay = 0.999

    def __init__(self, ctx):
        super().__init__(ctx)
        self.module = DualFormer(self.config)
        self.alphas = diffusion.cosine_alphas_cumprod(self.config.diffusion.steps)

    def setup(self):
        ctx = self.ctx
        self.data = {name: dual_data(ctx, name, split) for name, split in ctx.splits()}
        stream_stats(self.module, self.data["train"]["x0"], self.data["train"]["key_mask"])
        self.module.object_encoder.load_state_dict(ctx.modules["art"].object_encoder.state_dict())
        self.module.object_encoder.requires_grad_(ctx.object_features == "trained")
        self.ema = copy.deepcopy(self.module).requires_grad_(False)
        self.steps_done = 0
        self.denoise = torch.compile(self.module.denoise) if ctx.compile else self.module.denoise

    def items(self):
        return len(self.ctx.train)

    def _terms(self, model, split, data, idx, k, t, noise, drop):
        x0 = model.standardise(data["x0"][idx])
        key_mask = data["key_mask"][idx]
        x_t = diffusion.q_sample(x0, t, noise, self.alphas)
        text = torch.where(drop[:, None], torch.zeros_like(split.text[idx]), split.text[idx])
        if self.ctx.object_features == "trained":
            feature = model.encode_object(split.points[idx], data["maps"][idx, k])
        else:
            feature = data["features"][idx, k]
        cond = model.condition(t, text, feature, data["refs"][idx, k])
        denoise = self.denoise if model is self.module else model.denoise
        return losses.dual_loss(model, denoise(x_t, cond, key_mask), x0, key_mask, self.config.loss)

    def _draw(self, gen, idx, sets):
        b, n = len(idx), self.config.frames
        k = pick_sets(gen, b, sets)
        t = torch.randint(0, self.config.diffusion.steps, (b,), generator=gen)
        noise = randn((b, n, self.module.width), gen)
        drop = torch.rand(b, generator=gen) < self.config.diffusion.cond_drop
        return k, t, noise, drop

    def loss(self, idx, gen):
        data = self.data["train"]
        k, t, noise, drop = self._draw(gen, idx, data["features"].shape[1])
        return self._terms(self.module, self.ctx.train, data, idx, k, t, noise, drop)

    def after_step(self):
        self.steps_done += 1
        decay = min(self.ema_decay, (1 + self.steps_done) / (10 + self.steps_done))
        with torch.no_grad():
            for e, p in zip(self.ema.parameters(), self.module.parameters()):
                e.lerp_(p, 1 - decay)

    def trained(self):
        return self.ema

    def extra_state(self):
        return {"ema": self.ema.state_dict(), "steps_done": self.steps_done}

    def load_extra_state(self, state):
        self.ema.load_state_dict(state["ema"])
        self.steps_done = state["steps_done"]

    @torch.no_grad()
    def validate(self):
        """The EMA model on the validation split at fixed timesteps and noise, with predicted
        conditions and the text kept."""
        split, data = self.ctx.val, self.data["val"]
        gen = torch.Generator().manual_seed(VAL_SEED)
        rows = []
        for idx in chunks(len(split), 64):
            _, t, noise, _ = self._draw(gen, idx, 1)
            k = torch.zeros(len(idx), dtype=torch.long)
            drop = torch.zeros(len(idx), dtype=torch.bool)
            rows.append({"n": len(idx), **self._terms(self.ema, split, data, idx, k, t, noise, drop)})
        return mean_terms(rows)


# ---------------------------------------------------------------- ProxiRefine


def denoised_motion(ctx: Context, split: Split, dual: DualFormer, data: dict, seed: int) -> torch.Tensor:
    """DualFormer's own sample of each sequence: the standardised ground truth noised to
    ``REFINE_NOISE_T`` and denoised by DDIM (``REFINE_DDIM_STEPS``, g = 1) under the first
    predicted condition set; de-standardised ``[S, N, width]``."""
    alphas = diffusion.cosine_alphas_cumprod(ctx.config.diffusion.steps)
    ts = torch.linspace(REFINE_NOISE_T, 0, REFINE_DDIM_STEPS).round().long().unique_consecutive().tolist()
    plan = diffusion.SamplingPlan.ddim_over(alphas, ts)
    gen = torch.Generator().manual_seed(seed)
    out = []
    with torch.no_grad():
        for idx in chunks(len(split), 32):
            x0 = dual.standardise(data["x0"][idx])
            t = torch.full((len(idx),), REFINE_NOISE_T, dtype=torch.long)
            x = diffusion.q_sample(x0, t, randn(x0.shape, gen), alphas)
            key_mask = data["key_mask"][idx]
            for i, step in enumerate(plan.timesteps):
                ts_b = torch.full((len(idx),), float(step))
                cond = dual.condition(ts_b, split.text[idx], data["features"][idx, 0], data["refs"][idx, 0])
                x = diffusion.diffusion_step(x, dual.denoise(x, cond, key_mask), plan.coefficients[i], None)
            out.append(dual.destandardise(x))
    return torch.cat(out)


def refine_inputs(ctx: Context, split: Split, dual: DualFormer, mani: ManiVAE, data: dict, seed: int) -> dict:
    """ProxiRefine's inputs from DualFormer's denoised samples, as the engine builds them
    (docs/pipeline.md steps 6–8): the object track (β by Gram–Schmidt, γ clamped), ManiVAE's
    decoded poses (left hands through the mirror), ``T = O^α + R``, the 21 joints and their
    nearest points on the posed meshes, the cues and masks."""
    x = denoised_motion(ctx, split, dual, data, seed)
    streams = dual.split_streams(x)
    s, n = len(split), split.obj.shape[1]
    obj = streams["O"].clone()
    obj[..., 3:9] = rot6d_of(obj[..., 3:9])
    obj[..., 9] = torch.minimum(torch.maximum(obj[..., 9], split.joint_lo[:, None]), split.joint_hi[:, None])
    obj[..., 9] = obj[..., 9] * split.articulated[:, None].float()
    r = torch.stack([streams["R_l"], streams["R_r"]], dim=2) * split.present[:, None, :, None].float()
    z = torch.stack([streams["z_l"], streams["z_r"]], dim=2)
    pose = split.pose.clone()
    items = present_items(split)
    with torch.no_grad():
        for idx in chunks(len(items), 2048):
            seq, frame, hand_idx = items[idx].unbind(1)
            left = hand_idx == LEFT
            _, r_c, pts = split.mani_inputs(seq, frame, hand_idx, obj[seq, frame], r[seq, frame, hand_idx])
            decoded = mani.decode(z[seq, frame, hand_idx], r_c, pts)
            pose[seq, frame, hand_idx] = rot6d_of(canonical(decoded, left, mirror_pose))
        left = torch.zeros(s, n, 2, dtype=torch.bool)
        left[..., LEFT] = True
        betas = split.betas[:, None].expand(-1, n, -1, -1)
        wrist = obj[:, :, None, :3] + r
        joints = hand_forward(ctx.joints_hand, pose, wrist, betas, left).joints
        nearest = torch.zeros_like(joints)
        for i, entry in enumerate(split.entries):
            geom = ctx.library.get(entry)
            rot, gamma, alpha = rot6d_to_matrix(obj[i, :, 3:9]), obj[i, :, 9], obj[i, :, :3]
            pts, parts, tri_ids = ctx.library.samples(entry)
            samples = geom.pose_points(pts, parts, rot, gamma, alpha)
            hands = split.present[i]
            q = joints[i][:, hands].reshape(n, -1, 3)
            found = nearest_on_mesh(q, geom.posed_triangles(rot, gamma, alpha), samples, tri_ids)
            nearest[i][:, hands] = found.reshape(n, int(hands.sum()), -1, 3)
    cue, mask = proximity_cues(joints, nearest, ctx.config.refine.eta, ctx.config.refine.mask_distance)
    return {"r": r, "pose": pose, "obj": obj, "cue": cue, "nearest": nearest, "mask": mask}


class RefineStage(Stage):
    name = "refine"
    lr = 3e-4

    def __init__(self, ctx):
        super().__init__(ctx)
        self.module = ProxiRefine(self.config)

    def setup(self):
        ctx = self.ctx
        dual, mani = ctx.modules["dual"], ctx.modules["mani"]
        key = module_key(dual, mani, ctx.modules["art"], ctx.modules.get("contact")) + ablation_tag(ctx.config)
        self.data = {}
        for name, split in ctx.splits():
            seed = REFINE_SEED + (name != "train")
            make = lambda s=split, n=name, seed=seed: refine_inputs(ctx, s, dual, mani, dual_data(ctx, n, s), seed)
            self.data[name] = cached(ctx, f"refine_{name}", key, make)

    def items(self):
        return len(self.ctx.train)

    def _terms(self, split, data, idx):
        n = split.obj.shape[1]
        presence = split.present[idx, None, :].expand(-1, n, -1)
        r_hat, pose_hat, obj = data["r"][idx], data["pose"][idx], data["obj"][idx]
        r_ref, pose_ref = self.module(r_hat, pose_hat, data["cue"][idx], obj, presence.float())
        left = torch.zeros(len(idx), n, 2, dtype=torch.bool)
        left[..., LEFT] = True
        betas = split.betas[idx, None].expand(-1, n, -1, -1)
        joints = hand_forward(self.ctx.joints_hand, pose_ref, obj[:, :, None, :3] + r_ref, betas, left).joints
        g = GEOMETRY_SCALE
        return losses.refine_loss(r_ref * g, split.r[idx] * g, pose_ref, split.pose[idx], joints * g,
                                  data["nearest"][idx] * g, data["mask"][idx], presence, self.config.loss)

    def loss(self, idx, gen):
        return self._terms(self.ctx.train, self.data["train"], idx)

    @torch.no_grad()
    def validate(self):
        """The refined hands against the truth, and the same terms for the unrefined input
        (``input_r``, ``input_p``: what refinement has to beat)."""
        split, data = self.ctx.val, self.data["val"]
        rows = []
        for idx in chunks(len(split), 32):
            terms = self._terms(split, data, idx)
            hands = split.present[idx, None, :].expand(-1, split.obj.shape[1], -1).float()
            cnt = hands.sum().clamp_min(1)
            in_r = (((data["r"][idx] - split.r[idx]) * GEOMETRY_SCALE).square().sum(-1) * hands).sum() / cnt
            in_p = ((data["pose"][idx] - split.pose[idx]).square().sum(-1) * hands).sum() / cnt
            rows.append({"n": len(idx), **terms, "input_r": in_r, "input_p": in_p})
        return mean_terms(rows)


STAGES = {"contact": ContactStage, "mani": ManiStage, "art": ArtStage, "dual": DualStage, "refine": RefineStage}
#: What each stage needs trained first.
NEEDS = {"contact": (), "mani": (), "art": ("contact",), "dual": ("contact", "mani", "art"),
         "refine": ("contact", "mani", "art", "dual")}


def needs(name: str, config: ModelConfig) -> tuple[str, ...]:
    """``NEEDS[name]`` under the config's ablations: without ContactVAE nothing needs it (the maps
    are zero). ArtPlanner is still trained under ``no_art``: its PointNet++ is DualFormer's."""
    return tuple(n for n in NEEDS[name] if not (n == "contact" and config.ablation.no_contact))


def trained_stages(config: ModelConfig) -> list[str]:
    """The stages a run trains under the config's ablations, in order: less ContactVAE under
    ``no_contact`` and ProxiRefine under ``no_refine``."""
    removed = {"contact": config.ablation.no_contact, "refine": config.ablation.no_refine}
    return [n for n in STAGES if not removed.get(n, False)]
