"""Keyframe selection (S4.1 step 2): ranking, suppression by type, coverage, K; ν(k) of Eq. (S1)."""

import numpy as np
import pytest

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.events import EVENT_KINDS
from sketch2colab.storyboard.keyframes import (KeyframeConfig, fills_needed, frames_to_locations, nu,
                                               rank_events, select_keyframes)
from sketch2colab.storyboard.quality import keyframe_free_runs
from sketch2colab.storyboard.types import Event

CONFIG = KeyframeConfig()
EXACT = KeyframeConfig(budget=(5, 5), fill_jitter=0.0)  # a fixed budget, no jitter


def _select(events, num_frames=120, config=EXACT, seed=0):
    return select_keyframes(tuple(events), num_frames, config, np.random.default_rng(seed)).tolist()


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


def test_ranking_by_tier_then_score():
    events = (Event(5, "speed_peak", 0, 20, 3.0), Event(9, "root_start", 0, 0, 1.2),
              Event(7, "contact_offset", 1, 21, 1.0), Event(8, "stance_onset", 0, 10, 1.0),
              Event(3, "root_reversal", 0, 0, 0.9))
    assert [e.frame for e in rank_events(events, CONFIG)] == [7, 9, 3, 5]  # stance: tier 0


def test_no_events_fill_hand_computed():
    # G = 60, E = 36: virtual keyframes at E - G - 1 = -25 and N + G - E = 144; two fills at
    # -25 + 169 / 3 = 31.3 -> 31 and 31 + 113 / 2 = 87.5 -> 88 (runs 31, 56, 31)
    assert fills_needed([], 120, EXACT) == 2
    assert _select(()) == [31, 88]


def test_contact_offset_is_not_suppressed_by_a_nearby_onset():
    # the case: a grasp 13 frames before the release must not hide it
    events = [Event(40, "contact_onset", 0, 20), Event(53, "contact_offset", 0, 20),
              Event(45, "root_stop", 0, 0, 1.0), Event(47, "speed_peak", 0, 21, 2.0)]
    frames = _select(events)
    assert 40 in frames and 53 in frames
    assert 45 not in frames and 47 not in frames  # lower tiers within 0.1 N of a contact beat


def test_events_within_merge_frames_share_a_keyframe():
    events = [Event(50, "contact_onset", 0, 20), Event(52, "contact_onset", 1, 21),
              Event(100, "root_reversal", 0, 0, 0.9)]
    frames = _select(events)
    assert 50 in frames and 52 not in frames and 100 in frames


def test_far_lower_tier_beats_are_kept():
    events = [Event(30, "contact_onset", 0, 20), Event(80, "root_turn", 1, 0, 0.7),
              Event(100, "speed_peak", 0, 15, 0.5)]
    assert _select(events) == [30, 80, 100]


def test_tier_zero_is_never_a_keyframe():
    stance = [Event(f, "stance_onset", 0, 10) for f in (30, 89)]
    assert _select(stance) == _select(())  # the same fills; stance frames are not snapped to


def test_coverage_fill_snaps_to_a_nearby_event():
    # one beat at 30 leaves 89 frames after it: one fill, near 30 + 114 / 2 = 87 and within
    # [144 - 61, 30 + 61] = [83, 91]; the travel beat at 90 (over budget) is taken there
    kept = KeyframeConfig(budget=(1, 1), fill_jitter=0.2)
    events = [Event(30, "contact_onset", 0, 20), Event(90, "root_stop", 1, 0, 1.0)]
    assert fills_needed([30], 120, kept) == 1
    assert _select(events, config=kept) == [30, 90]
    fills = {_select(events[:1], config=kept, seed=s)[1] for s in range(20)}
    assert fills <= set(range(83, 92)) and len(fills) > 1  # jittered, within the window


def test_k_max_bounds_and_lowest_ranked_beats_go_first():
    events = [Event(f, "contact_onset", 0, 20, 1.0 + 0.01 * i) for i, f in enumerate(range(5, 120, 16))]
    frames = _select(events)
    assert len(frames) == 5
    ranked = [e.frame for e in rank_events(tuple(events), EXACT)]
    assert frames == sorted(ranked[:5]) or fills_needed(sorted(ranked[:5]), 120, EXACT) > 0
    assert keyframe_free_runs(np.array(frames), 120)[1:-1].max() <= 60


@pytest.mark.parametrize("num_frames", [2, 10, 16, 45, 120, 301])
def test_random_events_give_valid_covering_keyframes(num_frames):
    rng = np.random.default_rng(num_frames)
    gap, edge = int(0.5 * num_frames), int(0.3 * num_frames)
    for trial in range(40):
        count = int(rng.integers(0, 9))
        events = tuple(Event(int(f), str(rng.choice(EVENT_KINDS)), 0, -1, float(s))
                       for f, s in zip(rng.integers(0, num_frames, count), rng.random(count)))
        frames = np.asarray(_select(events, num_frames, CONFIG, seed=trial))
        assert 2 <= len(frames) <= 5 and (np.diff(frames) > 0).all()
        assert frames.min() >= 0 and frames.max() < num_frames
        runs = keyframe_free_runs(frames, num_frames)
        if num_frames >= 10:
            assert runs[0] <= edge and runs[-1] <= edge and runs[1:-1].max(initial=0) <= gap


def test_k_follows_the_events_and_the_seed():
    # four travel beats 25 frames apart: the drawn budget (2..5) takes 2, 3 or all 4; coverage
    # then adds one keyframe after the 2nd or 3rd (the 2nd's snaps to the beat at 95)
    beats = [Event(f, "root_start", 0, 0, 1.0) for f in (20, 45, 70, 95)]
    runs = {tuple(_select(beats, config=CONFIG, seed=s)) for s in range(40)}
    assert {len(r) for r in runs} == {3, 4} and (20, 45, 95) in runs and (20, 45, 70, 95) in runs
    assert _select(beats, config=CONFIG, seed=3) == _select(beats, config=CONFIG, seed=3)
    assert len(_select(())) == 2 and len(_select(beats)) == 4
    contacts = beats + [Event(f, "contact_onset", 1, 21) for f in (5, 58)]
    assert all({5, 58} <= set(_select(contacts, config=CONFIG, seed=s)) for s in range(20))


@pytest.mark.parametrize("kwargs", [dict(num_keyframes=(3, 2)), dict(tiers={"speed_peak": 1}),
                                    dict(budget=(1, 7)), dict(spacing_fraction=2.0),
                                    dict(edge_fraction=0.7), dict(merge_frames=-1)])
def test_bad_keyframe_config(kwargs):
    with pytest.raises(ConfigError, match=str(list(kwargs)[0])):
        KeyframeConfig(**kwargs)
