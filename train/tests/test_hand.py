"""The hand forward against an independent homogeneous-matrix implementation, and the file format."""
import json

import pytest
import torch
from safetensors.torch import save_file

from duethoi_train.hand import MANO_PARENTS, HandLayer
from duethoi_train.rotation import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix

V = 40


def synthetic_rig(seed=0):
    g = torch.Generator().manual_seed(seed)
    v_template = torch.randn(V, 3, generator=g) * 0.05
    regressor = torch.rand(16, V, generator=g) ** 4
    regressor = regressor / regressor.sum(1, keepdim=True)
    weights = torch.softmax(torch.randn(V, 16, generator=g) * 3, dim=1)
    return dict(
        v_template=v_template,
        shapedirs=torch.randn(V, 3, 10, generator=g) * 1e-3,
        posedirs=torch.randn(V, 3, 135, generator=g) * 1e-3,
        j_regressor=regressor,
        weights=weights,
        faces=torch.randint(0, V, (20, 3), generator=g),
        tip_vertex_ids=torch.tensor([3, 9, 17, 25, 33]),
    )


def reference_forward(rig, rot, wrist, betas):
    """One hand, float64, 4×4 transforms: G_j = G_parent · [R_j | J_j − J_parent]."""
    d = {k: v.double() if v.is_floating_point() else v for k, v in rig.items()}
    v_s = d["v_template"] + torch.einsum("vcl,l->vc", d["shapedirs"], betas)
    joints = d["j_regressor"] @ v_s
    feats = (rot[1:] - torch.eye(3, dtype=torch.float64)).reshape(135)
    v_p = v_s + torch.einsum("vck,k->vc", d["posedirs"], feats)

    def homo(r, t):
        m = torch.eye(4, dtype=torch.float64)
        m[:3, :3], m[:3, 3] = r, t
        return m

    g = [homo(rot[0], joints[0])]
    for j in range(1, 16):
        p = MANO_PARENTS[j]
        g.append(g[p] @ homo(rot[j], joints[j] - joints[p]))
    a = [gj @ homo(torch.eye(3, dtype=torch.float64), -joints[j]) for j, gj in enumerate(g)]
    verts = []
    for v in range(V):
        blended = sum(d["weights"][v, j] * a[j] for j in range(16))
        verts.append((blended @ torch.cat([v_p[v], torch.ones(1, dtype=torch.float64)]))[:3])
    verts = torch.stack(verts) + (wrist - joints[0])
    posed = torch.stack([gj[:3, 3] for gj in g]) + (wrist - joints[0])
    return verts, torch.cat([posed, verts[rig["tip_vertex_ids"]]])


def test_forward_matches_the_homogeneous_reference():
    rig = synthetic_rig()
    hand = HandLayer(**rig).double()
    g = torch.Generator().manual_seed(1)
    rot = axis_angle_to_matrix(torch.randn(16, 3, generator=g, dtype=torch.float64) * 0.6)
    wrist = torch.tensor([0.1, 0.2, -0.3], dtype=torch.float64)
    betas = torch.randn(10, generator=g, dtype=torch.float64)
    out = hand(matrix_to_rot6d(rot).reshape(96), wrist, betas)
    verts, joints = reference_forward(rig, rot, wrist, betas)
    torch.testing.assert_close(out.vertices, verts)
    torch.testing.assert_close(out.joints, joints)
    assert out.joints.shape == (21, 3)
    torch.testing.assert_close(out.joints[0], wrist)


def test_rest_pose_is_the_template_moved_to_the_wrist_and_batches_broadcast():
    rig = synthetic_rig(2)
    hand = HandLayer(**rig)
    identity = matrix_to_rot6d(torch.eye(3)).repeat(16)
    wrist = torch.tensor([0.5, 0.0, 0.0])
    out = hand(identity, wrist)
    j0 = rig["j_regressor"][0] @ rig["v_template"]
    torch.testing.assert_close(out.vertices, rig["v_template"] + wrist - j0)
    batched = hand(identity.expand(4, 2, 96), wrist.expand(4, 2, 3))
    assert batched.vertices.shape == (4, 2, V, 3) and batched.joints.shape == (4, 2, 21, 3)
    torch.testing.assert_close(batched.vertices[3, 1], out.vertices)


def test_hand_file_round_trip_and_bad_files(tmp_path):
    rig = synthetic_rig(3)
    tensors = {
        "v_template": rig["v_template"], "shapedirs": rig["shapedirs"], "posedirs": rig["posedirs"],
        "J_regressor": rig["j_regressor"], "weights": rig["weights"],
        "kintree_parents": torch.tensor(MANO_PARENTS, dtype=torch.int64),
        "faces": rig["faces"].to(torch.int64), "tip_vertex_ids": rig["tip_vertex_ids"].to(torch.int64),
    }
    config = {"format": "duethoi.hand/1", "side": "right", "name": "test", "source": "synthetic", "translation": "wrist_joint"}
    path = tmp_path / "hand.safetensors"
    save_file(tensors, str(path), metadata={"config": json.dumps(config)})
    hand = HandLayer.from_file(path)
    torch.testing.assert_close(hand.v_template, rig["v_template"])
    assert hand.tip_vertex_ids.tolist() == [3, 9, 17, 25, 33]

    bad_format = tmp_path / "bad.safetensors"
    save_file(tensors, str(bad_format), metadata={"config": json.dumps(config | {"format": "mano"})})
    with pytest.raises(ValueError, match="format"):
        HandLayer.from_file(bad_format)
    bad_tree = tmp_path / "tree.safetensors"
    save_file(tensors | {"kintree_parents": torch.zeros(16, dtype=torch.int64)}, str(bad_tree),
              metadata={"config": json.dumps(config)})
    with pytest.raises(ValueError, match="MANO"):
        HandLayer.from_file(bad_tree)
    missing = tmp_path / "missing.safetensors"
    save_file({k: v for k, v in tensors.items() if k != "posedirs"}, str(missing), metadata={"config": json.dumps(config)})
    with pytest.raises(ValueError, match="posedirs"):
        HandLayer.from_file(missing)


def test_rig_shape_errors_name_the_array():
    rig = synthetic_rig()
    with pytest.raises(ValueError, match="posedirs"):
        HandLayer(**(rig | {"posedirs": torch.zeros(V, 3, 134)}))
    with pytest.raises(ValueError, match="tip_vertex_ids"):
        HandLayer(**(rig | {"tip_vertex_ids": torch.tensor([0, 1, 2, 3, V])}))


def test_rot6d_round_trip_and_gram_schmidt():
    m = axis_angle_to_matrix(torch.tensor([0.3, -1.2, 0.5]))
    torch.testing.assert_close(rot6d_to_matrix(matrix_to_rot6d(m)), m)
    skewed = rot6d_to_matrix(torch.tensor([2.0, 0.0, 0.0, 1.0, 3.0, 0.0]))
    torch.testing.assert_close(skewed, torch.eye(3))
    assert abs(torch.linalg.det(rot6d_to_matrix(torch.tensor([1.0, 1.0, 0.0, 0.0, 1.0, 1.0]))).item() - 1) < 1e-6
