"""RoPE: the relative-position property, the axis split, bad shapes."""

import pytest
import torch

from leapbot_lite.config import ConfigError
from leapbot_lite.mot.rope import (
    apply_rope,
    axis_split,
    rope_1d_angles,
    rope_3d_angles,
    rope_tables,
    semantic_positions,
)


def _dot(q, k, table_q, table_k):
    return (apply_rope(q, table_q) * apply_rope(k, table_k)).sum(-1)


def test_1d_dot_depends_only_on_offset():
    g = torch.Generator().manual_seed(0)
    d = 32
    q, k = torch.randn(1, d, generator=g), torch.randn(1, d, generator=g)
    pos = torch.arange(40)
    table = rope_tables(rope_1d_angles(pos, d))
    dots = {}
    for i, j in [(3, 1), (10, 8), (39, 37), (5, 9), (20, 24), (0, 0), (17, 17)]:
        dots[(i, j)] = _dot(q, k, table[:, i:i + 1], table[:, j:j + 1]).item()
    assert dots[(3, 1)] == pytest.approx(dots[(10, 8)], abs=1e-4)
    assert dots[(3, 1)] == pytest.approx(dots[(39, 37)], abs=1e-4)
    assert dots[(5, 9)] == pytest.approx(dots[(20, 24)], abs=1e-4)
    assert dots[(0, 0)] == pytest.approx(dots[(17, 17)], abs=1e-4)
    assert dots[(0, 0)] == pytest.approx((q * k).sum().item(), abs=1e-4)  # offset 0: no rotation
    assert abs(dots[(3, 1)] - dots[(5, 9)]) > 1e-3  # different offsets: different scores


def test_3d_dot_depends_only_on_offset_per_axis():
    g = torch.Generator().manual_seed(1)
    d = 32
    q, k = torch.randn(1, d, generator=g), torch.randn(1, d, generator=g)
    pi, pj = torch.tensor([[1, 2, 3]]), torch.tensor([[0, 5, 1]])
    base = _dot(q, k, rope_tables(rope_3d_angles(pi, d)), rope_tables(rope_3d_angles(pj, d)))
    for shift in ([2, 0, 0], [0, 3, 0], [0, 0, 7], [4, 1, 9]):
        s = torch.tensor([shift])
        moved = _dot(q, k, rope_tables(rope_3d_angles(pi + s, d)),
                     rope_tables(rope_3d_angles(pj + s, d)))
        assert moved.item() == pytest.approx(base.item(), abs=1e-4)
    # changing the offset along any single axis changes the score
    for axis in range(3):
        pk = pj.clone()
        pk[0, axis] += 1
        other = _dot(q, k, rope_tables(rope_3d_angles(pi, d)), rope_tables(rope_3d_angles(pk, d)))
        assert abs(other.item() - base.item()) > 1e-4


def test_rotation_preserves_norm_and_split_sums():
    for d in (6, 8, 16, 32, 64, 70):
        t, h, w = axis_split(d)
        assert t + h + w == d and t % 2 == h % 2 == w % 2 == 0 and min(t, h, w) > 0
    assert axis_split(64) == (24, 20, 20)
    x = torch.randn(2, 3, 5, 16)
    table = rope_tables(rope_3d_angles(semantic_positions(1, 1, 1, 5), 16))
    assert torch.allclose(apply_rope(x, table).norm(dim=-1), x.norm(dim=-1), atol=1e-5)


def test_views_never_share_positions():
    pos = semantic_positions(n_views=2, t=2, h=3, w=4)
    assert pos.shape == (2 * 2 * 3 * 4, 3)
    assert len({tuple(p) for p in pos.tolist()}) == pos.shape[0]
    fut = semantic_positions(2, 2, 3, 4, t_offset=2)
    assert fut[:, 0].min() == 2 and pos[:, 0].max() == 1


def test_bad_shapes():
    with pytest.raises(ConfigError, match="head_dim"):
        axis_split(7)
    with pytest.raises(ConfigError, match="pos"):
        rope_3d_angles(torch.zeros(4, 2), 16)
    with pytest.raises(ConfigError, match="rope table"):
        apply_rope(torch.randn(1, 5, 16), rope_tables(rope_1d_angles(torch.arange(4), 16)))
