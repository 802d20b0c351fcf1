"""The trainers on the fixture dataset (tests/fixtures/synth, written by ``duethoi synth``) with the
tiny config: frames and mirrors as the engine has them, statistics over present hands only, each
stage's loss falling on a tiny overfit, exact resume, and the exported whole-model file."""
import csv
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from duethoi_train import export, train
from duethoi_train.config import ModelConfig
from duethoi_train.hand import HandLayer
from duethoi_train.models import DualFormer, ManiVAE
from duethoi_train.objects import (MOVING, ObjectGeometry, ObjectLibrary, closest_points_on_triangles,
                                   nearest_exhaustive, nearest_on_mesh, read_obj)
from duethoi_train.prepare import LEFT, hand_forward, load_split, mirror_points, mirror_pose
from duethoi_train.rotation import rot6d_to_matrix
from duethoi_train.stages import dual_targets, stream_stats
from duethoi_train.synth_data import SynthDataset
from test_contract import EXPECTED

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "synth"
# `duethoi objects mug laptop oven --write tests/fixtures/synth_objects` and, for `open/`,
# `duethoi objects laptop --write tests/fixtures/synth_objects/open --articulation 1.0`.
OBJECTS = REPO / "tests" / "fixtures" / "synth_objects"
RIG = REPO / "weights" / "hand" / "duethoi_right.safetensors"
STEPS = 30


@pytest.fixture(scope="module")
def data():
    return SynthDataset(FIXTURE)


@pytest.fixture(scope="module")
def split(data):
    return load_split(data, "train", ObjectLibrary(OBJECTS), ModelConfig.tiny().mani.points)


def test_left_mirror_reproduces_the_stored_left_joints(split):
    """Left hands through the mirror (pose R → MRM, wrist x → −x) and the shipped right rig give
    the joints synth stored; without the mirror they are centimetres off."""
    hand = HandLayer.from_file(RIG)
    n = split.obj.shape[1]
    left = torch.zeros(len(split), n, 2, dtype=torch.bool)
    left[..., LEFT] = True
    betas = split.betas[:, None].expand(-1, n, -1, -1)
    joints = hand_forward(hand, split.pose, split.wrist, betas, left).joints
    err = (joints - split.joints).norm(dim=-1).amax(-1)  # [S, N, 2]
    present = split.present[:, None, :].expand(-1, n, -1)
    assert split.present[:, LEFT].any() and split.present[:, 1].any()
    assert err[present].max() < 1e-5
    unmirrored = (hand(split.pose, split.wrist, betas).joints - split.joints).norm(dim=-1).amax(-1)
    assert unmirrored[..., LEFT][present[..., LEFT]].max() > 1e-2


def test_mani_inputs_are_canonical_and_posed_by_the_frame(split):
    seq = torch.nonzero(split.present[:, LEFT] & split.articulated)[0, 0]
    frame = split.gamma[seq].argmax()
    assert split.gamma[seq, frame] > 0.3
    pick = lambda h: (seq[None], frame[None], torch.tensor([h]))
    pose_l, r_l, pts_l = split.mani_inputs(*pick(LEFT))
    pose_r, r_r, pts_r = split.mani_inputs(*pick(1))
    torch.testing.assert_close(pose_l, mirror_pose(split.pose[seq, frame, LEFT])[None])
    torch.testing.assert_close(r_l, mirror_points(split.wrist[seq, frame, LEFT] - split.obj[seq, frame, :3])[None])
    torch.testing.assert_close(pts_l, mirror_points(pts_r))
    # The right-hand view is the FPS subset rotated and articulated, without translation.
    geom = ObjectLibrary(OBJECTS).get(split.entries[seq])
    idx = split.mani_idx[seq]
    want = geom.pose_points(split.points[seq, idx], split.parts[seq, idx],
                            rot6d_to_matrix(split.obj[seq, frame, 3:9])[None], split.gamma[seq, frame][None])
    torch.testing.assert_close(pts_r, want)
    moving = split.parts[seq, idx] == MOVING
    assert moving.any() and (pts_r[0, moving] - split.points[seq, idx][moving]).norm(dim=-1).max() > 0.01


def test_joint_transform_matches_the_engine():
    """The laptop's lid posed at γ = 1 rad equals the mesh the engine wrote at that articulation."""
    rest = ObjectGeometry.load(OBJECTS / "laptop.json")
    for part, pid in (("moving", MOVING), ("base", 0)):
        v, _ = getattr(rest, part)
        opened, _ = read_obj(OBJECTS / "open" / f"laptop.{part}.obj")
        posed = rest.pose_points(v, torch.full((len(v),), pid), torch.eye(3)[None], torch.tensor([1.0]))[0]
        torch.testing.assert_close(posed, opened, atol=2e-6, rtol=0)
    assert (rest.moving[0] - read_obj(OBJECTS / "open" / "laptop.moving.obj")[0]).abs().max() > 0.05


def test_closest_points_on_triangles_against_dense_sampling():
    g = torch.Generator().manual_seed(0)
    tri = torch.randn(1, 40, 3, 3, generator=g, dtype=torch.float64)
    p = torch.randn(1, 25, 3, generator=g, dtype=torch.float64) * 1.5
    exact = (nearest_exhaustive(p, tri) - p).norm(dim=-1)
    u = torch.linspace(0, 1, 120, dtype=torch.float64)
    uu, vv = torch.meshgrid(u, u, indexing="ij")
    keep = (uu + vv) <= 1
    uu, vv = uu[keep], vv[keep]
    a, b, c = tri[0, :, 0, None], tri[0, :, 1, None], tri[0, :, 2, None]
    dense = (a + (b - a) * uu[:, None] + (c - a) * vv[:, None]).reshape(-1, 3)
    sampled = torch.cdist(p[0], dense).min(-1).values
    assert (sampled - exact[0]).min() > -1e-12  # nothing is closer than the exact answer
    assert (sampled - exact[0]).max() < 0.02  # and the grid comes within its spacing
    assert closest_points_on_triangles(p, tri).shape == (1, 25, 40, 3)


def test_nearest_on_mesh_is_exact_near_the_surface(split):
    library = ObjectLibrary(OBJECTS)
    objects = [e["object"] for e in split.entries]
    for seq in (objects.index("laptop"), objects.index("mug")):  # two parts, one; every fourth frame
        entry = split.entries[seq]
        geom = library.get(entry)
        obj = split.obj[seq, ::4]
        rot, gamma, alpha = rot6d_to_matrix(obj[:, 3:9]), obj[:, 9], obj[:, :3]
        tri = geom.posed_triangles(rot, gamma, alpha)
        pts, parts, ids = library.samples(entry)
        q = split.joints[seq, ::4][:, split.present[seq]].reshape(obj.shape[0], -1, 3)
        fast = nearest_on_mesh(q, tri, geom.pose_points(pts, parts, rot, gamma, alpha), ids)
        exact = nearest_exhaustive(q, tri)
        d = (exact - q).norm(dim=-1)
        # Exact for joints in touch (within 5 mm); out to 3 cm the 16 nearest samples can all lie
        # on a face next to the nearest one (the fixture: a point 1.3 mm off, its distance 0.4 mm
        # long, at 8–29 mm), which the cues' 1 cm scale hardly sees.
        touching, near = d < 0.005, d < 0.03
        assert touching.sum() > 10
        assert (fast - exact).norm(dim=-1)[touching].max() < 1e-6
        assert ((fast - q).norm(dim=-1) - d)[near].max() < 5e-4
        assert ((fast - q).norm(dim=-1) - d).max() < 1e-3


def test_stream_statistics_ignore_absent_hands(split):
    cfg = ModelConfig.tiny()
    x0, key_mask = _targets(split, cfg)
    clean, poisoned = DualFormer(cfg), DualFormer(cfg)
    stream_stats(clean, x0, key_mask)
    bad = x0.clone()
    width = clean.stream_mask(key_mask)
    bad[~width] = 1e3
    stream_stats(poisoned, bad, key_mask)
    for a in ("z_l", "z_r", "R_l", "R_r", "O"):
        torch.testing.assert_close(getattr(poisoned.stats, a).mean, getattr(clean.stats, a).mean)
        torch.testing.assert_close(getattr(poisoned.stats, a).std, getattr(clean.stats, a).std)
    # R_l over the sequences with a left hand only, against a direct computation.
    r = split.wrist[:, :, LEFT] - split.obj[..., :3]
    rows = r[split.present[:, LEFT]].reshape(-1, 3).double()
    torch.testing.assert_close(clean.stats.R_l.mean, rows.mean(0).float())
    torch.testing.assert_close(clean.stats.R_l.std, rows.std(0, unbiased=False).float())


def _targets(split, cfg):
    """DualFormer targets with a random ManiVAE (only the config is read from the context)."""
    torch.manual_seed(0)
    return dual_targets(SimpleNamespace(config=cfg), split, ManiVAE(cfg))


def _run(out, *extra):
    args = ["--data", str(FIXTURE), "--out", str(out), "--config", "tiny", "--objects", str(OBJECTS),
            "--val-split", "test", "--log-every", "5", "--val-every", str(STEPS), "--warmup", "3",
            "--checkpoint-minutes", "1000", *extra]
    assert train.main(args) == 0


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Every stage for STEPS steps on the 8 training sequences, then the export."""
    out = tmp_path_factory.mktemp("run")
    _run(out, "--stage", "all", "--steps", str(STEPS), "--batch", "8", "--lr", "3e-3")
    return out


def _rows(out, stage, split):
    with open(out / "losses" / f"{stage}.csv") as f:
        return [r for r in csv.DictReader(f) if r["split"] == split]


@pytest.mark.parametrize("stage", train.ORDER)
def test_every_stage_loss_falls_on_a_tiny_overfit(run, stage):
    rows = _rows(run, stage, "train")
    first, last = float(rows[0]["total"]), float(rows[-1]["total"])
    assert int(rows[-1]["step"]) == STEPS
    assert last < 0.9 * first, (stage, first, last)
    assert (run / "losses" / f"{stage}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (run / "weights" / f"{stage}.safetensors").exists()


def test_export_loads_back_with_every_contract_name(run):
    path = run / "duethoi-tiny.safetensors"
    model, config = export.load_module(path)
    tensors, meta = export.load_tensor_file(path)
    want = {f"{m}.{k}" for m in EXPECTED for k in EXPECTED[m](config)}
    assert set(tensors) == want
    assert {v.dtype for v in tensors.values()} == {torch.float16}
    prov = json.loads(meta["provenance"])
    index = json.loads((FIXTURE / "index.json").read_text())
    assert prov["data"]["seed"] == index["seed"] == 3
    assert prov["data"]["sequences"] == len(index["sequences"])
    assert {k: v["steps"] for k, v in prov["stages"].items()} == {s: STEPS for s in train.ORDER}
    assert prov["torch"] == torch.__version__ and (len(prov["commit"]) == 40 or prov["commit"] == "unknown")
    # The trained DualFormer's stats are in the file, not the defaults.
    assert not torch.equal(model.dual.stats.R_r.std, torch.ones(3))
    trained, _ = export.load_module(run / "weights" / "dual.safetensors")
    torch.testing.assert_close(model.dual.stats.R_r.mean, trained.stats.R_r.mean, atol=1e-3, rtol=1e-3)


def test_a_resumed_run_equals_an_uninterrupted_one(run, tmp_path):
    """DualFormer (optimizer, EMA, RNG, data order) for 6 steps, straight or stopped after 3 and
    resumed: the same checkpoint, bit for bit."""
    outs, halfway = {}, None
    for name, stops in (("straight", [None]), ("resumed", ["3", None])):
        out = tmp_path / name
        (out / "weights").mkdir(parents=True)
        for stage in ("contact", "mani", "art"):
            shutil.copy(run / "weights" / f"{stage}.safetensors", out / "weights")
        shutil.copytree(run / "cache", out / "cache")
        for stop in stops:
            extra = ["--stop-after", stop] if stop else []
            _run(out, "--stage", "dual", "--steps", "6", "--batch", "4", "--log-every", "1", *extra)
            if stop:
                halfway = torch.load(out / "checkpoints" / "dual.pt", weights_only=False)
                assert halfway["step"] == 3 and not (out / "weights" / "dual.safetensors").exists()
        outs[name] = torch.load(out / "checkpoints" / "dual.pt", weights_only=False)
    a, b = outs["straight"], outs["resumed"]
    assert a["step"] == b["step"] == 6 and a["order"] == b["order"]
    same = lambda x, y: x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)
    assert same(a["model"], b["model"])
    assert same(a["extra"]["ema"], b["extra"]["ema"])
    sa, sb = a["optimizer"]["state"], b["optimizer"]["state"]
    assert sa.keys() == sb.keys() and all(same(sa[i], sb[i]) for i in sa)
    assert torch.equal(a["rng"], b["rng"])
    assert a["history"] == b["history"]
    # The comparison can fail: three more steps do change the weights.
    assert not same(halfway["model"], b["model"])


def test_a_finished_stage_extends_to_a_longer_target(run, tmp_path):
    """A finished DualFormer asked for more steps resumes from its checkpoint and rewrites its
    weights with the new count; asked for no more, it is left as it is."""
    out = tmp_path / "extended"
    (out / "weights").mkdir(parents=True)
    for stage in ("contact", "mani", "art"):
        shutil.copy(run / "weights" / f"{stage}.safetensors", out / "weights")
    shutil.copytree(run / "cache", out / "cache")
    common = ["--stage", "dual", "--batch", "4", "--log-every", "1"]
    _run(out, *common, "--steps", "3")
    weights = out / "weights" / "dual.safetensors"
    first = weights.read_bytes()
    _run(out, *common, "--steps", "3")
    assert weights.read_bytes() == first, "a finished stage was retrained for the same target"
    _run(out, *common, "--steps", "5")
    state = torch.load(out / "checkpoints" / "dual.pt", weights_only=False)
    assert state["step"] == 5
    steps = [r["step"] for r in state["history"] if r["split"] == "train"]
    assert steps == [1, 2, 3, 4, 5], steps
    _, meta = export.load_tensor_file(weights)
    assert json.loads(meta["training"])["steps"] == 5
    assert weights.read_bytes() != first


def test_an_ablation_run_trains_what_the_engine_runs_and_exports_without_the_removed_modules(tmp_path):
    """``--ablation``: no ContactVAE or ProxiRefine is trained, DualFormer conditions on zero
    contact maps and on γ₁ in every frame, it is flattened, and the export holds only the modules
    the ablated engine loads. A later invocation for another model in the same folder is refused."""
    out = tmp_path / "ablated"
    ablations = ["--ablation", "flattened", "--ablation", "no_contact", "--ablation", "no_art",
                 "--ablation", "no_refine"]
    _run(out, *ablations, "--stage", "all", "--steps", "3", "--batch", "4")
    assert sorted(p.stem for p in (out / "weights").glob("*.safetensors")) == ["art", "dual", "mani"]
    model, config = export.load_module(out / "duethoi-tiny.safetensors")
    assert config.dual.flattened and config.ablation.no_contact and config.ablation.no_art
    assert config.ablation.no_refine
    tensors, _ = export.load_tensor_file(out / "duethoi-tiny.safetensors")
    assert {k.split(".")[0] for k in tensors} == {"mani", "dual"}
    dual_cache = torch.load(next((out / "cache").glob("dual_train.pt")), weights_only=False)["value"]
    assert torch.count_nonzero(dual_cache["maps"]) == 0
    data = SynthDataset(FIXTURE)
    split = load_split(data, "train", ObjectLibrary(OBJECTS), ModelConfig.tiny().mani.points)
    refs = dual_cache["refs"]
    first = (split.gamma[:, :1] * split.articulated[:, None].float()).expand(-1, refs.shape[2])
    assert split.articulated.any() and (split.gamma[:, 0] != split.gamma[:, -1]).any()
    for k in range(refs.shape[1]):
        torch.testing.assert_close(refs[:, k], first)
    assert json.loads((out / "run.json").read_text())["ablations"] == ["flattened", "no_art", "no_contact",
                                                                       "no_refine"]
    with pytest.raises(SystemExit, match="ablations"):
        _run(out, "--stage", "dual", "--steps", "3", "--batch", "4")
    with pytest.raises(SystemExit, match="not trained"):
        _run(tmp_path / "other", "--ablation", "no_refine", "--stage", "refine", "--steps", "3")
