"""Soft polyline distance, Eqs. (S20)–(S21)."""

import math

import pytest
import torch

from sketch2colab.models.energies import point_segment_distances, soft_polyline_distance


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_point_segment_distance_hand_computed():
    a, b = _t([[[0.0, 0.0]]]), _t([[[4.0, 0.0]]])
    points = _t([[[2.0, 3.0], [7.0, 4.0], [-3.0, -4.0], [1.0, 0.0]]])
    # perpendicular foot inside, beyond b (3-4-5 to b), before a (3-4-5 to a), on the segment
    assert torch.allclose(point_segment_distances(points, a, b)[..., 0], _t([[3.0, 5.0, 5.0, 0.0]]))


def test_degenerate_segment_is_distance_to_its_point_with_finite_gradient():
    a = _t([[[1.0, 1.0]]]).requires_grad_()
    x = _t([[[4.0, 5.0]]]).requires_grad_()
    d = point_segment_distances(x, a, a)
    assert d.item() == pytest.approx(5.0)
    d.sum().backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(x.grad).all()
    assert torch.allclose(x.grad, _t([[[0.6, 0.8]]]))


def test_single_segment_soft_distance_is_normalised_by_arc_length():
    # one segment of length 10 px, point 2 px away, s_2D = 50: d_s = (2/50) / (10/50) = 0.2
    vertices = _t([[[0.0, 0.0], [10.0, 0.0]]])
    dist = soft_polyline_distance(_t([[[5.0, 2.0]]]), vertices, torch.tensor([[True]]),
                                  _t([50.0]), tau=0.02)
    assert dist.item() == pytest.approx(0.2)


def test_two_segment_logsumexp_hand_computed():
    # L = 20; point at distances 2 and 6 -> d = 0.1, 0.3; dist = -τ log(e^{-5} + e^{-15})
    vertices = _t([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]])
    x = _t([[[4.0, 2.0]]])
    dist = soft_polyline_distance(x, vertices, torch.tensor([[True, True]]), _t([1.0]), 0.02)
    assert dist.item() == pytest.approx(-0.02 * math.log(math.exp(-5) + math.exp(-15)))


def test_soft_min_is_below_exact_and_converges_as_tau_goes_to_zero():
    gen = torch.Generator().manual_seed(0)
    vertices = torch.rand(3, 9, 2, generator=gen, dtype=torch.float64) * 100
    points = torch.rand(3, 20, 2, generator=gen, dtype=torch.float64) * 100
    mask = torch.ones(3, 8, dtype=torch.bool)
    scale = _t([100.0, 100.0, 100.0])
    length = (vertices[:, 1:] - vertices[:, :-1]).norm(dim=-1).sum(-1) / 100
    exact = point_segment_distances(points / 100, vertices[:, :-1] / 100, vertices[:, 1:] / 100)
    exact = exact.amin(-1) / length[:, None]
    gaps = []
    for tau in (0.02, 1e-3, 1e-5):
        soft = soft_polyline_distance(points, vertices, mask, scale, tau)
        assert (soft <= exact + 1e-12).all()
        assert (soft >= exact - tau * math.log(8) - 1e-12).all()
        gaps.append((exact - soft).abs().max().item())
    assert gaps[-1] < 1e-4 and gaps[0] > gaps[-1]


def test_breaks_and_padding_are_ignored():
    # two strokes (0,0)-(10,0) and (20,0)-(30,0); the break segment (10,0)-(20,0) is invalid
    vertices = _t([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [99.0, 99.0]]])
    mask = torch.tensor([[True, False, True, False]])
    x = _t([[[15.0, 0.0]]])  # on the gap: 5 px from both strokes, L = 20
    soft = soft_polyline_distance(x, vertices, mask, _t([1.0]), tau=1e-6)
    assert soft.item() == pytest.approx(5.0 / 20.0, abs=1e-4)


def test_empty_polyline_gives_zero_and_degenerate_only_stays_finite():
    vertices = _t([[[1.0, 1.0], [1.0, 1.0]], [[2.0, 2.0], [2.0, 2.0]]])
    mask = torch.tensor([[False], [True]])
    dist = soft_polyline_distance(_t([[[0.0, 0.0]], [[0.0, 0.0]]]), vertices, mask, _t([1.0, 1.0]),
                                  0.02)
    assert dist[0].item() == 0.0
    assert torch.isfinite(dist).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_in_point_and_vertices(dim):
    gen = torch.Generator().manual_seed(1)
    points = torch.rand(2, 4, dim, generator=gen, dtype=torch.float64).requires_grad_()
    vertices = torch.rand(2, 5, dim, generator=gen, dtype=torch.float64).requires_grad_()
    mask = torch.tensor([[True, True, False, True], [True, True, True, True]])
    scale = _t([1.3, 0.7]).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda p, v, s: soft_polyline_distance(p, v, mask, s, 0.02), (points, vertices, scale))


def test_batched_equals_per_polyline_loop():
    gen = torch.Generator().manual_seed(2)
    points = torch.rand(3, 2, 6, 2, generator=gen, dtype=torch.float64) * 100  # (B, Jt, P, 2)
    vertices = torch.rand(3, 2, 7, 2, generator=gen, dtype=torch.float64) * 100
    mask = torch.rand(3, 2, 6, generator=gen) > 0.3
    mask[2, 1] = False  # an empty polyline
    scale = _t([120.0, 80.0, 100.0])
    full = soft_polyline_distance(points, vertices, mask, scale, 0.02)
    for c in range(3):
        for j in range(2):
            one = soft_polyline_distance(points[c:c + 1, j], vertices[c:c + 1, j],
                                         mask[c:c + 1, j], scale[c:c + 1], 0.02)
            torch.testing.assert_close(one[0], full[c, j])
