"""Floor and canonical start of motion clips (issue 2, section 5; DESIGN.md "Conventions").

Definitions (the one place they are fixed):

- **Floor**: the lowest joint height over all frames and people of a *sequence* (InterGen's
  rule; the skeleton's foot joints sit on the ground, see ``tests/factories.make_clip``).
  The whole sequence, objects included, is shifted so that height is y = 0. Floor is applied
  once per sequence, before windowing, so every window of a sequence shares one floor.
- **Body forward** of one person: the horizontal direction perpendicular to the body's
  left-right axis, ``across = (l_hip - r_hip) + (l_shoulder - r_shoulder)``, forward =
  ``across x up`` projected to xz and normalised (a rest-pose body, left = +X, faces +Z).
- **Pair facing** at a frame: the normalised mean of the people's body forwards when they
  face roughly the same way (dot >= 0, e.g. walking side by side while carrying); when they
  face each other (dot < 0) the mean is unstable, so person 1's forward is used. With one
  person, that person's forward.
- **Canonical start** of a window: the rigid motion about the vertical axis that moves the
  mean of the people's first-frame pelvis positions to the origin in xz (height unchanged)
  and turns the first-frame pair facing to +Z. It is applied to joint positions, global
  joint rotations, object poses and object anchors alike.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.rotations import R2Q, Q2R, R2six, six2R, yaw_rotation
from sketch2colab.datasets.skeleton import HIPS, PELVIS, SHOULDERS

_UP = np.array([0.0, 1.0, 0.0])


def floor_height(positions: np.ndarray) -> float:
    """Lowest joint height (metres) of positions (H, N, 22, 3): the floor's y."""
    return float(np.asarray(positions)[..., 1].min())


def body_forward(positions: np.ndarray) -> np.ndarray:
    """Horizontal unit forward direction (..., 3) of bodies (..., 22, 3) (module docstring)."""
    pos = np.asarray(positions, np.float64)
    across = (pos[..., HIPS[0], :] - pos[..., HIPS[1], :]
              + pos[..., SHOULDERS[0], :] - pos[..., SHOULDERS[1], :])  # (..., 3)
    forward = np.cross(across, _UP)
    forward[..., 1] = 0.0
    norm = np.linalg.norm(forward, axis=-1, keepdims=True)
    return forward / np.maximum(norm, 1e-9)


def pair_facing(frame_positions: np.ndarray) -> np.ndarray:
    """Pair facing (3,) of one frame's bodies (H, 22, 3), H >= 1 (module docstring)."""
    forwards = body_forward(frame_positions)  # (H, 3)
    if len(forwards) == 1 or float(forwards[0] @ forwards[1]) < 0.0:
        return forwards[0]
    mean = forwards.mean(axis=0)
    return mean / np.linalg.norm(mean)


def canonical_start_transform(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    """The canonical-start rigid motion of a clip: p' = rotation @ p + translation.

    Returns:
        (rotation (3, 3) about +Y, translation (3,) with zero y), float64.
    """
    first = clip.positions[:, 0]  # (H, 22, 3)
    facing = pair_facing(first)
    rotation = yaw_rotation(-np.arctan2(facing[0], facing[2]))  # facing -> +Z
    centre = first[:, PELVIS].astype(np.float64).mean(axis=0) * np.array([1.0, 0.0, 1.0])
    return rotation, -rotation @ centre


def transform_clip(clip: MotionClip, rotation: np.ndarray, translation: np.ndarray) -> MotionClip:
    """Apply p' = rotation @ p + translation to every spatial field of a clip.

    Args:
        clip: the clip.
        rotation: (3, 3) proper rotation.
        translation: (3,) metres.
    """
    rot = np.asarray(rotation, np.float64)
    t = np.asarray(translation, np.float64)
    positions = clip.positions @ rot.T + t  # (H, N, 22, 3)
    global_r = rot @ six2R(clip.rotations_6d.astype(np.float64))  # (H, N, 22, 3, 3)
    anchors = clip.object_anchors @ rot.T + t  # (O, N, K, 3)
    poses = clip.object_poses.astype(np.float64).copy()  # (O, N, 7)
    if len(poses):
        poses[..., :3] = poses[..., :3] @ rot.T + t
        poses[..., 3:] = R2Q(rot @ Q2R(poses[..., 3:]))
    return clip.replace(positions=positions.astype(np.float32),
                        rotations_6d=R2six(global_r).astype(np.float32),
                        object_poses=poses.astype(np.float32),
                        object_anchors=anchors.astype(np.float32))


def floor_clip(clip: MotionClip) -> MotionClip:
    """Shift a (whole-sequence) clip vertically so its floor is at y = 0."""
    return transform_clip(clip, np.eye(3), np.array([0.0, -floor_height(clip.positions), 0.0]))


def canonicalize_start(clip: MotionClip) -> MotionClip:
    """A window moved to its canonical start: first-frame pair centred in xz, facing +Z."""
    return transform_clip(clip, *canonical_start_transform(clip))
