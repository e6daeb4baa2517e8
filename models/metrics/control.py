"""Control metrics (Supp. S4.5, after Sketch2Anim [13] and OmniControl [11]).

- **Key-3D** (m): mean per-joint position error at keyframe frames, pelvis-aligned.
- **Key-2D** (px and ÷ s_2D): the same on joints projected with the clip's sketch camera.
- **Traj-3D / Traj-2D**: mean L2 over all controlled (frame, joint) entries of a clip, then
  over clips.
- **Failure rates** (OmniControl ``calculate_trajectory_error``, strict mode): a clip fails at a
  threshold when *any* controlled entry is farther than it; the entry failure rate is the share
  of controlled entries farther than it. Thresholds 0.2 m and 0.5 m.

Pelvis alignment (our reading of Sketch2Anim's keypose error, which compares poses, leaving
global placement to the trajectory metrics): at every keyframe, each pose is expressed relative
to *its own* pelvis, i.e. generated joints minus the generated pelvis at that frame and target
joints minus the target pelvis. In 2D the same is done with the projected pelvis. Pass
``align_pelvis=False`` for the unaligned (global) error.

Notation: B clips, H humans, N frames, K keyframes, J = 22 joints. Keyframe rows whose
``keyframe_mask`` is False are padding and may hold any frame index.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from sketch2colab.datasets.skeleton import NUM_JOINTS, PELVIS
from sketch2colab.models.metrics.aggregate import masked_mean
from sketch2colab.models.metrics.validation import as_bool, as_float, as_index, per_clip
from sketch2colab.storyboard.camera import PROJECTIONS

FAILURE_THRESHOLDS_M: tuple[float, ...] = (0.2, 0.5)


class Error2D(NamedTuple):
    """A 2D error per clip, (B,) each: in pixels and divided by the clip's s_2D."""

    pixels: torch.Tensor
    normalized: torch.Tensor


def project_joints(positions: torch.Tensor, intrinsics: torch.Tensor, world_to_camera: torch.Tensor,
                   projection: str = "perspective") -> torch.Tensor:
    """Π_cam of every joint with each clip's camera (:mod:`sketch2colab.storyboard.camera`).

    Args:
        positions: (B, ..., 3) world points, metres.
        intrinsics: (B, 3, 3) pixels.
        world_to_camera: (B, 4, 4).
        projection: a key of ``storyboard.camera.PROJECTIONS``.

    Returns:
        (B, ..., 2) pixels.
    """
    if projection not in PROJECTIONS:
        raise ValueError(f"projection must be one of {sorted(PROJECTIONS)}, got {projection!r}")
    points = torch.as_tensor(positions)
    flat = points.reshape(points.shape[0], -1, 3)  # (B, P, 3)
    pixels = PROJECTIONS[projection](flat, torch.as_tensor(intrinsics, dtype=flat.dtype),
                                     torch.as_tensor(world_to_camera, dtype=flat.dtype))
    return pixels.reshape(*points.shape[:-1], 2)  # (B, ..., 2)


def gather_keyframes(positions: torch.Tensor, keyframes: torch.Tensor) -> torch.Tensor:
    """Poses at keyframe frames: (B, H, N, J, C) with (B, K) frames -> (B, K, H, J, C).

    Out-of-range indices (padding rows) are clamped; mask them out downstream.
    """
    frames = keyframes.clamp(0, positions.shape[2] - 1)  # (B, K)
    batch = torch.arange(positions.shape[0], device=positions.device)[:, None]  # (B, 1)
    return positions[batch, :, frames]  # (B, K, H, J, C)


def _keypose_entries(keyframe_mask: torch.Tensor, joint_mask: torch.Tensor | None,
                     shape: tuple[int, ...], sizes: dict[str, int]) -> torch.Tensor:
    """(B, K, H, J) mask of keypose entries that count: valid keyframe and visible joint."""
    mask = keyframe_mask[:, :, None, None].expand(*shape)
    if joint_mask is None:
        return mask
    return mask & as_bool("joint_mask", joint_mask, ("B", "K", "H", NUM_JOINTS), sizes)


def _keypose_inputs(positions, target: tuple[str, torch.Tensor, int], keyframes, keyframe_mask,
                    joint_mask, sizes: dict[str, int]):
    """Checked Key-2D/3D inputs: positions (B, H, N, J, 3), target (B, K, H, J, C) named
    ``target[0]`` with C = ``target[2]``, 0-based keyframes (B, K), and the (B, K, H, J) mask."""
    name, value, coords = target
    pos = as_float("positions", positions, ("B", "H", None, NUM_JOINTS, 3), sizes)
    tgt = as_float(name, value, ("B", "K", "H", NUM_JOINTS, coords), sizes)
    frames = as_index("keyframes", keyframes, ("B", "K"), sizes)
    valid = _keypose_entries(as_bool("keyframe_mask", keyframe_mask, ("B", "K"), sizes), joint_mask,
                             tuple(tgt.shape[:-1]), sizes)
    return pos, tgt, frames, valid


def _keypose_error(generated: torch.Tensor, target: torch.Tensor, valid: torch.Tensor,
                   align_pelvis: bool) -> torch.Tensor:
    """Masked mean L2 over keypose entries (B, K, H, J, C), optionally pelvis-aligned -> (B,)."""
    if align_pelvis:
        generated = generated - generated[..., PELVIS:PELVIS + 1, :]
        target = target - target[..., PELVIS:PELVIS + 1, :]
    return masked_mean(torch.linalg.vector_norm(generated - target, dim=-1), valid)


def keypose_error_3d(positions: torch.Tensor, target_keyposes: torch.Tensor, keyframes: torch.Tensor,
                     keyframe_mask: torch.Tensor, joint_mask: torch.Tensor | None = None,
                     align_pelvis: bool = True) -> torch.Tensor:
    """Key-3D: mean per-joint error at keyframes, pelvis-aligned (see module docstring).

    Args:
        positions: (B, H, N, J, 3) generated joints, metres.
        target_keyposes: (B, K, H, J, 3) target 3D keyposes (storyboard ``keyposes_3d``).
        keyframes: (B, K) int 0-based frames ν(k) - 1.
        keyframe_mask: (B, K) bool, False on padding rows.
        joint_mask: optional (B, K, H, J) bool (e.g. ``keypose_visibility``); default all.
        align_pelvis: subtract each pose's own pelvis before comparing.

    Returns:
        (B,) metres; NaN for clips without a valid keyframe.
    """
    sizes: dict[str, int] = {}
    pos, target, frames, valid = _keypose_inputs(positions, ("target_keyposes", target_keyposes, 3),
                                                 keyframes, keyframe_mask, joint_mask, sizes)
    return _keypose_error(gather_keyframes(pos, frames), target, valid, align_pelvis)


def keypose_error_2d(positions: torch.Tensor, target_keyposes_2d: torch.Tensor, keyframes: torch.Tensor,
                     keyframe_mask: torch.Tensor, intrinsics: torch.Tensor, world_to_camera: torch.Tensor,
                     s_2d: torch.Tensor | float, joint_mask: torch.Tensor | None = None,
                     align_pelvis: bool = True, projection: str = "perspective") -> Error2D:
    """Key-2D: Key-3D's error on projected joints, in pixels and divided by s_2D.

    Args:
        positions: (B, H, N, J, 3) generated joints, metres.
        target_keyposes_2d: (B, K, H, J, 2) target keyposes, pixels.
        keyframes, keyframe_mask, joint_mask, align_pelvis: as in :func:`keypose_error_3d`.
        intrinsics: (B, 3, 3); world_to_camera: (B, 4, 4), the clips' sketch cameras.
        s_2d: (B,) or scalar, pixels (Supp. S2.5.1).
        projection: camera model, a key of ``storyboard.camera.PROJECTIONS``.

    Returns:
        :class:`Error2D` of (B,) values; NaN for clips without a valid keyframe.
    """
    sizes: dict[str, int] = {}
    pos, target, frames, valid = _keypose_inputs(positions, ("target_keyposes_2d", target_keyposes_2d, 2),
                                                 keyframes, keyframe_mask, joint_mask, sizes)
    scale = per_clip("s_2d", s_2d, pos.shape[0])
    k_mat = as_float("intrinsics", intrinsics, ("B", 3, 3), sizes)
    extrinsics = as_float("world_to_camera", world_to_camera, ("B", 4, 4), sizes)
    generated = project_joints(gather_keyframes(pos, frames), k_mat, extrinsics, projection)  # (B, K, H, J, 2)
    pixels = _keypose_error(generated, target, valid, align_pelvis)
    return Error2D(pixels, pixels / scale)


def trajectory_error_3d(positions: torch.Tensor, target: torch.Tensor, control_mask: torch.Tensor) -> torch.Tensor:
    """Traj-3D: mean L2 over the controlled (human, frame, joint) entries of each clip.

    Args:
        positions: (B, H, N, J, 3) generated joints, metres.
        target: (B, H, N, J, 3) target joints (ground truth / lifted proxies), metres.
        control_mask: (B, H, N, J) bool, the entries the protocol evaluates.

    Returns:
        (B,) metres; NaN for clips without a controlled entry.
    """
    errors, mask = _entry_errors_3d(positions, target, control_mask)
    return masked_mean(errors, mask)


def trajectory_error_2d(positions: torch.Tensor, target_2d: torch.Tensor, control_mask: torch.Tensor,
                        intrinsics: torch.Tensor, world_to_camera: torch.Tensor, s_2d: torch.Tensor | float,
                        projection: str = "perspective") -> Error2D:
    """Traj-2D: mean pixel distance of projected controlled joints to 2D targets.

    Args:
        positions: (B, H, N, J, 3) generated joints, metres.
        target_2d: (B, H, N, J, 2) per-frame 2D targets, pixels (e.g. :func:`project_joints`
            of the ground truth, or trajectory vertices placed at their frames).
        control_mask: (B, H, N, J) bool.
        intrinsics, world_to_camera, s_2d, projection: as in :func:`keypose_error_2d`.

    Returns:
        :class:`Error2D` of (B,) values; NaN for clips without a controlled entry.
    """
    sizes: dict[str, int] = {}
    pos = as_float("positions", positions, ("B", "H", "N", NUM_JOINTS, 3), sizes)
    target = as_float("target_2d", target_2d, ("B", "H", "N", NUM_JOINTS, 2), sizes)
    mask = as_bool("control_mask", control_mask, ("B", "H", "N", NUM_JOINTS), sizes)
    scale = per_clip("s_2d", s_2d, pos.shape[0])
    k_mat = as_float("intrinsics", intrinsics, ("B", 3, 3), sizes)
    extrinsics = as_float("world_to_camera", world_to_camera, ("B", 4, 4), sizes)
    generated = project_joints(pos, k_mat, extrinsics, projection)  # (B, H, N, J, 2)
    pixels = masked_mean(torch.linalg.vector_norm(generated - target, dim=-1), mask)
    return Error2D(pixels, pixels / scale)


def failure_rates(positions: torch.Tensor, target: torch.Tensor, control_mask: torch.Tensor,
                  thresholds: tuple[float, ...] = FAILURE_THRESHOLDS_M) -> dict[str, torch.Tensor]:
    """OmniControl's failure rates per clip (strict mode), for each threshold in metres.

    Args:
        positions, target, control_mask: as in :func:`trajectory_error_3d`.
        thresholds: distances in metres (default 0.2 and 0.5).

    Returns:
        ``{"traj_fail_<cm>cm": (B,), "kps_fail_<cm>cm": (B,)}``: 1.0/0.0 whether any controlled
        entry is beyond the threshold, and the share of controlled entries beyond it. NaN for
        clips without a controlled entry. Test-set rates are the means over clips.
    """
    errors, mask = _entry_errors_3d(positions, target, control_mask)
    has_entry = mask.reshape(mask.shape[0], -1).any(1)  # (B,)
    rates: dict[str, torch.Tensor] = {}
    for threshold in thresholds:
        if threshold <= 0:
            raise ValueError(f"failure thresholds must be > 0 m, got {threshold}")
        beyond = (errors > threshold) & mask  # (B, H, N, J)
        any_beyond = beyond.reshape(beyond.shape[0], -1).any(1).to(torch.float64)
        name = f"{round(threshold * 100):d}cm"
        rates[f"traj_fail_{name}"] = torch.where(has_entry, any_beyond, torch.nan)
        rates[f"kps_fail_{name}"] = masked_mean(beyond.to(torch.float64), mask)
    return rates


def _entry_errors_3d(positions: torch.Tensor, target: torch.Tensor,
                     control_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, H, N, J) L2 errors and the checked (B, H, N, J) mask."""
    sizes: dict[str, int] = {}
    pos = as_float("positions", positions, ("B", "H", "N", NUM_JOINTS, 3), sizes)
    ref = as_float("target", target, ("B", "H", "N", NUM_JOINTS, 3), sizes)
    mask = as_bool("control_mask", control_mask, ("B", "H", "N", NUM_JOINTS), sizes)
    return torch.linalg.vector_norm(pos - ref, dim=-1), mask
