"""Trajectory polylines (S4.1 step 4): smoothing, active intervals, arc-length resampling."""

import numpy as np
import pytest
from scipy.signal import savgol_filter

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.trajectories import (TrajectoryConfig, active_intervals, savgol_smooth,
                                                  MIN_SPACING_RATIO, arc_length_frames, local_spacings,
                                                  sample_tracks, smooth_tracks)


@pytest.mark.parametrize("deriv", [0, 1])
def test_savgol_smooth_is_scipys_filter(deriv):
    x = np.random.default_rng(0).normal(size=(3, 50, 2))
    ours = savgol_smooth(x, 9, 2, axis=1, deriv=deriv, delta=0.5)
    ref = savgol_filter(x, 9, 2, deriv=deriv, delta=0.5, axis=1, mode="nearest")
    assert np.allclose(ours, ref, atol=1e-12)


def test_smoothing_keeps_lines_and_clips_short_windows():
    n = np.arange(40, dtype=float)
    line = np.stack([3.0 * n + 1.0, -2.0 * n], -1)[None]  # (1, 40, 2)
    smooth = smooth_tracks(line, TrajectoryConfig())
    assert np.allclose(smooth[0, 5:-5], line[0, 5:-5])  # order-2 SG preserves lines
    short = np.random.default_rng(1).normal(size=(1, 4, 2))
    assert smooth_tracks(short, TrajectoryConfig()).shape == (1, 4, 2)  # window 9 -> 3


def test_active_interval_of_a_moving_stretch():
    n = np.arange(120)
    x = np.clip(n - 30, 0, 59) * 4.0  # still, moves 4 px/frame over frames 30..89, still
    track = np.stack([x, np.zeros(120)], -1)[None]
    (beg, end), = active_intervals(track, TrajectoryConfig())
    assert abs(beg - 30) <= 2 and abs(end - 89) <= 2


def test_short_motion_widened_to_min_length_on_the_clip():
    config = TrajectoryConfig(min_active_frames=8)
    tracks = np.zeros((3, 30, 2))
    tracks[1, -1] = 5.0  # moves only on the very last frame
    tracks[2, 10:] = 5.0  # moves only between frames 9 and 10
    intervals = active_intervals(tracks, config)
    assert intervals[0].tolist() == [0, 29]  # never moves: the whole clip
    assert intervals[1].tolist() == [22, 29]  # widened, shifted back onto the clip
    assert intervals[2, 1] - intervals[2, 0] + 1 == 8 and intervals[2, 0] <= 9 <= intervals[2, 1]


def test_arc_length_frames_hand_computed():
    # frames 0..4 at x = 0, 1, 3, 6, 10 (arc 10 px); spacing 4 -> 3 pieces of 10/3 px
    track = np.stack([np.array([0.0, 1.0, 3.0, 6.0, 10.0]), np.zeros(5)], -1)
    frames, counts = arc_length_frames(track[None], np.array([[0, 4]]), 4.0)
    assert counts.tolist() == [4]
    x = np.interp(frames, np.arange(5), track[:, 0])
    assert np.allclose(x, [0.0, 10 / 3, 20 / 3, 10.0])
    assert np.allclose(frames, [0.0, 2 + (10 / 3 - 3) / 3, 3 + (20 / 3 - 6) / 4, 4.0])


def test_arc_length_frames_skip_pauses_and_keep_both_ends():
    # still over frames 0..9, moves 2 px/frame over 10..29, still again: vertices ~5 px apart,
    # none inside the pauses except the interval's two ends
    x = np.clip(np.arange(40) - 10, 0, 20) * 2.0
    track = np.stack([x, np.zeros(40)], -1)
    frames, _ = arc_length_frames(track[None], np.array([[0, 39]]), 5.0)
    assert frames[0] == 0.0 and frames[-1] == 39.0 and len(frames) == 9
    assert np.allclose(np.diff(np.interp(frames, np.arange(40), x))[:-1], 5.0)
    assert (frames[1:-1] > 10).all() and (frames[1:-1] <= 30).all()
    static = np.zeros((12, 2))
    assert arc_length_frames(static[None], np.array([[2, 9]]), 5.0)[0].tolist() == [2.0, 9.0]


def test_arc_length_frames_batched_equals_one_track_at_a_time():
    rng = np.random.default_rng(4)
    tracks = np.cumsum(rng.normal(0, 3, (6, 50, 2)), 1)
    tracks[2] = 7.0                                                     # a static track
    intervals = np.array([[0, 49], [5, 30], [0, 49], [10, 11], [20, 49], [0, 7]])
    frames, counts = arc_length_frames(tracks, intervals, 6.0)
    parts = np.split(frames, np.cumsum(counts)[:-1])
    for t in range(6):
        alone, count = arc_length_frames(tracks[t:t + 1], intervals[t:t + 1], 6.0)
        assert count[0] == counts[t] and np.allclose(parts[t], alone)
        assert parts[t][0] == intervals[t, 0] and parts[t][-1] == intervals[t, 1]


def test_local_spacings_hand_computed():
    # a right-angle corner after two 10 px steps, then a straight run: eps = 0.5 px
    track = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [10.0, 20.0], [10.0, 30.0]])
    limit, knots = local_spacings(track[None], 15.0, 0.5)  # (1, 4), (1, 5)
    # the corner's own bound 2 eps / tan(45 deg) = 1 px is under MIN_SPACING_RATIO * 15 px and
    # both its steps are long: it becomes a knot; the arc bound sqrt(8 eps 10 / (pi / 2))
    # = 5.05 px still limits its two steps
    assert knots.tolist() == [[False, True, False, False, False]]
    np.testing.assert_allclose(limit[0], [np.sqrt(80 / np.pi), np.sqrt(80 / np.pi), 15.0, 15.0])
    frames, counts = arc_length_frames(track[None], np.array([[0, 4]]), 15.0, 0.5)
    assert 1.0 in frames.tolist() and counts.tolist() == [len(frames)]  # a vertex on the knot
    assert (np.diff(frames) > 0).all() and frames[0] == 0.0 and frames[-1] == 4.0
    # a circle of radius 100 px in 200 steps: corner 2 eps / tan(pi / 200) ~ 63.7 px,
    # arc sqrt(8 eps r) = 20 px (the sagitta bound)
    angle = np.linspace(0, 2 * np.pi, 201)
    circle = 100.0 * np.stack([np.cos(angle), np.sin(angle)], -1)
    limit, knots = local_spacings(circle[None], 30.0, 0.5)
    np.testing.assert_allclose(limit, 20.0, rtol=1e-3)
    assert not knots.any()
    assert (local_spacings(circle[None], 15.0, 0.5)[0] == 15.0).all()  # capped by the spacing
    assert (local_spacings(circle[None], 15.0, 0.0)[0] == 15.0).all()  # no chord error: no limit
    # a tight bend of short steps is floored at MIN_SPACING_RATIO * spacing (no knots of
    # sub-pixel segments), and never makes knots
    wiggle = np.stack([0.5 * np.arange(30.0), 0.4 * (np.arange(30) % 2)], -1)  # 0.64 px steps
    limit, knots = local_spacings(wiggle[None], 15.0, 0.5)
    assert np.isclose(limit.min(), MIN_SPACING_RATIO * 15.0) and not knots.any()


def test_sample_tracks_is_linear_between_frames():
    track = np.array([[0.0, 0.0, 0.0], [2.0, 4.0, 6.0], [2.0, 4.0, 8.0]])
    tracks = np.stack([track, -track])
    out = sample_tracks(tracks, np.array([0, 0, 1, 0]), np.array([0.0, 0.25, 1.5, 2.0]))
    assert np.allclose(out, [[0, 0, 0], [0.5, 1.0, 1.5], [-2.0, -4.0, -7.0], [2.0, 4.0, 8.0]])


@pytest.mark.parametrize("kwargs", [dict(joints=(0, 0)), dict(joints=(30,)), dict(joints=(3,)),
                                    dict(spacing_fraction=0.0), dict(chord_error_fraction=-0.1),
                                    dict(chord_error_fraction=0.05), dict(savgol_window=8), dict(trim_fraction=0.6)])
def test_bad_trajectory_config(kwargs):
    with pytest.raises(ConfigError):
        TrajectoryConfig(**kwargs)
