"""The state_dict names and shapes of every module are those docs/models.md lists, for the small,
paper and fixture configs. The expected tables below are transcribed from the contract text."""
import pytest
import torch

from duethoi_train import models
from duethoi_train.config import ModelConfig

CONFIGS = {"duethoi-small": ModelConfig.small(), "paper": ModelConfig.paper(), "duethoi-tiny": ModelConfig.tiny()}


def linear(name, inp, out):
    return {f"{name}.weight": (out, inp), f"{name}.bias": (out,)}


def mlp(name, *widths):
    table = {}
    for i, (a, b) in enumerate(zip(widths[:-1], widths[1:])):
        table |= linear(f"{name}.layers.{i}", a, b)
    return table


def pointnet(prefix, cfg, features=1):
    table, channels = {}, features
    for level, sa in enumerate(cfg.pointnet.sa, start=1):
        table |= mlp(f"{prefix}sa{level}.mlp", 3 + channels, *sa.widths)
        channels = sa.widths[-1]
    return table | mlp(f"{prefix}global_mlp", 3 + channels, *cfg.pointnet.global_mlp)


def contact(cfg):
    c = cfg.contact
    return (mlp("encoder.point_mlp", 3 + 1, c.point_hidden, c.hidden)
            | mlp("encoder.head", c.hidden + cfg.text_dim, c.hidden, 2 * c.latent)
            | linear("decoder.text_proj", cfg.text_dim, c.text_proj)
            | mlp("decoder.mlp", 3 + c.latent + c.text_proj, c.hidden, c.hidden, 1))


def art(cfg):
    a, n = cfg.art, cfg.frames
    return (pointnet("object_encoder.", cfg)
            | mlp("cond", cfg.pointnet.out_dim + cfg.text_dim + 3, a.hidden, a.hidden)
            | mlp("posterior", n + a.hidden, a.hidden, 2 * a.latent)
            | mlp("prior", a.hidden, a.hidden, 2 * a.latent)
            | mlp("decoder", a.latent + a.hidden, a.hidden, n))


def mani(cfg):
    m = cfg.mani
    return (mlp("point_encoder", 3, m.point_hidden, m.point_feat)
            | mlp("encoder", 96 + 3 + m.point_feat, m.hidden, m.hidden, 2 * m.latent)
            | mlp("decoder", m.latent + 3 + m.point_feat, m.hidden, m.hidden, 96))


def dual(cfg):
    d, dims = cfg.dual.dim, cfg.stream_dims
    table = {"slot_embed": (5, d)}
    for a, w in dims.items():
        table |= {f"stats.{a}.mean": (w,), f"stats.{a}.std": (w,)}
        table |= linear(f"in_proj.{a}", w, d)
        table |= linear(f"out_proj.{a}", d if cfg.dual.slot_restricted_heads else 5 * d, w)
    table |= linear("text_proj", cfg.text_dim, d) | pointnet("object_encoder.", cfg)
    table |= linear("object_proj", cfg.pointnet.out_dim, d) | mlp("time_mlp", d, d, d) | linear("art_proj", 3, d)
    for k in range(cfg.dual.blocks):
        p = f"blocks.{k}"
        table |= linear(f"{p}.ada_ln", d, 9 * d)
        for attn in ("slot_attn", "temporal_attn"):
            table |= linear(f"{p}.{attn}.qkv", d, 3 * d) | linear(f"{p}.{attn}.proj", d, d)
        table |= linear(f"{p}.mlp.fc1", d, cfg.dual.mlp_ratio * d) | linear(f"{p}.mlp.fc2", cfg.dual.mlp_ratio * d, d)
    return table | linear("final_ada", d, 2 * d)


def refine(cfg):
    r = cfg.refine
    table = linear("in_proj", 3 + 96 + 105 + 10, r.dim) | {"role_embed": (2, r.dim)}
    for k in range(r.blocks):
        p = f"blocks.{k}"
        table |= {f"{p}.norm1.weight": (r.dim,), f"{p}.norm1.bias": (r.dim,),
                  f"{p}.norm2.weight": (r.dim,), f"{p}.norm2.bias": (r.dim,)}
        table |= linear(f"{p}.attn.qkv", r.dim, 3 * r.dim) | linear(f"{p}.attn.proj", r.dim, r.dim)
        table |= mlp(f"{p}.mlp", r.dim, r.mlp_ratio * r.dim, r.dim)
    return table | linear("head_r", r.dim, 3) | linear("head_p", r.dim, 96)


EXPECTED = {"contact": contact, "art": art, "mani": mani, "dual": dual, "refine": refine}


def shapes(module):
    return {k: tuple(v.shape) for k, v in module.state_dict().items()}


@pytest.mark.parametrize("config_name", CONFIGS)
def test_state_dict_names_and_shapes_match_the_contract(config_name):
    cfg = CONFIGS[config_name]
    with torch.device("meta"):
        whole = models.DuetHOI(cfg)
        standalone = models.build_module("pointnet2", cfg)
    assert shapes(standalone) == pointnet("", cfg)
    counts = {}
    for name, expected in EXPECTED.items():
        module = getattr(whole, name)
        got, want = shapes(module), expected(cfg)
        assert sorted(set(got) - set(want)) == [] and sorted(set(want) - set(got)) == [], name
        assert got == want, name
        counts[name] = sum(p.numel() for p in module.parameters())
    total = sum(counts.values())
    print(f"\n{config_name}: " + ", ".join(f"{k} {v:,}" for k, v in counts.items()) + f"; total {total:,} parameters")
    assert set(shapes(whole)) == {f"{m}.{k}" for m in EXPECTED for k in EXPECTED[m](cfg)}


def test_parameter_counts_of_the_shipped_configs():
    """The counts docs/models.md quotes (pinned so a change to a module shows up here)."""
    def count(cfg):
        with torch.device("meta"):
            return {n: sum(p.numel() for p in m.parameters()) for n, m in models.DuetHOI(cfg).named_children()}
    assert count(ModelConfig.small()) == {
        "contact": 330_497, "art": 824_320, "mani": 269_312, "dual": 2_146_736, "refine": 437_091}
    assert count(ModelConfig.paper()) == {
        "contact": 330_497, "art": 868_438, "mani": 269_312, "dual": 54_461_360, "refine": 437_091}
