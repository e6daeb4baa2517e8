"""Hand-drawn perturbations (S4.1 step 5): statistics, arrows, breaks, dislocations."""

import numpy as np
import pytest

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.perturb import (PerturbConfig, arc_length, break_mask,
                                             dislocate_keyposes, perlin_normal_offsets, place_arrows,
                                             perturb_polylines, polyline_normals, thinning_mask)

QUIET = dict(perlin_amplitude_px=0.0, thinning=0.0, break_probability=0.0)


def _line(length=400, y=0.0):
    return np.stack([np.linspace(0.0, 399.0, length), np.full(length, y)], -1)


def _offsets(*lengths):
    return np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)


def test_arc_length_and_normals_per_polyline():
    pts = np.array([[0, 0], [3, 4], [3, 10], [5, 5], [5, 6]], float)
    off = _offsets(3, 2)
    assert np.allclose(arc_length(pts, off), [0, 5, 11, 0, 1])
    normals = polyline_normals(pts, off)
    assert np.allclose(normals[3], [-1.0, 0.0]) and np.allclose(normals[4], [-1.0, 0.0])


def test_arrow_at_known_position():
    pts = np.array([[0, 0], [10, 0], [10, 10]], float)  # arc length 20
    arrows = place_arrows(np.concatenate([pts, pts]), _offsets(3, 3), np.array([0.25, 0.75]), 12.0)
    assert np.allclose(arrows[0], [[5, 0], [17, 0]])
    assert np.allclose(arrows[1], [[10, 5], [10, 17]])


def test_arrow_within_middle_70_percent():
    config = PerturbConfig()
    rng = np.random.default_rng(0)
    lines = [_line(50 + i) for i in range(30)]
    for line, (_, arrow) in zip(lines, perturb_polylines(lines, config, rng)):
        fraction = arrow[0, 0] / line[-1, 0]  # the line runs along x from 0
        assert 0.15 - 1e-4 <= fraction <= 0.85 + 1e-4
        assert np.allclose(arrow[1] - arrow[0], [12.0, 0.0], atol=1e-4)  # points along motion


def test_jitter_std_within_configured_range():
    config = PerturbConfig(jitter_px=(1.0, 3.0), **QUIET)
    lines = [_line() for _ in range(40)]
    out = perturb_polylines(lines, config, np.random.default_rng(1))
    stds = np.array([(strokes[0] - line).std() for line, (strokes, _) in zip(lines, out)])
    assert all(len(strokes) == 1 for strokes, _ in out)
    assert (stds > 1.0 * 0.85).all() and (stds < 3.0 * 1.15).all()
    assert stds.min() < 1.6 and stds.max() > 2.4  # the std itself is drawn from the range


def test_perlin_offsets_are_normal_and_bounded():
    line = _line()
    off = perlin_normal_offsets(line, _offsets(len(line)), 2.0, 60.0, np.array([17.3]), 2)
    assert np.allclose(off[:, 0], 0.0)  # horizontal line: displaced along y only
    assert np.abs(off[:, 1]).max() <= 2.0 and np.abs(off[:, 1]).max() > 0.2
    assert np.abs(np.diff(off[:, 1])).max() < 0.5  # smooth (low frequency), not white noise


def test_thinning_keeps_ends_and_drops_the_configured_share():
    off = _offsets(1000, 500)
    keep = thinning_mask(off, 0.1, np.random.default_rng(2))
    assert keep[[0, 999, 1000, 1499]].all()
    assert 0.06 < 1.0 - keep.mean() < 0.14


def test_breaks_split_into_strokes_of_the_same_polyline():
    config = PerturbConfig(break_probability=0.99, max_breaks=2, thinning=0.0)
    lines = [_line(100, y=100.0 * i) for i in range(10)]
    out = perturb_polylines(lines, config, np.random.default_rng(3))
    assert sum(len(strokes) > 1 for strokes, _ in out) >= 8
    for line, (strokes, _) in zip(lines, out):
        assert all(len(s) >= 2 and s.dtype == np.float32 for s in strokes)
        assert sum(len(s) for s in strokes) < len(line) or len(strokes) == 1
        assert all(np.abs(s[:, 1] - line[0, 1]).max() < 20 for s in strokes)  # its own line
    mask = break_mask(_offsets(100, 5), config, np.random.default_rng(4))
    assert not mask[100:].any() and not mask[:2].any() and not mask[98:100].any()


def test_dislocations_within_radius():
    clean = np.random.default_rng(5).uniform(0, 512, (5, 2, 22, 2))
    drawn = dislocate_keyposes(clean, 512, PerturbConfig(), np.random.default_rng(6))
    shift = np.linalg.norm(drawn - clean, axis=-1)
    assert drawn.dtype == np.float32 and shift.max() <= 0.02 * 512 + 1e-3
    assert (shift.max(axis=(1, 2)) > 0.005 * 512).all()


def test_perturbation_is_deterministic():
    lines = [_line(80), _line(30, 5.0)]
    a = perturb_polylines(lines, PerturbConfig(), np.random.default_rng(7))
    b = perturb_polylines(lines, PerturbConfig(), np.random.default_rng(7))
    for (sa, aa), (sb, ab) in zip(a, b):
        assert np.array_equal(aa, ab) and all(np.array_equal(x, y) for x, y in zip(sa, sb))


@pytest.mark.parametrize("kwargs", [dict(jitter_px=(3.0, 1.0)), dict(arrow_range=(0.5, 1.5)),
                                    dict(thinning=1.0), dict(max_breaks=0), dict(perlin_octaves=0)])
def test_bad_perturb_config(kwargs):
    with pytest.raises(ConfigError):
        PerturbConfig(**kwargs)
