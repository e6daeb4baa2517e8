"""Real InterHuman reference figures and InterGen's processing, for ``generator_realism.py``.

The reference figures are InterGen's published statistics of real InterHuman: the per-channel
``global_mean`` / ``global_std`` of its 262-d representation (``data/global_mean.npy`` and
``data/global_std.npy`` in github.com/tr3e/InterGen, commit b1750df), rounded. That
representation (InterGen's ``datasets/interhuman.py`` + ``utils/utils.py``,
``process_motion_np``), as implemented here from its description:

1. per person, the first 22 joints' positions of ``motions_processed/person*/<id>.npy``
   (Z up) turned to Y up, and the local 6D rotations of joints 1-21 (columns 186:312) as
   stored; a window of at most 300 frames (InterGen's ``max_gt_length``; longer sequences
   give a window at a seeded random start, as its loader draws one);
2. floor: the lowest joint height over the window's frames and joints is y = 0;
3. canonical frame: the first frame's pelvis at the origin in xz, and the first frame's
   forward ``up x (r_hip - l_hip)`` turned to +Z;
4. rows for frames 0..T-2: positions (66), velocities ``p[n+1] - p[n]`` (66, metres per
   frame at 30 fps), the 6D rotations (126), foot contacts (4: left ankle, left foot, right
   ankle, right foot). A joint is in contact at frame n when its squared displacement to
   frame n+1 is below 0.001 m² (3.16 cm per frame, 0.95 m/s at 30 fps) **and** its height is
   below 0.12 m (ankles) / 0.05 m (feet joints, the toes);
5. left-right mirrored copies are part of the statistics (InterGen trains on mirrored
   copies; its means of left and right joints are exact mirror images).

Person 2 is kept in its own canonical frame: the published means have pelvis x = 0 and
z = 0.20 m, which fits per-person processing, not person 2 moved into person 1's frame.
"""

from __future__ import annotations

import numpy as np

WINDOW = 300
CONTACT_DISPLACEMENT_SQ = 0.001    # m², per frame at 30 fps
CONTACT_HEIGHTS = (0.12, 0.05)     # m, ankle and foot (toe) joints
FOOT_JOINTS = (7, 10, 8, 11)       # left ankle, left foot, right ankle, right foot
HIPS = (1, 2)                      # left, right
LEFT = (1, 4, 7, 10, 13, 16, 18, 20)
RIGHT = (2, 5, 8, 11, 14, 17, 19, 21)

JOINT_NAMES = ("pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle",
               "r_ankle", "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head",
               "l_shoulder", "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist")
# Per joint: the mean over x, y, z of global_std's velocity channels, cm per frame (30 fps).
REAL_VELOCITY_STD_CM = (1.10, 1.13, 1.13, 1.15, 1.42, 1.42, 1.17, 1.89, 1.89, 1.18, 2.05, 2.05,
                        1.17, 1.17, 1.17, 1.16, 1.24, 1.24, 1.66, 1.66, 2.21, 2.21)
# Per joint: global_mean's position y, metres.
REAL_MEAN_HEIGHT_M = (0.883, 0.798, 0.798, 0.993, 0.473, 0.473, 1.119, 0.109, 0.109, 1.167,
                      0.057, 0.057, 1.369, 1.279, 1.279, 1.428, 1.285, 1.285, 1.098, 1.098,
                      0.989, 0.989)
# Joints 1-21: the mean over the six 6D channels of global_std.
REAL_ROTATION_STD = (0.175, 0.175, 0.106, 0.196, 0.196, 0.063, 0.113, 0.113, 0.053, 0.053,
                     0.053, 0.126, 0.164, 0.164, 0.122, 0.249, 0.249, 0.268, 0.268, 0.213, 0.213)
REAL_ROTATION_STD_MIN = 0.0135     # smallest of global_std's 126 rotation channels
# Left shoulder (joint 16) 6D mean [R00, R01, R10, R11, R20, R21].
REAL_LEFT_SHOULDER_6D = (0.636, 0.596, -0.601, 0.667, 0.178, 0.122)
REAL_CONTACT = (0.684, 0.642)      # mean contact flag: ankles, feet (toes)
REAL_PELVIS_MEAN_Z = 0.197         # m, canonical frame
REAL_PELVIS_STD_XZ = (0.555, 0.748)


def real_from_files(mean_path: str, std_path: str) -> dict:
    """The same reference figures computed from InterGen's own ``global_mean/std.npy``."""
    mean, std = np.load(mean_path), np.load(std_path)
    vel = std[66:132].reshape(22, 3) * 100.0
    rot = std[132:258].reshape(21, 6)
    return {"velocity_std_cm": tuple(vel.mean(1)),
            "mean_height_m": tuple(mean[:66].reshape(22, 3)[:, 1]),
            "rotation_std": tuple(rot.mean(1)), "rotation_std_min": float(rot.min()),
            "left_shoulder_6d": tuple(mean[132:258].reshape(21, 6)[15]),
            "contact": (float(mean[258]), float(mean[259])),
            "pelvis_mean_z": float(mean[2]), "pelvis_std_xz": (float(std[0]), float(std[2]))}


def real_figures() -> dict:
    """The embedded reference figures (module docstring), same keys as :func:`real_from_files`."""
    return {"velocity_std_cm": REAL_VELOCITY_STD_CM, "mean_height_m": REAL_MEAN_HEIGHT_M,
            "rotation_std": REAL_ROTATION_STD, "rotation_std_min": REAL_ROTATION_STD_MIN,
            "left_shoulder_6d": REAL_LEFT_SHOULDER_6D, "contact": REAL_CONTACT,
            "pelvis_mean_z": REAL_PELVIS_MEAN_Z, "pelvis_std_xz": REAL_PELVIS_STD_XZ}


def _yaw_to_z(forward: np.ndarray) -> np.ndarray:
    """(3, 3) rotation about +Y taking the horizontal ``forward`` to +Z."""
    angle = np.arctan2(forward[0], forward[2])
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def intergen_rows(motion: np.ndarray, rng: np.random.Generator, refloor: bool = True
                  ) -> dict[str, np.ndarray]:
    """One person's file block (T, 492), Z up -> InterGen's per-frame rows (steps 1-4).

    Returns:
        :func:`canonical_rows` of the window (at most 300 frames, 30 fps).
    """
    if len(motion) > WINDOW:
        start = int(rng.integers(0, len(motion) - WINDOW))
        motion = motion[start:start + WINDOW]
    z_up = motion[:, :66].reshape(-1, 22, 3).astype(np.float64)
    positions = z_up @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # (x, z, -y)
    return canonical_rows(positions, motion[:, 186:312].reshape(-1, 21, 6), 1.0, refloor)


def canonical_rows(positions: np.ndarray, rotations: np.ndarray, frame_ratio: float,
                   refloor: bool = True) -> dict[str, np.ndarray]:
    """Steps 2-4 of the module docstring on Y-up positions.

    Args:
        positions: (T, 22, 3) Y up, metres.
        rotations: (T, 21, 6) local 6D rotations of joints 1-21.
        frame_ratio: frame duration over 1/30 s (2 at 15 fps): the contact displacement limit
            is scaled so it means the same speed, and velocities are given per 1/30 s.
        refloor: step 2 (InterGen's floor at the lowest joint); False keeps the heights as
            given (the floor the people stand on).

    Returns:
        ``positions`` (T-1, 22, 3) m, ``velocities`` (T-1, 22, 3) m per 1/30 s, ``rotations``
        (T-1, 21, 6), ``contacts`` (T-1, 4) bool in :data:`FOOT_JOINTS` order.
    """
    pos = np.array(positions, np.float64)
    if refloor:
        pos[..., 1] -= pos[..., 1].min()
    pos -= pos[0, 0] * np.array([1.0, 0.0, 1.0])
    across = pos[0, HIPS[1]] - pos[0, HIPS[0]]
    forward = np.cross([0.0, 1.0, 0.0], across)
    pos = pos @ _yaw_to_z(forward / np.linalg.norm(forward)).T
    step = pos[1:] - pos[:-1]                                     # (T-1, 22, 3)
    feet = list(FOOT_JOINTS)
    limits = np.array([CONTACT_HEIGHTS[0], CONTACT_HEIGHTS[1]] * 2)
    moved = (step[:, feet] ** 2).sum(-1) < CONTACT_DISPLACEMENT_SQ * frame_ratio ** 2
    return {"positions": pos[:-1], "velocities": step / frame_ratio,
            "rotations": np.asarray(rotations[:-1], np.float64),
            "contacts": moved & (pos[:-1, feet, 1] < limits)}


def mirrored(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Left-right mirror of :func:`intergen_rows` output (x negated, left/right joints swapped).

    A mirror ``M = diag(-1, 1, 1)`` turns a rotation R into ``M R M``: the 6D channels
    R01, R10, R20 change sign (indices 1, 2, 4 of ``[R00, R01, R10, R11, R20, R21]``).
    """
    perm = np.arange(22)
    perm[list(LEFT)], perm[list(RIGHT)] = RIGHT, LEFT
    out = {}
    for key in ("positions", "velocities"):
        value = rows[key][:, perm].copy()
        value[..., 0] *= -1.0
        out[key] = value
    rot = rows["rotations"][:, perm[1:] - 1].copy()
    rot[..., [1, 2, 4]] *= -1.0
    out["rotations"] = rot
    out["contacts"] = rows["contacts"][:, [2, 3, 0, 1]]
    return out
