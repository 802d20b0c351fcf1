"""The engine's counter-based RNG (src/rng.rs) in numpy: Philox4x32-10 keyed by a 64-bit seed, with
the counter ``(index lo, index hi, stream lo, stream hi)``, so Python draws the very numbers the
engine draws (initial noise on stream ``2^64 − 1``, step ``i``'s noise on stream ``i``).
"""
from __future__ import annotations

import ctypes
import ctypes.util

import numpy as np
import torch

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_LO = np.uint64(0xFFFFFFFF)
_32 = np.uint64(32)

#: The stream of the diffusion sampler's initial noise x_T.
INITIAL_NOISE_STREAM = 2**64 - 1
#: The stream of ContactVAE's inference latent z_C.
CONTACT_STREAM = 2**64 - 2
#: The stream of ArtPlanner's stochastic prior sample.
ART_STREAM = 2**64 - 3

_INV_2_24 = np.float32(1.0 / 16_777_216.0)
_TAU = np.float32(2.0 * np.pi)


def _libm_f32(name: str):
    """The C library's float32 ``name`` (``logf``, ``cosf``) as a numpy ufunc: the functions the
    engine's CPU backend calls for ``f32::ln`` and ``f32::cos``, so the noise agrees bit for bit."""
    path = ctypes.util.find_library("m")
    if path is None:
        raise OSError("the C math library (libm) was not found; the engine's noise needs its logf and cosf")
    fn = getattr(ctypes.CDLL(path), name)
    fn.restype, fn.argtypes = ctypes.c_float, [ctypes.c_float]
    ufunc = np.frompyfunc(fn, 1, 1)
    return lambda x: np.asarray(ufunc(np.asarray(x, dtype=np.float32)), dtype=np.float32)


_logf = _libm_f32("logf")
_cosf = _libm_f32("cosf")


def philox4x32_10(counter, key) -> np.ndarray:
    """Philox4x32 with 10 rounds. ``counter: [..., 4]`` and ``key: [..., 2]`` (uint32, broadcast
    against each other) → ``[..., 4]`` uint32."""
    counter = np.asarray(counter, dtype=np.uint64)
    key = np.asarray(key, dtype=np.uint64)
    c0, c1, c2, c3 = (counter[..., i] for i in range(4))
    k0, k1 = key[..., 0], key[..., 1]
    for rnd in range(10):
        if rnd:
            k0 = (k0 + _W0) & _LO
            k1 = (k1 + _W1) & _LO
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0, c1, c2, c3 = (p1 >> _32) ^ c1 ^ k0, p1 & _LO, (p0 >> _32) ^ c3 ^ k1, p0 & _LO
    return np.stack(np.broadcast_arrays(c0, c1, c2, c3), axis=-1).astype(np.uint32)


def _draw(seed: int, stream: int, index: np.ndarray) -> np.ndarray:
    index = np.asarray(index, dtype=np.uint64)
    for name, v in (("seed", seed), ("stream", stream)):
        if not 0 <= v < 2**64:
            raise ValueError(f"{name} {v} is not a 64-bit unsigned integer")
    counter = np.stack(
        np.broadcast_arrays(
            index & _LO, index >> _32, np.uint64(stream & 0xFFFFFFFF), np.uint64(stream >> 32)
        ),
        axis=-1,
    )
    key = np.array([seed & 0xFFFFFFFF, seed >> 32], dtype=np.uint64)
    return philox4x32_10(counter, key)


def uniform(seed: int, stream: int, index) -> np.ndarray:
    """Uniform samples in ``[0, 1)`` with 24 random bits: element ``index`` (int array) of
    ``stream`` under ``seed``, float32."""
    r = _draw(seed, stream, index)
    return (r[..., 0] >> np.uint32(8)).astype(np.float32) * _INV_2_24


def normal(seed: int, stream: int, index) -> np.ndarray:
    """Standard normal samples, float32: Box–Muller on the first two Philox outputs,
    ``u1 = ((r0 >> 8) + 1)/2^24``, ``u2 = (r1 >> 8)/2^24``, ``z = sqrt(−2 ln u1)·cos(2π u2)``, each
    operation in float32 as the engine's CPU backend computes it (ln and cos through the C
    library's ``logf`` and ``cosf``), so the values agree bit for bit."""
    r = _draw(seed, stream, index)
    u1 = ((r[..., 0] >> np.uint32(8)) + np.uint32(1)).astype(np.float32) * _INV_2_24
    u2 = (r[..., 1] >> np.uint32(8)).astype(np.float32) * _INV_2_24
    radius = np.sqrt(np.float32(-2.0) * _logf(u1))
    return (radius * _cosf(_TAU * u2)).astype(np.float32)


def randn(shape, seed: int, stream: int) -> torch.Tensor:
    """``randn(shape, seed, stream)`` of the engine: element ``i`` (row-major) is
    ``normal(seed, stream, i)``; a float32 tensor."""
    count = int(np.prod(shape, dtype=np.int64))
    return torch.from_numpy(normal(seed, stream, np.arange(count, dtype=np.uint64)).reshape(shape))
