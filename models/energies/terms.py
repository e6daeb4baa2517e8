"""Every guidance energy of a decoded motion against its targets (Supp. S2.5; Algorithm S1 l. 12).

:func:`energy_terms` evaluates all of :data:`.weights.TERM_NAMES` from what the frozen
decoder returns (``FrozenDecoder.decode``: ``positions`` (B, H, N, 22, 3) m,
``rotations_6d`` (B, H, N, 22, 6), ``object_poses`` (B, O, N, 7), ``object_anchors``
(B, O, N, K_o, 3); other keys are ignored) and a :class:`.targets.GuidanceTargets`. The
weights λ_r(t) and the CTMC gate of (S45) are applied afterwards by ``total_energy``.
:func:`frame_features` gives the per-frame interaction distances the CTMC features use
(Supp. S2.6 "Features").

Gates (S14–S19): g_time and g_path as printed; g_qual,key from the targets' K̂_3D; g_qual,tr
= 1, since a lifted trajectory T̂_3D is a resampled polyline with no per-frame lift p̂_n
(the paper: "If lift quality is unavailable we set the corresponding quality gate to 1").
"""

from __future__ import annotations

from typing import Mapping

import torch

from sketch2colab.datasets.skeleton import WRISTS
from sketch2colab.models.energies import gates
from sketch2colab.models.energies.body import sole_heights
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.interaction import (contact_distances, contact_energy,
                                                       spacing_distances, spacing_energy)
from sketch2colab.models.energies.keyframe_trajectory import (
    keyframe_energy_2d, keyframe_energy_3d, trajectory_energy_2d, trajectory_energy_3d,
)
from sketch2colab.models.energies.normalization import guard_scale, keyframe_frame_index, safe_norm
from sketch2colab.models.energies.penetration import penetration_energy
from sketch2colab.models.energies.physics import (foot_skating_energy, ground_energy,
                                                  smoothness_energy)
from sketch2colab.models.energies.targets import GuidanceTargets
from sketch2colab.models.energies.weights import TERM_NAMES
from sketch2colab.storyboard.camera import PROJECTIONS

MIN_S_3D = 1e-3  # metres; s_3D below this is raised to it before dividing (a degenerate body)


def _empty_term(positions: torch.Tensor) -> torch.Tensor:
    """(B,) zeros that depend on the motion (zero gradient, never NaN): a term with no element."""
    return positions.flatten(1)[:, :0].sum(1)


def hand_pairs(targets: GuidanceTargets) -> torch.Tensor:
    """(B, H · 2, 2) int64 rows [h, wrist joint], the hands in :attr:`contact_window` order."""
    b, h = targets.human_mask.shape
    rows = torch.tensor([[hh, j] for hh in range(h) for j in WRISTS],
                        device=targets.human_mask.device)
    return rows.expand(b, -1, -1)


def hand_object_gaps(positions: torch.Tensor, object_poses: torch.Tensor,
                     targets: GuidanceTargets) -> torch.Tensor:
    """Gap between each hand's surface and the nearest real object of its clip, metres.

    Args:
        positions: (B, H, N, 22, 3); object_poses: (B, O, N, 7).
        targets: supplies the grids and the object mask (``grids`` must not be None).

    Returns:
        (B, H · 2, N) metres (:func:`.interaction.contact_distances`); 0 in a clip without a
        real object.
    """
    pairs = hand_pairs(targets)  # (B, Pc, 2)
    gaps = []
    for o in range(object_poses.shape[1]):
        rows = torch.cat([pairs, torch.full_like(pairs[..., :1], o)], -1)  # (B, Pc, 3)
        gaps.append(contact_distances(positions, object_poses, targets.grids, rows))
    gap = torch.stack(gaps, 1)  # (B, O, Pc, N)
    real = targets.object_mask[:, :, None, None]
    nearest = gap.masked_fill(~real, float("inf")).amin(1)  # (B, Pc, N)
    return torch.where(real.any(1), nearest, 0.0)


def _keyframe_terms(pos: torch.Tensor, t: GuidanceTargets, cfg: EnergyConfig) -> dict:
    n = pos.shape[2]
    camera = (t.intrinsics, t.world_to_camera)
    projection = PROJECTIONS[t.camera_model]
    time = gates.time_gate(t.locations, t.keyframe_mask, n, cfg)  # (S14)
    quality = gates.keyframe_quality_gate(t.keyposes_3d, t.keyposes_2d, t.s_2d, *camera, cfg,
                                          projection)  # (S16)
    weights = gates.keyframe_weights_2d(time, keyframe_frame_index(t.locations, n), quality,
                                        cfg)  # (S18)
    keys = (t.locations, t.keyframe_mask, t.keypose_mask)
    return {"key_2d": keyframe_energy_2d(pos, t.keyposes_2d, *keys, weights, t.s_2d, *camera,
                                         projection),
            "key_3d": keyframe_energy_3d(pos, t.keyposes_3d, *keys,
                                         guard_scale(t.s_3d, MIN_S_3D))}


def _trajectory_terms(pos: torch.Tensor, t: GuidanceTargets, cfg: EnergyConfig) -> dict:
    n = pos.shape[2]
    path = gates.path_gate(t.intervals, n, cfg)  # (S15)
    weights = gates.trajectory_weights_2d(path, gates.trajectory_quality_gate(
        None, t.s_3d, n, cfg), cfg)  # (S19), g_qual,tr = 1 (module docstring)
    tr = (t.intervals, t.trajectory_mask)
    return {"tr_2d": trajectory_energy_2d(pos, t.trajectory_joints, t.polylines_2d,
                                          t.segments_2d, *tr, weights, t.s_2d, t.intrinsics,
                                          t.world_to_camera, cfg, PROJECTIONS[t.camera_model]),
            "tr_3d": trajectory_energy_3d(pos, t.trajectory_joints, t.paths_3d, t.segments_3d,
                                          *tr, guard_scale(t.s_3d, MIN_S_3D), cfg)}


def _interaction_terms(pos: torch.Tensor, poses: torch.Tensor | None, t: GuidanceTargets,
                       s_3d: torch.Tensor, cfg: EnergyConfig,
                       contact_frame_gate: torch.Tensor | None = None) -> dict:
    spacing = spacing_distances(pos, cfg.m_sp * s_3d, t.human_mask)  # (B, H·22, N)
    terms = {"sp": spacing_energy(spacing, t.spacing_active, s_3d, cfg)}  # (S28)
    if t.grids is None or poses is None:
        terms["cnt"] = torch.zeros_like(s_3d)
        return terms
    active = (t.contact_window.flatten(1, 2) & t.hand_object_contact[:, None, None]
              & t.human_mask.repeat_interleave(len(WRISTS), 1)[..., None])  # (B, H·2, N)
    terms["cnt"] = contact_energy(hand_object_gaps(pos, poses, t), active, s_3d, cfg,  # (S27)
                                  contact_frame_gate)  # per-frame (S45) when given
    return terms


def energy_terms(motion: Mapping[str, torch.Tensor], targets: GuidanceTargets,
                 cfg: EnergyConfig = DEFAULT_CONFIG,
                 contact_frame_gate: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """Every energy of :data:`.weights.TERM_NAMES`, each (B,), differentiable in the motion.

    Args:
        motion: decoded motion (module docstring); ``rotations_6d``, ``object_poses`` and
            ``object_anchors`` may be absent (their terms then leave them out).
        targets: from :func:`.targets.build_guidance_targets` (on the motion's device).
        cfg: the energies' constants.
        contact_frame_gate: optional (B, N) per-frame CTMC gate of E_cnt (S45; see
            :func:`.interaction.contact_energy`); then pass no ``contact_gate`` to
            ``total_energy``.

    Returns:
        name -> (B,) energy, in :data:`TERM_NAMES` order; terms without elements (e.g. E_cnt
        of a clip without objects) are 0 with zero gradient.
    """
    pos = motion["positions"]
    rot, poses = motion.get("rotations_6d"), motion.get("object_poses")
    anchors = motion.get("object_anchors")
    s_3d = guard_scale(targets.s_3d, MIN_S_3D)
    has_objects = targets.grids is not None and poses is not None
    terms = {**_keyframe_terms(pos, targets, cfg), **_trajectory_terms(pos, targets, cfg),
             **_interaction_terms(pos, poses, targets, s_3d, cfg, contact_frame_gate)}
    terms["pen"] = penetration_energy(  # (S30)
        pos, s_3d, poses if has_objects else None, targets.object_points if has_objects else None,
        targets.grids if has_objects else None, targets.object_mask, cfg, targets.human_mask)
    terms["foot"] = foot_skating_energy(pos, s_3d, cfg, targets.human_mask)  # (S31)
    use_anchors = has_objects and anchors is not None
    terms["gnd"] = ground_energy(pos, s_3d, anchors if use_anchors else None,  # (S32)
                                 targets.support_mask if use_anchors else None, targets.human_mask)
    terms["sm"] = smoothness_energy(pos, s_3d, rot, targets.human_mask)  # (S33)
    # a term with nothing active (spacing while everyone is apart) is still a function of the
    # motion, with zero gradient, so each term can be differentiated on its own
    return {name: terms[name] + _empty_term(pos) for name in TERM_NAMES}


def frame_features(motion: Mapping[str, torch.Tensor], targets: GuidanceTargets
                   ) -> dict[str, torch.Tensor]:
    """Per-frame interaction distances for the CTMC features h_t (Supp. S2.6), normalised by s_3D.

    Args:
        motion: decoded motion (see :func:`energy_terms`).
        targets: the batch's targets.

    Returns:
        ``hand_object`` (B, N, H, 2): gap between each hand's surface and the nearest object
        (0 without objects); ``hand_anchor`` (B, N, H, 2): wrist to the nearest designated
        anchor of any object (0 without objects); ``foot_ground`` (B, N, H, 4): sole heights
        (heels, toes); ``contact_window`` (B, N, H, 2) float: the storyboard's intended hand
        contact; ``has_object`` (B,) bool. Padded humans are 0.
    """
    pos = motion["positions"]
    b, h, n = pos.shape[:3]
    s_3d = guard_scale(targets.s_3d, MIN_S_3D).view(b, 1, 1, 1)
    human = targets.human_mask[:, None, :, None].to(pos.dtype)  # (B, 1, H, 1)
    hands = pos.new_zeros(b, n, h, 2)
    anchor = pos.new_zeros(b, n, h, 2)
    poses, anchors = motion.get("object_poses"), motion.get("object_anchors")
    if targets.grids is not None and poses is not None:
        gap = hand_object_gaps(pos, poses, targets)  # (B, H·2, N)
        hands = gap.view(b, h, 2, n).permute(0, 3, 1, 2)
    if targets.grids is not None and anchors is not None:
        wrists = pos[..., list(WRISTS), :].permute(0, 2, 1, 3, 4)  # (B, N, H, 2, 3)
        world = anchors.permute(0, 2, 1, 3, 4).flatten(2, 3)  # (B, N, O·K_o, 3)
        dist = safe_norm(wrists[..., None, :] - world[:, :, None, None])  # (B, N, H, 2, O·K_o)
        real = targets.object_mask.repeat_interleave(anchors.shape[3], 1)  # (B, O·K_o)
        nearest = dist.masked_fill(~real[:, None, None, None], float("inf")).amin(-1)
        anchor = torch.where(real.any(1).view(b, 1, 1, 1), nearest, 0.0)
    feet = sole_heights(pos, targets.human_mask).permute(0, 2, 1, 3)  # (B, N, H, 4)
    window = targets.contact_window.permute(0, 3, 1, 2).to(pos.dtype)  # (B, N, H, 2)
    return {"hand_object": hands / s_3d * human, "hand_anchor": anchor / s_3d * human,
            "foot_ground": feet / s_3d * human, "contact_window": window * human,
            "has_object": targets.object_mask.any(1)}
