"""Per-entity motion features for the latent space (Supp. S1 "Time, entities, and motion", S2.3).

The scene state M_n of Supp. S1 is split into V = H + O entity tokens. Each human token uses
the representation of generative motion models (HumanML3D, InterGen): a **root trajectory**
and **pelvis-relative joints**, with velocities that are the finite differences of the
positions. Per frame n (channels of ``HUMAN_WIDTH``):

    root        pelvis world position r_n (3), metres, the clip's world frame (Y up)
    local       p_{n,j} - r_n for the 21 non-root joints (63), metres, world-aligned axes
    velocities  (p_{n+1,j} - p_{n,j}) fps for all 22 joints (66), m/s (last frame repeated)
    rotations   global 6D joint rotations R_{n,j} (132)
    contacts    binary foot contacts of ankles and feet (4)

so p_{n,j} = r_n + local_{n,j} (:func:`human_positions`) gives world positions back, in the
frame the storyboard camera uses. Pose channels no longer carry the clip's world spread (only
``root`` does). The pelvis-relative joints keep world-aligned axes rather than HumanML3D's
heading frame: decoding then needs no rotation by a decoded heading, whose errors grow with
limb length (a heading-frame variant reconstructed the built-in data worse in our trials).

Each object token carries its rigid pose O_n^(o) (t + q, w first) and its K_o world anchors
Y_n^(o). The two kinds are zero-padded to one common width ``FEATURE_WIDTH`` so one tensor
(B, V, N, D) holds a batch; ``ENTITY_HUMAN`` / ``ENTITY_OBJECT`` / ``ENTITY_PAD`` label the
slots, and the model adds a type embedding. Slots are fixed per model: humans first
(``max_humans``), then objects (``max_objects``); an absent entity (an HH clip has no object)
is a padded slot with mask False.

Normalisation is per channel: x_norm = (x - mean) / std with :class:`FeatureStats`; contact
channels keep mean 0 / std 1 so they stay binary. :func:`rotate_translate` moves raw features
rigidly about the vertical axis (training augmentation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sketch2colab.datasets.anchors import NUM_ANCHORS
from sketch2colab.datasets.rotations import Qmul, R2six, six2R
from sketch2colab.datasets.skeleton import ANKLES, FEET, NUM_JOINTS, PELVIS

ENTITY_PAD, ENTITY_HUMAN, ENTITY_OBJECT = 0, 1, 2
# Version of the channel layout below, recorded in VQ-VAE checkpoints (1: absolute world
# positions, velocities, rotations, contacts; 2: root trajectory + pelvis-relative joints).
FEATURE_VERSION = 2

# Joints whose ground contact is a feature: left/right ankle, left/right foot.
CONTACT_JOINTS: tuple[int, ...] = ANKLES + FEET
CONTACT_MAX_HEIGHT_M = 0.12
CONTACT_MAX_SPEED_MPS = 0.35

_J3, _J6, _L3 = NUM_JOINTS * 3, NUM_JOINTS * 6, (NUM_JOINTS - 1) * 3
# Human channel slices (see the module docstring).
HUMAN_ROOT = slice(0, 3)
HUMAN_LOCAL = slice(3, 3 + _L3)
HUMAN_VEL = slice(HUMAN_LOCAL.stop, HUMAN_LOCAL.stop + _J3)
HUMAN_ROT = slice(HUMAN_VEL.stop, HUMAN_VEL.stop + _J6)
HUMAN_CONTACT = slice(HUMAN_ROT.stop, HUMAN_ROT.stop + len(CONTACT_JOINTS))
HUMAN_WIDTH = HUMAN_CONTACT.stop
# Object channel slices: pose t (3) + q (4) | anchors (K_o * 3).
OBJECT_POSE = slice(0, 7)
OBJECT_ANCHORS = slice(7, 7 + NUM_ANCHORS * 3)
OBJECT_WIDTH = OBJECT_ANCHORS.stop
FEATURE_WIDTH = max(HUMAN_WIDTH, OBJECT_WIDTH)


def joint_velocities(positions: torch.Tensor, fps: torch.Tensor | float) -> torch.Tensor:
    """Forward-difference velocities, units per second; the last frame repeats the previous one.

    Args:
        positions: (..., N, J, C), e.g. joint positions in metres.
        fps: frames per second, a float or a tensor broadcastable to (..., 1, 1, 1).

    Returns:
        (..., N, J, C) velocities.
    """
    diff = positions[..., 1:, :, :] - positions[..., :-1, :, :]  # (..., N-1, J, C)
    if diff.shape[-3] == 0:
        return torch.zeros_like(positions)
    diff = torch.cat([diff, diff[..., -1:, :, :]], dim=-3)  # (..., N, J, C)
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


def human_features(positions: torch.Tensor, rotations_6d: torch.Tensor, fps: float) -> torch.Tensor:
    """Pack humans into (..., N, HUMAN_WIDTH) raw features (layout in the module docstring).

    Args:
        positions: (..., N, 22, 3) metres, world frame.
        rotations_6d: (..., N, 22, 6) global 6D rotations.
        fps: frames per second.
    """
    root = positions[..., PELVIS, :]  # (..., N, 3)
    local = positions[..., 1:, :] - root[..., None, :]  # (..., N, 21, 3)
    vel = joint_velocities(positions, fps)  # (..., N, 22, 3)
    parts = [root, local.flatten(-2), vel.flatten(-2), rotations_6d.flatten(-2), foot_contacts(positions, vel)]
    return torch.cat(parts, dim=-1)


def human_positions(raw: torch.Tensor) -> torch.Tensor:
    """World joint positions (..., N, 22, 3) from raw human features (..., N, HUMAN_WIDTH):
    p_0 = r, p_j = r + local_j. Differentiable."""
    root = raw[..., HUMAN_ROOT]  # (..., N, 3)
    local = raw[..., HUMAN_LOCAL].reshape(*raw.shape[:-1], NUM_JOINTS - 1, 3)  # (..., N, 21, 3)
    return torch.cat([root[..., None, :], local + root[..., None, :]], dim=-2)


def human_motion(raw: torch.Tensor, rotations: bool = True) -> dict[str, torch.Tensor]:
    """Raw human features (..., N, HUMAN_WIDTH) -> world positions (..., N, 22, 3) m,
    global rotations_6d (..., N, 22, 6) (Gram-Schmidt projected; left out when ``rotations`` is
    False), velocities (..., N, 22, 3) m/s and foot_contacts (..., N, 4). Differentiable."""
    lead = raw.shape[:-1]
    out = {"positions": human_positions(raw), "velocities": raw[..., HUMAN_VEL].reshape(*lead, NUM_JOINTS, 3),
           "foot_contacts": raw[..., HUMAN_CONTACT]}
    if rotations:
        out["rotations_6d"] = R2six(six2R(raw[..., HUMAN_ROT].reshape(*lead, NUM_JOINTS, 6)))
    return out


def object_features(poses: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Pack objects: poses (..., O, N, 7) and anchors (..., O, N, K_o, 3) -> (..., O, N, OBJECT_WIDTH).

    With no objects (O = 0, where clips store K_o = 0 anchors) the result is (..., 0, N,
    OBJECT_WIDTH), so clips with and without objects stack and share statistics.
    """
    if poses.shape[-3] == 0:
        return poses.new_zeros((*poses.shape[:-1], OBJECT_WIDTH))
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


def turn_about_y(x: torch.Tensor, yaw: torch.Tensor, axis: int = -1) -> torch.Tensor:
    """Each 3-vector along ``axis`` of x (B, ..., 3, ...) turned by R_y(yaw) about +Y through the
    origin: (x, y, z) -> (c x + s z, y, c z − s x), c, s = cos, sin of ``yaw`` (B,)."""
    x0, x1, x2 = x.unbind(axis)
    shape = (-1,) + (1,) * (x0.ndim - 1)
    c, s = torch.cos(yaw).reshape(shape), torch.sin(yaw).reshape(shape)
    return torch.stack([c * x0 + s * x2, x1, c * x2 - s * x0], axis)


def rotate_translate(features: torch.Tensor, yaw: torch.Tensor, shift: torch.Tensor,
                     max_humans: int) -> torch.Tensor:
    """Move raw slot features rigidly: rotate by ``yaw`` about +Y through the origin, then shift.

    Every channel follows (root, joints, velocities, rotations, object poses and anchors);
    contacts and heights do not change. Used to augment VQ-VAE training windows, so the
    decoder sees each motion at many world placements.

    Args:
        features: (B, V, N, FEATURE_WIDTH) raw (unnormalised) slot features.
        yaw: (B,) radians; shift: (B, 3) metres (its y is ignored: the floor stays at y = 0).
        max_humans: number of human slots.
    """
    zero = torch.zeros_like(yaw)
    shift = shift * torch.tensor([1.0, 0.0, 1.0], dtype=shift.dtype, device=shift.device)
    move = shift[:, None, None, :]  # (B, 1, 1, 3)

    def turn(x: torch.Tensor, axis: int = -1) -> torch.Tensor:
        return turn_about_y(x, yaw, axis)

    def turn_flat(x: torch.Tensor) -> torch.Tensor:  # (B, S, N, M*3) -> same
        return turn(x.reshape(*x.shape[:3], -1, 3)).reshape(x.shape)

    hum, obj = features[:, :max_humans], features[:, max_humans:]
    six = hum[..., HUMAN_ROT].reshape(*hum.shape[:3], NUM_JOINTS, 3, 2)  # the first two columns of R
    six = turn(six, axis=-2).reshape(*hum.shape[:3], -1)
    hum = torch.cat([turn_flat(hum[..., HUMAN_ROOT]) + move, turn_flat(hum[..., HUMAN_LOCAL]),
                     turn_flat(hum[..., HUMAN_VEL]), six, hum[..., HUMAN_CONTACT.start:]], dim=-1)
    half = yaw / 2
    q_yaw = torch.stack([torch.cos(half), zero, torch.sin(half), zero], -1)[:, None, None]  # (B, 1, 1, 4)
    quat = Qmul(q_yaw.expand(*obj.shape[:3], 4), obj[..., 3:7])
    quat = quat * torch.where(quat[..., :1] < 0, -1.0, 1.0)
    anchors = turn_flat(obj[..., OBJECT_ANCHORS]) + move.repeat(1, 1, 1, NUM_ANCHORS)
    obj = torch.cat([turn_flat(obj[..., :3]) + move, quat, anchors, obj[..., OBJECT_WIDTH:]], dim=-1)
    return torch.cat([hum, obj], dim=1)


def unpack_positions(features: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
                     max_humans: int) -> tuple[torch.Tensor, torch.Tensor]:
    """World joint positions (B, H, N, 22, 3) and object anchors (B, O, N, K_o, 3), metres, of
    normalised slot features (B, V, N, FEATURE_WIDTH): the cheap part of :func:`unpack_motion`."""
    raw = features * std[:, None] + mean[:, None]  # (B, V, N, D)
    obj = raw[:, max_humans:]
    return (human_positions(raw[:, :max_humans, :, :HUMAN_WIDTH]),
            obj[..., OBJECT_ANCHORS].reshape(*obj.shape[:3], NUM_ANCHORS, 3))


def unpack_motion(features: torch.Tensor, mean: torch.Tensor, std: torch.Tensor,
                  max_humans: int, rotations: bool = True) -> dict[str, torch.Tensor]:
    """Normalised slot features back to MotionClip fields in world units (differentiable).

    Rotations are projected onto valid 6D (Gram-Schmidt via ``six2R``) and quaternions
    normalised with w >= 0.

    Args:
        features: (B, V, N, FEATURE_WIDTH) normalised.
        mean, std: (V, FEATURE_WIDTH) from :meth:`FeatureStats.slot_tensors`.
        max_humans: number of human slots (the rest are objects).
        rotations: False leaves ``rotations_6d`` out (their projection is most of the unpacking).

    Returns:
        positions (B, H, N, 22, 3) m, rotations_6d (B, H, N, 22, 6), velocities
        (B, H, N, 22, 3) m/s, foot_contacts (B, H, N, 4), object_poses (B, O, N, 7),
        object_anchors (B, O, N, K_o, 3) m.
    """
    raw = features * std[:, None] + mean[:, None]  # (B, V, N, D)
    obj = raw[:, max_humans:]
    pose = obj[..., OBJECT_POSE]
    quat = pose[..., 3:] / pose[..., 3:].norm(dim=-1, keepdim=True).clamp_min(1e-8)
    quat = quat * torch.where(quat[..., :1] < 0, -1.0, 1.0)
    return {**human_motion(raw[:, :max_humans, :, :HUMAN_WIDTH], rotations),
            "object_poses": torch.cat([pose[..., :3], quat], dim=-1),
            "object_anchors": obj[..., OBJECT_ANCHORS].reshape(*obj.shape[:3], NUM_ANCHORS, 3)}
