"""Object scenes (CORE4D-like: two people and one object).

Rules every scene keeps (checked by the tests): an object moves only while someone's hands
are fully on it (weight 1), and the holders' pelvis paths follow it rigidly then (their pose
relative to the object is constant); when nobody holds it the object rests on its support and
does not move: the floor (lowest vertex at y = 0) or the raised surface of ``onto_surface`` /
``take_down`` (``SceneScript.support_height``; the surface itself is not in the data, a CORE4D
sequence has one object). A grip completes on the frame grid (``script.on_frame``), so the
frame before an object first moves already has the grip at weight 1. Builders take
``(rng, asset, fps)`` and return ``(actors, track, params)``; the params name what was drawn.
Every scene lasts 8-12 s: move durations are scaled down to fit ``MOVE_BUDGET``.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.rotations import yaw_rotation
from sketch2colab.datasets.synth.actor import Actor
from sketch2colab.datasets.synth.meshes import GripFrame, floor_height, grip_frames, push_frames
from sketch2colab.datasets.synth.paths import compose_planar, heading_towards
from sketch2colab.datasets.synth.script import MAX_DURATION, ObjectTrack, frame_times, on_frame

STAND_OFF = 0.32   # m at scale 1, pelvis distance behind a grip
PUSH_OFF = 0.42    # m at scale 1, pelvis distance behind a pushed face
ARRIVE = 2.7       # s, latest arrival at the object
TAIL = 0.8 + 1.6 + 0.2  # s after the last move: release, step back, margin


def start_pose(rng: np.random.Generator, goal: np.ndarray, distance: float) -> np.ndarray:
    """A pose ``distance`` m behind ``goal`` (give or take 45 degrees), facing it."""
    angle = goal[2] + np.pi + rng.uniform(-0.8, 0.8)
    xz = goal[:2] + distance * np.array([np.sin(angle), np.cos(angle)])
    return np.array([xz[0], xz[1], heading_towards(xz, goal[:2])])


def carrier(actor: Actor, obj: ObjectTrack, grip: GripFrame, hands: str,
            arrive: tuple[float, float], reach: tuple[float, float],
            release: tuple[float, float], leave: float | None, speed: float = 1.0,
            stand_off: float = STAND_OFF) -> None:
    """A person who walks to an object's face, grips it, follows it, lets go and steps back.

    Args:
        actor: the person.
        obj: the object's track.
        grip: the face to grip.
        hands: ``both``, ``left`` or ``right``.
        arrive: (start, end) of the walk to the object, s.
        reach: the grip rises to weight 1 over this window; release: falls over this one.
        leave: time the person has stepped back after letting go (None: stays).
        speed: walking speed, m/s (sets how far away the person starts).
        stand_off: pelvis distance behind the grip at body scale 1, metres.
    """
    rel = grip.stand_pose(stand_off * actor.shape.scale)
    stand_in = compose_planar(obj.at(reach[0]), rel)
    stand_out = compose_planar(obj.at(release[1]), rel)
    start = start_pose(actor.rng, stand_in, speed * (arrive[1] - arrive[0]) * 0.8)
    for t, pose in ((0.0, start), (arrive[0], start), (arrive[1], stand_in), (reach[0], stand_in),
                    (release[1], stand_out)):
        actor.key(t, pose)
    if leave is not None:
        back = compose_planar(stand_out, np.array([0.0, -0.6, actor.rng.uniform(-0.8, 0.8)]))
        actor.key(release[1] + 0.1, stand_out)
        actor.key(leave, back)
    actor.follow(obj, rel, reach[0], release[1])
    slots = {"both": ((0, 0), (1, 1)), "left": ((0, 2),), "right": ((1, 2),)}[hands]
    for hand, slot in slots:
        actor.reach(hand, reach, release, obj.world(grip.wrists[slot]))
    actor.look((arrive[0], arrive[0] + 0.4), (reach[0] - 0.2, reach[0] + 0.3), obj.world(np.zeros(3)))


def pair(rng: np.random.Generator, times: np.ndarray) -> tuple[Actor, Actor]:
    """Two actors who look at each other by default."""
    a, b = Actor(rng, times), Actor(rng, times)
    a.partner, b.partner = b, a
    return a, b


def _shifted(grip: GripFrame, along: float) -> GripFrame:
    """The same face grip moved ``along`` m sideways (the person's left)."""
    left = np.cross([0.0, 1.0, 0.0], -grip.outward)
    return GripFrame(wrists=grip.wrists + along * left, outward=grip.outward)


def _fit(durations: list[float], budget: float) -> list[float]:
    """Durations scaled down (faster) so they sum to at most ``budget``."""
    total = sum(durations)
    return durations if total <= budget else [d * budget / total for d in durations]


def team_move(rng, asset: ObjectAsset, fps: float, moves: list[tuple[float, ...]],
              faces: tuple[GripFrame, GripFrame], start_lift: float = 0.0,
              stand_off: float = STAND_OFF, goal_look: bool = False):
    """Both walk to their faces, grip, move the object through ``moves``, let go, step back.

    Args:
        moves: ``(duration, x, z, turn, lift)`` waypoints in the object's start frame.
        faces: where persons 1 and 2 grip.
        start_lift: the object's height above the floor before it is gripped (a surface).
        goal_look: both glance at where the object goes before moving it.

    Returns:
        (actors, object track, end time of the last move).
    """
    arrive = 0.3 + rng.uniform(1.7, ARRIVE - 0.3)
    reach = (arrive + 0.2, on_frame(arrive + 1.0, fps))
    yaw0 = rng.uniform(-np.pi, np.pi)
    rot = yaw_rotation(yaw0)
    budget = MAX_DURATION - TAIL - reach[1]
    durations = _fit([m[0] for m in moves], budget)
    keys = [(0.0, 0.0, 0.0, yaw0, start_lift), (reach[1], 0.0, 0.0, yaw0, start_lift)]
    t = reach[1]
    for dt, (_, x, z, turn, lift) in zip(durations, moves):
        t += dt
        xz = (rot @ np.array([x, 0.0, z]))[[0, 2]]
        keys.append((t, *xz, yaw0 + turn, lift))
    release = (t + 0.1, t + 0.8)
    times = frame_times(release[1] + rng.uniform(1.2, 1.6), fps)
    obj = ObjectTrack.from_keys(asset, times, keys)
    actors = pair(rng, times)
    for p, actor in enumerate(actors):
        carrier(actor, obj, faces[p], "both", (0.3, arrive), reach, release, release[1] + 1.2,
                1.0, stand_off)
        if goal_look:
            goal = np.array([keys[-1][1], 0.3, keys[-1][2]])
            actor.look((reach[0], reach[0] + 0.3), (reach[1] + 0.6, reach[1] + 1.0), goal)
    return actors, obj, t


def _carry_height(rng, asset: ObjectAsset, low: float = 0.8, high: float = 1.0) -> float:
    return float(rng.uniform(low, high) - floor_height(asset))


def carry(rng, asset, fps, both_know: bool = False):
    """Lift together, carry 1-2.5 m (turning a little), put down."""
    distance, angle = rng.uniform(1.0, 2.5), rng.uniform(-np.pi, np.pi)
    turn, lift, speed = rng.uniform(-0.8, 0.8), _carry_height(rng, asset), rng.uniform(0.4, 0.75)
    x, z = distance * np.sin(angle), distance * np.cos(angle)
    moves = [(rng.uniform(0.9, 1.3), 0.0, 0.0, 0.0, lift), (distance / speed, x, z, turn, lift),
             (rng.uniform(0.9, 1.2), x, z, turn, 0.0)]
    actors, obj, _ = team_move(rng, asset, fps, moves, grip_frames(asset), goal_look=both_know)
    return actors, obj, {"speed": speed, "turn": turn, "distance": distance}


def around(rng, asset, fps):
    """Carry together along a detour to one side, as if round an obstacle, and put down."""
    distance, side = rng.uniform(1.6, 2.6), rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.0)
    lift, speed = _carry_height(rng, asset), rng.uniform(0.45, 0.75)
    leg = np.hypot(distance / 2, side)
    moves = [(rng.uniform(0.9, 1.2), 0.0, 0.0, 0.0, lift),
             (leg / speed, side, distance / 2, 0.25 * side, lift),
             (leg / speed, 0.0, distance, 0.0, lift), (rng.uniform(0.9, 1.2), 0.0, distance, 0.0, 0.0)]
    actors, obj, _ = team_move(rng, asset, fps, moves, grip_frames(asset))
    return actors, obj, {"speed": speed, "side": "left" if side > 0 else "right"}


def lift(rng, asset, fps, rotate: bool = False, low: bool = False):
    """Raise together to chest height (``rotate``: and turn it round), hold, lower.

    ``low`` turns it round on the spot barely off the floor (CORE4D's ``rot``)."""
    height = rng.uniform(0.25, 0.4) if low else rng.uniform(1.0, 1.3) - floor_height(asset)
    turn = rng.choice([-1.0, 1.0]) * np.pi if (rotate or low) else 0.0
    moves = [(rng.uniform(1.0, 1.4), 0.0, 0.0, 0.0, height),
             (rng.uniform(2.2, 3.2) if turn else rng.uniform(1.0, 2.0), 0.0, 0.0, turn, height),
             (rng.uniform(1.0, 1.3), 0.0, 0.0, turn, 0.0)]
    actors, obj, _ = team_move(rng, asset, fps, moves, grip_frames(asset))
    return actors, obj, {"turn": turn, "height": height}


def push(rng, asset, fps):
    """Both push it along the floor side by side, hands on the same side face."""
    face = push_frames(asset)[2 + int(rng.integers(2))]
    distance, speed = rng.uniform(1.0, 2.2), rng.uniform(0.35, 0.6)
    away = -face.outward
    x, z = distance * away[0], distance * away[2]
    width = float(np.ptp(asset.vertices @ np.cross([0.0, 1.0, 0.0], -face.outward)))
    along = float(np.clip(0.25 * width, 0.18, 0.3))
    faces = (_shifted(face, along), _shifted(face, -along))
    moves = [(distance / speed, x, z, rng.uniform(-0.2, 0.2), 0.0)]
    actors, obj, _ = team_move(rng, asset, fps, moves, faces, stand_off=PUSH_OFF)
    return actors, obj, {"speed": speed, "distance": distance}


def drag(rng, asset, fps):
    """Person 1 pulls it along the floor walking backwards, person 2 pushes the far end."""
    faces = push_frames(asset)
    distance, speed = rng.uniform(1.0, 2.0), rng.uniform(0.35, 0.55)
    toward = faces[0].outward
    moves = [(distance / speed, distance * toward[0], distance * toward[2], 0.0, 0.0)]
    actors, obj, _ = team_move(rng, asset, fps, moves, (faces[0], faces[1]), stand_off=PUSH_OFF)
    return actors, obj, {"speed": speed, "distance": distance}


def onto_surface(rng, asset, fps, take_down: bool = False):
    """Carry together and put it on a raised surface (``take_down``: lift it off one and put it
    on the floor). The surface is not in the data."""
    support = rng.uniform(0.45, 0.8)
    distance, angle = rng.uniform(0.8, 1.6), rng.uniform(-np.pi, np.pi)
    x, z = distance * np.sin(angle), distance * np.cos(angle)
    carry_lift = max(_carry_height(rng, asset), support + 0.08)
    start, end = (support, 0.0) if take_down else (0.0, support)
    moves = [(rng.uniform(0.9, 1.2), 0.0, 0.0, 0.0, max(start, carry_lift)),
             (distance / rng.uniform(0.45, 0.7), x, z, 0.0, carry_lift),
             (rng.uniform(0.9, 1.3), x, z, 0.0, end)]
    actors, obj, _ = team_move(rng, asset, fps, moves, grip_frames(asset), start_lift=start)
    return actors, obj, {"support": support, "height": support}
