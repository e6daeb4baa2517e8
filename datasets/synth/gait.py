"""Footstep planning for the generator: planted feet that roll heel to toe and never slide.

Each foot is a rigid body with three points (body frame of the foot: +Z along the foot, +Y
up): the **toe joint** T (the skeleton's ``*_foot`` joint, ``FootGeometry.toe_height``
above the sole), the **heel** H on the sole ``heel_back`` behind T, and the ankle, rigidly
offset from T as in the rest skeleton. A foot pose is T's position, the heading (yaw) and a
pitch φ (toes up > 0).

Where feet go (deterministic): the script gives, per frame, where each foot would stand
relative to the pelvis (``stance``: ``[x, z, yaw]`` of T's floor point, body frame);
composed with the pelvis path it is the foot's *desired* floor pose D_f(t). Wherever a D_f
moves or turns, the interval is split into ``m`` equal step slots of length Δ (the natural
cadence for its peak speed, ``_slot_count``); in slot k one
foot (alternating, the one on the side of travel first) lifts at ``t0 + (k + 0.1)Δ`` and
lands at ``t0 + (k + 1)Δ`` on D_f half a slot later (the last two steps on the final pose).
A step whose target is within ``SKIP_DISTANCE`` / ``SKIP_TURN`` of where the foot stands is
not taken. Between steps a foot is planted and its toe joint does not move at all.

One step of one foot, in four phases:

1. **flat**: sole on the floor (T at ``toe_height``, φ = 0);
2. **heel-off** (the last ``HEEL_OFF`` of a slot before lift-off, forward steps only): the
   heel rises, the foot pitching about T down to ``-TOE_OFF_PITCH`` (T fixed, the toes
   stay flat: the toe joint bends by -φ);
3. **swing** (0.9 Δ): T's height rises over the first quarter and falls over the last
   quarter of the swing (``SWING_RISE``) by ``clearance`` (6-10 cm, larger for longer steps),
   its floor position moves within ``SWING_MOVE`` only (minimum-jerk), so T is clear of the
   floor whenever it moves fast; pitch and heading blend to the landing values;
4. **heel strike** (``ROLL`` of a slot): the heel touches at D_f with the toes up by
   ``HEEL_STRIKE_PITCH`` and the foot rolls about the heel down to flat.

Pitches scale with the step's forward length (side and backward steps lift flat). Scripted
lifts (``add_lifts``: a hop, a kick, a knee raise) are swings that put the foot back where it
stood, with their own height and a forward excursion of the toe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from sketch2colab.datasets.rotations import A2R, yaw_rotation
from sketch2colab.datasets.synth.paths import compose_planar, min_jerk

MIN_SLOT = 0.28             # s, shortest step
MAX_SLOT = 0.62             # s, longest step
TURN_PER_STEP = 0.55        # rad of heading change per step at most
TOE_OFF_PITCH = 0.55        # rad, heel raised at lift-off of a full-length step
HEEL_STRIKE_PITCH = 0.28    # rad, toes up at heel strike of a full-length step
HEEL_OFF = 0.35             # fraction of a slot
ROLL = 0.22                 # fraction of a slot
SKIP_DISTANCE = 0.03        # m
SKIP_TURN = 0.1             # rad
SWING_MOVE = (0.08, 0.95)   # part of the swing in which the toe moves along the floor
SWING_RISE = 0.25           # part of the swing over which the toe rises (and at the end falls)


@dataclass(frozen=True)
class FootGeometry:
    """One person's foot: toe joint, heel and ankle (metres, scaled with the body).

    Attributes:
        toe_to_ankle: (2, 3) ankle minus toe joint in the rest pose (left, right).
        toe_height: toe-joint height above the sole with the foot flat.
        heel_back: heel contact point behind the toe joint, along the foot.
    """

    toe_to_ankle: np.ndarray
    toe_height: float
    heel_back: float


@dataclass(frozen=True)
class FootPlan:
    """Per-frame poses of both feet (index 0 left, 1 right), N frames.

    Attributes:
        toes: (2, N, 3) toe-joint positions, metres.
        ankles: (2, N, 3) ankle positions, metres.
        rotations: (2, N, 3, 3) global foot (ankle joint) rotations.
        toe_bend: (2, N) toe-joint bend relative to the foot, radians (>= 0 while the heel
            is raised).
        stance: (2, N) bool, True while the toe joint is planted (flat or heel-off).
        support: (2, N) in [0, 1], how much the foot bears weight (1 planted, 0 swinging).
    """

    toes: np.ndarray
    ankles: np.ndarray
    rotations: np.ndarray
    toe_bend: np.ndarray
    stance: np.ndarray
    support: np.ndarray


@dataclass(frozen=True)
class _Step:
    lift: float
    land: float
    start: np.ndarray   # (3,) floor pose [x, z, yaw] of T before
    end: np.ndarray     # (3,) after
    toe_off: float      # rad
    strike: float       # rad
    clearance: float    # m
    kick: float = 0.0   # m, forward excursion of the toe at mid-swing (a kick or knee lift)


def _moving_intervals(desired: np.ndarray, fps: float) -> list[tuple[int, int]]:
    """Frame ranges ``[n0, n1]`` where either desired foot pose moves or turns (dilated)."""
    speed = np.linalg.norm(np.diff(desired[..., :2], axis=1), axis=-1).max(0) * fps
    turn = np.abs(np.diff(desired[..., 2], axis=1)).max(0) * fps
    moving = binary_dilation(np.concatenate([(speed > 0.01) | (turn > 0.03), [False]]), iterations=2)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(int), [0]])))
    n = desired.shape[1]
    return [(int(a), int(min(b, n - 1))) for a, b in zip(edges[::2], edges[1::2])]


def stride(step_length: float, speed: float) -> float:
    """Step length (m) at walking ``speed`` (m/s): longer steps when faster (0.6-1.35 x)."""
    return step_length * float(np.clip(0.55 + 0.45 * speed / 1.2, 0.6, 1.35))


def _slot_count(desired: np.ndarray, duration: float, step_length: float, fps: float) -> int:
    """Number of steps for one moving interval of the desired poses (2, n, 3).

    The cadence is the natural one at the interval's peak speed (one :func:`stride` per slot,
    slots of ``MIN_SLOT``-``MAX_SLOT``), with enough steps that none is longer than 1.1
    strides or turns more than ``TURN_PER_STEP``; at least two.
    """
    steps = np.linalg.norm(np.diff(desired[..., :2], axis=1), axis=-1)  # (2, n-1)
    turn = np.abs(np.diff(desired[..., 2], axis=1)).sum(1).max()
    peak = float(steps.max(initial=0.0)) * fps
    length = stride(step_length, peak)
    natural = np.clip(length / max(peak, 1e-6), MIN_SLOT, MAX_SLOT)
    m = max(2, int(round(duration / natural)), int(np.ceil(turn / TURN_PER_STEP)) + 1,
            int(np.ceil(steps.sum(1).max() / (1.1 * length))) + 1)
    if duration / m < MIN_SLOT:
        m = max(2, int(duration / MIN_SLOT))
    return m


def _interp(times: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, times, values[:, d]) for d in range(values.shape[1])])


def _make_step(lift: float, land: float, start: np.ndarray, end: np.ndarray,
               step_length: float) -> _Step:
    heading = np.array([np.sin(start[2]), np.cos(start[2])])
    forward = float((end[:2] - start[:2]) @ heading)
    length = float(np.linalg.norm(end[:2] - start[:2]))
    amount = np.clip(forward / (2.0 * step_length), 0.0, 1.0)
    return _Step(lift, land, start, end, TOE_OFF_PITCH * amount, HEEL_STRIKE_PITCH * amount,
                 0.06 + 0.04 * min(1.0, length / (2.0 * step_length)))


def plan_steps(desired: np.ndarray, times: np.ndarray, step_length: float
               ) -> tuple[list[list[_Step]], np.ndarray]:
    """The step list of each foot (module rule) and the initial floor poses (2, 3)."""
    fps = 1.0 / (times[1] - times[0])
    current = [desired[f, 0].copy() for f in range(2)]
    steps: list[list[_Step]] = [[], []]
    for n0, n1 in _moving_intervals(desired, fps):
        t0, t1 = times[n0], times[n1]
        m = _slot_count(desired[:, n0:n1 + 1], t1 - t0, step_length, fps)
        slot = (t1 - t0) / m
        travel = desired[:, n1, :2].mean(0) - desired[:, n0, :2].mean(0)
        yaw0 = desired[:, n0, 2].mean()
        lead = 0 if travel @ np.array([np.cos(yaw0), -np.sin(yaw0)]) >= 0 else 1
        for k in range(m):
            foot = (lead + k) % 2
            centre = t1 if k >= m - 2 else min(t0 + (k + 1.5) * slot, t1)
            target = _interp(times, desired[foot], centre)
            if (np.linalg.norm(target[:2] - current[foot][:2]) < SKIP_DISTANCE
                    and abs(target[2] - current[foot][2]) < SKIP_TURN and k < m - 2):
                continue
            if np.linalg.norm(target[:2] - current[foot][:2]) < 1e-6 and target[2] == current[foot][2]:
                continue
            steps[foot].append(_make_step(t0 + (k + 0.1) * slot, t0 + (k + 1.0) * slot,
                                          current[foot], target, step_length))
            current[foot] = target
    return steps, desired[:, 0].copy()


def add_lifts(steps: list[list[_Step]], first: np.ndarray, lifts: np.ndarray) -> None:
    """Insert scripted foot lifts (in place): rows ``[foot, t0, t1, height, kick]`` lift a
    planted foot off and put it back where it stood (a hop, a kick, a knee raise)."""
    for foot, t0, t1, height, kick in lifts:
        foot = int(foot)
        before = [s for s in steps[foot] if s.land <= t0]
        if any(s.lift < t1 and s.land > t0 for s in steps[foot]):
            raise ValueError(f"a scripted foot lift at {t0:.2f}-{t1:.2f} s overlaps a step")
        pose = before[-1].end if before else first[foot]
        steps[foot].append(_Step(float(t0), float(t1), pose, pose, 0.0, 0.0, float(height), float(kick)))
        steps[foot].sort(key=lambda s: s.lift)


def _pitched(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(..., 3, 3) foot rotation: heading ``yaw`` then toes up by ``pitch``."""
    axis = np.zeros((*pitch.shape, 3))
    axis[..., 0] = -pitch
    return yaw_rotation(yaw) @ A2R(axis)


def _heel_pivot_toe(pose: np.ndarray, pitch: np.ndarray, geo: FootGeometry) -> np.ndarray:
    """(K, 3) toe-joint positions of a foot rolling about its heel (heel on the floor)."""
    heading = np.array([np.sin(pose[2]), 0.0, np.cos(pose[2])])
    up = geo.toe_height * np.cos(pitch) + geo.heel_back * np.sin(pitch)
    along = -geo.toe_height * np.sin(pitch) + geo.heel_back * np.cos(pitch) - geo.heel_back
    base = np.array([pose[0], 0.0, pose[1]])
    return base + along[:, None] * heading + up[:, None] * np.array([0.0, 1.0, 0.0])


def _foot_track(times: np.ndarray, first: np.ndarray, steps: list[_Step], geo: FootGeometry):
    """Per-frame toe position (N, 3), yaw, pitch, toe bend, stance and support (N,) each."""
    n = len(times)
    slot_of = [s.land - s.lift for s in steps]
    toe = np.tile([first[0], geo.toe_height, first[1]], (n, 1)).astype(np.float64)
    yaw, pitch, bend = np.full(n, first[2], np.float64), np.zeros(n), np.zeros(n)
    stance, support = np.ones(n, bool), np.ones(n)
    previous_land = -np.inf
    for step, swing in zip(steps, slot_of):
        slot = swing / 0.9
        after = times >= step.lift
        toe[after] = [step.end[0], geo.toe_height, step.end[1]]
        yaw[after] = step.end[2]
        heel = min(HEEL_OFF * slot, max(step.lift - previous_land - ROLL * slot, 0.0))
        if step.toe_off > 0.0 and heel > 0.0:
            w = (times >= step.lift - heel) & (times < step.lift)
            u = min_jerk((times[w] - step.lift + heel) / heel)
            pitch[w], bend[w] = -step.toe_off * u, step.toe_off * u
            support[w] = 1.0 - 0.7 * u
        w = (times >= step.lift) & (times < step.land)
        u = (times[w] - step.lift) / swing
        land_pitch = np.full(1, step.strike)
        land_toe = _heel_pivot_toe(step.end, land_pitch, geo)[0]
        ease = min_jerk((u - SWING_MOVE[0]) / (SWING_MOVE[1] - SWING_MOVE[0]))[:, None]
        rise = np.minimum(min_jerk(u / SWING_RISE), min_jerk((1.0 - u) / SWING_RISE))
        start_toe = np.array([step.start[0], geo.toe_height, step.start[1]])
        heading = np.array([np.sin(step.start[2]), 0.0, np.cos(step.start[2])])
        toe[w] = start_toe + ease * (land_toe - start_toe) + step.kick * rise[:, None] * heading
        toe[w, 1] = (start_toe[1] + min_jerk(u) * (land_toe[1] - start_toe[1])
                     + step.clearance * rise)
        yaw[w] = step.start[2] + min_jerk(u) * (step.end[2] - step.start[2])
        pitch[w] = -step.toe_off + min_jerk(u) * (step.strike + step.toe_off)
        bend[w] = step.toe_off * (1.0 - min_jerk(u / 0.3))
        stance[w], support[w] = False, 0.0
        roll = ROLL * slot
        w = (times >= step.land) & (times < step.land + roll)
        u = min_jerk((times[w] - step.land) / roll)
        pitch[w] = step.strike * (1.0 - u)
        toe[w] = _heel_pivot_toe(step.end, pitch[w], geo)
        stance[w], support[w] = step.strike == 0.0, 0.3 + 0.7 * u
        previous_land = step.land
    return toe, yaw, pitch, bend, stance, support


def plan_footsteps(root: np.ndarray, stance: np.ndarray, times: np.ndarray,
                   geometry: FootGeometry, step_length: float,
                   heel: np.ndarray | None = None, lifts: np.ndarray | None = None) -> FootPlan:
    """Plan both feet under a pelvis path (module docstring).

    Args:
        root: (N, 3) pelvis planar path ``[x, z, yaw]`` (yaw unwrapped).
        stance: (2, N, 3) where each toe joint's floor point stands relative to the pelvis,
            ``[x, z, yaw]`` in the body frame.
        times: (N,) frame times, seconds.
        geometry: the person's feet.
        step_length: mean step length, metres.
        heel: (2, N) optional heel raise of a planted foot, radians (the foot pitches about
            its toe joint, the toes stay flat; a resting leg); applied where the toe joint is
            planted, as the larger of it and the heel-off.
        lifts: (K, 5) optional scripted lifts ``[foot, t0, t1, height, kick]`` (``add_lifts``).

    Returns:
        The per-frame :class:`FootPlan`.
    """
    desired = np.stack([compose_planar(root, stance[f]) for f in range(2)])  # (2, N, 3)
    steps, first = plan_steps(desired, times, step_length)
    if lifts is not None and len(lifts):
        add_lifts(steps, first, lifts)
    parts = [_foot_track(times, first[f], steps[f], geometry) for f in range(2)]
    toes, yaws, pitches, bends, planted = (np.stack([p[i] for p in parts]) for i in range(5))
    if heel is not None:
        raised = np.where(planted, heel, 0.0)
        pitches, bends = np.minimum(pitches, -raised), np.maximum(bends, raised)
    rotations = _pitched(yaws, pitches)  # (2, N, 3, 3)
    ankles = toes + np.einsum("fnij,fj->fni", rotations, geometry.toe_to_ankle)
    return FootPlan(toes=toes, ankles=ankles, rotations=rotations, toe_bend=bends, stance=planted,
                    support=np.stack([p[5] for p in parts]))
