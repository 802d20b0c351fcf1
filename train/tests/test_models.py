"""Module behaviour: shapes, initial identities, masks of absent hands, ablation switches."""
from dataclasses import replace

import pytest
import torch

from duethoi_train import models
from duethoi_train.config import AblationConfig, DualConfig, ModelConfig
from duethoi_train.fixtures import randomize_

CFG = ModelConfig.tiny()
B, N, M = 2, CFG.frames, CFG.points


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def points(g):
    return (torch.rand(B, M, 3, generator=g) * 2 - 1) * 0.1


def dual_args(g, width):
    mask = torch.ones(B, N, 5)
    mask[1, :, 0] = mask[1, :, 2] = 0
    return dict(
        x_t=torch.randn(B, N, width, generator=g), t=torch.tensor([999.0, 5.0]),
        text=torch.randn(B, CFG.text_dim, generator=g), points=points(g),
        contact_prob=torch.rand(B, M, generator=g), art_ref=torch.rand(B, N, generator=g), key_mask=mask,
    )


def test_pointnet2_shapes_and_levels():
    net = models.PointNet2(CFG.pointnet)
    g = gen()
    p = points(g)
    levels = net.levels(p, torch.rand(B, M, 1, generator=g))
    assert [tuple(lv.features.shape) for lv in levels] == [(B, 16, 16), (B, 4, 32)]
    assert [tuple(lv.neighbour_idx.shape) for lv in levels] == [(B, 16, 8), (B, 4, 8)]
    assert torch.equal(levels[0].centres, torch.gather(p, 1, levels[0].centre_idx[..., None].expand(-1, -1, 3)))
    assert net(p, torch.rand(B, M, 1, generator=g)).shape == (B, CFG.pointnet.out_dim)


def test_pointnet2_with_fewer_points_than_centres_uses_them_all():
    net = models.PointNet2(CFG.pointnet)
    p = torch.rand(1, 10, 3) * 0.02
    levels = net.levels(p, torch.zeros(1, 10, 1))
    assert levels[0].centre_idx.shape == (1, 10)


def test_contact_vae_shapes_and_reparameterisation():
    vae = models.ContactVAE(CFG)
    g = gen(1)
    p, labels, text = points(g), (torch.rand(B, M, generator=g) < 0.3).float(), torch.randn(B, CFG.text_dim, generator=g)
    mu, logvar = vae.encoder(p, labels, text)
    assert mu.shape == logvar.shape == (B, CFG.contact.latent)
    logits, mu2, _ = vae(p, labels, text, torch.zeros(B, CFG.contact.latent))
    assert logits.shape == (B, M)
    torch.testing.assert_close(logits, vae.decoder(p, mu2, text))


def test_art_planner_prior_mean_and_samples():
    art = models.ArtPlanner(CFG)
    g = gen(2)
    p, prob, text = points(g), torch.rand(B, M, generator=g), torch.randn(B, CFG.text_dim, generator=g)
    gamma = torch.rand(B, N, generator=g)
    gamma_bar, q, prior = art(p, prob, text, gamma, torch.zeros(B, CFG.art.latent))
    assert gamma_bar.shape == (B, N) and q[0].shape == prior[0].shape == (B, CFG.art.latent)
    mean = art.plan(p, prob, text, gamma[:, 0])
    c = art.condition(p, prob, text, gamma[:, 0])
    torch.testing.assert_close(mean, art.decode(art.prior_params(c)[0], c))
    torch.testing.assert_close(art.plan(p, prob, text, gamma[:, 0], torch.zeros(B, CFG.art.latent)), mean)
    assert not torch.allclose(art.plan(p, prob, text, gamma[:, 0], torch.ones(B, CFG.art.latent)), mean)


def test_mani_vae_object_feature_is_wrist_relative():
    mani = randomize_(models.ManiVAE(CFG), gen(3))
    g = gen(4)
    pose, r = torch.randn(5, 96, generator=g), torch.randn(5, 3, generator=g) * 0.1
    pts = torch.randn(5, CFG.mani.points, 3, generator=g) * 0.1
    shift = torch.tensor([0.3, -0.2, 0.1])
    torch.testing.assert_close(mani.object_feature(pts + shift, r + shift), mani.object_feature(pts, r))
    mu, logvar = mani.encode(pose, r, pts)
    assert mu.shape == (5, CFG.mani.latent)
    assert mani.decode(mu, r, pts).shape == (5, 96)
    # Leading axes broadcast: frames × hands at once.
    assert mani.encode(pose.reshape(5, 1, 96), r.reshape(5, 1, 3), pts.reshape(5, 1, -1, 3))[0].shape == (5, 1, CFG.mani.latent)


def test_dualformer_outputs_zeros_at_init():
    dual = models.DualFormer(CFG)
    out = dual(**dual_args(gen(5), dual.width))
    assert out.shape == (B, N, dual.width) and torch.equal(out, torch.zeros_like(out))


def test_dualformer_absent_hand_entries_do_not_matter_and_come_out_zero():
    dual = randomize_(models.DualFormer(CFG), gen(6))
    args = dual_args(gen(7), dual.width)
    out = dual(**args)
    absent = ~dual.stream_mask(args["key_mask"])
    assert absent.sum() == N * (CFG.mani.latent + 3)
    assert torch.equal(out[absent], torch.zeros(int(absent.sum())))
    noisy = dict(args, x_t=torch.where(absent, torch.full_like(args["x_t"], float("nan")), args["x_t"]))
    torch.testing.assert_close(dual(**noisy), out)
    # A present entry does matter.
    moved = args["x_t"].clone()
    moved[0, 0, 0] += 1
    assert not torch.allclose(dual(**dict(args, x_t=moved)), out)


def test_dualformer_standardisation_round_trip():
    dual = randomize_(models.DualFormer(CFG), gen(8))
    x = torch.randn(B, N, dual.width)
    torch.testing.assert_close(dual.destandardise(dual.standardise(x)), x)
    o = dual.split_streams(dual.standardise(x))["O"]
    torch.testing.assert_close(o, (dual.split_streams(x)["O"] - dual.stats.O.mean) / dual.stats.O.std)


def test_dualformer_null_text_changes_the_condition():
    dual = randomize_(models.DualFormer(CFG), gen(9))
    a = dual_args(gen(10), dual.width)
    obj = dual.encode_object(a["points"], a["contact_prob"])
    c = dual.condition(a["t"], a["text"], obj, a["art_ref"])
    c0 = dual.condition(a["t"], torch.zeros_like(a["text"]), obj, a["art_ref"])
    assert c.shape == (B, N, CFG.dual.dim)
    torch.testing.assert_close(c - c0, (dual.text_proj(a["text"]) - dual.text_proj.bias)[:, None].expand_as(c))


@pytest.mark.parametrize("variant", [dict(flattened=True), dict(slot_restricted_heads=True)])
def test_dualformer_ablation_variants(variant):
    cfg = replace(CFG, dual=DualConfig(dim=16, blocks=1, heads=2, mlp_ratio=2, **variant))
    dual = randomize_(models.DualFormer(cfg), gen(11))
    head_in = 16 if variant.get("slot_restricted_heads") else 80
    assert dual.out_proj["O"].weight.shape == (10, head_in)
    assert dual(**dual_args(gen(12), dual.width)).shape == (B, N, dual.width)


def test_slot_restricted_head_reads_only_its_own_slot():
    from duethoi_train.ops import layer_norm, modulate
    cfg = replace(CFG, dual=DualConfig(dim=16, blocks=1, heads=2, mlp_ratio=2, slot_restricted_heads=True))
    dual = randomize_(models.DualFormer(cfg), gen(13))
    captured = {}
    dual.blocks[-1].register_forward_hook(lambda m, i, o: captured.update(grid=o, cond=i[1]))
    out = dual(**dual_args(gen(14), dual.width))
    shift, scale = dual.final_ada(torch.nn.functional.silu(captured["cond"])).chunk(2, dim=-1)
    h = modulate(layer_norm(captured["grid"]), shift, scale)
    torch.testing.assert_close(dual.split_streams(out)["O"], dual.out_proj["O"](h[:, :, 4]))


def test_dualformer_guided_sampling_with_guidance_one_is_conditional():
    from duethoi_train import diffusion
    dual = randomize_(models.DualFormer(CFG), gen(15))
    a = dual_args(gen(16), dual.width)
    plan = diffusion.SamplingPlan.ddim(diffusion.cosine_alphas_cumprod(100), 2)
    x_T = diffusion.initial_noise((B, N, dual.width), 1)
    one = dual.sample(x_T, plan, 1, 1.0, a["text"], a["points"], a["contact_prob"], a["art_ref"], a["key_mask"])
    two = dual.sample(x_T, plan, 1, 2.0, a["text"], a["points"], a["contact_prob"], a["art_ref"], a["key_mask"])
    assert len(one.x) == 2 and not torch.allclose(one.x[-1], two.x[-1])
    cond = dual.condition(torch.full((B,), 99.0), a["text"], dual.encode_object(a["points"], a["contact_prob"]), a["art_ref"])
    torch.testing.assert_close(one.x0_hat[0], dual.denoise(x_T, cond, a["key_mask"]))


def refine_args(g):
    presence = torch.ones(B, N, 2)
    presence[1, :, 1] = 0
    return (torch.randn(B, N, 2, 3, generator=g), torch.randn(B, N, 2, 96, generator=g),
            torch.randn(B, N, 2, models.CUE_DIM, generator=g), torch.randn(B, N, 10, generator=g), presence)


def test_proxirefine_is_the_identity_at_init():
    refine = models.ProxiRefine(CFG)
    r, pose, cue, obj, presence = refine_args(gen(17))
    r_ref, p_ref = refine(r, pose, cue, obj, presence)
    assert torch.equal(r_ref, r) and torch.equal(p_ref, pose)


def test_proxirefine_absent_hand_does_not_reach_the_present_one():
    refine = randomize_(models.ProxiRefine(CFG), gen(18))
    r, pose, cue, obj, presence = refine_args(gen(19))
    r_ref, p_ref = refine(r, pose, cue, obj, presence)
    r2 = r.clone()
    r2[1, :, 1] = 1e3
    r_ref2, p_ref2 = refine(r2, pose, cue, obj, presence)
    torch.testing.assert_close(r_ref2[1, :, 0], r_ref[1, :, 0])
    torch.testing.assert_close(p_ref2[1, :, 0], p_ref[1, :, 0])
    r3 = r.clone()
    r3[0, :, 1] += 1.0  # a present hand does reach the other
    assert not torch.allclose(refine(r3, pose, cue, obj, presence)[0][0, :, 0], r_ref[0, :, 0])


def test_proximity_cues_known_values():
    joints = torch.zeros(21, 3)
    nearest = torch.zeros(21, 3)
    nearest[0] = torch.tensor([0.0, 0.01, 0.0])
    nearest[1] = torch.tensor([0.03, 0.04, 0.0])
    cue, mask = models.proximity_cues(joints, nearest, 100.0, 0.02)
    assert cue.shape == (105,)
    torch.testing.assert_close(cue[:5], torch.tensor([0.0, -0.01, 0.0, 0.01, torch.exp(torch.tensor(-1.0)).item()]))
    torch.testing.assert_close(cue[5:10], torch.tensor([-0.03, -0.04, 0.0, 0.05, torch.exp(torch.tensor(-5.0)).item()]))
    assert mask[0] and not mask[1] and mask[2:].all()


def test_duethoi_drops_ablated_modules():
    full = models.DuetHOI(CFG)
    assert [n for n, _ in full.named_children()] == ["contact", "art", "mani", "dual", "refine"]
    cut = models.DuetHOI(replace(CFG, ablation=AblationConfig(no_contact=True, no_art=True, no_refine=True)))
    assert [n for n, _ in cut.named_children()] == ["mani", "dual"]
    with pytest.raises(ValueError):
        models.build_module("nope", CFG)
