"""Hand-drawn perturbations (S4.1 step 5): statistics, arrows, breaks, dislocations."""

import numpy as np
import pytest

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.perturb import (PerturbConfig, arc_length, break_mask, dislocate_keyposes,
                                             figure_heights, local_spacing, perlin_normal_offsets,
                                             place_arrows, points_at, perturb_polylines,
                                             polyline_normals, thinning_mask)

QUIET = dict(perlin_amplitude_px=0.0, thinning=0.0, break_probability=0.0)
UNCAPPED = dict(max_offset_ratio=1e6)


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


def test_local_spacing_and_points_at_hand_computed():
    pts = np.array([[0, 0], [3, 4], [3, 10], [5, 5], [5, 6], [9, 9]], float)
    off = _offsets(3, 2, 1)
    assert np.allclose(local_spacing(pts, off), [5, 5.5, 6, 1, 1, 0])
    at = points_at(pts, off, np.array([0, 0, 0, 1, 2]), np.array([2.5, 8.0, 50.0, 0.5, 3.0]))
    assert np.allclose(at, [[1.5, 2], [3, 7], [3, 10], [5, 5.5], [9, 9]])


def _distance_to(point, line):
    a, b = line[:-1], line[1:]
    t = np.clip(((point - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1), 0, 1)
    return np.linalg.norm(a + (b - a) * t[:, None] - point, axis=-1).min()


def test_arrows_on_strokes_hand_computed():
    # trajectory 0: strokes of 10 px and 30 px (drawn length 40); trajectory 1: 5 px; 2: none
    strokes = [np.array([[0, 0], [10, 0]]), np.array([[20, 0], [20, 30]]), np.array([[0, 50], [5, 50]])]
    pts, off = np.concatenate(strokes).astype(float), _offsets(2, 2, 2)
    owner = np.array([0, 0, 1])
    arrows, has = place_arrows(pts, off, owner, 3, np.array([0.25, 0.5, 0.5]), 12.0)
    assert np.allclose(arrows[0], [[20, 0], [20, 12]])  # 10 px along: the second stroke's start
    assert np.allclose(arrows[1, 0], arrows[1, 1])       # drawn 5 px < 24: no arrow
    assert has.tolist() == [True, True, False] and not arrows[2].any()
    arrows, _ = place_arrows(pts, off, owner, 3, np.array([0.1, 0.5, 0.5]), 12.0)
    assert np.allclose(arrows[0], [[20, 9], [20, 21]])  # first stroke too short: the longest's middle
    arrows, _ = place_arrows(pts, off, owner, 3, np.array([0.95, 0.5, 0.5]), 12.0)
    assert np.allclose(arrows[0], [[20, 18], [20, 30]])  # shifted back to fit on its stroke


def test_arrow_within_middle_70_percent_along_motion():
    config = PerturbConfig(**QUIET)
    lines = [_line(20 + i % 10) for i in range(30)]  # vertices 14-21 px apart, as synthesized
    for line, (strokes, _, arrow) in zip(lines, perturb_polylines(lines, config, np.random.default_rng(0))):
        drawn = strokes[0]
        fraction = arc_length(drawn.astype(float), _offsets(len(drawn)))
        tail_arc = fraction[np.argmin(np.linalg.norm(drawn - arrow[0], axis=1))] / fraction[-1]
        assert 0.15 - 0.05 <= tail_arc <= 0.85 + 0.05
        chord = arrow[1] - arrow[0]  # 12 px along the wobbly stroke: along the motion (+x)
        assert chord[0] > 6.0 and abs(chord[1]) < chord[0]
        assert max(_distance_to(arrow[0], drawn), _distance_to(arrow[1], drawn)) < 1e-3


def test_arrows_never_sit_over_a_break():
    config = PerturbConfig(break_probability=0.99, max_breaks=2)
    lines = [_line(100, y=100.0 * i) for i in range(20)]
    out = perturb_polylines(lines, config, np.random.default_rng(3))
    assert sum(len(strokes) > 1 for strokes, _, _ in out) >= 15
    for strokes, _, arrow in out:
        assert any(max(_distance_to(arrow[0], s), _distance_to(arrow[1], s)) < 1e-3 for s in strokes)


def test_jitter_std_within_configured_range():
    config = PerturbConfig(jitter_px=(1.0, 3.0), **QUIET, **UNCAPPED)
    lines = [_line() for _ in range(40)]
    out = perturb_polylines(lines, config, np.random.default_rng(1))
    stds = np.array([(strokes[0] - line).std() for line, (strokes, _, _) in zip(lines, out)])
    assert all(len(strokes) == 1 for strokes, _, _ in out)
    assert (stds > 1.0 * 0.85).all() and (stds < 3.0 * 1.15).all()
    assert stds.min() < 1.6 and stds.max() > 2.4  # the std itself is drawn from the range


def test_no_vertex_moves_further_than_its_local_spacing_cap():
    # vertices 2 px apart, jitter 3 px and Perlin 1.5 px RMS: the 0.5 × 2 px cap binds
    lines = [np.stack([np.arange(60) * 2.0, np.full(60, 10.0 * i)], -1) for i in range(20)]
    config = PerturbConfig(jitter_px=(3.0, 3.0), max_offset_ratio=0.5)
    out = perturb_polylines(lines, config, np.random.default_rng(8))
    moved = np.concatenate([np.linalg.norm(s - line[src], axis=1) for line, (strokes, sources, _)
                            in zip(lines, out) for s, src in zip(strokes, sources)])
    assert moved.max() <= 0.5 * 2.0 + 1e-4 and (moved > 0.99).mean() > 0.5
    static = perturb_polylines([np.array([[5.0, 5.0], [5.2, 5.0]])], config, np.random.default_rng(9))
    assert np.abs(static[0][0][0] - [[5.0, 5.0], [5.2, 5.0]]).max() <= 0.1 + 1e-4  # stays a dot


def test_perlin_offsets_are_normal_low_frequency_and_visible():
    line = _line()
    off = perlin_normal_offsets(line, _offsets(len(line)), 1.5, 150.0, np.array([17.3]), 1)
    assert np.allclose(off[:, 0], 0.0)  # horizontal line: displaced along y only
    assert np.abs(np.diff(off[:, 1])).max() < 0.15  # 1 px apart: smooth, not white noise
    lines = [_line(2000) * 10 for _ in range(1)]  # 20000 px: many wavelengths
    long = perlin_normal_offsets(lines[0], _offsets(2000), 1.5, 150.0, np.array([3.0]), 1)
    rms = np.sqrt((long[:, 1] ** 2).mean())
    assert 1.0 < rms < 2.0 and np.abs(long[:, 1]).mean() > 0.7  # RMS ~ the amplitude


def test_thinning_keeps_ends_and_drops_the_configured_share():
    off = _offsets(1000, 500)
    keep = thinning_mask(off, 0.1, np.random.default_rng(2))
    assert keep[[0, 999, 1000, 1499]].all()
    assert 0.06 < 1.0 - keep.mean() < 0.14


def test_breaks_split_into_strokes_of_the_same_polyline():
    config = PerturbConfig(break_probability=0.99, max_breaks=2, thinning=0.0)
    lines = [_line(100, y=100.0 * i) for i in range(10)]
    out = perturb_polylines(lines, config, np.random.default_rng(3))
    assert sum(len(strokes) > 1 for strokes, _, _ in out) >= 8
    for line, (strokes, sources, _) in zip(lines, out):
        assert all(len(s) >= 2 and s.dtype == np.float32 for s in strokes)
        assert sum(len(s) for s in strokes) < len(line) or len(strokes) == 1
        assert all(np.abs(s[:, 1] - line[0, 1]).max() < 20 for s in strokes)  # its own line
        joined = np.concatenate(sources)
        assert (np.diff(joined) > 0).all() and joined.dtype == np.int32  # in order, disjoint
        assert all(np.linalg.norm(s - line[src], axis=1).max() < 15 for s, src in zip(strokes, sources))
    mask = break_mask(_offsets(100, 5), config, np.random.default_rng(4))
    assert not mask[100:].any() and not mask[:2].any() and not mask[98:100].any()


def test_dislocations_within_radius_of_the_figure_height():
    rng = np.random.default_rng(5)
    clean = rng.uniform(0, 100, (5, 2, 22, 2))
    clean[:, 1, :, 1] *= 3.0                                     # figure 1 is three times taller
    heights = figure_heights(clean)
    assert np.allclose(heights, np.ptp(clean[..., 1], axis=-1))
    drawn = dislocate_keyposes(clean, PerturbConfig(), np.random.default_rng(6))
    shift = np.linalg.norm(drawn - clean, axis=-1).max(-1)       # (K, H)
    assert drawn.dtype == np.float32 and (shift <= 0.02 * heights + 1e-3).all()
    assert (shift > 0.005 * heights).all()
    assert (shift[:, 1] > shift[:, 0]).mean() >= 0.8             # scales with the figure


def test_perturbation_is_deterministic():
    lines = [_line(80), _line(30, 5.0)]
    a = perturb_polylines(lines, PerturbConfig(), np.random.default_rng(7))
    b = perturb_polylines(lines, PerturbConfig(), np.random.default_rng(7))
    for (sa, ia, aa), (sb, ib, ab) in zip(a, b):
        assert np.array_equal(aa, ab) and all(np.array_equal(x, y) for x, y in zip(sa, sb))
        assert all(np.array_equal(x, y) for x, y in zip(ia, ib))


@pytest.mark.parametrize("kwargs", [dict(jitter_px=(3.0, 1.0)), dict(arrow_range=(0.5, 1.5)),
                                    dict(thinning=1.0), dict(max_breaks=0), dict(perlin_octaves=0),
                                    dict(max_offset_ratio=-1.0)])
def test_bad_perturb_config(kwargs):
    with pytest.raises(ConfigError):
        PerturbConfig(**kwargs)
