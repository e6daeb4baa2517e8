"""The capsule body and the foot's contact geometry used by the energies (Supp. S2.5.4).

No body mesh is available, so every human is a set of capsules, one per bone of the 22-joint
skeleton, and its feet touch the floor at sole points derived from the skeleton:

* :data:`~sketch2colab.datasets.skeleton.BONE_RADII`: the capsule radius of the bone ending
  at each joint (the storyboard's person-contact events use the same body).
  :data:`JOINT_RADII`: the body's radius at a joint, the largest radius of the bones meeting there (the sphere of the
  capsule body around the joint; the hand's surface at the wrist, for contact).
* A toe (foot) joint sits :func:`toe_heights` d above the sole of its flat foot: the
  skeleton's :data:`~sketch2colab.datasets.skeleton.TOE_JOINT_HEIGHT` per unit rest
  foot-bone length (:data:`TOE_HEIGHT_FRACTIONS`), times the body's own foot-bone length.
  The heel's sole point lies :func:`heel_heights` h_heel + d below the ankle: h_heel is the
  ankle's height above its toe joint when the foot is flat, i.e. the rest skeleton's vertical
  ankle→foot offset as a fraction of that bone's length (:data:`HEEL_HEIGHT_FRACTIONS`),
  times the body's own foot-bone length.
* Ingest puts the lowest joint of a sequence at y = 0 (``datasets.canonicalize``): the toe
  joint of a planted foot of the person with the thinnest feet. The floor people stand on and
  objects rest on is therefore :func:`floor_depth` = min_h d_h *below* y = 0, and a planted
  toe joint of a person with thicker feet rests d_h − min d above y = 0. :func:`sole_heights`
  are heights above that floor (0 for every flat foot at rest); E_gnd's object supports and
  E_pen's objects meet the ground plane there.
* The foot bone's capsule tapers to the toe-joint plane: at a fraction f along ankle → toe
  its radius is min(r_foot, (1 − f) h_heel), the height of its axis above a flat foot's toe
  joint, so a resting foot never reaches below y = 0 (:func:`foot_radius_taper`).

Heel and toe heights are functions of the motion's own foot bones (differentiable, so every
energy built on them has its exact gradient; the bones are rigid, so in practice they are
constants of the body).
"""

from __future__ import annotations

import numpy as np
import torch

from sketch2colab.datasets.skeleton import (ANKLES, BONE_RADII, BONES, FEET, JOINT_NAMES,
                                             REST_OFFSETS, TOE_JOINT_HEIGHT)
from sketch2colab.models.energies.normalization import safe_norm

BONE_RADIUS_LIST: tuple[float, ...] = tuple(BONE_RADII[JOINT_NAMES[c]] for _, c in BONES)
JOINT_RADII: tuple[float, ...] = tuple(
    max(BONE_RADII[JOINT_NAMES[c]] for p, c in BONES if j in (p, c))
    for j in range(len(JOINT_NAMES)))
# Ankle height above the toe joint of a flat foot, per unit foot-bone length (left, right).
HEEL_HEIGHT_FRACTIONS: tuple[float, ...] = tuple(
    float(-REST_OFFSETS[f, 1] / np.linalg.norm(REST_OFFSETS[f])) for f in FEET)
# Toe joint height above a flat foot's sole, per unit foot-bone length (left, right).
TOE_HEIGHT_FRACTIONS: tuple[float, ...] = tuple(
    float(TOE_JOINT_HEIGHT / np.linalg.norm(REST_OFFSETS[f])) for f in FEET)
FOOT_BONES: tuple[int, ...] = tuple(BONES.index((a, f)) for a, f in zip(ANKLES, FEET))


def _foot_lengths(positions: torch.Tensor, fractions: tuple[float, ...]) -> torch.Tensor:
    """(B, H, 2) frame-mean ankle → toe bone length (left, right) times ``fractions``."""
    length = safe_norm(positions[..., list(FEET), :] - positions[..., list(ANKLES), :])
    fraction = torch.tensor(fractions, dtype=positions.dtype, device=positions.device)
    return length.mean(2) * fraction  # (B, H, N, 2) -> (B, H, 2)


def heel_heights(positions: torch.Tensor) -> torch.Tensor:
    """h_heel: each foot's ankle height above its toe joint when flat, metres (module docstring).

    Args:
        positions: (B, H, N, 22, 3) metres.

    Returns:
        (B, H, 2) left, right; the frame-mean foot-bone length times
        :data:`HEEL_HEIGHT_FRACTIONS`.
    """
    return _foot_lengths(positions, HEEL_HEIGHT_FRACTIONS)


def toe_heights(positions: torch.Tensor) -> torch.Tensor:
    """d: each toe joint's height above its sole when flat, metres (module docstring).

    Args:
        positions: (B, H, N, 22, 3) metres.

    Returns:
        (B, H, 2) left, right; the frame-mean foot-bone length times
        :data:`TOE_HEIGHT_FRACTIONS`.
    """
    return _foot_lengths(positions, TOE_HEIGHT_FRACTIONS)


def floor_depth(positions: torch.Tensor, human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """How far the floor people stand on lies below y = 0: min d over real humans' feet, metres.

    Args:
        positions: (B, H, N, 22, 3) metres.
        human_mask: (B, H) bool, real humans (default: all).

    Returns:
        (B,) metres >= 0.
    """
    toes = toe_heights(positions)  # (B, H, 2)
    if human_mask is not None:
        toes = toes.masked_fill(~human_mask[..., None], float("inf"))
    depth = toes.flatten(1).amin(1)
    return torch.where(torch.isfinite(depth), depth, 0.0)


def sole_heights(positions: torch.Tensor, human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Heights of the four sole points above the floor (module docstring).

    Heels: ankle − h_heel − d; toes: toe joint − d; the floor is :func:`floor_depth` below
    y = 0.

    Args:
        positions: (B, H, N, 22, 3) metres.
        human_mask: (B, H) bool, real humans (default: all); padded humans do not move the
            floor.

    Returns:
        (B, H, N, 4) metres, in the order L heel, R heel, L toe, R toe; 0 for a flat foot
        resting on the floor.
    """
    up = positions[..., 1]  # (B, H, N, 22)
    lift = (floor_depth(positions, human_mask)[:, None, None] - toe_heights(positions))  # (B, H, 2)
    heels = up[..., list(ANKLES)] - heel_heights(positions)[:, :, None, :]
    return torch.cat([heels, up[..., list(FEET)]], -1) + lift.repeat(1, 1, 2)[:, :, None, :]


def foot_radius_taper(samples_per_bone: int, heel: torch.Tensor) -> torch.Tensor:
    """Radii of the foot bones' axis samples: min(r_foot, (1 − f) h_heel) (module docstring).

    Args:
        samples_per_bone: S, samples at fractions f = (i + ½)/S from ankle to toe.
        heel: (..., 2) h_heel of the left and right foot, metres.

    Returns:
        (..., 2, S) metres.
    """
    frac = (torch.arange(samples_per_bone, dtype=heel.dtype, device=heel.device) + 0.5)
    frac = frac / samples_per_bone  # (S,)
    base = torch.tensor([BONE_RADIUS_LIST[b] for b in FOOT_BONES], dtype=heel.dtype,
                        device=heel.device)  # (2,)
    return torch.minimum(base[:, None], (1.0 - frac) * heel[..., None])
