"""Keyframe events and selection (S4.1 step 2) and ν(k) of Eq. (S1)."""

import numpy as np
import pytest

from factories import make_box_asset, make_still_clip
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import FEET, WRISTS
from sketch2colab.storyboard.keyframes import (KeyframeConfig, detect_events, frames_to_locations,
                                               hysteresis, num_keyframes, nu, select_keyframes)
from sketch2colab.storyboard.types import Event

CONFIG = KeyframeConfig()
BOX = make_box_asset()


def _events(clip, config=CONFIG):
    rot = np.repeat(np.eye(3)[None, None], clip.num_objects, 0).repeat(clip.num_frames, 1)
    boxes = np.array([[BOX.vertices.min(0), BOX.vertices.max(0)]] * clip.num_objects).reshape(-1, 2, 3)
    return detect_events(clip.positions, clip.fps, config, rot, clip.object_poses[..., :3],
                         clip.object_anchors, boxes)


def _frames(events, kind, human=None, joint=None):
    return [e.frame for e in events if e.kind == kind and (human is None or e.human == human)
            and (joint is None or e.joint == joint)]


def test_nu_hand_computed():
    # Eq. (S1): ν(k) = 1 + round(k (N - 1) / N)
    assert list(nu(np.array([0.0, 1.0, 60.0, 120.0]), 120)) == [1, 2, 61, 120]  # 0, 0.99, 59.5, 119
    assert list(nu(np.array([3.0]), 6)) == [4]  # 3 * 5 / 6 = 2.5 rounds half up to 3
    assert list(nu(np.array([0.0]), 1)) == [1]


@pytest.mark.parametrize("num_frames", [1, 2, 16, 120, 301])
def test_locations_round_trip_through_nu(num_frames):
    frames = np.arange(num_frames)
    locations = frames_to_locations(frames, num_frames)
    assert locations.dtype == np.float32
    assert (locations >= 0).all() and (locations <= num_frames).all()
    assert np.array_equal(nu(locations, num_frames) - 1, frames)


def test_hysteresis_hand_computed():
    d = np.array([0.2, 0.12, 0.08, 0.12, 0.14, 0.16, 0.09, 0.11])
    state = hysteresis(d < 0.10, d > 0.15)
    assert state.tolist() == [False, False, True, True, True, False, True, True]


def test_contact_onset_and_offset_found():
    clip = make_still_clip(num_frames=120)
    pos = clip.positions.copy()
    n = np.arange(120)
    # box face at x = 0.3; distance = x - 0.3 crosses 0.10 (enter) at frame 40, 0.15 (leave) at 81
    x = np.where(n < 40, 0.4 + 0.02 * (40 - n), 0.35)
    x = np.where(n > 80, 0.35 + 0.05 * (n - 80), x)
    pos[0, :, WRISTS[0]] = np.stack([x, np.full(120, 1.0), np.zeros(120)], -1)
    events = _events(clip.replace(positions=pos))
    onsets = _frames(events, "contact_onset", 0, WRISTS[0])
    offsets = _frames(events, "contact_offset", 0, WRISTS[0])
    assert len(onsets) == 1 and abs(onsets[0] - 40) <= 2
    assert len(offsets) == 1 and abs(offsets[0] - 82) <= 2


def test_hand_to_hand_contact():
    clip = make_still_clip(num_frames=90, objects=0)
    pos = clip.positions.copy()
    n = np.arange(90)
    gap = np.clip(0.5 - 0.01 * n, 0.02, None)  # < 0.10 from frame 41 on
    pos[0, :, WRISTS[1]] = np.stack([np.zeros(90), np.full(90, 1.3), -gap / 2], -1)
    pos[1, :, WRISTS[1]] = np.stack([np.zeros(90), np.full(90, 1.3), gap / 2], -1)
    onsets = _frames(_events(clip.replace(positions=pos)), "contact_onset", 0, WRISTS[1])
    assert len(onsets) == 1 and abs(onsets[0] - 41) <= 2


def test_foot_stance_onset():
    clip = make_still_clip(num_frames=90, objects=0)
    pos = clip.positions.copy()
    n = np.arange(90)
    lift = np.clip(0.3 - 0.03 * (n - 20), 0.0, 0.3)  # foot lands at frame 30 at 0.9 m/s
    pos[0, :, FEET[0], 1] += lift
    events = _events(clip.replace(positions=pos))
    onsets = _frames(events, "stance_onset", 0, FEET[0])
    offsets = _frames(events, "stance_offset", 0, FEET[0])
    assert len(onsets) == 1 and 29 <= onsets[0] <= 33
    assert len(offsets) == 0  # it starts raised: no stance to leave
    assert not _frames(events, "stance_onset", 1)  # the other person never moves


def test_root_reversal():
    clip = make_still_clip(num_frames=120, objects=0)
    n = np.arange(120)
    x = np.where(n <= 60, n, 120 - n) / 30.0  # +1 m/s until frame 60, then -1 m/s
    pos = clip.positions.copy()
    pos[0, :, :, 0] += x[:, None]
    events = _events(clip.replace(positions=pos))
    reversals = _frames(events, "root_reversal", 0)
    assert len(reversals) == 1 and abs(reversals[0] - 60) <= 2
    assert not _frames(events, "root_reversal", 1)


def test_speed_peak():
    clip = make_still_clip(num_frames=120, objects=0)
    n = np.arange(120)
    speed = 1.5 * np.exp(-0.5 * ((n - 70) / 6.0) ** 2)  # m/s, one bump at frame 70
    pos = clip.positions.copy()
    pos[1, :, :, 0] += (np.cumsum(speed) / 30.0)[:, None]
    peaks = _frames(_events(clip.replace(positions=pos)), "speed_peak", 1)
    assert len(peaks) == 1 and abs(peaks[0] - 70) <= 2


def test_still_clip_has_no_events():
    assert _events(make_still_clip(num_frames=60)) == ()


@pytest.mark.parametrize("num_frames", [2, 10, 16, 45, 60, 120, 150, 400])
def test_k_in_range_and_frames_distinct(num_frames):
    rng = np.random.default_rng(num_frames)
    events = tuple(Event(int(f), "speed_peak", 0, -1, float(s))
                   for f, s in zip(rng.integers(0, num_frames, 6), rng.random(6)))
    frames = select_keyframes(events, num_frames, CONFIG)
    assert 2 <= len(frames) <= 5 and len(frames) == num_keyframes(num_frames, CONFIG)
    assert len(set(frames.tolist())) == len(frames) and (np.diff(frames) > 0).all()
    assert frames.min() >= 0 and frames.max() < num_frames


def test_selection_covers_events_with_nms():
    events = (Event(50, "contact_onset", 0, 20), Event(52, "contact_onset", 1, 21),
              Event(100, "root_reversal", 0, 0, 0.9))
    frames = select_keyframes(events, 120, CONFIG)  # K = round(120 / 30) = 4, gap 15 frames
    assert len(frames) == 4
    assert 50 in frames and 52 not in frames and 100 in frames
    assert np.abs(np.diff(frames)).min() >= 15


def test_selection_without_events_spreads_evenly():
    frames = select_keyframes((), 120, CONFIG)
    assert len(frames) == 4 and np.diff(frames).min() >= 20
    assert frames.min() >= 5 and frames.max() <= 114


@pytest.mark.parametrize("kwargs", [dict(num_keyframes=(3, 2)), dict(contact_enter=0.2),
                                    dict(stance_height=(0.1, 0.05)), dict(weights={"speed_peak": 1.0}),
                                    dict(nms_fraction=2.0)])
def test_bad_keyframe_config(kwargs):
    with pytest.raises(ConfigError, match=str(list(kwargs)[0])):
        KeyframeConfig(**kwargs)
