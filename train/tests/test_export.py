"""Weight files: what the engine loads, and back."""
import json
from dataclasses import replace

import pytest
import torch
from safetensors import safe_open

from duethoi_train import models
from duethoi_train.config import AblationConfig, ModelConfig
from duethoi_train.export import load_module, save_module, save_tensor_file
from duethoi_train.fixtures import randomize_

CFG = ModelConfig.tiny()


@pytest.mark.parametrize("name", ["pointnet2", "contact", "art", "mani", "dual", "refine"])
def test_module_round_trip(tmp_path, name):
    module = randomize_(models.build_module(name, CFG), torch.Generator().manual_seed(1))
    path = tmp_path / f"{name}.safetensors"
    save_module(module, CFG, name, path)
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
        keys = list(f.keys())
        assert all(f.get_tensor(k).dtype == torch.float32 for k in keys)
    assert meta["module"] == name and ModelConfig.from_json(meta["config"]) == CFG
    assert sorted(keys) == sorted(f"{name}.{k}" for k in module.state_dict())
    loaded, cfg = load_module(path)
    assert cfg == CFG
    for k, v in module.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k


def test_whole_model_round_trip_with_ablations(tmp_path):
    cfg = replace(CFG, ablation=AblationConfig(no_refine=True))
    whole = randomize_(models.DuetHOI(cfg), torch.Generator().manual_seed(2))
    path = tmp_path / "duethoi.safetensors"
    save_module(whole, cfg, "duethoi", path)
    loaded, _ = load_module(path)
    assert not hasattr(loaded, "refine")
    with safe_open(str(path), framework="pt") as f:
        assert {k.split(".")[0] for k in f.keys()} == {"contact", "art", "mani", "dual"}
        assert "dual.stats.O.std" in f.keys()
    torch.testing.assert_close(loaded.dual.stats.O.std, whole.dual.stats.O.std)


def test_loading_refuses_mismatched_files(tmp_path):
    module = models.build_module("mani", CFG)
    state = {f"mani.{k}": v for k, v in module.state_dict().items()}
    meta = {"config": CFG.to_json(), "module": "mani"}
    missing = tmp_path / "missing.safetensors"
    save_tensor_file(missing, {k: v for k, v in state.items() if "decoder" not in k}, meta)
    with pytest.raises(RuntimeError, match="decoder"):
        load_module(missing)
    foreign = tmp_path / "foreign.safetensors"
    save_tensor_file(foreign, state | {"dual.slot_embed": torch.zeros(5, 32)}, meta)
    with pytest.raises(ValueError, match="outside"):
        load_module(foreign)
    no_config = tmp_path / "no_config.safetensors"
    save_tensor_file(no_config, state, {"module": "mani"})
    with pytest.raises(ValueError, match="'config'"):
        load_module(no_config)
    other_config = tmp_path / "other.safetensors"
    save_tensor_file(other_config, state, {"config": ModelConfig.small().to_json(), "module": "mani"})
    with pytest.raises(RuntimeError, match="size mismatch"):
        load_module(other_config)


def test_writes_are_atomic(tmp_path):
    path = tmp_path / "w.safetensors"
    save_tensor_file(path, {"a": torch.ones(2)}, {"config": json.dumps({})})
    with pytest.raises(Exception):
        save_tensor_file(path, {"a": torch.zeros(3)}, {"config": 5})  # fails inside the writer
    with safe_open(str(path), framework="pt") as f:
        assert torch.equal(f.get_tensor("a"), torch.ones(2))
    assert [p.name for p in tmp_path.iterdir()] == ["w.safetensors"]


def test_files_are_byte_for_byte_deterministic_and_readable(tmp_path):
    module = randomize_(models.build_module("contact", CFG), torch.Generator().manual_seed(3))
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    save_module(module, CFG, "contact", a)
    save_module(module, CFG, "contact", b)
    assert a.read_bytes() == b.read_bytes()
    header_len = int.from_bytes(a.read_bytes()[:8], "little")
    assert header_len % 8 == 0
    with safe_open(str(a), framework="pt") as f:
        assert torch.equal(f.get_tensor("contact.decoder.mlp.layers.2.bias"), module.decoder.mlp.layers[2].bias)


def test_float16_files_round_and_refuse_overflow(tmp_path):
    path = tmp_path / "h.safetensors"
    save_tensor_file(path, {"a": torch.tensor([1.0, 1e-3, -3.3])}, {"config": "{}"}, "F16")
    with safe_open(str(path), framework="pt") as f:
        a = f.get_tensor("a")
    assert a.dtype == torch.float16
    assert torch.equal(a, torch.tensor([1.0, 1e-3, -3.3]).half())
    with pytest.raises(ValueError, match="outside the F16 range"):
        save_tensor_file(path, {"a": torch.tensor([7e4])}, {"config": "{}"}, "F16")
    with pytest.raises(ValueError, match="unsupported dtype"):
        save_tensor_file(path, {"a": torch.ones(1)}, {"config": "{}"}, "BF16")
