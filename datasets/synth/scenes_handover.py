"""Object scenes where the roles differ: hand-overs, joining or leaving midway, placing.

Same rules and contract as ``scenes_object.py`` (read its docstring). Longest draws are in
the comments; the tests check 8-12 s over many draws.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.rotations import yaw_rotation
from sketch2colab.datasets.synth.meshes import floor_height, grip_frames, push_frames
from sketch2colab.datasets.synth.scenes_object import carrier, pair
from sketch2colab.datasets.synth.script import ObjectTrack, frame_times, on_frame


def _arrive(rng, fps: float, low: float = 1.8, high: float = 2.4):
    arrive = 0.3 + rng.uniform(low, high)
    return arrive, (arrive + 0.2, on_frame(arrive + 1.1, fps))


def _along(yaw: float, direction: np.ndarray, distance: float) -> np.ndarray:
    """World xz of ``distance`` m along a canonical-frame ``direction`` of an object at ``yaw``."""
    return distance * (yaw_rotation(yaw) @ direction)[[0, 2]]


def handoff(rng, asset, fps, giver: int = 0, one_hand: bool = False):
    """The giver carries it towards the other, who takes it and carries it away.

    ``giver`` 0 is CORE4D's ``pass1`` (person 1 passes to person 2), 1 is ``pass2``.
    ``one_hand``: the giver carries it in one hand by its end and the taker takes it with one
    hand; otherwise the giver uses both hands and the taker one (its dominant hand).
    """
    # Longest: 0.3 + 2.4 + 1.1 + 1/15 + 1.0 + 1.1 / 0.5 + 1.0 + 1.0 + 0.2 + 0.8 / 0.4 + 0.6 = 11.87 s.
    ends = grip_frames(asset)
    g_end, t_end = (0, 1) if giver == 0 else (1, 0)
    arrive, reach_a = _arrive(rng, fps)
    up = reach_a[1] + 1.0
    yaw0 = rng.uniform(-np.pi, np.pi)
    forward = -ends[g_end].outward
    d1 = rng.uniform(0.8, 1.1)
    p1 = _along(yaw0, forward, d1)
    at_b = up + d1 / 0.5
    reach_b = (at_b + 0.1, at_b + 1.0)
    release_a = (reach_b[1] + 0.3, reach_b[1] + 1.0)
    angle = rng.uniform(-0.6, 0.6)
    d2 = rng.uniform(0.6, 0.8)
    p2 = p1 + _along(yaw0 + angle, forward, d2)
    end = release_a[1] + 0.2 + d2 / 0.4
    lift = (rng.uniform(0.7, 0.8) if one_hand else rng.uniform(0.85, 1.0)) - floor_height(asset)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach_a[1], 0.0, 0.0, yaw0, 0.0),
            (up, 0.0, 0.0, yaw0, lift), (at_b, *p1, yaw0, lift),
            (release_a[1] + 0.2, *p1, yaw0, lift), (end, *p2, yaw0 + angle, lift)]
    times = frame_times(end + 0.6, fps)
    obj = ObjectTrack.from_keys(asset, times, keys)
    actors = pair(rng, times)
    give, take = actors[giver], actors[1 - giver]
    hands = ("left", "right")
    carrier(give, obj, ends[g_end], hands[give.hand] if one_hand else "both", (0.3, arrive),
            reach_a, release_a, release_a[1] + 1.3)
    carrier(take, obj, ends[t_end], hands[take.hand], (0.8, at_b - 0.6), reach_b,
            (times[-1] + 1.0, times[-1] + 2.0), None)
    return actors, obj, {"give_hand": give.hand if one_hand else -1, "take_hand": take.hand,
                         "turn": angle}


def place(rng, asset, fps):
    """One carries it a short way and sets it down; the other then grips it where it stands."""
    # Longest: 0.3 + 2.4 + 1.1 + 1/15 + 1.0 + 1.2 / 0.5 + 1.0 + 0.8 + 1.2 + 1.5 = 11.77 s.
    ends = grip_frames(asset)
    arrive, reach = _arrive(rng, fps)
    up = reach[1] + 1.0
    yaw0 = rng.uniform(-np.pi, np.pi)
    distance = rng.uniform(0.8, 1.2)
    xz = _along(yaw0, -ends[0].outward, distance)
    down = up + distance / 0.5 + 1.0
    release = (down + 0.1, down + 0.8)
    lift = rng.uniform(0.8, 0.95) - floor_height(asset)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach[1], 0.0, 0.0, yaw0, 0.0), (up, 0.0, 0.0, yaw0, lift),
            (down - 1.0, *xz, yaw0, lift), (down, *xz, yaw0, 0.0)]
    reach_b = (release[1] + 0.3, release[1] + 1.2)
    times = frame_times(reach_b[1] + 1.5, fps)
    obj = ObjectTrack.from_keys(asset, times, keys)
    placer, joiner = pair(rng, times)
    carrier(placer, obj, ends[0], "both", (0.3, arrive), reach, release, release[1] + 1.2)
    carrier(joiner, obj, ends[1], "both", (down - 2.2, reach_b[0] - 0.1), reach_b,
            (times[-1] + 1.0, times[-1] + 2.0), None)
    return (placer, joiner), obj, {"distance": distance}


def join(rng, asset, fps):
    """Person 1 drags it backwards alone; person 2 joins, they lift and carry it together.

    Both hold the end faces high (``push_frames``), where one pulls an object along."""
    # Longest: 0.3 + 2.0 + 1.1 + 1/15 + 0.8 x 1.2 / 0.4 + 1.0 + 1/15 + 1.0 + 0.8 / 0.6 + 1.0
    # + 0.8 + 0.6 = 11.67 s.
    ends = push_frames(asset)
    arrive, reach_a = _arrive(rng, fps, 1.4, 2.0)
    yaw0 = rng.uniform(-np.pi, np.pi)
    drag = rng.uniform(0.8, 1.2)
    p1 = _along(yaw0, ends[0].outward, drag)
    dragged = reach_a[1] + drag / rng.uniform(0.4, 0.5) * 0.8
    reach_b = (dragged + 0.3, on_frame(dragged + 1.0, fps))
    up = reach_b[1] + 1.0
    carry = rng.uniform(0.5, 0.8)
    angle = rng.uniform(-0.7, 0.7)
    p2 = p1 + _along(yaw0 + angle, ends[0].outward, carry)
    moved = up + carry / 0.6
    down = moved + 1.0
    release = (down + 0.1, down + 0.8)
    lift = rng.uniform(0.8, 0.95) - floor_height(asset)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach_a[1], 0.0, 0.0, yaw0, 0.0), (dragged, *p1, yaw0, 0.0),
            (reach_b[1], *p1, yaw0, 0.0), (up, *p1, yaw0, lift), (moved, *p2, yaw0 + angle, lift),
            (down, *p2, yaw0 + angle, 0.0)]
    times = frame_times(release[1] + 0.6, fps)
    obj = ObjectTrack.from_keys(asset, times, keys)
    first, second = pair(rng, times)
    carrier(first, obj, ends[0], "both", (0.3, arrive), reach_a, release, times[-1])
    carrier(second, obj, ends[1], "both", (max(0.3, dragged - 2.6), reach_b[0] - 0.1), reach_b,
            release, times[-1])
    return (first, second), obj, {"drag": drag, "turn": angle}


def leave(rng, asset, fps):
    """They carry it together and set it down; person 2 leaves, person 1 drags it on alone
    (holding the end faces high, ``push_frames``)."""
    # Longest: 0.3 + 2.2 + 1.1 + 1/15 + 1.0 + 1.0 / 0.6 + 1.0 + 0.8 + 1.0 / 0.35 ... <= 12 s.
    ends = push_frames(asset)
    arrive, reach = _arrive(rng, fps, 1.5, 2.0)
    yaw0 = rng.uniform(-np.pi, np.pi)
    up = reach[1] + 1.0
    carry = rng.uniform(0.6, 1.0)
    p1 = _along(yaw0, ends[0].outward, carry)
    moved = up + carry / 0.6
    down = moved + 1.0
    release_b = (down + 0.1, down + 0.8)
    drag = rng.uniform(0.6, 1.0)
    p2 = p1 + _along(yaw0, ends[0].outward, drag)
    dragged = release_b[1] + 0.2 + drag / 0.45
    release_a = (dragged + 0.1, dragged + 0.8)
    lift = rng.uniform(0.8, 0.95) - floor_height(asset)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach[1], 0.0, 0.0, yaw0, 0.0), (up, 0.0, 0.0, yaw0, lift),
            (moved, *p1, yaw0, lift), (down, *p1, yaw0, 0.0), (release_b[1] + 0.2, *p1, yaw0, 0.0),
            (dragged, *p2, yaw0, 0.0)]
    times = frame_times(min(release_a[1] + 1.0, 12.0), fps)
    obj = ObjectTrack.from_keys(asset, times, keys)
    stayer, leaver = pair(rng, times)
    carrier(stayer, obj, ends[0], "both", (0.3, arrive), reach, release_a, None)
    carrier(leaver, obj, ends[1], "both", (0.3, arrive), reach, release_b, None)
    out = leaver.pose(release_b[1])
    away = rng.uniform(-1.2, 1.2)
    heading = out[2] + np.pi + away
    goal = out[:2] + 2.2 * np.array([np.sin(heading), np.cos(heading)])
    leaver.key(release_b[1] + 0.2, out)
    leaver.key(release_b[1] + 0.8, np.array([*out[:2], heading]))
    leaver.key(min(release_b[1] + 0.8 + 2.2 / 1.0, times[-1]), np.array([*goal, heading]))
    return (stayer, leaver), obj, {"drag": drag, "away": "left" if away > 0 else "right"}
