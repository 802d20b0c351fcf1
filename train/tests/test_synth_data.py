"""The synthetic dataset reader against the fixture dataset written by ``duethoi synth``
(tests/fixtures/synth: ``duethoi synth --out tests/fixtures/synth --sequences 12 --seed 3
--objects mug,laptop,oven --points 128 --shard-size 5``)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from duethoi_train.synth_data import MODES, DatasetError, SynthDataset

FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "synth"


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
