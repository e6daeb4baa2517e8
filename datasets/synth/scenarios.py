"""Scene scripts of the built-in generator: who walks where, what the hands reach for.

Object scenes (CORE4D, one object each): ``carry`` (two people lift and carry together),
``handoff`` (one person carries two-handed, the other takes it one-handed and carries it
away), ``lift`` (two people raise it to a height and put it back), ``place`` (one person
carries it and sets it down, the other then grips it where it stands).
Person-only scenes (InterHuman): ``approach``, ``handshake``, ``pass_by``.

Rules every script keeps (checked by the tests): an object moves only while someone's hands
are fully on it (weight 1), and the holders' pelvis paths follow it rigidly then (their
pose relative to the object is constant); when nobody holds it the object rests on the floor
(lowest vertex at y = 0). The first rule holds on the frame grid, not only in continuous
time: the moment a grip completes is snapped to the first frame at or after it
(:func:`_on_frame`), so the frame before an object first moves already has the grip at
weight 1 (otherwise the lift would start between a frame with weight < 1 and the next).
Every scene lasts ``MIN_DURATION``-``MAX_DURATION`` s: the random ranges below are chosen so
the longest draw stays under ``MAX_DURATION`` (sums are in the comments). Each script draws
its parameters from the generator it is given.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.rotations import yaw_rotation
from sketch2colab.datasets.synth.body import BodyShape
from sketch2colab.datasets.synth.meshes import GripFrame, floor_height, grip_frames
from sketch2colab.datasets.synth.paths import (compose_planar, heading_towards, keyframe_track,
                                               smoothstep_window, unwrap_keys)

WALK_SPEED = 0.7    # m/s, mean walking speed of approaches
CARRY_SPEED = 0.5   # m/s, mean speed while carrying
MIN_DURATION = 8.0   # s; every scene lasts 8-12 s so ingest gets a 120-frame window
MAX_DURATION = 12.0  # s; longest draw of each scene, see the sums in the scene builders


@dataclass(frozen=True)
class PersonScript:
    """What drives one body (N frames): pelvis path and wrist targets with weights."""

    shape: BodyShape
    root: np.ndarray      # (N, 3) planar [x, z, yaw]
    targets: np.ndarray   # (2, N, 3) wrist targets (left, right), world, metres
    weights: np.ndarray   # (2, N) in [0, 1]


@dataclass(frozen=True)
class SceneScript:
    """A whole scene: two people, at most one object, labels."""

    scenario: str
    fps: float
    people: tuple[PersonScript, PersonScript]
    asset: ObjectAsset | None
    object_transforms: np.ndarray | None  # (N, 4, 4) world-from-object, float64
    action: str                           # CORE4D label "<class>_<detail>" ("" if none)
    texts: tuple[str, str, str]


@dataclass(frozen=True)
class _ObjectTrack:
    """An object's keyframed motion: planar pose (N, 3) and transforms (N, 4, 4)."""

    planar: np.ndarray
    transforms: np.ndarray
    fps: float

    def at(self, t: float) -> np.ndarray:
        """Planar pose at time ``t`` (the nearest frame)."""
        return self.planar[min(int(round(t * self.fps)), len(self.planar) - 1)]

    @classmethod
    def from_keys(cls, asset: ObjectAsset, times: np.ndarray, keys: list[tuple[float, ...]]
                  ) -> "_ObjectTrack":
        """Keys ``(t, x, z, yaw, lift)``; the object stands on the floor at lift 0."""
        key_t = np.array([k[0] for k in keys])
        values = np.array([k[1:] for k in keys], np.float64)
        values[:, 2] = np.unwrap(values[:, 2])
        track = keyframe_track(key_t, values, times)  # (N, 4)
        transforms = np.tile(np.eye(4), (len(times), 1, 1))
        transforms[:, :3, :3] = yaw_rotation(track[:, 2])
        transforms[:, :3, 3] = np.stack(
            [track[:, 0], floor_height(asset) + track[:, 3], track[:, 1]], -1)
        return cls(planar=track[:, :3], transforms=transforms, fps=1.0 / (times[1] - times[0]))

    def world(self, point: np.ndarray) -> np.ndarray:
        """(N, 3) world track of a canonical-frame point."""
        return self.transforms[:, :3, :3] @ point + self.transforms[:, :3, 3]


def _times(end: float, fps: float) -> np.ndarray:
    return np.arange(int(round(max(end, MIN_DURATION) * fps))) / fps


def _on_frame(t: float, fps: float) -> float:
    """The time of the first frame at or after ``t`` (frame k is at ``k / fps``, as in _times)."""
    return float(np.ceil(t * fps - 1e-9)) / fps


def _root_path(times, keys, follow=None) -> np.ndarray:
    """Pelvis path from planar keys ``(t, pose)``, overridden while following an object.

    ``follow = (obj, rel, t0, t1)``: during [t0, t1] the pelvis is ``obj ∘ rel``.
    """
    root = keyframe_track(np.array([k[0] for k in keys]),
                          unwrap_keys(np.stack([k[1] for k in keys])), times)
    if follow is not None:
        obj, rel, t0, t1 = follow
        mask = (times >= t0) & (times <= t1)
        root[mask] = compose_planar(obj.planar[mask], rel)
    root[:, 2] = np.unwrap(root[:, 2])
    return root


def _start_pose(rng: np.random.Generator, goal: np.ndarray, distance: float) -> np.ndarray:
    """A pose ``distance`` m behind ``goal`` (give or take 45 degrees), facing it."""
    angle = goal[2] + np.pi + rng.uniform(-0.8, 0.8)
    xz = goal[:2] + distance * np.array([np.sin(angle), np.cos(angle)])
    return np.array([xz[0], xz[1], heading_towards(xz, goal[:2])])


def _carrier(rng, shape, times, obj, grip: GripFrame, hands: str, arrive: tuple[float, float],
             reach: tuple[float, float], release: tuple[float, float], leave: float | None):
    """A person who walks to an object's end, grips it, follows it, lets go and steps back."""
    rel = grip.stand_pose(0.32 * shape.scale)
    stand_in = compose_planar(obj.at(reach[0]), rel)
    stand_out = compose_planar(obj.at(release[1]), rel)
    start = _start_pose(rng, stand_in, WALK_SPEED * (arrive[1] - arrive[0]) * 0.8)
    keys = [(0.0, start), (arrive[0], start), (arrive[1], stand_in), (reach[0], stand_in),
            (release[1], stand_out)]
    if leave is not None:
        back = compose_planar(stand_out, np.array([0.0, -0.5, rng.uniform(-0.6, 0.6)]))
        keys += [(release[1] + 0.1, stand_out), (leave, back)]
    root = _root_path(times, keys, (obj, rel, reach[0], release[1]))
    weight = smoothstep_window(times, reach, release)
    targets, weights = np.zeros((2, len(times), 3)), np.zeros((2, len(times)))
    slots = ((0, 0), (1, 1)) if hands == "both" else ((1, 2),)
    for hand, slot in slots:
        targets[hand], weights[hand] = obj.world(grip.wrists[slot]), weight
    return PersonScript(shape=shape, root=root, targets=targets, weights=weights)


def _shapes(rng: np.random.Generator) -> tuple[BodyShape, BodyShape]:
    return BodyShape(float(rng.uniform(0.92, 1.08))), BodyShape(float(rng.uniform(0.92, 1.08)))


def _two_carrier_scene(rng, asset, fps, carry: bool):
    """``carry`` (lift, move together, put down) or ``lift`` (raise, hold, put down)."""
    # Longest draw (carry): 0.3 + 2.6 + 1.1 + 1/15 + 1.3 + 1.4 / 0.5 + 1.3 + 0.9 + 1.5 = 11.87 s;
    # lift: the same with at most 2.0 s of holding up instead of 2.8 s of carrying.
    ends = grip_frames(asset)
    arrive = 0.3 + rng.uniform(2.0, 2.6)
    reach = (arrive + 0.2, _on_frame(arrive + 1.1, fps))
    height = rng.uniform(0.85, 1.0) if carry else rng.uniform(1.0, 1.25)
    lift = height - floor_height(asset)
    up = reach[1] + rng.uniform(1.0, 1.3)
    yaw0 = rng.uniform(-np.pi, np.pi)
    if carry:
        distance, angle = rng.uniform(0.9, 1.4), rng.uniform(-np.pi, np.pi)
        move_end = up + distance / CARRY_SPEED
        x, z = distance * np.sin(angle), distance * np.cos(angle)
        turn = rng.uniform(-0.5, 0.5)
    else:
        move_end, x, z, turn = up + rng.uniform(1.0, 2.0), 0.0, 0.0, 0.0
    down = move_end + rng.uniform(1.0, 1.3)
    release = (down + 0.1, down + 0.9)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach[1], 0.0, 0.0, yaw0, 0.0), (up, 0.0, 0.0, yaw0, lift),
            (move_end, x, z, yaw0 + turn, lift), (down, x, z, yaw0 + turn, 0.0)]
    times = _times(release[1] + 1.5, fps)
    obj = _ObjectTrack.from_keys(asset, times, keys)
    shapes = _shapes(rng)
    people = tuple(
        _carrier(rng, shapes[p], times, obj, ends[p], "both", (0.3, arrive), reach, release,
                 release[1] + 1.3) for p in range(2))
    return people, obj


def _handoff_scene(rng, asset, fps):
    """A carries two-handed towards B; B takes it one-handed and carries it away."""
    # Longest draw: 0.3 + 2.4 + 1.1 + 1/15 + 1.0 + 1.1 / 0.5 + 1.0 + 1.0 + 0.2 + 0.8 / 0.4 + 0.6
    # = 11.87 s.
    ends = grip_frames(asset)
    arrive = 0.3 + rng.uniform(1.8, 2.4)
    reach_a = (arrive + 0.2, _on_frame(arrive + 1.1, fps))
    up = reach_a[1] + 1.0
    yaw0 = rng.uniform(-np.pi, np.pi)
    forward = -ends[0].outward  # canonical direction A walks in
    d1 = rng.uniform(0.8, 1.1)
    p1 = d1 * (yaw_rotation(yaw0) @ forward)[[0, 2]]
    at_b = up + d1 / CARRY_SPEED
    reach_b = (at_b + 0.1, at_b + 1.0)
    release_a = (reach_b[1] + 0.3, reach_b[1] + 1.0)
    angle = yaw0 + rng.uniform(-0.6, 0.6)
    d2 = rng.uniform(0.6, 0.8)
    p2 = p1 + d2 * (yaw_rotation(angle) @ forward)[[0, 2]]
    end = release_a[1] + 0.2 + d2 / (0.8 * CARRY_SPEED)
    lift = rng.uniform(0.85, 1.0) - floor_height(asset)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach_a[1], 0.0, 0.0, yaw0, 0.0),
            (up, 0.0, 0.0, yaw0, lift), (at_b, *p1, yaw0, lift),
            (release_a[1] + 0.2, *p1, yaw0, lift), (end, *p2, yaw0, lift)]
    times = _times(end + 0.6, fps)
    obj = _ObjectTrack.from_keys(asset, times, keys)
    shapes = _shapes(rng)
    giver = _carrier(rng, shapes[0], times, obj, ends[0], "both", (0.3, arrive), reach_a,
                     release_a, release_a[1] + 1.3)
    taker = _carrier(rng, shapes[1], times, obj, ends[1], "right", (0.8, at_b - 0.6), reach_b,
                     (times[-1] + 1.0, times[-1] + 2.0), None)
    return (giver, taker), obj


def _place_scene(rng, asset, fps):
    """A carries the object a short way and sets it down; B then grips it where it stands."""
    # Longest draw: 0.3 + 2.4 + 1.1 + 1/15 + 1.0 + 1.2 / 0.5 + 1.0 + 0.8 + 1.2 + 1.5 = 11.77 s.
    ends = grip_frames(asset)
    arrive = 0.3 + rng.uniform(1.8, 2.4)
    reach = (arrive + 0.2, _on_frame(arrive + 1.1, fps))
    up = reach[1] + 1.0
    yaw0 = rng.uniform(-np.pi, np.pi)
    distance = rng.uniform(0.8, 1.2)
    xz = distance * (yaw_rotation(yaw0) @ -ends[0].outward)[[0, 2]]
    move_end = up + distance / CARRY_SPEED
    down = move_end + 1.0
    release = (down + 0.1, down + 0.8)
    lift = rng.uniform(0.8, 0.95) - floor_height(asset)
    keys = [(0.0, 0.0, 0.0, yaw0, 0.0), (reach[1], 0.0, 0.0, yaw0, 0.0), (up, 0.0, 0.0, yaw0, lift),
            (move_end, *xz, yaw0, lift), (down, *xz, yaw0, 0.0)]
    reach_b = (release[1] + 0.3, release[1] + 1.2)
    times = _times(reach_b[1] + 1.5, fps)
    obj = _ObjectTrack.from_keys(asset, times, keys)
    shapes = _shapes(rng)
    placer = _carrier(rng, shapes[0], times, obj, ends[0], "both", (0.3, arrive), reach, release,
                      release[1] + 1.2)
    joiner = _carrier(rng, shapes[1], times, obj, ends[1], "both", (down - 2.2, reach_b[0] - 0.1),
                      reach_b, (times[-1] + 1.0, times[-1] + 2.0), None)
    return (placer, joiner), obj


def _idle(shape: BodyShape, times: np.ndarray, root: np.ndarray) -> PersonScript:
    n = len(times)
    return PersonScript(shape=shape, root=root, targets=np.zeros((2, n, 3)), weights=np.zeros((2, n)))


def _approach_scene(rng, fps):
    """Two people walk towards each other and stop at talking distance."""
    gap, start_gap = rng.uniform(1.0, 1.4), rng.uniform(4.0, 5.5)
    yaw = rng.uniform(-np.pi, np.pi)
    walk = (rng.uniform(0.3, 1.0), 0.0)
    walk = (walk[0], walk[0] + (start_gap - gap) / (2 * 0.8 * WALK_SPEED))
    times = _times(walk[1] + rng.uniform(2.0, 3.5), fps)
    people = []
    for p, shape in enumerate(_shapes(rng)):
        sign = 1.0 if p == 0 else -1.0
        facing = yaw + (0.0 if p == 0 else np.pi)
        fwd = np.array([np.sin(yaw), np.cos(yaw)])
        start = np.array([*(-sign * start_gap / 2 * fwd), facing])
        stop = np.array([*(-sign * gap / 2 * fwd), facing])
        delay = 0.0 if p == 0 else rng.uniform(0.0, 0.6)
        root = _root_path(times, [(0.0, start), (walk[0] + delay, start), (walk[1] + delay, stop)])
        people.append(_idle(shape, times, root))
    return tuple(people)


def _handshake_scene(rng, fps):
    """Walk up to each other, shake right hands, let go and step back."""
    gap = rng.uniform(0.72, 0.82)
    start_gap = rng.uniform(3.0, 4.0)
    yaw = rng.uniform(-np.pi, np.pi)
    fwd = np.array([np.sin(yaw), np.cos(yaw)])
    walk = (0.4, 0.4 + (start_gap - gap) / (2 * 0.8 * WALK_SPEED))
    reach, shake = (walk[1] + 0.1, walk[1] + 1.0), rng.uniform(1.2, 2.0)
    release = (reach[1] + shake, reach[1] + shake + 0.8)
    leave = release[1] + 1.4
    times = _times(leave + 0.5, fps)
    shapes = _shapes(rng)
    height = 0.55 * (shapes[0].scale + shapes[1].scale)
    meet = np.array([0.0, height, 0.0]) + np.zeros((len(times), 3))
    meet[:, 1] += 0.03 * np.sin(2 * np.pi * 2.5 * (times - reach[1])) * smoothstep_window(
        times, (reach[1], reach[1] + 0.2), (release[0] - 0.2, release[0]))
    people = []
    for p, shape in enumerate(shapes):
        sign = 1.0 if p == 0 else -1.0
        facing = yaw + (0.0 if p == 0 else np.pi)
        start = np.array([*(-sign * start_gap / 2 * fwd), facing])
        stop = np.array([*(-sign * gap / 2 * fwd), facing])
        back = np.array([*(-sign * (gap / 2 + 0.5) * fwd), facing])
        root = _root_path(times, [(0.0, start), (walk[0], start), (walk[1], stop),
                                  (release[1], stop), (leave, back)])
        targets, weights = np.zeros((2, len(times), 3)), np.zeros((2, len(times)))
        targets[1] = meet - sign * 0.03 * np.array([fwd[0], 0.0, fwd[1]])
        weights[1] = smoothstep_window(times, reach, release)
        people.append(PersonScript(shape=shape, root=root, targets=targets, weights=weights))
    return tuple(people)


def _pass_by_scene(rng, fps):
    """Two people walk past each other in opposite directions."""
    length, side = rng.uniform(4.0, 5.5), rng.uniform(0.35, 0.5)
    yaw = rng.uniform(-np.pi, np.pi)
    fwd, left = np.array([np.sin(yaw), np.cos(yaw)]), np.array([np.cos(yaw), -np.sin(yaw)])
    walk = (0.5, 0.5 + length / WALK_SPEED)
    times = _times(walk[1] + 1.0, fps)
    people = []
    for p, shape in enumerate(_shapes(rng)):
        sign = 1.0 if p == 0 else -1.0
        facing = yaw + (0.0 if p == 0 else np.pi)
        offset = sign * side * left
        start = np.array([*(offset - sign * length / 2 * fwd), facing])
        stop = np.array([*(offset + sign * length / 2 * fwd), facing])
        root = _root_path(times, [(0.0, start), (walk[0], start), (walk[1], stop)])
        people.append(_idle(shape, times, root))
    return tuple(people)


_OBJECT_SCENES: dict[str, tuple[Callable, str, tuple[str, str, str]]] = {
    "carry": (lambda r, a, f: _two_carrier_scene(r, a, f, carry=True), "move1_carry_together",
              ("two people lift the {o} together and carry it", "two persons carry a {o}",
               "the pair picks up the {o}, moves it and puts it down")),
    "lift": (lambda r, a, f: _two_carrier_scene(r, a, f, carry=False), "raise_lift_together",
             ("two people raise the {o} to chest height and lower it",
              "two persons lift a {o} up and put it back", "the pair raises the {o}")),
    "handoff": (_handoff_scene, "pass1_handoff",
                ("one person carries the {o} and hands it over", "a person passes a {o} to another",
                 "the second person takes the {o} with one hand and carries it away")),
    "place": (_place_scene, "move2_place",
              ("one person carries the {o} and sets it down", "a person places a {o}",
               "the {o} is put down and the other person grips it")),
}

_PERSON_SCENES: dict[str, tuple[Callable, tuple[str, str, str]]] = {
    "approach": (_approach_scene, ("two people walk towards each other and stop",
                                   "two persons approach each other", "the pair meets face to face")),
    "handshake": (_handshake_scene, ("two people walk up to each other and shake hands",
                                     "two persons shake right hands", "the pair meets, shakes hands and steps back")),
    "pass_by": (_pass_by_scene, ("two people walk past each other", "two persons pass by each other",
                                 "the pair crosses paths walking in opposite directions")),
}

OBJECT_SCENARIOS: tuple[str, ...] = tuple(_OBJECT_SCENES)
PERSON_SCENARIOS: tuple[str, ...] = tuple(_PERSON_SCENES)


def object_scene(name: str, rng: np.random.Generator, fps: float, asset: ObjectAsset) -> SceneScript:
    """Script one of :data:`OBJECT_SCENARIOS` with ``asset`` (CORE4D-style, one object)."""
    build, action, texts = _OBJECT_SCENES[name]
    people, obj = build(rng, asset, fps)
    return SceneScript(scenario=name, fps=fps, people=people, asset=asset,
                       object_transforms=obj.transforms, action=action,
                       texts=tuple(t.format(o=asset.category) for t in texts))


def person_scene(name: str, rng: np.random.Generator, fps: float) -> SceneScript:
    """Script one of :data:`PERSON_SCENARIOS` (InterHuman-style, no object)."""
    build, texts = _PERSON_SCENES[name]
    return SceneScript(scenario=name, fps=fps, people=build(rng, fps), asset=None,
                       object_transforms=None, action="", texts=texts)
