"""Philox4x32-10 and the engine's normal samples, bit for bit."""
import numpy as np
import pytest

from duethoi_train import rng


def test_philox_known_answers():
    """Random123's kat_vectors, as in src/rng.rs."""
    cases = [
        ([0, 0, 0, 0], [0, 0], [0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8]),
        ([0xFFFFFFFF] * 4, [0xFFFFFFFF] * 2, [0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD]),
        ([0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344], [0xA4093822, 0x299F31D0],
         [0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1]),
    ]
    for counter, key, want in cases:
        assert rng.philox4x32_10(counter, key).tolist() == want


#: (seed, stream, index, bits of the engine's rng::normal, bits of rng::uniform), printed by the
#: engine (src/rng.rs) itself. The last four are values where a float64-then-round Box–Muller differs
#: from the engine's float32 one.
ENGINE_VALUES = [
    (0, 0, 0, 0x3F7DBB34, 0x3ECC4FD0),
    (7, 3, 11, 0x3DA79D34, 0x3F61024D),
    (42, 2**64 - 1, 0, 0x3E227EE2, 0x3F260D81),
    (42, 2**64 - 1, 1, 0xBE123283, 0x3F71DCFE),
    (42, 2**64 - 1, 95, 0x3F400130, 0x3F31C5F2),
    (1 << 40 | 5, 2, (1 << 33) + 9, 0x3F6A5694, 0x3E3658D4),
    (123456789, 0, 1000, 0xBEECA9A6, 0x3F0CEEAF),
    (99, 5, 50, 0xBF3C7604, None),
    (99, 5, 60, 0x3F49D1CD, None),
    (99, 5, 74, 0x3BBAB4E1, None),
    (99, 5, 132, 0xBDCF912A, None),
]


@pytest.mark.parametrize("seed,stream,index,normal_bits,uniform_bits", ENGINE_VALUES)
def test_normal_and_uniform_match_the_engine_bit_for_bit(seed, stream, index, normal_bits, uniform_bits):
    z = rng.normal(seed, stream, np.array([index], dtype=np.uint64))
    assert z.dtype == np.float32
    assert int(z.view(np.uint32)[0]) == normal_bits
    if uniform_bits is not None:
        u = rng.uniform(seed, stream, np.array([index], dtype=np.uint64))
        assert int(u.view(np.uint32)[0]) == uniform_bits


def test_randn_is_row_major_elements_of_one_stream():
    t = rng.randn((3, 4), 9, 2)
    flat = rng.normal(9, 2, np.arange(12, dtype=np.uint64))
    assert t.shape == (3, 4) and np.array_equal(t.numpy().ravel(), flat)
    assert not np.array_equal(rng.randn((12,), 9, 3).numpy(), flat), "streams differ"
    assert not np.array_equal(rng.randn((12,), 10, 2).numpy(), flat), "seeds differ"


def test_normal_moments():
    z = rng.normal(7, 3, np.arange(100_000, dtype=np.uint64)).astype(np.float64)
    # Standard errors at n = 1e5: mean 0.0032, variance 0.0045; bounds are about 5 of them.
    assert abs(z.mean()) < 0.016 and abs(z.var() - 1) < 0.023 and np.isfinite(z).all()


def test_out_of_range_seed_or_stream_is_refused():
    with pytest.raises(ValueError):
        rng.normal(-1, 0, np.arange(2, dtype=np.uint64))
    with pytest.raises(ValueError):
        rng.normal(0, 2**64, np.arange(2, dtype=np.uint64))
