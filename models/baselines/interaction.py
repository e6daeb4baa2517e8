"""Object-aware interaction quantities the two baselines of Supp. S4.6 share.

RetrievAdapt's encoder takes "relative human–object distances and contact flags" as features;
both baselines add "soft contact and penetration" losses to their training objectives. Both are
measured here on motion in world units (``FrozenDecoder.decode`` / ``features.unpack_motion``
layout) against the clip's ground truth, reusing the guidance energies of Supp. S2.5:

    wrist_anchor_distances  d[b, h, w, o, n] = min_a ‖p_wrist − Y_a^(o)‖, metres
    contact_flags           d < EventConfig.contact_enter (the storyboard's contact threshold)
    soft_contact_loss       E_cnt of Eq. (S27) on the predicted d over the ground truth's
                            contact frames (hands that touch an object keep touching it)
    soft_penetration_loss   E_pen of Eq. (S30) with the ground plane and the other person as the
                            scene (see the function for why objects are not part of it)
"""

from __future__ import annotations

import torch

from sketch2colab.datasets.skeleton import WRISTS
from sketch2colab.models.energies import contact_energy, guard_scale, penetration_energy, scale_3d
from sketch2colab.models.energies.terms import MIN_S_3D
from sketch2colab.storyboard.events import EventConfig

CONTACT_ENTER_M = EventConfig().contact_enter


def wrist_anchor_distances(positions: torch.Tensor, anchors: torch.Tensor,
                           object_mask: torch.Tensor) -> torch.Tensor:
    """Distance of each wrist to the nearest designated anchor of each object.

    Args:
        positions: (B, H, N, 22, 3) metres.
        anchors: (B, O, N, K_o, 3) world anchors, metres.
        object_mask: (B, O) bool, real objects.

    Returns:
        (B, H, 2, O, N) metres; +inf for padded objects (and when K_o = 0).
    """
    wrists = positions[:, :, :, list(WRISTS)].permute(0, 1, 3, 2, 4)  # (B, H, 2, N, 3)
    if anchors.shape[1] == 0 or anchors.shape[3] == 0:
        return positions.new_full((*wrists.shape[:3], anchors.shape[1], positions.shape[2]), float("inf"))
    gap = wrists[:, :, :, None, :, None] - anchors[:, None, None]  # (B, H, 2, O, N, K_o, 3)
    dist = gap.square().sum(-1).clamp_min(1e-12).sqrt().amin(-1)  # (B, H, 2, O, N)
    return dist.masked_fill(~object_mask[:, None, None, :, None], float("inf"))


def contact_flags(distances: torch.Tensor) -> torch.Tensor:
    """(…) bool: a wrist within ``EventConfig.contact_enter`` (0.10 m) of an object's anchor."""
    return distances < CONTACT_ENTER_M


def soft_contact_loss(pred: dict[str, torch.Tensor], truth: dict[str, torch.Tensor],
                      entity_mask: torch.Tensor) -> torch.Tensor:
    """E_cnt (S27) of the predicted wrist–anchor gaps over the ground truth's contact frames.

    Args:
        pred, truth: motion with ``positions`` (B, H, N, 22, 3) and ``object_anchors``
            (B, O, N, K_o, 3); ``truth`` is the clip itself.
        entity_mask: (B, H + O) present slots.

    Returns:
        (B,) loss; 0 (with a gradient) for clips without contact.
    """
    h = truth["positions"].shape[1]
    objects = entity_mask[:, h:]
    gt = wrist_anchor_distances(truth["positions"], truth["object_anchors"], objects)
    active = contact_flags(gt) & entity_mask[:, :h, None, None, None]  # (B, H, 2, O, N)
    d = wrist_anchor_distances(pred["positions"], pred["object_anchors"], objects)
    d = torch.where(active, d, torch.zeros_like(d))  # inf outside contact would poison the gradient
    s_3d = guard_scale(scale_3d(truth["positions"]), MIN_S_3D)
    return contact_energy(d.flatten(1, 3), active.flatten(1, 3), s_3d)


def soft_penetration_loss(positions: torch.Tensor, truth_positions: torch.Tensor,
                          human_mask: torch.Tensor) -> torch.Tensor:
    """E_pen (S30) of predicted bodies against the ground plane and each other.

    Deviation: the objects are left out of the scene. Their SDF grids live in the motion
    folder's object table, which the training batches do not carry; object contact is kept
    by :func:`soft_contact_loss` instead. (Evaluation measures object penetration in full.)

    Args:
        positions: (B, H, N, 22, 3) predicted, metres.
        truth_positions: (B, H, N, 22, 3) the clip's, for its scale s_3D.
        human_mask: (B, H) bool.

    Returns:
        (B,) loss.
    """
    s_3d = guard_scale(scale_3d(truth_positions), MIN_S_3D)
    return penetration_energy(positions, s_3d, human_mask=human_mask)
