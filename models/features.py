"""Per-entity motion features for the latent space (Supp. S1 "Time, entities, and motion", S2.3).

The scene state M_n of Supp. S1 is split into V = H + O entity tokens. Each human token at
frame n carries positions P_n^(h), global 6D rotations R_n^(h), joint velocities and four
binary foot contacts; each object token carries its rigid pose O_n^(o) (t + q, w first) and
its K_o world anchors Y_n^(o). The two kinds are zero-padded to one common width
``FEATURE_WIDTH`` so one tensor (B, V, N, D) holds a batch; ``ENTITY_HUMAN`` /
``ENTITY_OBJECT`` / ``ENTITY_PAD`` label the slots, and the model adds a type embedding.

Slots are fixed per model: humans first (``max_humans``), then objects (``max_objects``);
an absent entity (an HH clip has no object) is a padded slot with mask False.

Normalisation is per channel: x_norm = (x - mean) / std with :class:`FeatureStats`; contact
channels keep mean 0 / std 1 so they stay binary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sketch2colab.datasets.anchors import NUM_ANCHORS
from sketch2colab.datasets.rotations import R2six, six2R
from sketch2colab.datasets.skeleton import ANKLES, FEET, NUM_JOINTS

ENTITY_PAD, ENTITY_HUMAN, ENTITY_OBJECT = 0, 1, 2

# Joints whose ground contact is a feature: left/right ankle, left/right foot.
CONTACT_JOINTS: tuple[int, ...] = ANKLES + FEET
CONTACT_MAX_HEIGHT_M = 0.12
CONTACT_MAX_SPEED_MPS = 0.35

_J3, _J6 = NUM_JOINTS * 3, NUM_JOINTS * 6
# Human channel slices: positions (66) | rotations 6D (132) | velocities (66) | contacts (4).
HUMAN_POS = slice(0, _J3)
HUMAN_ROT = slice(_J3, _J3 + _J6)
HUMAN_VEL = slice(_J3 + _J6, 2 * _J3 + _J6)
HUMAN_CONTACT = slice(2 * _J3 + _J6, 2 * _J3 + _J6 + len(CONTACT_JOINTS))
HUMAN_WIDTH = HUMAN_CONTACT.stop
# Object channel slices: pose t (3) + q (4) | anchors (K_o * 3).
OBJECT_POSE = slice(0, 7)
OBJECT_ANCHORS = slice(7, 7 + NUM_ANCHORS * 3)
OBJECT_WIDTH = OBJECT_ANCHORS.stop
FEATURE_WIDTH = max(HUMAN_WIDTH, OBJECT_WIDTH)


def joint_velocities(positions: torch.Tensor, fps: torch.Tensor | float) -> torch.Tensor:
    """Forward-difference joint velocities, m/s; the last frame repeats the previous one.

    Args:
        positions: (..., N, J, 3) metres.
        fps: frames per second, a float or a tensor broadcastable to (..., 1, 1, 1).

    Returns:
        (..., N, J, 3) velocities.
    """
    diff = positions[..., 1:, :, :] - positions[..., :-1, :, :]  # (..., N-1, J, 3)
    if diff.shape[-3] == 0:
        return torch.zeros_like(positions)
    diff = torch.cat([diff, diff[..., -1:, :, :]], dim=-3)  # (..., N, J, 3)
    return diff * fps


def foot_contacts(positions: torch.Tensor, velocities: torch.Tensor) -> torch.Tensor:
    """Binary contacts of ``CONTACT_JOINTS``: low (y < 0.12 m) and slow (< 0.35 m/s).

    Args:
        positions, velocities: (..., N, 22, 3).

    Returns:
        (..., N, 4) float 0/1.
    """
    idx = list(CONTACT_JOINTS)
    low = positions[..., idx, 1] < CONTACT_MAX_HEIGHT_M
    slow = velocities[..., idx, :].norm(dim=-1) < CONTACT_MAX_SPEED_MPS
    return (low & slow).to(positions.dtype)


def human_features(positions: torch.Tensor, rotations_6d: torch.Tensor,
                   fps: torch.Tensor | float) -> torch.Tensor:
    """Pack humans into (..., N, HUMAN_WIDTH) raw features.

    Args:
        positions: (..., N, 22, 3) metres.
        rotations_6d: (..., N, 22, 6) global 6D rotations.
        fps: frames per second.
    """
    vel = joint_velocities(positions, fps)
    parts = [positions.flatten(-2), rotations_6d.flatten(-2), vel.flatten(-2),
             foot_contacts(positions, vel)]
    return torch.cat(parts, dim=-1)


def object_features(poses: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Pack objects: poses (..., N, 7) and anchors (..., N, K_o, 3) -> (..., N, OBJECT_WIDTH)."""
    return torch.cat([poses, anchors.flatten(-2)], dim=-1)


@dataclass(frozen=True)
class FeatureStats:
    """Per-channel mean/std of raw features: human (HUMAN_WIDTH,) and object (OBJECT_WIDTH,)."""

    human_mean: np.ndarray
    human_std: np.ndarray
    object_mean: np.ndarray
    object_std: np.ndarray

    def __post_init__(self) -> None:
        for name, width in (("human", HUMAN_WIDTH), ("object", OBJECT_WIDTH)):
            for kind in ("mean", "std"):
                arr = np.asarray(getattr(self, f"{name}_{kind}"), np.float32)
                if arr.shape != (width,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"{name}_{kind} must be finite with shape ({width},), "
                                     f"got {arr.shape}")
                object.__setattr__(self, f"{name}_{kind}", arr)
        if (self.human_std <= 0).any() or (self.object_std <= 0).any():
            raise ValueError("feature std must be > 0 in every channel")

    @classmethod
    def from_features(cls, human: np.ndarray, objects: np.ndarray, min_std: float = 1e-2) -> "FeatureStats":
        """Stats of raw features human (M, HUMAN_WIDTH) and objects (M', OBJECT_WIDTH).

        Standard deviations are floored at ``min_std`` (constant channels); contact channels
        keep mean 0 and std 1. With no object rows the object stats are 0 / 1.
        """
        h_mean, h_std = human.mean(0), np.maximum(human.std(0), min_std)
        h_mean[HUMAN_CONTACT], h_std[HUMAN_CONTACT] = 0.0, 1.0
        if len(objects):
            o_mean, o_std = objects.mean(0), np.maximum(objects.std(0), min_std)
        else:
            o_mean, o_std = np.zeros(OBJECT_WIDTH), np.ones(OBJECT_WIDTH)
        return cls(h_mean, h_std, o_mean, o_std)

    def to_dict(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in ("human_mean", "human_std", "object_mean", "object_std")}

    @classmethod
    def from_dict(cls, d: dict) -> "FeatureStats":
        return cls(**{k: np.asarray(d[k], np.float32) for k in ("human_mean", "human_std", "object_mean", "object_std")})

    def slot_tensors(self, max_humans: int, max_objects: int,
                     device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std laid out per slot: two (V, FEATURE_WIDTH) tensors (pad channels 0 / 1)."""
        mean = np.zeros((max_humans + max_objects, FEATURE_WIDTH), np.float32)
        std = np.ones_like(mean)
        mean[:max_humans, :HUMAN_WIDTH], std[:max_humans, :HUMAN_WIDTH] = self.human_mean, self.human_std
        mean[max_humans:, :OBJECT_WIDTH], std[max_humans:, :OBJECT_WIDTH] = self.object_mean, self.object_std
        return torch.from_numpy(mean).to(device), torch.from_numpy(std).to(device)


def slot_types(max_humans: int, max_objects: int) -> torch.Tensor:
    """(V,) entity type of each slot: humans first, then objects."""
    return torch.tensor([ENTITY_HUMAN] * max_humans + [ENTITY_OBJECT] * max_objects)


def pack_entities(human: torch.Tensor, objects: torch.Tensor, max_humans: int,
                  max_objects: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Place raw features of one clip into the fixed slots.

    Args:
        human: (H, N, HUMAN_WIDTH), H <= max_humans.
        objects: (O, N, OBJECT_WIDTH), O <= max_objects.

    Returns:
        features (V, N, FEATURE_WIDTH) zero-padded, mask (V,) bool (True = present).
    """
    num_h, num_o, n = human.shape[0], objects.shape[0], human.shape[1]
    if num_h > max_humans or num_o > max_objects:
        raise ValueError(f"clip has {num_h} humans / {num_o} objects, model slots are "
                         f"{max_humans} / {max_objects}")
    out = human.new_zeros((max_humans + max_objects, n, FEATURE_WIDTH))
    out[:num_h, :, :HUMAN_WIDTH] = human
    out[max_humans:max_humans + num_o, :, :OBJECT_WIDTH] = objects
    mask = torch.zeros(max_humans + max_objects, dtype=torch.bool)
    mask[:num_h] = True
    mask[max_humans:max_humans + num_o] = True
    return out, mask


def normalize(features: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
              mask: torch.Tensor) -> torch.Tensor:
    """(x - mean) / std per slot; padded slots stay zero. features (B, V, N, D), mask (B, V)."""
    out = (features - mean[:, None]) / std[:, None]
    return out * mask[..., None, None].to(out.dtype)


def unpack_motion(features: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
                  max_humans: int) -> dict[str, torch.Tensor]:
    """Normalised slot features back to MotionClip fields (differentiable).

    Rotations are projected onto valid 6D (Gram-Schmidt via ``six2R``) and quaternions
    normalised with w >= 0.

    Args:
        features: (B, V, N, FEATURE_WIDTH) normalised.
        mean, std: (V, FEATURE_WIDTH) from :meth:`FeatureStats.slot_tensors`.
        max_humans: number of human slots (the rest are objects).

    Returns:
        positions (B, H, N, 22, 3) m, rotations_6d (B, H, N, 22, 6), velocities
        (B, H, N, 22, 3) m/s, foot_contacts (B, H, N, 4), object_poses (B, O, N, 7),
        object_anchors (B, O, N, K_o, 3) m.
    """
    raw = features * std[:, None] + mean[:, None]  # (B, V, N, D)
    hum, obj = raw[:, :max_humans], raw[:, max_humans:]
    lead = hum.shape[:3]
    six = hum[..., HUMAN_ROT].reshape(*lead, NUM_JOINTS, 6)
    pose = obj[..., OBJECT_POSE]
    quat = pose[..., 3:] / pose[..., 3:].norm(dim=-1, keepdim=True).clamp_min(1e-8)
    quat = quat * torch.where(quat[..., :1] < 0, -1.0, 1.0)
    return {
        "positions": hum[..., HUMAN_POS].reshape(*lead, NUM_JOINTS, 3),
        "rotations_6d": R2six(six2R(six)),
        "velocities": hum[..., HUMAN_VEL].reshape(*lead, NUM_JOINTS, 3),
        "foot_contacts": hum[..., HUMAN_CONTACT],
        "object_poses": torch.cat([pose[..., :3], quat], dim=-1),
        "object_anchors": obj[..., OBJECT_ANCHORS].reshape(*obj.shape[:3], NUM_ANCHORS, 3),
    }
