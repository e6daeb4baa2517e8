"""Trajectory polylines (S4.1 step 4): smoothing, active intervals, subsampling."""

import numpy as np
import pytest
from scipy.signal import savgol_filter

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.trajectories import (TrajectoryConfig, active_intervals, savgol_smooth,
                                                  smooth_tracks, subsample_frames)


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


def test_subsample_frames_keeps_last():
    assert subsample_frames((3, 10), 3).tolist() == [3, 6, 9, 10]
    assert subsample_frames((0, 8), 2).tolist() == [0, 2, 4, 6, 8]


@pytest.mark.parametrize("kwargs", [dict(joints=(0, 0)), dict(joints=(30,)), dict(stride=0),
                                    dict(savgol_window=8), dict(trim_fraction=0.6)])
def test_bad_trajectory_config(kwargs):
    with pytest.raises(ConfigError):
        TrajectoryConfig(**kwargs)
