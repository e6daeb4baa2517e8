"""The 22-joint SMPL(-X) body skeleton used everywhere in the toolkit.

One place per fact: joint names, parents, kinematic chains, named index groups and a
SMPL-like rest pose live here and are imported by loaders, the generator, the storyboard
stage, energies and metrics.

Conventions (see DESIGN.md): world frame Y up, metres; a body in its rest pose faces +Z and
its left side is +X (the SMPL convention).
"""

from __future__ import annotations

import numpy as np

NUM_JOINTS = 22

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)

PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)

JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}

# Kinematic chains from the root outwards (used for drawing stick figures and for FK order).
KINEMATIC_CHAINS: tuple[tuple[int, ...], ...] = (
    (0, 2, 5, 8, 11),          # right leg
    (0, 1, 4, 7, 10),          # left leg
    (0, 3, 6, 9, 12, 15),      # spine to head
    (9, 14, 17, 19, 21),       # right arm
    (9, 13, 16, 18, 20),       # left arm
)

# Bones as (parent, child) pairs, in joint order.
BONES: tuple[tuple[int, int], ...] = tuple((p, c) for c, p in enumerate(PARENTS) if p >= 0)

PELVIS = 0
HEAD = 15
WRISTS: tuple[int, int] = (20, 21)
ANKLES: tuple[int, int] = (7, 8)
FEET: tuple[int, int] = (10, 11)
HIPS: tuple[int, int] = (1, 2)
SHOULDERS: tuple[int, int] = (16, 17)
END_EFFECTORS: tuple[int, ...] = (20, 21, 10, 11, 15)
# Joints whose 2D trajectories are drawn by default (Supp. S4.1 step 4, "end-effectors (hands,
# feet, head) and selected mid-body joints"): the pelvis, the end-effectors, then the elbows
# (mid-body joints that show how the arms bend when reaching, lifting or passing). The one
# list of trajectory joints: the storyboard config draws a subset of it, and the training
# loader maps trajectories into slots in this order.
TRAJECTORY_JOINTS: tuple[int, ...] = (0, 20, 21, 10, 11, 15, 18, 19)
# Cross protocol (Supp. S4.5): pelvis, left foot, right foot, head, left wrist, right wrist.
CROSS_PROTOCOL_JOINTS: tuple[int, ...] = (0, 10, 11, 15, 20, 21)
# Bones whose mean length defines s_3D (Supp. S2.5.1): limbs and spine, stable under pose.
SCALE_BONES: tuple[tuple[int, int], ...] = (
    (1, 4), (4, 7), (2, 5), (5, 8),          # thighs, shins
    (16, 18), (18, 20), (17, 19), (19, 21),  # upper arms, forearms
    (0, 3), (3, 6), (6, 9), (9, 12),         # spine
)

# SMPL-like neutral rest pose (T-pose), metres, pelvis at the origin, facing +Z.
# Values follow the SMPL neutral template's regressed joints, rounded to millimetres.
REST_POSE: np.ndarray = np.array(
    [
        [0.000, 0.000, 0.000],     # pelvis
        [0.070, -0.091, -0.004],   # left_hip
        [-0.068, -0.091, -0.005],  # right_hip
        [-0.001, 0.114, -0.026],   # spine1
        [0.106, -0.474, 0.008],    # left_knee
        [-0.104, -0.478, 0.003],   # right_knee
        [0.007, 0.251, 0.000],     # spine2
        [0.089, -0.889, -0.042],   # left_ankle
        [-0.086, -0.891, -0.045],  # right_ankle
        [0.003, 0.302, 0.000],     # spine3
        [0.122, -0.950, 0.073],    # left_foot
        [-0.116, -0.952, 0.073],   # right_foot
        [0.000, 0.513, -0.042],    # neck
        [0.080, 0.421, -0.030],    # left_collar
        [-0.074, 0.419, -0.034],   # right_collar
        [0.007, 0.577, 0.018],     # head
        [0.174, 0.448, -0.048],    # left_shoulder
        [-0.167, 0.446, -0.052],   # right_shoulder
        [0.432, 0.436, -0.070],    # left_elbow
        [-0.426, 0.436, -0.072],   # right_elbow
        [0.684, 0.444, -0.076],    # left_wrist
        [-0.680, 0.444, -0.078],   # right_wrist
    ],
    dtype=np.float64,
)

# Rest-pose offsets of each joint from its parent, (22, 3); the root's offset is zero.
REST_OFFSETS: np.ndarray = np.concatenate(
    [np.zeros((1, 3)), REST_POSE[1:] - REST_POSE[list(PARENTS[1:])]], axis=0
)

# Height of the toe (``*_foot``) joint centre above the sole of a flat foot, metres, for the
# rest skeleton: the joint sits inside the foot, not on the floor. The built-in generator
# scales it with the body (``synth.body``); the energies find each body's own from its
# foot-bone length (``models.energies.body``).
TOE_JOINT_HEIGHT = 0.03

# The capsule body (models.energies.body, storyboard.events' person contacts): the radius of
# the bone ending at each joint, metres; rough half-thicknesses of the SMPL neutral body,
# hand-set (not fitted).
BONE_RADII: dict[str, float] = {
    "left_hip": 0.08, "right_hip": 0.08, "spine1": 0.10, "left_knee": 0.07,
    "right_knee": 0.07, "spine2": 0.10, "left_ankle": 0.05, "right_ankle": 0.05,
    "spine3": 0.10, "left_foot": 0.03, "right_foot": 0.03, "neck": 0.05, "left_collar": 0.05,
    "right_collar": 0.05, "head": 0.09, "left_shoulder": 0.05, "right_shoulder": 0.05,
    "left_elbow": 0.045, "right_elbow": 0.045, "left_wrist": 0.035, "right_wrist": 0.035,
}


def bone_lengths(positions: np.ndarray, bones: tuple[tuple[int, int], ...] = BONES) -> np.ndarray:
    """Lengths of the given bones.

    Args:
        positions: joint positions (..., 22, 3).
        bones: (parent, child) pairs.

    Returns:
        (..., len(bones)) lengths in the units of ``positions``.
    """
    parent = np.array([p for p, _ in bones])
    child = np.array([c for _, c in bones])
    return np.linalg.norm(positions[..., child, :] - positions[..., parent, :], axis=-1)
