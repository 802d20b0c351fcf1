"""The config JSON: round trips, the documented fields, strict reading."""
import json

import pytest

from duethoi_train.config import ModelConfig


@pytest.mark.parametrize("cfg", [ModelConfig.small(), ModelConfig.paper(), ModelConfig.tiny()])
def test_json_round_trip(cfg):
    assert ModelConfig.from_json(cfg.to_json()) == cfg


def test_small_and_paper_values():
    small, paper = ModelConfig.small().to_dict(), ModelConfig.paper().to_dict()
    assert small["pointnet"]["sa"][0] == {"centres": 256, "radius": 0.04, "k": 32, "widths": [64, 64, 128]}
    assert small["dual"] == {"dim": 128, "blocks": 4, "heads": 4, "mlp_ratio": 4, "flattened": False,
                             "slot_restricted_heads": False}
    assert (small["frames"], small["fps"], small["points"]) == (64, 20, 1024)
    assert (paper["frames"], paper["fps"], paper["points"]) == (150, 30, 1024)
    assert (paper["dual"]["dim"], paper["dual"]["blocks"], paper["dual"]["heads"]) == (512, 8, 8)
    assert small["ablation"] == {"no_contact": False, "no_art": False, "no_refine": False}


def test_strict_reading_names_the_field():
    good = ModelConfig.small().to_dict()
    unknown = json.loads(json.dumps(good))
    unknown["dual"]["depth"] = 3
    with pytest.raises(ValueError, match=r"config\.dual: unknown field\(s\) \['depth'\]"):
        ModelConfig.from_dict(unknown)
    missing = json.loads(json.dumps(good))
    del missing["refine"]["eta"]
    with pytest.raises(ValueError, match=r"config\.refine: missing field\(s\) \['eta'\]"):
        ModelConfig.from_dict(missing)
    wrong = json.loads(json.dumps(good))
    wrong["pointnet"]["sa"][1]["k"] = 3.5
    with pytest.raises(ValueError, match=r"config\.pointnet\.sa\[1\]\.k: expected an integer"):
        ModelConfig.from_dict(wrong)
    flag = json.loads(json.dumps(good))
    flag["dual"]["flattened"] = 1
    with pytest.raises(ValueError, match="expected true or false"):
        ModelConfig.from_dict(flag)


def test_integers_are_accepted_for_float_fields():
    d = ModelConfig.small().to_dict()
    d["refine"]["eta"] = 100
    assert ModelConfig.from_dict(d).refine.eta == 100.0
