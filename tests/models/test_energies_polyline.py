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


def test_two_segment_soft_min_over_log_distances_hand_computed():
    # L = 20; point at distances 2 and 6 -> d = 0.1, 0.3; dist = exp(−τ log(d1^−50 + d2^−50))
    vertices = _t([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]])
    mask = torch.tensor([[True, True]])
    dist = soft_polyline_distance(_t([[[4.0, 2.0]]]), vertices, mask, _t([1.0]), 0.02)
    assert dist.item() == pytest.approx(math.exp(-0.02 * math.log(0.1 ** -50 + 0.3 ** -50)))
    # equidistant from both segments (2 px from each near the corner): d · 2^(−τ)
    dist = soft_polyline_distance(_t([[[8.0, 2.0]]]), vertices, mask, _t([1.0]), 0.02)
    assert dist.item() == pytest.approx(0.1 * 2.0 ** -0.02)


@pytest.mark.parametrize("segments", [10, 40, 120])
def test_zero_on_a_straight_stroke_and_growing_off_it(segments):
    # the printed S21 is −0.014 to −0.035 on such a 300 px line and its square is smallest
    # 4–15 px beside it; the distance here is 0 on the line, positive and increasing off it
    xs = torch.linspace(0.0, 300.0, segments + 1, dtype=torch.float64)
    vertices = torch.stack([xs, torch.zeros_like(xs)], -1)[None]
    mask = torch.ones(1, segments, dtype=torch.bool)
    along = torch.linspace(0.5, 299.5, 37, dtype=torch.float64)  # many positions on the line
    offsets = _t([0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 15.0, 30.0])
    points = torch.stack([along[:, None].expand(-1, 8), offsets.expand(37, -1)], -1)
    dist = soft_polyline_distance(points.reshape(1, -1, 2), vertices, mask, _t([300.0]), 0.02)
    dist = dist.reshape(37, 8)
    assert (dist[:, 0].abs() < 1e-12).all()
    assert (dist[:, 1:] > 0).all() and (dist[:, 1:].diff(dim=1) > 0).all()
    exact = offsets / 300.0  # L = 1 in s_2D units
    assert (dist <= exact + 1e-15).all() and (dist >= exact * segments ** -0.02 - 1e-15).all()


def test_bounds_and_convergence_as_tau_goes_to_zero():
    # min_s d_s · S^(−τ) <= dist <= min_s d_s, → min_s d_s as τ → 0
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
        assert (soft <= exact * (1 + 1e-12)).all()
        assert (soft >= exact * 8 ** -tau * (1 - 1e-12)).all()
        gaps.append((exact - soft).abs().max().item())
    assert gaps[-1] < 1e-4 and gaps[0] > gaps[-1]


def test_gradient_is_finite_and_zero_on_the_stroke():
    vertices = _t([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]]).requires_grad_()
    points = _t([[[5.0, 0.0], [10.0, 0.0], [10.0, 5.0], [3.0, 4.0]]]).requires_grad_()
    dist = soft_polyline_distance(points, vertices, torch.tensor([[True, True]]), _t([1.0]), 0.02)
    points_grad, vertices_grad = torch.autograd.grad(dist.square().sum(), (points, vertices))
    assert torch.isfinite(points_grad).all() and torch.isfinite(vertices_grad).all()
    assert torch.equal(points_grad[0, :3], torch.zeros(3, 2, dtype=torch.float64))
    assert points_grad[0, 3].norm() > 0


def test_breaks_and_padding_are_ignored():
    # two strokes (0,0)-(10,0) and (20,0)-(30,0); the break segment (10,0)-(20,0) is invalid
    vertices = _t([[[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0], [99.0, 99.0]]])
    mask = torch.tensor([[True, False, True, False]])
    x = _t([[[15.0, 0.0]]])  # on the gap: 5 px from both strokes, L = 20
    soft = soft_polyline_distance(x, vertices, mask, _t([1.0]), tau=0.02)
    assert soft.item() == pytest.approx(5.0 / 20.0 * 2.0 ** -0.02)
    # a padded copy (more vertices, invalid segments) gives the same distance
    longer = torch.cat([vertices, _t([[[5.0, 5.0], [7.0, 1.0]]])], 1)
    padded = torch.cat([mask, torch.tensor([[False, False]])], 1)
    assert soft_polyline_distance(x, longer, padded, _t([1.0]), tau=0.02).item() == soft.item()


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
