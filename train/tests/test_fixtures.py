"""The committed parity fixtures are what fixtures.py writes, small, and self-consistent."""
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from duethoi_train import fixtures
from duethoi_train.export import load_module, load_tensor_file

COMMITTED = fixtures.DEFAULT_OUT
TRAIN = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixtures")
    fixtures.write_fixtures(out)
    return out


def assert_same_as_committed(regenerated):
    names = sorted(p.name for p in regenerated.iterdir())
    assert names == sorted(p.name for p in COMMITTED.iterdir()), "run: python3 -m duethoi_train.fixtures"
    assert (regenerated / "README.md").read_text() == (COMMITTED / "README.md").read_text()
    for name in names:
        if not name.endswith(".safetensors"):
            continue
        new, new_meta = load_tensor_file(regenerated / name)
        old, old_meta = load_tensor_file(COMMITTED / name)
        assert new_meta == old_meta, name
        assert sorted(new) == sorted(old), name
        for k in new:
            # Weights and inputs are float64 derivations of uniform draws rounded once to float32
            # (fixtures.py): one ulp apart at most, and only where a float64 transcendental or sum
            # that differs in its last bit between CPUs sits on a float32 rounding boundary.
            # Outputs are float64 model runs rounded to float32, whose BLAS and vectorised kernels
            # (AVX-512, AVX2, none) round differently: 1e-6 relative covers a float64 difference
            # amplified through the modules, far below the engine tests' 1e-5.
            # Indices, masks and labels are small integers, so both tolerances keep them exact.
            if k.startswith("out."):
                tol = dict(rtol=1e-6, atol=1e-7)
            else:
                tol = dict(rtol=fixtures.INPUT_RTOL, atol=0)
            torch.testing.assert_close(new[k], old[k], **tol, msg=f"{name}: {k}")


def test_committed_fixtures_are_current(regenerated):
    assert_same_as_committed(regenerated)


@pytest.mark.parametrize("capability", ["default", "avx2"])
def test_fixtures_come_out_the_same_on_narrower_simd_paths(tmp_path, capability):
    """torch picks its vectorised kernels per CPU (AVX-512, AVX2, none); ``ATEN_CPU_CAPABILITY``
    caps the choice, so this machine also writes what an AVX2-only or a plain CPU would."""
    script = (
        "import sys, torch; from pathlib import Path; from duethoi_train import fixtures; "
        "fixtures.write_fixtures(Path(sys.argv[1])); print(torch.backends.cpu.get_cpu_capability())"
    )
    env = {**os.environ, "ATEN_CPU_CAPABILITY": capability, "PYTHONPATH": str(TRAIN)}
    run = subprocess.run([sys.executable, "-c", script, str(tmp_path)], env=env, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    used = run.stdout.split()[-1].lower()
    if platform.machine() in ("x86_64", "AMD64"):
        # The asked path ran, or the plain one on an x86 CPU without AVX2 (other CPUs run their
        # own kernels whatever is asked).
        assert used in (capability, "default"), used
    assert_same_as_committed(tmp_path)


def test_fixtures_are_small():
    total = sum(p.stat().st_size for p in COMMITTED.iterdir())
    assert total < 2_000_000, f"{total} bytes"


def test_every_case_names_existing_weights_and_float32_tensors():
    for io in COMMITTED.glob("*.io.safetensors"):
        tensors, meta = load_tensor_file(io)
        info = json.loads(meta["config"])
        assert info["case"] == io.name.split(".")[0]
        assert (COMMITTED / f"{info['weights']}.weights.safetensors").exists()
        assert all(t.dtype == torch.float32 for t in tensors.values())
        assert any(k.startswith("in.") for k in tensors) and any(k.startswith("out.") for k in tensors)


def test_float32_modules_reproduce_the_float64_outputs():
    """What an engine test does: load the weights, run in float32, compare at a tight tolerance."""
    dual, _ = load_module(COMMITTED / "dual.weights.safetensors")
    t, _ = load_tensor_file(COMMITTED / "dual.io.safetensors")
    x0 = dual(t["in.x_t"], t["in.t"], t["in.text"], t["in.points"], t["in.contact_prob"], t["in.art_ref"], t["in.key_mask"])
    torch.testing.assert_close(x0, t["out.x0_hat"], rtol=1e-5, atol=1e-5)
    refine, _ = load_module(COMMITTED / "refine.weights.safetensors")
    t, _ = load_tensor_file(COMMITTED / "refine.io.safetensors")
    r_ref, p_ref = refine(t["in.r"], t["in.pose"], t["in.cue"], t["in.obj"], t["in.presence"])
    torch.testing.assert_close(p_ref, t["out.pose_ref"], rtol=1e-5, atol=1e-5)
    pn, _ = load_module(COMMITTED / "pointnet2.weights.safetensors")
    t, _ = load_tensor_file(COMMITTED / "pointnet2.io.safetensors")
    levels = pn.levels(t["in.points"], t["in.features"])
    assert torch.equal(levels[0].neighbour_idx.float(), t["out.sa1.neighbour_idx"])
    assert (t["out.sa1.neighbour_idx"][..., 1:] == t["out.sa1.neighbour_idx"][..., :1]).any(), "padding exercised"


def test_sampling_fixtures_follow_their_plans():
    t, meta = load_tensor_file(COMMITTED / "dual_ddim.io.safetensors")
    assert t["out.timesteps"].tolist() == [999, 666, 333, 0]
    a, b = t["out.coefficients"][1, 0], t["out.coefficients"][1, 1]
    torch.testing.assert_close(t["out.x"][1], a * t["out.x0_hat"][1] + b * t["out.x"][0])
    torch.testing.assert_close(t["out.x"][-1], t["out.sample"])
    t, meta = load_tensor_file(COMMITTED / "dual_ddpm.io.safetensors")
    c = t["out.coefficients"][0]
    torch.testing.assert_close(t["out.x"][0], c[0] * t["out.x0_hat"][0] + c[1] * t["in.x_T"] + c[2] * t["in.noise"][0])
    assert json.loads(meta["config"])["seed"] == fixtures.DDPM_SEED
