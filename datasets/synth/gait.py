"""Footstep planning for the generator: planted feet that follow a pelvis path.

Rule (deterministic): wherever the pelvis moves or turns, the interval is split into ``m``
equal step slots of length Δ; in slot k one foot (alternating, the one on the side of travel
first) lifts at ``t0 + (k + 0.1)Δ`` and lands at ``t0 + (k + 1)Δ`` where the pelvis will be
half a slot later (the last two steps land on the final standing pose). A planted foot does
not move at all — its ankle target is constant — which is what makes the feet slide-free;
the pelvis height is then lowered wherever a leg could not reach (``body.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation

from sketch2colab.datasets.synth.paths import compose_planar, min_jerk

SWING_CLEARANCE = 0.07      # m, peak ankle lift during swing
MIN_SLOT = 0.30             # s, shortest step
MAX_SLOT = 0.70             # s, longest step
TURN_PER_STEP = 0.5         # rad of heading change per step at most


@dataclass(frozen=True)
class FootPlan:
    """Per-frame ankle targets of both feet (index 0 left, 1 right).

    Attributes:
        ankles: (2, N, 3) ankle target positions, metres.
        yaw: (2, N) foot headings, radians (the foot is kept flat).
        stance: (2, N) bool, True while the foot is planted.
    """

    ankles: np.ndarray
    yaw: np.ndarray
    stance: np.ndarray


def _moving_intervals(root: np.ndarray, fps: float) -> list[tuple[int, int]]:
    """Frame ranges ``[n0, n1]`` where the pelvis moves or turns (dilated by two frames)."""
    speed = np.linalg.norm(np.diff(root[:, :2], axis=0), axis=-1) * fps
    turn = np.abs(np.diff(root[:, 2])) * fps
    moving = np.concatenate([(speed > 0.01) | (turn > 0.03), [False]])
    moving = binary_dilation(moving, iterations=2)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(int), [0]])))
    return [(int(a), int(min(b, len(root) - 1))) for a, b in zip(edges[::2], edges[1::2])]


def _slot_count(root: np.ndarray, duration: float, step_length: float) -> int:
    """Number of steps for one moving interval (module rule)."""
    dist = np.linalg.norm(np.diff(root[:, :2], axis=0), axis=-1).sum()
    turn = np.abs(np.diff(root[:, 2])).sum()
    m = max(2, int(np.ceil(dist / step_length)) + 1, int(np.ceil(turn / TURN_PER_STEP)) + 1,
            int(np.ceil(duration / MAX_SLOT)))
    if duration / m < MIN_SLOT:
        m = max(2, int(duration / MIN_SLOT))
    return m


def _interp_pose(times: np.ndarray, root: np.ndarray, t: float) -> np.ndarray:
    return np.array([np.interp(t, times, root[:, d]) for d in range(3)])


def plan_footsteps(root: np.ndarray, times: np.ndarray, ankle_rest: np.ndarray,
                   ankle_height: float, step_length: float) -> FootPlan:
    """Plan planted footsteps under a pelvis path.

    Args:
        root: (N, 3) pelvis planar path ``[x, z, yaw]`` (yaw unwrapped).
        times: (N,) frame times, seconds.
        ankle_rest: (2, 2) standing ankle ``[x, z]`` offsets from the pelvis, body frame.
        ankle_height: ankle height above the floor with the foot flat, metres.
        step_length: mean step length, metres.

    Returns:
        The per-frame :class:`FootPlan`.
    """
    fps = 1.0 / (times[1] - times[0])
    stand = [compose_planar(root[0], np.array([*ankle_rest[f], 0.0])) for f in range(2)]
    knots = [[(times[0], stand[f], False)] for f in range(2)]  # (time, pose, swing-into)
    for n0, n1 in _moving_intervals(root, fps):
        t0, t1 = times[n0], times[n1]
        m = _slot_count(root[n0:n1 + 1], t1 - t0, step_length)
        slot = (t1 - t0) / m
        travel = root[n1, :2] - root[n0, :2]
        left = np.array([np.cos(root[n0, 2]), -np.sin(root[n0, 2])])
        lead = 0 if travel @ left >= 0 else 1
        for k in range(m):
            foot = (lead + k) % 2
            centre = t1 if k >= m - 2 else min(t0 + (k + 1.5) * slot, t1)
            pose = compose_planar(_interp_pose(times, root, centre),
                                  np.array([*ankle_rest[foot], 0.0]))
            knots[foot].append((t0 + (k + 0.1) * slot, knots[foot][-1][1], False))
            knots[foot].append((t0 + (k + 1.0) * slot, pose, True))
    ankles, yaws, stances = [], [], []
    for f in range(2):
        key_t = np.array([k[0] for k in knots[f]] + [times[-1] + 1.0])
        key_p = np.stack([k[1] for k in knots[f]] + [knots[f][-1][1]])  # (K, 3)
        swing_into = np.array([k[2] for k in knots[f]] + [False])
        seg = np.clip(np.searchsorted(key_t, times, side="right") - 1, 0, len(key_t) - 2)
        frac = np.clip((times - key_t[seg]) / (key_t[seg + 1] - key_t[seg]), 0.0, 1.0)
        swing = swing_into[seg + 1] & (frac > 0.0)
        pose = key_p[seg] + min_jerk(frac)[:, None] * (key_p[seg + 1] - key_p[seg])
        height = ankle_height + np.where(swing, SWING_CLEARANCE * np.sin(np.pi * frac), 0.0)
        ankles.append(np.stack([pose[:, 0], height, pose[:, 1]], axis=-1))
        yaws.append(pose[:, 2])
        stances.append(~swing)
    return FootPlan(ankles=np.stack(ankles), yaw=np.stack(yaws), stance=np.stack(stances))
