"""Smooth keyframe tracks and planar poses for the generator's scene scripts.

A planar pose is ``[x, z, yaw]``: a position on the floor (metres) and a heading about +Y
(radians) — a body with yaw θ faces ``(sin θ, 0, cos θ)`` (``rotations.yaw_rotation``).
Keyframed values move between keys with :func:`cruise`, a speed profile that ramps up
smoothly, cruises, and ramps down, so every motion starts and ends at rest while its peak
speed stays 1 / (1 - ramp) times the mean (walking does not turn into running mid-way).
Blend weights use the minimum-jerk profile ``10u^3 - 15u^4 + 6u^5``.
"""

from __future__ import annotations

import numpy as np


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk ease of ``u`` clipped to [0, 1] (zero velocity and acceleration at ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)


def cruise(u: np.ndarray, ramp: float = 0.3) -> np.ndarray:
    """Progress in [0, 1] of a move with smooth speed ramps of length ``ramp`` at both ends.

    Speed is ``v_max * smoothstep(u / ramp)`` while ramping up, ``v_max = 1 / (1 - ramp)``
    while cruising, symmetric at the end; the integral of smoothstep ``3x^2 - 2x^3`` is
    ``x^3 - x^4 / 2``.
    """
    u = np.clip(u, 0.0, 1.0)
    v_max = 1.0 / (1.0 - ramp)

    def ramp_in(x: np.ndarray) -> np.ndarray:
        x = np.clip(x / ramp, 0.0, 1.0)
        return v_max * ramp * (x ** 3 - 0.5 * x ** 4)

    middle = v_max * (0.5 * ramp + (u - ramp))
    return np.where(u < ramp, ramp_in(u), np.where(u > 1.0 - ramp, 1.0 - ramp_in(1.0 - u), middle))


def smoothstep_window(times: np.ndarray, on: tuple[float, float], off: tuple[float, float]
                      ) -> np.ndarray:
    """A weight rising over ``on = (t0, t1)`` and falling over ``off = (t2, t3)``, (N,)."""
    rise = min_jerk((times - on[0]) / max(on[1] - on[0], 1e-6))
    fall = 1.0 - min_jerk((times - off[0]) / max(off[1] - off[0], 1e-6))
    return np.minimum(rise, fall)


def keyframe_track(key_times: np.ndarray, key_values: np.ndarray, times: np.ndarray
                   ) -> np.ndarray:
    """Evaluate a keyframed track with :func:`cruise` segments, held outside the keys.

    Args:
        key_times: (K,) increasing key times, seconds.
        key_values: (K, D) values at the keys (unwrap angles before calling).
        times: (N,) query times, seconds.

    Returns:
        (N, D) values.
    """
    key_times = np.asarray(key_times, np.float64)
    key_values = np.asarray(key_values, np.float64).reshape(len(key_times), -1)
    if len(key_times) == 1:
        return np.repeat(key_values, len(times), axis=0)
    seg = np.clip(np.searchsorted(key_times, times, side="right") - 1, 0, len(key_times) - 2)
    span = np.maximum(key_times[seg + 1] - key_times[seg], 1e-9)
    ease = cruise((times - key_times[seg]) / span)[:, None]  # (N, 1)
    return key_values[seg] + ease * (key_values[seg + 1] - key_values[seg])


def compose_planar(parent: np.ndarray, child: np.ndarray) -> np.ndarray:
    """World pose of ``child`` given relative to ``parent``; (..., 3) ``[x, z, yaw]`` each."""
    c, s = np.cos(parent[..., 2]), np.sin(parent[..., 2])
    x = parent[..., 0] + c * child[..., 0] + s * child[..., 1]
    z = parent[..., 1] - s * child[..., 0] + c * child[..., 1]
    return np.stack([x, z, parent[..., 2] + child[..., 2]], axis=-1)


def heading_towards(src_xz: np.ndarray, dst_xz: np.ndarray) -> float:
    """Yaw (radians) of a body at ``src_xz`` facing ``dst_xz``."""
    d = np.asarray(dst_xz, np.float64) - np.asarray(src_xz, np.float64)
    return float(np.arctan2(d[0], d[1]))


def unwrap_keys(poses: np.ndarray) -> np.ndarray:
    """Planar key poses (K, 3) with yaws unwrapped so each turn takes the short way."""
    poses = np.array(poses, np.float64)
    poses[:, 2] = np.unwrap(poses[:, 2])
    return poses
