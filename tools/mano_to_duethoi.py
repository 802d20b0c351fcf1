#!/usr/bin/env python3
"""Convert a MANO model pickle (``MANO_RIGHT.pkl`` or ``MANO_LEFT.pkl``) into the duethoi hand format.

The output is a ``duethoi.hand/1`` safetensors file (``docs/formats.md``) that ``HandModel::load``
reads. Only numpy is needed:

- MANO's pickles were written by Python 2 with chumpy ``Ch`` arrays and a ``scipy.sparse``
  ``csc_matrix`` joint regressor. A restricted unpickler maps those classes to small stand-ins that
  keep the pickled state, so neither chumpy nor scipy is imported, and it refuses every other class
  or function a pickle could name (a pickle can otherwise run arbitrary code).
- The safetensors file is written by hand: an 8-byte little-endian header length, the JSON header
  (tensor dtypes, shapes and byte ranges, plus the config under ``__metadata__``), then the raw
  little-endian data. Floats are stored as F32, indices as I64.

The rig keeps MANO's frame and units (metres). The engine drives it by ``T``, the world position of
the wrist joint 0 (config ``"translation": "wrist_joint"``); for MANO data ``T = transl + J0(beta)``.

Left hands: the engine processes left hands by mirroring the right rig (DESIGN.md section 3), so
converting ``MANO_RIGHT.pkl`` is all it needs. A converted ``MANO_LEFT.pkl`` is stored as it is with
``"side": "left"``; ``HandModel::load`` mirrors it into the canonical right rig. MANO_LEFT.pkl's x
shape directions carry the right hand's sign (smplx issue #48); ``--fix-left-shapedirs`` negates
``shapedirs[:, 0, :]`` so that a shape coefficient shapes the left hand as the mirror of the right.

Usage: ``python tools/mano_to_duethoi.py MANO_RIGHT.pkl mano_right.safetensors``
"""

import argparse
import json
import os
import pickle
import sys
from pathlib import Path

import numpy as np

FORMAT = "duethoi.hand/1"
TRANSLATION = "wrist_joint"
NUM_JOINTS = 16
NUM_BETAS = 10
NUM_POSE_FEATURES = 9 * (NUM_JOINTS - 1)
PCA_DIM = 3 * (NUM_JOINTS - 1)
MANO_PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
# MANO's fingertip vertices in the engine's order index, middle, pinky, ring, thumb (the ids smplx
# uses for MANO: thumb 744, index 320, middle 443, ring 554, pinky 671).
MANO_TIP_VERTEX_IDS = [320, 443, 671, 554, 744]
# How far a vertex's skin weights may sum from 1 (the engine's check; f32 rounding is ~1e-7).
WEIGHT_SUM_TOLERANCE = 1e-4


class ConversionError(Exception):
    """The input is not a MANO model this converter can read; the message says what is wrong."""


class ChStandIn:
    """Stands in for ``chumpy.ch.Ch``: keeps the pickled state, whose ``x`` is the array."""

    def __setstate__(self, state):
        self.state = state

    def to_array(self, key):
        value = self.state.get("x") if isinstance(self.state, dict) else None
        if value is None:
            raise ConversionError(f"`{key}` is a chumpy Ch without a stored value `x`")
        return np.asarray(value)


class SparseStandIn:
    """Stands in for ``scipy.sparse`` compressed matrices: keeps ``data``, ``indices``, ``indptr``
    and the shape, and densifies them. ``compressed_axis`` is 1 for CSC (columns), 0 for CSR."""

    compressed_axis = 1

    def __setstate__(self, state):
        self.state = state

    def to_array(self, key):
        s = self.state
        shape = s.get("_shape", s.get("shape"))
        if shape is None or not all(k in s for k in ("data", "indices", "indptr")):
            raise ConversionError(f"`{key}` is a sparse matrix without data, indices, indptr and shape")
        data, indices, indptr = (np.asarray(s[k]) for k in ("data", "indices", "indptr"))
        dense = np.zeros(tuple(int(n) for n in shape), dtype=np.float64)
        outer = dense.shape[self.compressed_axis]
        if len(indptr) != outer + 1:
            raise ConversionError(f"`{key}`: indptr has {len(indptr)} entries for {outer} compressed lines")
        for line in range(outer):
            lo, hi = int(indptr[line]), int(indptr[line + 1])
            if self.compressed_axis == 1:
                dense[indices[lo:hi], line] = data[lo:hi]
            else:
                dense[line, indices[lo:hi]] = data[lo:hi]
        return dense


class CsrStandIn(SparseStandIn):
    compressed_axis = 0


# Globals a MANO pickle needs besides chumpy and scipy.sparse: numpy's array reconstruction and
# Python's object construction (Python 2 names `copy_reg`, `__builtin__` too), and `_codecs.encode`,
# which Python 3 protocol-2 pickles use for bytes (a model re-saved by Python 3).
_BUILTINS = {"object", "set", "frozenset", "list", "dict", "tuple", "slice", "complex", "bytearray"}
_ALLOWED = (
    {(m, n) for m in ("builtins", "__builtin__") for n in _BUILTINS}
    | {(m, n) for m in ("copyreg", "copy_reg") for n in ("_reconstructor", "__newobj__")}
    | {("numpy", n) for n in ("ndarray", "dtype")}
    | {("_codecs", "encode")}
    | {
        (f"numpy.{core}.{sub}", n)
        for core in ("core", "_core")
        for sub in ("multiarray", "numeric")
        for n in ("_reconstruct", "scalar", "_frombuffer")
    }
)


class ManoUnpickler(pickle.Unpickler):
    """Unpickles a MANO model with chumpy and scipy.sparse replaced by stand-ins, refusing any
    other class or function."""

    def find_class(self, module, name):
        if module == "chumpy" or module.startswith("chumpy."):
            if name == "Ch":
                return ChStandIn
            raise ConversionError(
                f"the pickle holds a chumpy `{module}.{name}` (an expression, not a stored array); "
                "only plain chumpy.ch.Ch values can be converted without chumpy"
            )
        if module.startswith("scipy.sparse"):
            if name in ("csc_matrix", "csc_array"):
                return SparseStandIn
            if name in ("csr_matrix", "csr_array"):
                return CsrStandIn
            raise ConversionError(f"the pickle holds a sparse `{module}.{name}`; only CSC and CSR are supported")
        if (module, name) not in _ALLOWED:
            raise ConversionError(f"refusing to unpickle `{module}.{name}`: a MANO model does not hold it")
        if module.startswith("numpy.core") and hasattr(np, "_core"):
            # numpy 2 moved numpy.core to numpy._core; the old path still works but warns.
            module = "numpy._core" + module[len("numpy.core"):]
        return super().find_class(module, name)


def load_mano(path):
    """The MANO model at `path` as a dict of numpy arrays and stand-ins."""
    try:
        with open(path, "rb") as f:
            model = ManoUnpickler(f, encoding="latin1").load()
    except OSError as e:
        raise ConversionError(f"{path}: cannot read: {e}") from e
    except ConversionError as e:
        raise ConversionError(f"{path}: {e}") from e
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError) as e:
        raise ConversionError(f"{path}: not a readable MANO pickle: {e}") from e
    if not isinstance(model, dict):
        raise ConversionError(f"{path}: the pickle holds a {type(model).__name__}, not a MANO model dict")
    return model


def as_array(model, key, shape=None, required=True):
    """`model[key]` as a dense numpy array, checked against `shape` (None entries: any size)."""
    if key not in model:
        if required:
            raise ConversionError(f"the model has no `{key}` (keys: {', '.join(sorted(map(str, model)))})")
        return None
    value = model[key]
    if isinstance(value, (ChStandIn, SparseStandIn)):
        value = value.to_array(key)
    value = np.asarray(value)
    if value.dtype == object:
        raise ConversionError(f"`{key}` is not a numeric array")
    if shape is not None and (
        value.ndim != len(shape) or any(want is not None and got != want for got, want in zip(value.shape, shape))
    ):
        shown = tuple("N" if n is None else n for n in shape)
        raise ConversionError(f"`{key}` has shape {value.shape}; expected {shown}")
    if np.issubdtype(value.dtype, np.floating) and not np.all(np.isfinite(value)):
        raise ConversionError(f"`{key}` has {int(np.sum(~np.isfinite(value)))} NaN/Inf values")
    return value


def parents_from_kintree(table):
    """MANO's `kintree_table` (2 × 16: parent ids over joint ids; the root's parent is -1 or the
    unsigned 2^32 - 1) as a list of parents, checked against MANO's tree."""
    if not np.array_equal(table[1], np.arange(NUM_JOINTS)):
        raise ConversionError(f"`kintree_table` lists joints {table[1].tolist()}, not 0..15 in order")
    parents = [int(p) for p in table[0]]
    parents[0] = -1 if parents[0] in (-1, 2**32 - 1) else parents[0]
    if parents != MANO_PARENTS:
        raise ConversionError(f"`kintree_table` gives parents {parents}; MANO's tree is {MANO_PARENTS}")
    return parents


def convert(model, side, name, source, tip_vertex_ids=MANO_TIP_VERTEX_IDS, fix_left_shapedirs=False):
    """The hand-format tensors (name -> numpy array, float32 or int64) and config of a MANO model."""
    if side not in ("left", "right"):
        raise ConversionError(f"side must be 'left' or 'right', not {side!r}")
    if fix_left_shapedirs and side != "left":
        raise ConversionError("--fix-left-shapedirs applies to a left model only")
    v_template = as_array(model, "v_template", (None, 3))
    v = v_template.shape[0]
    shapedirs = as_array(model, "shapedirs", (v, 3, None))
    if shapedirs.shape[2] < NUM_BETAS:
        raise ConversionError(f"`shapedirs` has {shapedirs.shape[2]} shape directions; the format needs {NUM_BETAS}")
    shapedirs = shapedirs[:, :, :NUM_BETAS].copy()
    if fix_left_shapedirs:
        shapedirs[:, 0, :] *= -1.0
    posedirs = as_array(model, "posedirs", (v, 3, NUM_POSE_FEATURES))
    j_regressor = as_array(model, "J_regressor", (NUM_JOINTS, v))
    weights = as_array(model, "weights", (v, NUM_JOINTS))
    faces = as_array(model, "f", (None, 3))
    parents = parents_from_kintree(as_array(model, "kintree_table", (2, NUM_JOINTS)))

    sums = weights.sum(axis=1)
    off = np.nonzero(np.abs(sums - 1.0) > WEIGHT_SUM_TOLERANCE)[0]
    if len(off):
        raise ConversionError(f"`weights` of {len(off)} vertices do not sum to 1 (vertex {off[0]}: {sums[off[0]]})")
    if not np.issubdtype(faces.dtype, np.integer) or faces.size == 0 or faces.min() < 0 or faces.max() >= v:
        raise ConversionError(f"`f` must hold at least one face of vertex indices in 0..{v}")
    tips = [int(t) for t in tip_vertex_ids]
    if len(tips) != 5 or min(tips) < 0 or max(tips) >= v:
        raise ConversionError(f"tip vertex ids {tips} must be 5 vertex indices in 0..{v} (index, middle, pinky, ring, thumb)")

    f32 = lambda a: np.ascontiguousarray(a, dtype="<f4")  # noqa: E731
    i64 = lambda a: np.ascontiguousarray(a, dtype="<i8")  # noqa: E731
    tensors = {
        "v_template": f32(v_template),
        "shapedirs": f32(shapedirs),
        "posedirs": f32(posedirs),
        "J_regressor": f32(j_regressor),
        "weights": f32(weights),
        "kintree_parents": i64(parents),
        "faces": i64(faces),
        "tip_vertex_ids": i64(tips),
    }
    components = as_array(model, "hands_components", (PCA_DIM, PCA_DIM), required=False)
    mean = as_array(model, "hands_mean", (PCA_DIM,), required=False)
    if (components is None) != (mean is None):
        raise ConversionError("the model has one of `hands_components` and `hands_mean` but not both")
    if components is not None:
        tensors["hands_components"] = f32(components)
        tensors["hands_mean"] = f32(mean)
    config = {"format": FORMAT, "side": side, "name": name, "source": source, "translation": TRANSLATION}
    return tensors, config


_DTYPES = {np.dtype("<f4"): "F32", np.dtype("<i8"): "I64"}


def safetensors_bytes(tensors, config):
    """A safetensors file: header length (u64 LE), JSON header padded with spaces to a multiple of
    8 bytes, then the tensors' raw little-endian bytes in name order."""
    header = {"__metadata__": {"config": json.dumps(config, sort_keys=True)}}
    chunks, offset = [], 0
    for name in sorted(tensors):
        array = tensors[name]
        raw = array.tobytes(order="C")
        header[name] = {"dtype": _DTYPES[array.dtype], "shape": list(array.shape), "data_offsets": [offset, offset + len(raw)]}
        chunks.append(raw)
        offset += len(raw)
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + b"".join(chunks)


def write_atomically(path, data):
    """Writes `data` to a temporary sibling of `path`, then renames it over `path`."""
    path = Path(path)
    temp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, path)
    except OSError as e:
        temp.unlink(missing_ok=True)
        raise ConversionError(f"{path}: cannot write: {e}") from e


def side_from_name(path):
    """'left' or 'right' from a MANO file name (MANO_LEFT.pkl, MANO_RIGHT.pkl), else None."""
    stem = Path(path).stem.upper()
    found = [side for side in ("left", "right") if side.upper() in stem]
    return found[0] if len(found) == 1 else None


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("input", help="MANO_RIGHT.pkl or MANO_LEFT.pkl")
    parser.add_argument("output", help="the hand-format .safetensors file to write")
    parser.add_argument("--side", choices=("left", "right"), help="default: from the input's file name")
    parser.add_argument("--name", help="the rig's name in the config (default: the input's file stem)")
    parser.add_argument(
        "--tip-vertex-ids",
        default=",".join(map(str, MANO_TIP_VERTEX_IDS)),
        help="fingertip vertices, index,middle,pinky,ring,thumb (default: MANO's %(default)s)",
    )
    parser.add_argument(
        "--fix-left-shapedirs",
        action="store_true",
        help="negate shapedirs[:, 0, :] of a left model (MANO_LEFT's x shape directions carry the right hand's sign)",
    )
    args = parser.parse_args(argv)
    try:
        side = args.side or side_from_name(args.input)
        if side is None:
            raise ConversionError(f"cannot tell the side from the name {Path(args.input).name!r}; pass --side")
        try:
            tips = [int(t) for t in args.tip_vertex_ids.split(",")]
        except ValueError as e:
            raise ConversionError(f"--tip-vertex-ids must be 5 comma-separated integers: {e}") from e
        name = args.name or Path(args.input).stem
        source = (
            f"converted by tools/mano_to_duethoi.py from {Path(args.input).name}; MANO model, "
            "licence https://mano.is.tue.mpg.de/license (do not redistribute)"
        )
        tensors, config = convert(load_mano(args.input), side, name, source, tips, args.fix_left_shapedirs)
        write_atomically(args.output, safetensors_bytes(tensors, config))
    except ConversionError as e:
        print(f"mano_to_duethoi: {e}", file=sys.stderr)
        return 2
    if side == "left" and not args.fix_left_shapedirs:
        print(
            "mano_to_duethoi: note: MANO_LEFT.pkl's shapedirs[:, 0, :] carry the right hand's sign; "
            "consider --fix-left-shapedirs, or convert MANO_RIGHT.pkl (the engine mirrors it for left hands)",
            file=sys.stderr,
        )
    v = tensors["v_template"].shape[0]
    print(f"wrote {args.output}: {side} hand {name!r}, {v} vertices, {tensors['faces'].shape[0]} faces")
    return 0


if __name__ == "__main__":
    sys.exit(main())
