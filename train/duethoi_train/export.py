"""Weight files the engine loads (docs/formats.md, "Weight files"; docs/models.md, "Weight files"):
float32 (or float16) safetensors with the model config JSON under the metadata key ``config`` and the module's
name under ``module``. Tensor names are always full names: ``{module}.{state_dict name}`` for a
file holding one module (``dual.blocks.0.ada_ln.weight``), the ``DuetHOI`` state_dict for the whole
model (``duethoi``), which is the union of its modules' files. Files are written atomically (a
temporary file renamed over the target).
"""
from __future__ import annotations

import json
import os
import struct
import tempfile
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from torch import nn

from .config import ModelConfig
from .models import DuetHOI, build_module

#: Metadata key of the model config (``duethoi::weights::CONFIG_KEY``).
CONFIG_KEY = "config"
#: Metadata key naming which module a file holds (``duethoi`` for the whole model).
MODULE_KEY = "module"
#: The module name of a whole-model file (names prefixed ``contact.``, ``art.``, …).
WHOLE_MODEL = "duethoi"
#: Stored float types: safetensors dtype name → little-endian numpy type.
DTYPES = {"F32": "<f4", "F16": "<f2"}


def safetensors_bytes(tensors: dict[str, torch.Tensor], metadata: dict[str, str], dtype: str = "F32") -> bytes:
    """A safetensors file of ``tensors`` as little-endian ``dtype`` (``F32`` or ``F16``, rounded to
    nearest) with string ``metadata``, laid out deterministically (tensors in name order, header
    keys sorted), so equal contents give equal bytes. ``F16`` refuses a finite value beyond its
    range (±65504) rather than store an infinity."""
    if dtype not in DTYPES:
        raise ValueError(f"unsupported dtype {dtype!r}; known: {', '.join(DTYPES)}")
    for key, value in metadata.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f"safetensors metadata must map strings to strings, got {key!r}: {value!r}")
    header: dict = {"__metadata__": dict(sorted(metadata.items()))}
    blobs, offset = [], 0
    for name in sorted(tensors):
        values = tensors[name].detach().to(torch.float32).cpu().contiguous().numpy()
        with np.errstate(over="ignore"):
            stored = values.astype(DTYPES[dtype])
        overflow = np.isinf(stored) & np.isfinite(values)
        if overflow.any():
            raise ValueError(f"tensor {name!r}: {values[overflow][0]} is outside the {dtype} range; store as F32")
        data = stored.tobytes()
        header[name] = {"dtype": dtype, "shape": list(tensors[name].shape), "data_offsets": [offset, offset + len(data)]}
        blobs.append(data)
        offset += len(data)
    text = json.dumps(header, sort_keys=True, separators=(",", ":"), ensure_ascii=False).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + b"".join(blobs)


def save_tensor_file(
    path: str | Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str], dtype: str = "F32"
) -> None:
    """Writes ``tensors`` (as ``dtype``) with string ``metadata`` to ``path`` atomically
    (:func:`safetensors_bytes`)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    content = safetensors_bytes(tensors, metadata, dtype)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(content)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def load_tensor_file(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Every tensor of a safetensors file (as stored) and its metadata."""
    with safe_open(str(path), framework="pt") as f:
        return {k: f.get_tensor(k) for k in f.keys()}, dict(f.metadata() or {})


def save_module(module: nn.Module, config: ModelConfig, name: str, path: str | Path, dtype: str = "F32") -> None:
    """Writes ``module``'s state_dict (parameters and buffers, as ``dtype``) with ``config`` and
    the module ``name`` (``pointnet2``, ``contact``, …, or ``duethoi`` for a :class:`DuetHOI`,
    whose names carry their module prefixes already); a single module's names get the prefix
    ``{name}.``."""
    prefix = "" if name == WHOLE_MODEL else f"{name}."
    tensors = {prefix + k: v for k, v in module.state_dict().items()}
    save_tensor_file(path, tensors, {CONFIG_KEY: config.to_json(), MODULE_KEY: name}, dtype)


def load_module(path: str | Path) -> tuple[nn.Module, ModelConfig]:
    """Builds the module a weight file names from its config and loads its tensors (strict:
    every name and shape must match, else ``RuntimeError`` listing them). Returns the module
    (float32) and the config."""
    tensors, meta = load_tensor_file(path)
    for key in (CONFIG_KEY, MODULE_KEY):
        if key not in meta:
            raise ValueError(f"{path}: the safetensors metadata has no {key!r} entry")
    config = ModelConfig.from_json(meta[CONFIG_KEY])
    name = meta[MODULE_KEY]
    if name == WHOLE_MODEL:
        module, state = DuetHOI(config), tensors
    else:
        module, prefix = build_module(name, config), f"{name}."
        outside = sorted(k for k in tensors if not k.startswith(prefix))
        if outside:
            raise ValueError(f"{path}: a `{name}` file holds tensors outside `{prefix}*`: {outside}")
        state = {k[len(prefix):]: v for k, v in tensors.items()}
    module.load_state_dict({k: v.to(torch.float32) for k, v in state.items()}, strict=True)
    return module, config


def metadata_json(meta: dict) -> dict[str, str]:
    """A fixture's description as the ``config`` metadata entry (so the engine's loader opens it)."""
    return {CONFIG_KEY: json.dumps(meta, separators=(",", ":"))}
