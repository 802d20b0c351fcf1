"""The shipped weights (``weights/duethoi-small.safetensors``: trained, float16, complete, with
provenance) and the seed-initialised file ``default_weights.py`` writes (what every module is before
training)."""
import json

import torch
from safetensors import safe_open

from duethoi_train import default_weights, shipped_fixture
from duethoi_train.config import ModelConfig
from duethoi_train.export import load_module, load_tensor_file
from duethoi_train.models import DuetHOI
from duethoi_train.train import ORDER

SHIPPED = shipped_fixture.SHIPPED
STREAMS = ("z_l", "z_r", "R_l", "R_r", "O")


def zero_initialised(state):
    """The parts the contract initialises to zero (adaLN, final modulation, output heads)."""
    return [k for k in state if ".out_proj." in k or ".final_ada." in k or ".ada_ln." in k
            or k.startswith(("refine.head_r.", "refine.head_p."))]


def test_shipped_file_is_a_float16_whole_model_with_every_contract_name():
    with safe_open(str(SHIPPED), framework="pt") as f:
        meta, keys = f.metadata(), sorted(f.keys())
        assert all(f.get_tensor(k).dtype == torch.float16 for k in keys)
    assert meta["module"] == "duethoi"
    assert ModelConfig.from_json(meta["config"]) == ModelConfig.small()
    assert keys == sorted(DuetHOI(ModelConfig.small()).state_dict())


def test_shipped_file_is_trained_and_says_how():
    _, meta = load_tensor_file(SHIPPED)
    prov = json.loads(meta["provenance"])
    assert prov["trainer"] == "python3 -m duethoi_train.train"
    data = prov["data"]
    assert data["generator"] and data["seed"] is not None and data["sequences"] > 0
    assert 0 < data["train_sequences_used"] <= data["splits"]["train"]
    assert set(prov["stages"]) == set(ORDER)
    assert all(s["steps"] > 0 and s["minutes"] > 0 for s in prov["stages"].values()), prov["stages"]
    assert len(prov["commit"]) == 40 and prov["torch"]
    model, _ = load_module(SHIPPED)
    state = model.state_dict()
    # Training moved every zero-initialised head and set the stream statistics from the data.
    assert all(torch.count_nonzero(state[k]) > 0 for k in zero_initialised(state) if not k.endswith("bias"))
    for a in STREAMS:
        assert torch.all(torch.isfinite(state[f"dual.stats.{a}.mean"]))
        assert torch.all(state[f"dual.stats.{a}.std"] > 0)
        assert not torch.all(state[f"dual.stats.{a}.std"] == 1), a


#: How far a rewritten float16 value may lie from another run's: one float16 ulp (relative 2^-10,
#: absolute 2^-24 for subnormals). torch's ``uniform_`` (the ``nn.Linear`` init) computes
#: ``u·(hi − lo) + lo`` with a fused multiply-add in its AVX2 and AVX-512 builds and without one in
#: its plain build, so float32 values differ in their last bit between CPUs and a few in 10^4 round
#: to the neighbouring float16 (measured with ATEN_CPU_CAPABILITY=default on an AVX-512 Xeon: at
#: most 103 of 230 144 entries per tensor, each by one ulp).
F16_ULP = dict(rtol=2.0**-10, atol=2.0**-24)


def test_seed_file_is_deterministic_and_zero_where_the_contract_says(tmp_path):
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    default_weights.write(a, ModelConfig.small())
    default_weights.write(b, ModelConfig.small())
    assert a.read_bytes() == b.read_bytes()
    model, config = load_module(a)
    assert config == ModelConfig.small()
    state = model.state_dict()
    zero = zero_initialised(state)
    assert zero and all(torch.count_nonzero(state[k]) == 0 for k in zero)
    for s in STREAMS:
        assert torch.count_nonzero(state[f"dual.stats.{s}.mean"]) == 0
        assert torch.all(state[f"dual.stats.{s}.std"] == 1)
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
