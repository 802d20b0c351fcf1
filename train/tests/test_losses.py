"""Loss formulas on values worked out by hand."""
import math

import pytest
import torch

from duethoi_train import losses, models
from duethoi_train.config import LossConfig, ModelConfig
from duethoi_train.fixtures import randomize_
from duethoi_train.hand import HandOutput
from duethoi_train.rotation import axis_angle_to_matrix, matrix_to_rot6d

W = LossConfig()


def test_kl_to_the_standard_normal():
    zero = torch.zeros(3, 4)
    assert torch.equal(losses.kl_standard_normal(zero, zero), torch.zeros(3))
    # μ = 1, σ² = e: ½(1 + e − 1 − 1) per dimension.
    got = losses.kl_standard_normal(torch.ones(1, 2), torch.ones(1, 2))
    torch.testing.assert_close(got, torch.tensor([2 * 0.5 * (math.e - 1)]))


def test_kl_between_gaussians():
    mu, lv = torch.randn(2, 3), torch.randn(2, 3)
    torch.testing.assert_close(losses.kl_gaussians(mu, lv, mu, lv), torch.zeros(2))
    torch.testing.assert_close(losses.kl_gaussians(mu, lv, torch.zeros(2, 3), torch.zeros(2, 3)),
                               losses.kl_standard_normal(mu, lv))
    # q = N(1, 1), p = N(0, e): ½(1 − 0 + (1 + 1)/e − 1).
    got = losses.kl_gaussians(torch.ones(1, 1), torch.zeros(1, 1), torch.zeros(1, 1), torch.ones(1, 1))
    torch.testing.assert_close(got, torch.tensor([0.5 * (1 + 2 / math.e - 1)]))


def test_dice_known_values():
    t = torch.tensor([1.0, 0.0])
    assert losses.dice_loss(t, t, 1.0).item() == 0.0
    torch.testing.assert_close(losses.dice_loss(torch.tensor([0.5, 0.5]), t, 1.0), torch.tensor(1 / 3))
    torch.testing.assert_close(losses.dice_loss(torch.tensor([0.0, 1.0]), t, 1.0), torch.tensor(1 - 1 / 3))


def test_contact_loss_combines_bce_dice_and_kl():
    logits = torch.tensor([[0.0, 2.0, -1.0]])
    target = torch.tensor([[1.0, 1.0, 0.0]])
    mu, lv = torch.ones(1, 2), torch.zeros(1, 2)
    out = losses.contact_loss(logits, target, mu, lv, W)
    p = torch.sigmoid(logits)
    bce = -(target * p.log() + (1 - target) * (1 - p).log()).mean()
    torch.testing.assert_close(out["bce"], bce)
    torch.testing.assert_close(out["kl"], torch.tensor(1.0))
    torch.testing.assert_close(out["total"], bce + out["dice"] + 1e-3 * 1.0)


def test_art_loss_l1_and_prior_kl():
    out = losses.art_loss(torch.tensor([[1.0, 2.0]]), torch.tensor([[0.0, 4.0]]),
                          (torch.ones(1, 1), torch.zeros(1, 1)), (torch.zeros(1, 1), torch.zeros(1, 1)), W)
    torch.testing.assert_close(out["traj"], torch.tensor(1.5))
    torch.testing.assert_close(out["total"], torch.tensor(1.5 + 1e-3 * 0.5))


def test_mani_loss_with_a_linear_hand():
    def hand(pose):  # vertices = the pose as 32 points, joints = its first 21 points
        pts = pose.reshape(-1, 32, 3)
        return HandOutput(pts, pts[:, :21])

    pose, pose_hat = torch.zeros(2, 96), torch.zeros(2, 96)
    pose_hat[:, 0] = 2.0  # vertex 0 and joint 0 move by 2 along x
    out = losses.mani_loss(pose_hat, pose, torch.zeros(2, 16), torch.zeros(2, 16), hand, W)
    torch.testing.assert_close(out["param"], torch.tensor(4.0))
    torch.testing.assert_close(out["vertex"], torch.tensor(4.0 / 32))
    torch.testing.assert_close(out["joint"], torch.tensor(4.0 / 21))
    assert out["kl"].item() == 0.0


def rot6d_about_z(angle):
    return matrix_to_rot6d(axis_angle_to_matrix(torch.tensor([0.0, 0.0, angle])))


def test_dual_loss_masks_absent_hands_and_measures_the_object_rotation():
    cfg = ModelConfig.tiny()
    dual = randomize_(models.DualFormer(cfg), torch.Generator().manual_seed(0))
    b, n = 2, cfg.frames
    raw = torch.randn(b, n, dual.width) * 0.1
    o = dual.split_streams(raw)["O"]
    o[..., 3:9] = rot6d_about_z(0.0)
    x0 = dual.standardise(raw)
    raw_hat = raw.clone()
    dual.split_streams(raw_hat)["O"][..., 3:9] = rot6d_about_z(0.3)
    key_mask = torch.ones(b, n, 5)
    key_mask[1, :, 0] = key_mask[1, :, 2] = 0
    x0_hat = dual.standardise(raw_hat)
    out = losses.dual_loss(dual, x0_hat, x0, key_mask, W)
    torch.testing.assert_close(out["rot"], torch.tensor(0.3), rtol=0, atol=1e-3)
    for a in ("z_l", "z_r", "R_l", "R_r"):
        assert out[a].item() == 0.0
    # Errors in absent entries do not count; present ones do, as a mean over present entries.
    broken = x0_hat.clone()
    broken[1, :, :cfg.mani.latent] += 5.0
    torch.testing.assert_close(losses.dual_loss(dual, broken, x0, key_mask, W)["total"], out["total"])
    broken[0, :, :cfg.mani.latent] += 2.0
    moved = losses.dual_loss(dual, broken, x0, key_mask, W)
    torch.testing.assert_close(moved["z_l"], torch.tensor(4.0))
    torch.testing.assert_close(moved["total"], out["total"] + 4.0)


def test_refine_loss_known_values_and_no_selected_joints():
    b, n = 1, 2
    r, pose = torch.zeros(b, n, 2, 3), torch.zeros(b, n, 2, 96)
    r_ref = r.clone()
    r_ref[..., 0] = 1.0
    joints = torch.zeros(b, n, 2, 21, 3)
    targets = joints.clone()
    targets[..., 0, :] = torch.tensor([0.01, 0.02, 0.0])
    mask = torch.zeros(b, n, 2, 21, dtype=torch.bool)
    mask[..., 0] = True
    presence = torch.ones(b, n, 2)
    presence[..., 1] = 0
    out = losses.refine_loss(r_ref, r, pose, pose, joints, targets, mask, presence, W)
    torch.testing.assert_close(out["r"], torch.tensor(1.0))
    torch.testing.assert_close(out["contact"], torch.tensor(0.03))
    torch.testing.assert_close(out["total"], torch.tensor(1.0 + 0.5 * 0.03))
    none = losses.refine_loss(r, r, pose, pose, joints, targets, torch.zeros_like(mask), presence, W)
    assert none["contact"].item() == 0.0 and none["total"].item() == 0.0


def test_losses_backpropagate():
    logits = torch.zeros(1, 4, requires_grad=True)
    losses.contact_loss(logits, torch.tensor([[1.0, 0, 0, 1]]), torch.zeros(1, 2), torch.zeros(1, 2), W)["total"].backward()
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0


@pytest.mark.parametrize("angle", [0.0, 1e-4, 1.0, math.pi - 1e-3])
def test_geodesic_angle_is_the_rotation_angle(angle):
    from duethoi_train.rotation import geodesic_angle, rot6d_to_matrix
    a = rot6d_to_matrix(rot6d_about_z(angle))
    assert abs(geodesic_angle(a, torch.eye(3)).item() - angle) < 2e-3
