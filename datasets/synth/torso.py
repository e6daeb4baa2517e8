"""Pelvis, spine, neck and head of the generator's body (steps 1-3 of ``body.py``).

Pelvis: heading = the path's yaw plus the gait's pelvis rotation (the pelvis turns with the
forward-swinging leg), position = the path plus a lateral shift over the supporting foot and
the script's weight shift, height = standing height lowered by the knee bend, the crouch's
knee share (``knees``: people stoop first, ``stoop``, and bend their knees for low reaches),
the scripted squat and sitting, capped wherever a leg could not reach its ankle (so planted feet never slide).

The pelvis lists with a lateral weight shift (the unloaded side drops, ``PELVIS_LIST``).

Spine (joints 3, 6, 9, each a third of the total): forward pitch = crouch bend + scripted bend
+ posture, yaw = scripted twist minus 1.5x the gait's pelvis rotation (the shoulders counter-
rotate) plus ``CHEST_SHARE`` of the gaze's turn, roll = the pelvis's list undone plus a lean over the loaded leg (``TRUNK_LEAN``) plus
the scripted lean. Neck (40 %) and head (60 %) turn the face towards the look target (or
level and straight ahead when there is none), within ``LOOK_LIMITS``, tilting into the turn.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d, minimum_filter1d


SPINE = (3, 6, 9)
MAX_PITCH = 1.0      # rad, total forward spine bend at full crouch
MAX_TILT = 0.6       # rad, forward pelvis tilt (hip flexion) at full crouch
UPRIGHT_STOOP = 0.65  # share of the crouch's forward bend a squat lift (upright = 1) gives up
KNEE_START = 0.3     # crouch at which the knees start to bend (stoop first)
MAX_DROP = 0.58      # pelvis drop at full crouch, as a fraction of body scale (metres)
SIT_TILT = -0.15     # rad, pelvis tilt when seated (rolled back; the lower spine takes it up)
SEAT_PELVIS = 0.50   # pelvis height when seated, as a fraction of body scale (metres)
PELVIS_YAW_GAIN = 0.16   # rad of pelvis rotation per metre of fore-aft toe separation
PELVIS_LIST = 2.5    # rad of pelvis roll per metre of lateral shift (the unloaded side drops)
TRUNK_LEAN = 1.0     # rad of trunk lean over the loaded leg per metre of lateral shift
HEAD_TILT = 0.15     # head roll per rad of head yaw (the head tilts into a turn)
LOOK_LIMITS = (1.1, 0.6)  # rad, |yaw| and |pitch| of the head relative to the chest
NECK_SHARE = 0.4
CHEST_SHARE = 0.25   # of the gaze's yaw away from the pelvis heading, taken by the chest


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation by ``angle`` (...,) radians about coordinate axis 0 (X), 1 (Y) or 2 (Z)."""
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((*angle.shape, 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i], out[..., j, j] = c, c
    out[..., i, j], out[..., j, i] = -s, s
    return out


def euler_yxz(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation R_y(yaw) R_x(pitch) R_z(roll); pitch > 0 bends forward (+Z down)."""
    return axis_rotation(1, yaw) @ axis_rotation(0, pitch) @ axis_rotation(2, roll)


def stoop(crouch: np.ndarray, upright: np.ndarray | float = 0.0) -> np.ndarray:
    """Share (0-1) of the full forward bend at ``crouch``: people bend first (full at 0.6).

    ``upright`` (0-1) blends towards a squat lift that keeps the trunk up (``UPRIGHT_STOOP`` of
    the bend given up at 1): what people do when the object in front would be in the way of a
    stooping head (``body.py``, step 2).
    """
    return np.minimum(1.0, crouch / 0.6) * (1.0 - UPRIGHT_STOOP * upright)


def knees(crouch: np.ndarray, upright: np.ndarray | float = 0.0) -> np.ndarray:
    """Share (0-1) of the full pelvis drop at ``crouch``: the knees bend only past 0.3 (from the
    start in an upright squat lift, ``upright`` = 1; see :func:`stoop`)."""
    start = KNEE_START * (1.0 - np.asarray(upright))
    return np.clip((crouch - start) / (1.0 - start), 0.0, 1.0) ** 1.3


def pelvis_rotation(yaw: np.ndarray, crouch: np.ndarray, sit: np.ndarray, shift: np.ndarray,
                    upright: np.ndarray | float = 0.0) -> np.ndarray:
    """(..., N, 3, 3) pelvis orientation: heading, forward tilt with crouch (back when seated),
    and the list of a lateral weight shift ``shift`` (N,) metres (+ = over the left leg)."""
    tilt = MAX_TILT * stoop(crouch, upright) + SIT_TILT * sit
    return euler_yxz(np.broadcast_to(yaw, tilt.shape), tilt,
                     np.broadcast_to(PELVIS_LIST * shift, tilt.shape))


def gait_pelvis(root: np.ndarray, toes: np.ndarray, support: np.ndarray, sway: float,
                fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Lateral pelvis shift (N,) metres (+ = body left) and pelvis rotation (N,) from the feet.

    Args:
        root: (N, 3) pelvis path ``[x, z, yaw]``.
        toes: (2, N, 3) toe-joint positions.
        support: (2, N) weight each foot bears.
        sway: fraction of the way the pelvis shifts towards the support centre.
        fps: frames per second.
    """
    w = support + 1e-6
    centre = (w[..., None] * toes[..., [0, 2]]).sum(0) / w.sum(0)[:, None]  # (N, 2)
    left = np.stack([np.cos(root[:, 2]), -np.sin(root[:, 2])], -1)           # body +X
    fwd = np.stack([np.sin(root[:, 2]), np.cos(root[:, 2])], -1)
    shift = sway * ((centre - root[:, :2]) * left).sum(-1)
    ahead = ((toes[0, :, [0, 2]].T - toes[1, :, [0, 2]].T) * fwd).sum(-1)    # left toe ahead, m
    sigma = 0.07 * fps
    return (gaussian_filter1d(shift, sigma, mode="nearest"),
            gaussian_filter1d(-PELVIS_YAW_GAIN * ahead, sigma, mode="nearest"))


def pelvis_height(pelvis_xz: np.ndarray, hips: np.ndarray, ankles: np.ndarray, reach: np.ndarray,
                  wanted: np.ndarray, fps: float) -> np.ndarray:
    """(..., N) pelvis heights: ``wanted`` smoothed, capped where a leg cannot reach its ankle.

    Args:
        pelvis_xz: (N, 2) pelvis floor positions.
        hips: (..., 2, N, 3) hip offsets from the pelvis (world axes), per leg.
        ankles: (2, N, 3) ankle targets.
        reach: (2,) usable leg lengths (thigh + shin), metres.
        wanted: (..., N) desired heights.
        fps: frames per second.
    """
    bound = np.full(wanted.shape, np.inf)
    for leg in range(2):
        hip_xz = pelvis_xz + hips[..., leg, :, :][..., [0, 2]]
        horiz = np.linalg.norm(ankles[leg][:, [0, 2]] - hip_xz, axis=-1)
        vertical = np.sqrt(np.maximum(reach[leg] ** 2 - horiz ** 2, 0.0))
        bound = np.minimum(bound, ankles[leg][:, 1] + vertical - hips[..., leg, :, 1])
    # the bound dips for a frame or two as a foot lands far out: smooth it from below (a
    # minimum filter three sigmas wide, then the Gaussian) so the pelvis has no kinks
    sigma = 0.05 * fps
    bound = gaussian_filter1d(minimum_filter1d(bound, 2 * int(np.ceil(3 * sigma)) + 1, axis=-1,
                                               mode="nearest"), sigma, axis=-1, mode="nearest")
    smooth = gaussian_filter1d(np.minimum(wanted, bound), 0.08 * fps, axis=-1, mode="nearest")
    return np.minimum(np.minimum(smooth, bound), wanted)  # smoothing never lifts a crouch


def spine_rotations(crouch: np.ndarray, bend: np.ndarray, twist: np.ndarray, side: np.ndarray,
                    shift: np.ndarray, sit: np.ndarray, posture: float,
                    upright: np.ndarray | float = 0.0) -> np.ndarray:
    """(..., N, 3, 3) local rotation of each spine joint (module docstring).

    ``side`` (+ leans to the body's left) adds to the lean over the loaded leg, and the
    spine first undoes the pelvis's list, so the chest stays near upright.
    """
    pitch = (MAX_PITCH * stoop(crouch, upright) + bend + posture - SIT_TILT * sit) / len(SPINE)
    roll = -(PELVIS_LIST * shift + TRUNK_LEAN * shift + side) / len(SPINE)
    return euler_yxz(np.broadcast_to(twist / len(SPINE), pitch.shape), pitch,
                     np.broadcast_to(roll, pitch.shape))


def head_rotations(chest: np.ndarray, neck: np.ndarray, look: np.ndarray, look_w: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Local neck and head rotations (N, 3, 3) turning the face towards ``look``.

    Args:
        chest: (N, 3, 3) spine3 global rotation (the neck's parent).
        neck: (N, 3) neck joint positions.
        look: (N, 3) world points to look at.
        look_w: (N,) in [0, 1]; 0 looks level and straight ahead (the chest's heading).
    """
    ahead = chest[:, :, 2].copy()
    ahead[:, 1] = 0.0
    ahead /= np.maximum(np.linalg.norm(ahead, axis=-1, keepdims=True), 1e-9)
    target = look - neck
    target /= np.maximum(np.linalg.norm(target, axis=-1, keepdims=True), 1e-9)
    gaze = ahead + look_w[:, None] * (target - ahead)
    local = np.einsum("nji,nj->ni", chest, gaze)          # gaze in the chest frame
    yaw = np.clip(np.arctan2(local[:, 0], local[:, 2]), -LOOK_LIMITS[0], LOOK_LIMITS[0])
    pitch = np.clip(-np.arctan2(local[:, 1], np.hypot(local[:, 0], local[:, 2])),
                    -LOOK_LIMITS[1], LOOK_LIMITS[1])
    roll = -HEAD_TILT * yaw
    return (euler_yxz(NECK_SHARE * yaw, NECK_SHARE * pitch, NECK_SHARE * roll),
            euler_yxz((1 - NECK_SHARE) * yaw, (1 - NECK_SHARE) * pitch, (1 - NECK_SHARE) * roll))
