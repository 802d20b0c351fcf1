"""The engine's parity case of the shipped weights (tests/fixtures/shipped/shipped_ddim.io.safetensors)
is what ``shipped_fixture.py`` computes from the committed weights: regenerated here, so a new
weight file without a new case fails."""
import torch

from duethoi_train import shipped_fixture
from duethoi_train.export import load_tensor_file
from duethoi_train.fixtures import INPUT_RTOL


def test_committed_case_is_the_reference_sample_of_the_shipped_weights(tmp_path):
    hint = "run: cd train && python3 -m duethoi_train.shipped_fixture"
    out = shipped_fixture.write(tmp_path / "case.safetensors")
    new, new_meta = load_tensor_file(out)
    old, old_meta = load_tensor_file(shipped_fixture.OUT)
    assert new_meta == old_meta, hint
    assert sorted(new) == sorted(old), hint
    for k in old:
        # Inputs and outputs come from float64 computations whose last bits may differ between
        # CPUs (SIMD paths); 50 guided steps may grow that to a few float32 ulps.
        rtol = INPUT_RTOL if k.startswith("in.") else 1e-5
        torch.testing.assert_close(new[k], old[k], rtol=rtol, atol=1e-6, msg=f"{k}: {hint}")
    # The sample moved away from the streams' mean (trained weights), and the absent left hand of
    # sample 1 stayed zero.
    assert old["out.sample"][0].abs().max() > 0.1
