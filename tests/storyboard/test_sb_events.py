"""Motion-salient events (S4.1 step 2): contacts, hand-offs, stance, travel, speed peaks."""

import numpy as np
import pytest

from factories import make_box_asset, make_still_clip
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import BONE_RADII, FEET, PELVIS, WRISTS
from scipy.signal import find_peaks

from sketch2colab.storyboard.events import (EventConfig, debounce, detect_events, edges, find_row_peaks,
                                            hand_body_distances,
                                            hysteresis)

CONFIG = EventConfig()
BOX = make_box_asset()  # the still clip's box: x in [-0.3, 0.3], y in [0.8, 1.2], z in [-0.2, 0.2]


def _events(clip, config=CONFIG):
    rot = np.repeat(np.eye(3)[None, None], clip.num_objects, 0).repeat(clip.num_frames, 1)
    boxes = np.array([[BOX.vertices.min(0), BOX.vertices.max(0)]] * clip.num_objects).reshape(-1, 2, 3)
    return detect_events(clip.positions, clip.fps, config, rot, clip.object_poses[..., :3],
                         clip.object_anchors, boxes)


def _frames(events, kind, human=None, joint=None):
    return [e.frame for e in events if e.kind == kind and (human is None or e.human == human)
            and (joint is None or e.joint == joint)]


def _walk(clip, human, velocity, fps=30.0):
    """Shift a person's whole body by the integral of a (N, 3) velocity, m/s."""
    pos = clip.positions.copy()
    pos[human] += (np.cumsum(velocity, 0) / fps)[:, None]
    return clip.replace(positions=pos)


def test_hysteresis_hand_computed():
    d = np.array([0.2, 0.12, 0.08, 0.12, 0.14, 0.16, 0.09, 0.11])
    state = hysteresis(d < 0.10, d > 0.15)
    assert state.tolist() == [False, False, True, True, True, False, True, True]


def test_debounce_hand_computed():
    state = np.array([1, 1, 0, 1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 1, 1], bool)
    # the 1-frame gap at 2 is filled; the 1-frame run at 9 is dropped; edge runs stay
    out = debounce(state, 2)
    assert out.astype(int).tolist() == [1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 1, 1]
    assert np.array_equal(debounce(state, 1), state)
    onsets, offsets = edges(out)
    assert onsets.ravel().tolist() == [13] and offsets.ravel().tolist() == [6]


def test_row_peaks_equal_scipys_per_row():
    rng = np.random.default_rng(0)
    for _ in range(100):
        rows = np.cumsum(rng.normal(size=(int(rng.integers(1, 6)), int(rng.integers(3, 60)))), 1)
        r, c, p = find_row_peaks(rows, 0.5)
        ref = [(i, int(n), v) for i, row in enumerate(rows)
               for n, v in zip(*(lambda x: (x[0], x[1]["prominences"]))(find_peaks(row, prominence=0.5)))]
        assert list(zip(r.tolist(), c.tolist())) == [x[:2] for x in ref]
        assert np.allclose(p, [x[2] for x in ref])


def _wrist_at(clip, human, wrist, x, y=1.0, z=0.0):
    pos = clip.positions.copy()
    pos[human, :, wrist] = np.stack([x, np.full(len(x), y), np.broadcast_to(z, x.shape)], -1)
    return clip.replace(positions=pos)


def test_contact_onset_and_offset_found():
    clip = make_still_clip(num_frames=120)
    n = np.arange(120)
    # box face at x = 0.3; distance = x - 0.3 crosses 0.10 (enter) at frame 40, 0.15 (leave) at 81
    x = np.where(n < 40, 0.4 + 0.02 * (40 - n), 0.35)
    x = np.where(n > 80, 0.35 + 0.05 * (n - 80), x)
    events = _events(_wrist_at(clip, 0, WRISTS[0], x))
    onsets = _frames(events, "contact_onset", 0, WRISTS[0])
    offsets = _frames(events, "contact_offset", 0, WRISTS[0])
    assert len(onsets) == 1 and abs(onsets[0] - 40) <= 2
    assert len(offsets) == 1 and abs(offsets[0] - 82) <= 2


def test_contact_flicker_is_not_an_event():
    clip = make_still_clip(num_frames=90)
    n = np.arange(90)
    # a 3-frame touch (0.1 s < min_contact_seconds = 0.2 s at 30 fps), then a real one
    x = np.where((n >= 20) & (n < 23), 0.32, 0.6)
    x = np.where(n >= 50, 0.32, x)
    events = _events(_wrist_at(clip, 1, WRISTS[1], x))
    assert _frames(events, "contact_onset", 1, WRISTS[1]) == [50]
    assert _frames(events, "contact_offset", 1, WRISTS[1]) == []


def test_hand_to_hand_contact():
    """Each hand touches the other's body: the contact is one onset per toucher. The wrist
    centres close at 0.01 m per frame; the other's forearm capsule (radius BONE_RADII
    ["right_wrist"] = 0.035 m) ends at its wrist, so the surface gap gap - 0.035 drops below
    contact_enter = 0.10 m once gap < 0.135, at frame 37 (gap 0.13)."""
    clip = make_still_clip(num_frames=90, objects=0)
    pos = clip.positions.copy()
    n = np.arange(90)
    gap = np.clip(0.5 - 0.01 * n, 0.02, None)
    pos[0, :, WRISTS[1]] = np.stack([np.zeros(90), np.full(90, 1.3), -gap / 2], -1)
    pos[1, :, WRISTS[1]] = np.stack([np.zeros(90), np.full(90, 1.3), gap / 2], -1)
    events = _events(clip.replace(positions=pos))
    for human in (0, 1):
        assert _frames(events, "contact_onset", human, WRISTS[1]) == [37], human
        assert _frames(events, "contact_onset", human, WRISTS[0]) == [], human


def test_hand_on_the_other_persons_shoulder_is_a_contact_of_the_toucher_only():
    """A hand resting on the other's shoulder (not on its hand) is a person-person contact,
    recorded under the toucher's wrist; the touched person has none."""
    clip = make_still_clip(num_frames=90, objects=0)
    pos = clip.positions.copy()
    shoulder = pos[1, 0, 17]                                  # person 1's right shoulder
    n = np.arange(90)
    lift = np.where(n >= 45, 0.05 + BONE_RADII["right_shoulder"], 0.6)  # on it from frame 45
    pos[0, :, WRISTS[0]] = shoulder + np.stack([np.zeros(90), lift, np.zeros(90)], -1)
    events = _events(clip.replace(positions=pos))
    assert _frames(events, "contact_onset", 0, WRISTS[0]) == [45]
    assert not [e for e in events if e.kind == "contact_onset" and e.human == 1]


def test_hand_body_distance_hand_case():
    """A wrist 0.2 m straight above the midpoint of the other's upper-arm bone (radius 0.045,
    the elbow's bone) is 0.2 - 0.045 from its surface, unless another capsule is nearer."""
    pos = np.zeros((2, 1, 22, 3))
    pos[1, 0] = (10.0 + np.arange(22))[:, None] * np.array([0.0, 0.0, 1.0])  # every other joint far off
    pos[1, 0, 18] = [0.0, 0.0, 0.0]                                      # left elbow
    pos[1, 0, 16] = [-0.3, 0.0, 0.0]                                     # left shoulder
    pos[1, 0, 13] = [-0.3, 0.0, 0.0]                                     # left collar (a point bone)
    pos[0, 0] = 50.0
    pos[0, 0, WRISTS[0]] = [-0.15, 0.2, 0.0]
    d = hand_body_distances(pos)
    assert d.shape == (2, 2, 1)
    assert d[0, 0, 0] == pytest.approx(0.2 - BONE_RADII["left_elbow"])


def _holding(clip, human, wrist, frames):
    """The wrist touches the box face (x = 0.32) on ``frames`` (bool (N,)), else is 0.6 m off."""
    return _wrist_at(clip, human, wrist, np.where(frames, 0.32, 0.9), z=0.1 * (1 - 2 * human))


def test_handoff_at_the_givers_release():
    clip = make_still_clip(num_frames=120)
    n = np.arange(120)
    clip = _holding(clip, 0, WRISTS[0], (n >= 10) & (n < 70))
    clip = _holding(clip, 1, WRISTS[1], n >= 50)
    events = _events(clip)
    assert [(e.frame, e.human, e.joint) for e in events if e.kind == "handoff"] == [(70, 0, -1)]
    assert _frames(events, "contact_offset", 0, WRISTS[0]) == [70]
    assert _frames(events, "contact_onset", 1, WRISTS[1]) == [50]


def test_joint_carry_and_put_down_are_not_handoffs():
    clip = make_still_clip(num_frames=120)
    n = np.arange(120)
    clip = _holding(clip, 0, WRISTS[0], (n >= 10) & (n < 100))   # both grasp together,
    clip = _holding(clip, 1, WRISTS[1], (n >= 11) & (n < 101))   # carry, release together
    assert not _frames(_events(clip), "handoff")
    clip = _holding(clip, 1, WRISTS[1], n >= 11)                 # one puts down, one keeps it
    assert not _frames(_events(clip), "handoff")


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


def _velocity(n, pieces):
    """(N, 3) horizontal velocity, m/s: ``pieces`` of (first frame, last frame + 1, (vx, vz))."""
    vel = np.zeros((n, 3))
    for beg, end, (vx, vz) in pieces:
        vel[beg:end] = [vx, 0.0, vz]
    return vel


def test_start_and_stop_of_travel():
    clip = _walk(make_still_clip(num_frames=120, objects=0), 0, _velocity(120, [(30, 70, (1.0, 0.0))]))
    events = _events(clip)
    starts, stops = _frames(events, "root_start", 0, PELVIS), _frames(events, "root_stop", 0, PELVIS)
    assert len(starts) == 1 and abs(starts[0] - 30) <= 3
    assert len(stops) == 1 and abs(stops[0] - 70) <= 3
    assert not _frames(events, "root_reversal") and not _frames(events, "root_start", 1)
    assert not _frames(events, "speed_peak", 0)  # a travelling body is not an end-effector peak


@pytest.mark.parametrize("back, kind", [((-1.0, 0.0), "root_reversal"), ((0.0, 1.0), "root_turn"),
                                        ((1.0, 0.0), None)])
def test_heading_change_across_a_stop(back, kind):
    # walk +x, stand still for 1 s, walk on: back (reversal), sideways (turn) or ahead (none)
    vel = _velocity(120, [(10, 40, (1.0, 0.0)), (70, 100, back)])
    events = _events(_walk(make_still_clip(num_frames=120, objects=0), 0, vel))
    starts = _frames(events, "root_start", 0)
    assert len(starts) == 2 and abs(starts[1] - 70) <= 3
    changes = [(e.frame, e.kind) for e in events if e.kind in ("root_reversal", "root_turn")]
    assert changes == ([] if kind is None else [(starts[1], kind)])


def test_reversal_without_a_stop():
    clip = make_still_clip(num_frames=120, objects=0)
    n = np.arange(120)
    x = np.where(n <= 60, n, 120 - n) / 30.0  # +1 m/s until frame 60, then -1 m/s
    pos = clip.positions.copy()
    pos[0, :, :, 0] += x[:, None]
    events = _events(clip.replace(positions=pos))
    reversals = _frames(events, "root_reversal", 0)
    assert len(reversals) == 1 and abs(reversals[0] - 60) <= 2
    assert not _frames(events, "root_stop", 0) and not _frames(events, "root_reversal", 1)


def test_end_effector_speed_peak_while_standing():
    clip = make_still_clip(num_frames=120, objects=0)
    n = np.arange(120)
    speed = 1.5 * np.exp(-0.5 * ((n - 70) / 6.0) ** 2)  # m/s, one bump of the right wrist at 70
    pos = clip.positions.copy()
    pos[1, :, WRISTS[1], 1] += np.cumsum(speed) / 30.0
    events = _events(clip.replace(positions=pos))
    peaks = [(e.frame, e.joint) for e in events if e.kind == "speed_peak"]
    assert len(peaks) == 1 and abs(peaks[0][0] - 70) <= 2 and peaks[0][1] == WRISTS[1]
    assert all(e.human == 1 for e in events if e.kind == "speed_peak")


def test_still_clip_has_no_events():
    assert _events(make_still_clip(num_frames=60)) == ()


@pytest.mark.parametrize("kwargs", [dict(contact_enter=0.2), dict(stance_height=(0.1, 0.05)),
                                    dict(move_speed=(0.3, 0.1)), dict(turn_cosine=-0.9),
                                    dict(heading_seconds=0.0), dict(min_contact_seconds=-1.0)])
def test_bad_event_config(kwargs):
    with pytest.raises(ConfigError, match=str(list(kwargs)[0])):
        EventConfig(**kwargs)
