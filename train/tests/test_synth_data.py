"""The synthetic dataset reader against the fixture dataset written by ``duethoi synth``
(tests/fixtures/synth: ``duethoi synth --out tests/fixtures/synth --sequences 12 --seed 3
--objects mug,laptop,oven --points 128 --shard-size 5``)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from duethoi_train.hand import HandLayer
from duethoi_train.objects import ObjectLibrary
from duethoi_train.prepare import LEFT, hand_forward
from duethoi_train.rotation import rot6d_to_matrix
from duethoi_train.synth_data import MODES, DatasetError, SynthDataset

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "synth"
# The rig the index names (`hand_rig`: duethoi-procedural-right-v1), the trainer's default `--rig`.
RIG = REPO / "weights" / "hand" / "duethoi_right.safetensors"
# The dataset's own `objects/` (docs/synth.md, Format): each object's joint spec and part meshes.
OBJECTS = FIXTURE / "objects"
# src/synth/labels.rs: CONTACT_RADIUS_M.
CONTACT_RADIUS_M = 0.01
SEQUENCE_IDS = [e["id"] for e in json.loads((FIXTURE / "index.json").read_text())["sequences"]]


def test_reads_every_split_with_consistent_shapes():
    data = SynthDataset(FIXTURE)
    total = 0
    for split in ("train", "val", "test"):
        s = data.split(split)
        n = len(s["entries"])
        total += n
        assert s["hand_wrist"].shape == (n, data.frames, 2, 3)
        assert s["hand_pose"].shape == (n, data.frames, 2, 96)
        assert s["contact"].shape == (n, data.points)
        for row, e in enumerate(s["entries"]):
            assert e["split"] == split
            assert MODES[s["mode"][row]] == e["mode"]
            assert bool(s["hand_present"][row, 0]) == (e["left"] is not None)
            assert int(s["contact"][row].sum()) == e["contact_points"]
    assert total == len(data.sequences)


def test_rot6d_columns_are_orthonormal_and_embeddings_unit_length():
    data = SynthDataset(FIXTURE)
    s = data.split("train")
    present = s["hand_present"].astype(bool)
    r6 = s["hand_pose"].reshape(len(s["entries"]), data.frames, 2, 16, 6)[present[:, None, :].repeat(data.frames, 1)]
    a, b = r6[..., :3], r6[..., 3:]
    np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(b, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose((a * b).sum(-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(s["text_embedding"], axis=-1), 1.0, atol=1e-4)


def test_oven_and_held_out_phrasings_stay_out_of_train():
    data = SynthDataset(FIXTURE)
    held = set(data.index["held_out_templates"])
    for e in data.split("train")["entries"]:
        assert e["object"] != "oven"
        assert e["template"] not in held


def test_broken_datasets_raise_clear_errors(tmp_path):
    with pytest.raises(DatasetError, match="no dataset index"):
        SynthDataset(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(FIXTURE, broken)
    shard = broken / "shard-00000.safetensors"
    shard.write_bytes(shard.read_bytes()[:100])
    data = SynthDataset(broken)
    with pytest.raises(DatasetError, match="shard-00000"):
        data.shard(0)
    index = json.loads((broken / "index.json").read_text())
    index["format"] = "other/1"
    (broken / "index.json").write_text(json.dumps(index))
    with pytest.raises(DatasetError, match="other/1"):
        SynthDataset(broken)
    with pytest.raises(DatasetError, match="unknown split"):
        SynthDataset(FIXTURE).split("training")


def test_hand_shapes_are_per_present_hand_and_within_the_rigs_range():
    data = SynthDataset(FIXTURE)
    s = data.split("train")
    betas, present = s["hand_betas"], s["hand_present"].astype(bool)
    assert betas.shape == (len(s["entries"]), 2, 10)
    assert np.all(betas[~present] == 0)
    drawn = betas[present]
    assert len(drawn) > 0 and np.all(np.abs(drawn) <= 2.0)
    assert len(np.unique(drawn, axis=0)) == len(drawn), "every present hand has its own shape"


def test_a_beta_outside_the_rigs_range_is_refused(tmp_path):
    from safetensors.numpy import load_file, save_file

    broken = tmp_path / "broken"
    shutil.copytree(FIXTURE, broken)
    shard = broken / "shard-00000.safetensors"
    tensors = load_file(str(shard))
    tensors["hand_betas"][0, :, 0] = 5.0
    save_file(tensors, str(shard), metadata={"format": "duethoi.synth/1"})
    with pytest.raises(DatasetError, match="hand_betas"):
        SynthDataset(broken).shard(0)


@pytest.fixture(scope="module")
def replayed():
    """Every sequence of the fixture replayed in float64 from its stored inputs, by sequence id:
    the hand forward of each present hand (left hands through the mirror, ``prepare.hand_forward``:
    pose ``R → M R M``, wrist ``x → −x``, the right rig, the outputs mirrored back; DESIGN.md §3,
    docs/engine.md "Left hands") and the label points posed per frame by ``object_state`` with the
    object's joint (``ObjectGeometry.pose_points``: ``R_obj · J(γ) · p + α`` moving, ``R_obj · p + α``
    base)."""
    data = SynthDataset(FIXTURE)
    hand = HandLayer.from_file(RIG).double()
    library = ObjectLibrary(OBJECTS)
    out = {}
    for split in ("train", "val", "test"):
        s = data.split(split)
        for row, entry in enumerate(s["entries"]):
            t = lambda name: torch.from_numpy(np.ascontiguousarray(s[name][row])).double()
            obj = t("object_state")  # [N, 10]
            n = obj.shape[0]
            points = library.get(entry).pose_points(
                t("points"), torch.from_numpy(s["point_parts"][row].astype(np.int64)),
                rot6d_to_matrix(obj[:, 3:9]), obj[:, 9], obj[:, :3])  # [N, M, 3], world
            hands = {}
            for k in np.flatnonzero(s["hand_present"][row]):
                left = torch.full((n,), bool(k == LEFT))
                posed = hand_forward(hand, t("hand_pose")[:, k], t("hand_wrist")[:, k],
                                     t("hand_betas")[k].expand(n, -1), left)
                hands[int(k)] = (posed, t("hand_joints")[:, k])
            out[entry["id"]] = dict(entry=entry, points=points, hands=hands,
                                    contact=s["contact"][row].astype(bool))
    assert sorted(out) == sorted(SEQUENCE_IDS)
    return out


@pytest.mark.parametrize("seq", SEQUENCE_IDS)
def test_stored_joints_are_the_hand_forward_of_the_stored_pose_wrist_and_shape(replayed, seq):
    """``hand_joints`` of every present hand and frame is the forward of that frame's
    ``hand_pose``, ``hand_wrist`` and the hand's ``hand_betas`` with the shipped rig (left hands
    through the mirror). Measured max error over the fixture: 7.8e-8 m (f32 storage)."""
    r = replayed[seq]
    assert r["hands"], "every sequence has a hand"
    assert set(r["hands"]) == {k for k, role in ((0, r["entry"]["left"]), (1, r["entry"]["right"])) if role}
    for k, (posed, stored) in r["hands"].items():
        err = (posed.joints - stored).norm(dim=-1).max().item()
        assert err < 1e-5, f"sequence {seq}, hand {k}: joints {err:.2e} m off the forward"


@pytest.mark.parametrize("seq", SEQUENCE_IDS)
def test_static_contact_map_is_every_point_a_hand_vertex_came_within_1cm_of(replayed, seq):
    """``contact`` against its definition as src/synth/labels.rs computes it (``label`` and
    ``PointGrid::mark``; DESIGN.md §5): a label point is in contact when, in some frame (all N of
    them, whatever the hand's phase), some vertex of a present hand's posed mesh (all rig vertices,
    with the hand's β) lies within ``CONTACT_RADIUS_M`` = 1 cm (``<=``) of it, measured in the frame
    of the point's part. Both the point and the hand are posed rigidly per part, so the world
    distance is the same; the engine's wrist/box culling and grid cells skip only pairs farther
    than 1 cm. Only points whose min distance is within 1e-4 m of 1 cm may disagree (f32 rounding
    in the engine). Measured over the fixture: no disagreement, nearest margin 8.4e-5 m."""
    r = replayed[seq]
    points = r["points"]
    nearest = torch.full(points.shape[1:2], torch.inf, dtype=torch.float64)
    for posed, _ in r["hands"].values():
        nearest = torch.minimum(nearest, torch.cdist(points, posed.vertices).amin(dim=(0, 2)))
    nearest = nearest.numpy()
    touched = nearest <= CONTACT_RADIUS_M
    differ = touched != r["contact"]
    ambiguous = np.abs(nearest - CONTACT_RADIUS_M) <= 1e-4
    bad = np.flatnonzero(differ & ~ambiguous)
    assert len(bad) == 0, (f"sequence {seq}: contact disagrees at points {bad.tolist()} "
                           f"(stored {r['contact'][bad].astype(int).tolist()}, nearest hand vertex "
                           f"{np.round(nearest[bad], 5).tolist()} m)")
    # Every fixture sequence manipulates its object; an empty map would make the check vacuous.
    assert r["contact"].any(), f"sequence {seq}: no contact at all"
