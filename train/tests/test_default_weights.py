"""The shipped default weights: what default_weights.py writes, seed-initialised, float16, complete."""
import torch
from safetensors import safe_open

from duethoi_train import default_weights
from duethoi_train.config import ModelConfig
from duethoi_train.export import load_module, load_tensor_file
from duethoi_train.models import DuetHOI

COMMITTED = default_weights.DEFAULT_OUT


#: How far a regenerated float16 value may lie from the committed one: one float16 ulp (relative
#: 2^-10, absolute 2^-24 for subnormals). torch's ``uniform_`` (the ``nn.Linear`` init) computes
#: ``u·(hi − lo) + lo`` with a fused multiply-add in its AVX2 and AVX-512 builds and without one in
#: its plain build, so the float32 values differ in their last bit between CPUs and a few in 10^4
#: round to the neighbouring float16 (measured with ATEN_CPU_CAPABILITY=default on an AVX-512 Xeon:
#: at most 103 of 230 144 entries per tensor, each by one ulp).
F16_ULP = dict(rtol=2.0**-10, atol=2.0**-24)


def header(path):
    """A safetensors file's JSON header (names, dtypes, shapes, offsets, metadata)."""
    data = path.read_bytes()
    n = int.from_bytes(data[:8], "little")
    return data[8 : 8 + n]


def test_committed_file_is_what_the_script_writes(tmp_path):
    out = tmp_path / "duethoi-small.safetensors"
    default_weights.write(out, ModelConfig.small())
    hint = "run: cd train && python3 -m duethoi_train.default_weights"
    assert header(out) == header(COMMITTED), hint
    new, _ = load_tensor_file(out)
    old, _ = load_tensor_file(COMMITTED)
    for k in old:
        torch.testing.assert_close(new[k].float(), old[k].float(), **F16_ULP, msg=f"{k}: {hint}")


def test_file_is_a_float16_whole_model_with_every_contract_name():
    with safe_open(str(COMMITTED), framework="pt") as f:
        meta, keys = f.metadata(), sorted(f.keys())
        assert all(f.get_tensor(k).dtype == torch.float16 for k in keys)
    assert meta["module"] == "duethoi"
    assert ModelConfig.from_json(meta["config"]) == ModelConfig.small()
    assert keys == sorted(DuetHOI(ModelConfig.small()).state_dict())


def test_zero_initialised_parts_and_stats_are_as_the_contract_says():
    model, _ = load_module(COMMITTED)
    state = model.state_dict()
    zero = [k for k in state if ".out_proj." in k or ".final_ada." in k or ".ada_ln." in k
            or k.startswith(("refine.head_r.", "refine.head_p."))]
    assert zero and all(torch.count_nonzero(state[k]) == 0 for k in zero)
    for a in ("z_l", "z_r", "R_l", "R_r", "O"):
        assert torch.count_nonzero(state[f"dual.stats.{a}.mean"]) == 0
        assert torch.all(state[f"dual.stats.{a}.std"] == 1)
    # Everything else is initialised (not left zero), within float16 rounding of the reference.
    reference = default_weights.build(ModelConfig.small()).state_dict()
    for k, v in state.items():
        torch.testing.assert_close(v, reference[k].half().float(), **F16_ULP, msg=k)
        if k not in zero and "stats" not in k and not k.endswith("bias"):
            assert torch.count_nonzero(v) > 0, k


def test_build_leaves_the_callers_random_state_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    default_weights.build(ModelConfig.tiny())
    assert torch.equal(torch.rand(3), expected)
