"""Reader of the synthetic datasets written by ``duethoi synth`` (format ``duethoi.synth/1``,
documented in docs/synth.md): the JSON index plus safetensors shards, as numpy arrays per split.

    data = SynthDataset("data/synth")
    train = data.split("train")          # dict of stacked arrays + the index entries
    train["hand_wrist"].shape            # (S, N, 2, 3), hand 0 = left, 1 = right
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file

FORMAT = "duethoi.synth/1"
MODES = ("single_articulated", "single_rigid", "bimanual_articulated", "bimanual_rigid")
SPLITS = ("train", "val", "test")
# The generator draws each β component from N(0, 0.8²) clamped to this (docs/synth.md).
BETA_LIMIT = 2.0

# Tensor name -> (dtype, shape after the sequence axis; N = frames, M = points, D = text dim).
TENSORS = {
    "object_state": (np.float32, ("N", 10)),
    "hand_wrist": (np.float32, ("N", 2, 3)),
    "hand_pose": (np.float32, ("N", 2, 96)),
    "hand_joints": (np.float32, ("N", 2, 21, 3)),
    # Shape β per sequence and hand: drawn per hand (docs/synth.md), zeros for an absent hand.
    "hand_betas": (np.float32, (2, 10)),
    "points": (np.float32, ("M", 3)),
    "text_embedding": (np.float32, ("D",)),
    "hand_present": (np.uint8, (2,)),
    "hand_phase": (np.uint8, ("N", 2)),
    "point_parts": (np.uint8, ("M",)),
    "contact": (np.uint8, ("M",)),
    "mode": (np.uint8, ()),
}


class DatasetError(ValueError):
    """A dataset folder that is not a readable ``duethoi.synth/1`` dataset."""


class SynthDataset:
    def __init__(self, folder):
        self.folder = Path(folder)
        index_path = self.folder / "index.json"
        try:
            self.index = json.loads(index_path.read_text())
        except FileNotFoundError as e:
            raise DatasetError(f"{index_path}: no dataset index") from e
        except json.JSONDecodeError as e:
            raise DatasetError(f"{index_path}: not JSON: {e}") from e
        if self.index.get("format") != FORMAT:
            raise DatasetError(f"{index_path}: format is {self.index.get('format')!r}, expected {FORMAT!r}")
        self.frames = int(self.index["frames"])
        self.points = int(self.index["points"])
        self.text_dim = int(self.index["text_dim"])
        self.sequences = self.index["sequences"]

    def _shape(self, rows, spec):
        sizes = {"N": self.frames, "M": self.points, "D": self.text_dim}
        return (rows,) + tuple(sizes.get(d, d) for d in spec)

    def shard(self, i):
        """The tensors of shard ``i``, checked against the index."""
        entry = self.index["shards"][i]
        path = self.folder / entry["file"]
        try:
            tensors = load_file(str(path))
        except FileNotFoundError as e:
            raise DatasetError(f"{path}: missing shard") from e
        except Exception as e:  # safetensors raises its own error types for broken files
            raise DatasetError(f"{path}: not a safetensors file: {e}") from e
        for name, (dtype, spec) in TENSORS.items():
            if name not in tensors:
                raise DatasetError(f"{path}: missing tensor {name!r}")
            want = self._shape(entry["sequences"], spec)
            got = tensors[name]
            if got.dtype != dtype or got.shape != want:
                raise DatasetError(f"{path}: {name!r} is {got.dtype} {got.shape}, expected {np.dtype(dtype)} {want}")
        absent = tensors["hand_present"] == 0
        if np.any(tensors["hand_betas"][absent] != 0):
            raise DatasetError(f"{path}: 'hand_betas' of an absent hand is not zero")
        if np.any(np.abs(tensors["hand_betas"]) > BETA_LIMIT):
            raise DatasetError(f"{path}: 'hand_betas' outside the rig's range ±{BETA_LIMIT}")
        return tensors

    def split(self, name):
        """Every sequence of split ``name`` stacked: a dict of arrays plus ``"entries"``."""
        if name not in SPLITS:
            raise DatasetError(f"unknown split {name!r}; the splits are {', '.join(SPLITS)}")
        parts = {k: [] for k in TENSORS}
        entries = []
        for i, shard in enumerate(self.index["shards"]):
            rows = [e for e in self.sequences if e["shard"] == i and e["split"] == name]
            if not rows:
                continue
            tensors = self.shard(i)
            take = np.array([e["row"] for e in rows])
            for k in TENSORS:
                parts[k].append(tensors[k][take])
            entries.extend(rows)
        out = {
            k: (np.concatenate(v) if v else np.zeros(self._shape(0, TENSORS[k][1]), TENSORS[k][0]))
            for k, v in parts.items()
        }
        out["entries"] = entries
        return out
