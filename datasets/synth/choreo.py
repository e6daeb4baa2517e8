"""Reusable pieces of choreography for the scene builders: placements, walks, gestures.

Gesture points are chest-frame wrist positions relative to the shoulder (``Actor.gesture``):
+X the body's left, +Y up, +Z forward, metres at body scale 1 (scaled by the actor's height).
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.synth.actor import Actor
from sketch2colab.datasets.synth.arms import side_of
from sketch2colab.datasets.synth.paths import heading_towards, keyframe_track


def facing_line(yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit forward and left vectors (xz) of a line at heading ``yaw``."""
    return np.array([np.sin(yaw), np.cos(yaw)]), np.array([np.cos(yaw), -np.sin(yaw)])


def opposed(yaw: float, gap: float, offset: float = 0.0) -> list[np.ndarray]:
    """Poses ``[x, z, yaw]`` of two people facing each other ``gap`` m apart along ``yaw``;
    person 0 faces ``yaw``; ``offset`` moves both sideways."""
    fwd, left = facing_line(yaw)
    return [np.array([*(-gap / 2 * fwd + offset * left), yaw]),
            np.array([*(gap / 2 * fwd + offset * left), yaw + np.pi])]


def face(pose: np.ndarray, point: np.ndarray) -> np.ndarray:
    """``pose`` turned to face the floor point ``point`` (xz)."""
    return np.array([pose[0], pose[1], heading_towards(pose[:2], point)])


CRUISE = 0.7  # mean over peak speed of a keyed move (``paths.cruise`` with its 0.3 ramps)


def walk_time(distance: float, speed: float) -> float:
    """Seconds to walk ``distance`` m cruising at ``speed`` m/s (at least 0.6 s)."""
    return max(distance / (CRUISE * speed), 0.6)


def walk(actor: Actor, t0: float, start: np.ndarray, stop: np.ndarray, speed: float) -> float:
    """Keys for standing at ``start`` until ``t0`` then walking to ``stop`` cruising at
    ``speed`` m/s; returns the arrival time."""
    t1 = t0 + walk_time(float(np.linalg.norm(stop[:2] - start[:2])), speed)
    actor.key(t0, start)
    actor.key(t1, stop)
    return t1


def pace(actor: Actor, t0: float, rng: np.random.Generator, look_at: np.ndarray,
         reach: tuple[float, float] = (0.2, 0.45)) -> float:
    """A step or two to a new spot ``reach`` m away (any direction), ending turned towards the
    floor point ``look_at``; returns when it ends. Keys only (before the path is fixed)."""
    pose = actor.pose(t0)
    angle = rng.uniform(-np.pi, np.pi)
    xz = pose[:2] + rng.uniform(*reach) * np.array([np.sin(angle), np.cos(angle)])
    t1 = t0 + rng.uniform(0.8, 1.3)
    actor.key(t0, pose)
    actor.key(t1, np.array([*xz, pose[2] + np.angle(np.exp(1j * (heading_towards(xz, look_at) - pose[2])))]))
    return t1


def walk_off(actor: Actor, t0: float, rng: np.random.Generator, distance: tuple[float, float],
             speed: float) -> float:
    """Turn away (90-180 degrees either way) and walk off; returns the arrival time."""
    pose = actor.pose(t0)
    heading = pose[2] + rng.choice([-1.0, 1.0]) * rng.uniform(0.5 * np.pi, 0.95 * np.pi)
    turned = np.array([*pose[:2], heading])
    actor.key(t0, pose)
    actor.key(t0 + 0.6, turned)
    goal = pose[:2] + rng.uniform(*distance) * np.array([np.sin(heading), np.cos(heading)])
    return walk(actor, t0 + 0.6, turned, np.array([*goal, heading]), speed)


def wave(actor: Actor, hand: int, t0: float, t1: float, rng: np.random.Generator) -> dict:
    """Raise the hand above the shoulder and wave it side to side (about 2 Hz)."""
    s, scale = side_of(hand), actor.shape.scale
    freq = rng.uniform(1.6, 2.4)
    phase = 2 * np.pi * freq * (actor.times - t0)
    base = np.array([s * 0.22, 0.36, 0.16]) * scale
    points = base + np.stack([0.09 * np.sin(phase), 0.015 * np.cos(2 * phase),
                              np.zeros(actor.n)], -1) * scale
    actor.gesture(hand, (t0, t0 + 0.45), (t1 - 0.4, t1), points)
    actor.wrist(hand, (t0, t0 + 0.45), (t1 - 0.4, t1), flex=-0.3 + 0.35 * np.sin(phase),
                twist=0.9)
    return {"wave_hand": hand}


def point_at(actor: Actor, hand: int, t0: float, t1: float, direction: np.ndarray) -> None:
    """Point with a straight arm along the world ``direction`` (3,), chest frame at the moment."""
    d = direction / np.linalg.norm(direction)
    local = actor.to_chest(d) * 0.92 * actor.arm_length(hand)
    actor.gesture(hand, (t0, t0 + 0.4), (t1 - 0.4, t1), local)
    actor.wrist(hand, (t0, t0 + 0.4), (t1 - 0.4, t1), flex=-0.2)


def beats(actor: Actor, hands: tuple[int, ...], t0: float, t1: float,
          rng: np.random.Generator) -> None:
    """Talking hands: strokes between held points in front of the body every 0.3-0.7 s."""
    scale = actor.shape.scale
    keys = [t0]
    while keys[-1] < t1:
        keys.append(keys[-1] + rng.uniform(0.3, 0.7))
    keys = np.minimum(np.array(keys), t1)
    for hand in hands:
        s = side_of(hand)
        centre = np.array([-s * 0.06, -0.22, 0.30])
        points = centre + rng.uniform([-0.14, -0.1, -0.08], [0.14, 0.16, 0.1], (len(keys), 3))
        track = keyframe_track(keys, points * scale, actor.times)
        actor.gesture(hand, (t0, t0 + 0.4), (t1 - 0.4, t1), track)
        flex = keyframe_track(keys, rng.uniform(-0.4, 0.3, (len(keys), 1)), actor.times)[:, 0]
        actor.wrist(hand, (t0, t0 + 0.4), (t1 - 0.4, t1), flex=flex, twist=0.6)


def nod(actor: Actor, t0: float, t1: float, target: np.ndarray, count: int) -> None:
    """Look at ``target`` (N, 3) nodding ``count`` times between t0 and t1."""
    phase = np.clip((actor.times - t0) / max(t1 - t0, 1e-6), 0.0, 1.0)
    offset = np.zeros((actor.n, 3))
    offset[:, 1] = -0.12 * np.sin(np.pi * count * phase) ** 2
    actor.look((t0 - 0.2, t0), (t1, t1 + 0.2), target + offset)


def sit_down(actor: Actor, t0: float, duration: float, back: float) -> None:
    """Sit on an unseen seat behind the pelvis: the pelvis lowers and moves ``back`` m while
    the feet stay (their stance moves forward by as much), the trunk leaning forward."""
    on = (t0, t0 + duration)
    actor.add("sit", on, (1e9, 1e9 + 1), 1.0)
    actor.add("bend", (t0, t0 + 0.45 * duration), (t0 + 0.55 * duration, t0 + duration + 0.3), 0.45)
    for foot in (0, 1):
        actor.stance(foot, on, (1e9, 1e9 + 1), [0.0, back + 0.18 * actor.shape.scale, 0.0])


def stand_up(actor: Actor, t0: float, duration: float, back: float) -> None:
    """The reverse of :func:`sit_down` (lean forward, rise, feet back under the body)."""
    on = (t0, t0 + duration)
    actor.add("sit", on, (1e9, 1e9 + 1), -1.0)
    actor.add("bend", (t0 - 0.3, t0 + 0.4 * duration), (t0 + 0.5 * duration, t0 + duration), 0.5)
    for foot in (0, 1):
        actor.stance(foot, on, (1e9, 1e9 + 1), [0.0, -(back + 0.18 * actor.shape.scale), 0.0])


def speed_word(speed: float) -> str:
    """``slowly`` / ``at an easy pace`` / ``quickly`` for a walking speed in m/s."""
    return "slowly" if speed < 0.95 else ("quickly" if speed > 1.25 else "at an easy pace")
