"""The engine-semantics ops against plain reference computations and known answers."""
import math

import pytest
import torch

from duethoi_train import ops

AXES = (ops.SLOT, ops.TEMPORAL, ops.FULL)


def naive_attention(q, k, v, heads, axis, mask):
    """Loop-by-loop attention over explicit token lists, skipping masked keys."""
    b, n, s, d = q.shape
    hd = d // heads
    out = torch.zeros_like(q)
    if axis == ops.SLOT:
        seqs = [[(bi, i, a) for a in range(s)] for bi in range(b) for i in range(n)]
    elif axis == ops.TEMPORAL:
        seqs = [[(bi, i, a) for i in range(n)] for bi in range(b) for a in range(s)]
    else:
        seqs = [[(bi, i, a) for i in range(n) for a in range(s)] for bi in range(b)]
    for seq in seqs:
        keys = [tok for tok in seq if mask is None or mask[tok] != 0]
        for tok in seq:
            for h in range(heads):
                sl = slice(h * hd, (h + 1) * hd)
                if not keys:
                    continue
                scores = torch.stack([q[tok][sl] @ k[key][sl] for key in keys]) / math.sqrt(hd)
                w = torch.softmax(scores, dim=0)
                out[tok][sl] = sum(wi * v[key][sl] for wi, key in zip(w, keys))
    return out


@pytest.mark.parametrize("axis", AXES)
def test_grid_attention_matches_the_naive_loop_with_masks(axis):
    g = torch.Generator().manual_seed(1)
    q, k, v = (torch.randn(2, 3, 4, 8, generator=g, dtype=torch.float64) for _ in range(3))
    mask = (torch.rand(2, 3, 4, generator=g) > 0.4).double()
    mask[1, :, 2] = 0  # a slot masked in every frame: its temporal sequence has no keys
    mask[0, 1, :] = 0  # a frame with every slot masked: its slot sequence has no keys
    got = ops.grid_attention(q, k, v, 2, axis, mask)
    torch.testing.assert_close(got, naive_attention(q, k, v, 2, axis, mask), rtol=1e-12, atol=1e-12)
    unmasked = ops.grid_attention(q, k, v, 2, axis)
    torch.testing.assert_close(unmasked, naive_attention(q, k, v, 2, axis, None), rtol=1e-12, atol=1e-12)


def test_fully_masked_queries_get_zeros_and_masked_nan_does_not_leak():
    g = torch.Generator().manual_seed(2)
    q, k, v = (torch.randn(1, 4, 5, 8, generator=g) for _ in range(3))
    mask = torch.ones(1, 4, 5)
    mask[0, :, 0] = 0
    k_nan, v_nan = k.clone(), v.clone()
    k_nan[0, :, 0] = float("nan")
    v_nan[0, :, 0] = float("nan")
    temporal = ops.grid_attention(q, k_nan, v_nan, 2, ops.TEMPORAL, mask)
    assert torch.equal(temporal[0, :, 0], torch.zeros(4, 8)), "slot 0 has no valid temporal keys"
    for axis in AXES:
        with_nan = ops.grid_attention(q, k_nan, v_nan, 2, axis, mask)
        clean = ops.grid_attention(q, k, v, 2, axis, mask)
        assert torch.isfinite(with_nan).all(), axis
        torch.testing.assert_close(with_nan, clean)


def test_sinusoidal_embedding_layout_and_values():
    pos = torch.tensor([0.0, 1.0, 37.0, 999.0])
    emb = ops.sinusoidal_embedding(pos, 6, 10_000.0)
    f = torch.tensor([10_000.0 ** (-j / 3) for j in range(3)], dtype=torch.float64)
    want = torch.cat([torch.cos(pos.double()[:, None] * f), torch.sin(pos.double()[:, None] * f)], dim=1)
    torch.testing.assert_close(emb.double(), want, rtol=0, atol=2e-4)  # float32 arguments up to 999 rad
    assert torch.equal(emb[0], torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0]))
    odd = ops.sinusoidal_embedding(pos, 7)
    assert torch.equal(odd[:, :6], emb) and torch.equal(odd[:, 6], torch.zeros(4))
    with pytest.raises(ValueError):
        ops.sinusoidal_embedding(pos[None], 6)


def test_sinusoidal_arguments_are_rounded_to_float32_whatever_the_dtype():
    pos = torch.tensor([999.0, 371.0])
    e32 = ops.sinusoidal_embedding(pos, 32)
    e64 = ops.sinusoidal_embedding(pos.double(), 32)
    assert e64.dtype == torch.float64
    torch.testing.assert_close(e64.float(), e32, rtol=0, atol=2e-7)


def test_linear_stack_activation_placement():
    torch.manual_seed(0)
    x = torch.randn(3, 4)
    inner = ops.LinearStack([4, 5, 2])
    l0, l1 = inner.layers
    torch.testing.assert_close(inner(x), l1(torch.nn.functional.gelu(l0(x))))
    after = ops.LinearStack([4, 5, 2], act_after_last=True)
    a0, a1 = after.layers
    torch.testing.assert_close(after(x), torch.nn.functional.gelu(a1(torch.nn.functional.gelu(a0(x)))))
    assert [n for n, _ in inner.named_parameters()] == ["layers.0.weight", "layers.0.bias", "layers.1.weight", "layers.1.bias"]


def test_dual_block_is_the_identity_at_init_and_not_after_training_starts():
    torch.manual_seed(0)
    block = ops.DualBlock(16, 2, 4)
    x, c = torch.randn(2, 3, 5, 16), torch.randn(2, 3, 16)
    mask = torch.ones(2, 3, 5)
    mask[1, :, 0] = 0
    assert torch.equal(block(x, c, mask), x)
    with torch.no_grad():
        block.ada_ln.bias.normal_()
    assert not torch.allclose(block(x, c, mask), x)


def test_dual_block_matches_its_equation():
    torch.manual_seed(3)
    block = ops.DualBlock(8, 2, 2)
    with torch.no_grad():
        block.ada_ln.weight.normal_()
        block.ada_ln.bias.normal_()
    x, c = torch.randn(1, 2, 3, 8), torch.randn(1, 2, 8)
    m = block.ada_ln(torch.nn.functional.silu(c))[:, :, None, :].chunk(9, dim=-1)
    ln = lambda t: torch.nn.functional.layer_norm(t, (8,), eps=1e-6)
    h = ln(x) * (1 + m[1]) + m[0]
    y = x + m[2] * block.slot_attn(h)
    h = ln(y) * (1 + m[4]) + m[3]
    y = y + m[5] * block.temporal_attn(h)
    h = ln(y) * (1 + m[7]) + m[6]
    y = y + m[8] * block.mlp.fc2(torch.nn.functional.gelu(block.mlp.fc1(h)))
    torch.testing.assert_close(block(x, c), y)


def test_slot_attention_stays_within_a_frame_and_flattened_does_not():
    torch.manual_seed(4)
    x = torch.randn(1, 3, 5, 8)
    other = x.clone()
    other[0, 2] += 1.0  # change frame 2 only
    slot = ops.SelfAttention(8, 2, ops.SLOT)
    assert torch.equal(slot(x)[0, :2], slot(other)[0, :2])
    flat = ops.DualBlock(8, 2, 2, flattened=True)
    assert flat.slot_attn.axis == ops.FULL and flat.temporal_attn.axis == ops.FULL
    full = ops.SelfAttention(8, 2, ops.FULL)
    assert not torch.allclose(full(x)[0, :2], full(other)[0, :2])


def test_farthest_point_sampling_known_answers():
    line = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0], [10.0, 0, 0]]])
    assert ops.farthest_point_sample(line, 3).tolist() == [[0, 3, 2]]
    ties = torch.tensor([[[0.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0], [0.0, 0.5, 0]]])
    assert ops.farthest_point_sample(ties, 2).tolist() == [[0, 1]], "ties go to the lowest index"
    assert ops.farthest_point_sample(ties, 4)[0].sort().values.tolist() == [0, 1, 2, 3]
    with pytest.raises(ValueError):
        ops.farthest_point_sample(ties, 5)


def test_ball_query_is_inclusive_in_index_order_padded_or_minus_one():
    pts = torch.tensor([[[2.0, 0, 0], [0.5, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [0.25, 0, 0]]])
    centres = torch.tensor([[[0.0, 0, 0], [10.0, 0, 0], [2.0, 0, 0]]])
    idx = ops.ball_query(pts, centres, 1.0, 6)
    assert idx.tolist() == [[[1, 2, 3, 4, 1, 1], [-1] * 6, [0, 3, 0, 0, 0, 0]]]
    assert ops.ball_query(pts, centres, 1.0, 2).tolist() == [[[1, 2], [-1, -1], [0, 3]]]


def test_gather_rows_gives_zeros_for_outside_indices_and_max_pool():
    x = torch.arange(12.0).reshape(1, 4, 3)
    idx = torch.tensor([[[3, -1], [0, 4]]])
    got = ops.gather_rows(x, idx)
    assert got.shape == (1, 2, 2, 3)
    assert got.tolist() == [[[[9, 10, 11], [0, 0, 0]], [[0, 1, 2], [0, 0, 0]]]]
    assert ops.max_pool(got).tolist() == [[[9, 10, 11], [0, 1, 2]]]


def test_modulate_and_gated_residual_broadcast_per_frame():
    x = torch.ones(2, 3, 4, 5)
    shift, scale, gate = torch.randn(2, 3, 5), torch.randn(2, 3, 5), torch.randn(2, 3, 5)
    torch.testing.assert_close(ops.modulate(x, shift, scale), x * (1 + scale[:, :, None]) + shift[:, :, None])
    torch.testing.assert_close(ops.gated_residual(x, gate, x), x + gate[:, :, None] * x)
    g = torch.randn(2, 5)
    torch.testing.assert_close(ops.modulate(x, g, g), x * (1 + g[:, None, None]) + g[:, None, None])
