"""Keyframe and trajectory energies (Supp. S2.5.3, Eqs. S22–S25).

Shapes: B clips, H humans, N frames, K keyframes (padded, ``keyframe_mask``), Jt trajectories
per human (padded, ``trajectory_mask``), V polyline vertices (padded, ``segment_mask``).

Notation (code -> paper):
    positions (B, H, N, 22, 3)   -> P_{n,j}^{(h)} = p_{n,j}^{(h)}, decoded joints, metres
    projected                    -> p̃ = Π_cam(p), pixels
    keyposes_2d (B, K, H, 22, 2) -> K_2D^{(h)}[k, j], pixels
    keyposes_3d (B, K, H, 22, 3) -> K̂_3D^{(h)}[k, j], lifted proxies, metres
    joint_mask (B, K, H, 22)     -> χ_{ν(k),h,j} (e.g. the storyboard's keypose visibility)
    weights                      -> λ_key^2D (S18) / λ_tr^2D (S19) from :mod:`.gates`
    polylines (B, H, Jt, V, 2)   -> T_2D^{(h,j)}; lifted_paths (B, H, Jt, V, 3) -> T̂_3D^{(h,j)}
    intervals (B, H, Jt, 2)      -> [n_beg, n_end], 0-based inclusive frames
Global weights λ^3D and λ_r(t) are applied once, in :mod:`.guidance`.
"""

from __future__ import annotations

import torch

from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import (active_mean, guard_scale,
                                                        keyframe_frame_index)
from sketch2colab.models.energies.polyline import soft_polyline_distance
from sketch2colab.models.energies.sketch_plane import Projection, project_clip_points
from sketch2colab.storyboard.camera import project_points
from sketch2colab.storyboard.scales import MIN_S_2D


def gather_keyframe_joints(positions: torch.Tensor, locations: torch.Tensor) -> torch.Tensor:
    """Decoded joints at the keyframes' frames ν(k) (Eq. S1).

    Args:
        positions: (B, H, N, 22, C).
        locations: (B, K) keyframe locations k ∈ [0, N].

    Returns:
        (B, K, H, 22, C).
    """
    frames = keyframe_frame_index(locations, positions.shape[2])  # (B, K)
    batch = torch.arange(positions.shape[0], device=positions.device)[:, None]
    return positions.transpose(1, 2)[batch, frames]  # (B, N, H, 22, C) -> (B, K, H, 22, C)


def gather_trajectory_joints(positions: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """The trajectory joints' paths.

    Args:
        positions: (B, H, N, 22, C).
        joints: (B, H, Jt) int64 joint index of each trajectory.

    Returns:
        (B, H, Jt, N, C).
    """
    b, h, n, _, c = positions.shape
    index = joints[:, :, None, :, None].expand(b, h, n, joints.shape[-1], c)  # (B, H, N, Jt, C)
    return positions.gather(3, index).transpose(2, 3)


def trajectory_activity(intervals: torch.Tensor, trajectory_mask: torch.Tensor,
                        segment_mask: torch.Tensor, num_frames: int) -> torch.Tensor:
    """χ_{n,h,j} for trajectories: inside [n_beg, n_end] of a real, non-empty polyline.

    Args:
        intervals: (B, H, Jt, 2) 0-based inclusive frames.
        trajectory_mask: (B, H, Jt) bool, False for padding trajectories.
        segment_mask: (B, H, Jt, V − 1) bool.
        num_frames: N.

    Returns:
        (B, H, Jt, N) bool.
    """
    n = torch.arange(num_frames, device=intervals.device)
    inside = (n >= intervals[..., :1]) & (n <= intervals[..., 1:])  # (B, H, Jt, N)
    return inside & (trajectory_mask & segment_mask.any(-1))[..., None]


def keyframe_energy_2d(positions: torch.Tensor, keyposes_2d: torch.Tensor,
                       locations: torch.Tensor, keyframe_mask: torch.Tensor,
                       joint_mask: torch.Tensor, weights: torch.Tensor, s_2d: torch.Tensor,
                       intrinsics: torch.Tensor, world_to_camera: torch.Tensor,
                       projection: Projection = project_points) -> torch.Tensor:
    """E_key^2D of Eq. (S22), on the projected decoded joints p̃ = Π_cam(p).

    As printed, (S22) subtracts the lifted 3D joint p̂ from the 2D keypose; the only
    dimensionally consistent reading is the projection of the decoded joint, p̃_{ν(k),j}^{(h)},
    which is what this computes. Z = number of active (k, h, j).

    Args:
        positions: (B, H, N, 22, 3) metres.
        keyposes_2d: (B, K, H, 22, 2) pixels.
        locations: (B, K) keyframe locations.
        keyframe_mask: (B, K) bool.
        joint_mask: (B, K, H, 22) bool χ.
        weights: (B, K, H, 22) λ_key^2D (S18).
        s_2d: (B,) pixels (raised to ``storyboard.scales.MIN_S_2D``).
        intrinsics, world_to_camera: (B, 3, 3), (B, 4, 4).
        projection: Π_cam.

    Returns:
        (B,) energy.
    """
    at_keys = gather_keyframe_joints(positions, locations)  # (B, K, H, 22, 3)
    projected = project_clip_points(at_keys, intrinsics, world_to_camera, projection)
    residual = (projected - keyposes_2d) / guard_scale(s_2d, MIN_S_2D).view(-1, 1, 1, 1, 1)
    active = joint_mask & keyframe_mask[..., None, None]
    return active_mean(weights * residual.square().sum(-1), active)


def keyframe_energy_3d(positions: torch.Tensor, keyposes_3d: torch.Tensor,
                       locations: torch.Tensor, keyframe_mask: torch.Tensor,
                       joint_mask: torch.Tensor, s_3d: torch.Tensor) -> torch.Tensor:
    """E_key^3D of Eq. (S23) without its λ_key^3D (applied in :mod:`.guidance`).

    Args:
        positions: (B, H, N, 22, 3) metres.
        keyposes_3d: (B, K, H, 22, 3) lifted proxies K̂_3D, metres.
        locations, keyframe_mask, joint_mask: as in :func:`keyframe_energy_2d`.
        s_3d: (B,) metres.

    Returns:
        (B,) energy.
    """
    at_keys = gather_keyframe_joints(positions, locations)
    residual = (at_keys - keyposes_3d) / s_3d.view(-1, 1, 1, 1, 1)
    active = joint_mask & keyframe_mask[..., None, None]
    return active_mean(residual.square().sum(-1), active)


def trajectory_energy_2d(positions: torch.Tensor, joints: torch.Tensor,
                         polylines: torch.Tensor, segment_mask: torch.Tensor,
                         intervals: torch.Tensor, trajectory_mask: torch.Tensor,
                         weights: torch.Tensor, s_2d: torch.Tensor, intrinsics: torch.Tensor,
                         world_to_camera: torch.Tensor, cfg: EnergyConfig = DEFAULT_CONFIG,
                         projection: Projection = project_points) -> torch.Tensor:
    """E_tr^2D of Eq. (S24): λ_tr^2D χ dist(p̃, T_2D)², Z = number of active (n, h, j).

    Args:
        positions: (B, H, N, 22, 3) metres.
        joints: (B, H, Jt) int64 joint of each trajectory.
        polylines: (B, H, Jt, V, 2) pixels.
        segment_mask: (B, H, Jt, V − 1) bool.
        intervals: (B, H, Jt, 2) active intervals.
        trajectory_mask: (B, H, Jt) bool.
        weights: (B, H, Jt, N) λ_tr^2D (S19).
        s_2d: (B,) pixels (raised to ``storyboard.scales.MIN_S_2D``).
        intrinsics, world_to_camera: (B, 3, 3), (B, 4, 4).
        cfg: supplies τ_seg and the arc-length floor.
        projection: Π_cam.

    Returns:
        (B,) energy.
    """
    paths = gather_trajectory_joints(positions, joints)  # (B, H, Jt, N, 3)
    projected = project_clip_points(paths, intrinsics, world_to_camera, projection)
    dist = soft_polyline_distance(projected, polylines, segment_mask, guard_scale(s_2d, MIN_S_2D),
                                  cfg.tau_seg, cfg.min_arc_length)  # (B, H, Jt, N)
    active = trajectory_activity(intervals, trajectory_mask, segment_mask, positions.shape[2])
    return active_mean(weights * dist.square(), active)


def trajectory_energy_3d(positions: torch.Tensor, joints: torch.Tensor,
                         lifted_paths: torch.Tensor, segment_mask: torch.Tensor,
                         intervals: torch.Tensor, trajectory_mask: torch.Tensor,
                         s_3d: torch.Tensor, cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """E_tr^3D of Eq. (S25) without its λ_tr^3D: χ dist(P/s_3D, T̂_3D/s_3D)².

    Args:
        positions: (B, H, N, 22, 3) metres.
        joints: (B, H, Jt) int64.
        lifted_paths: (B, H, Jt, V, 3) lifted 3D polyline T̂_3D, metres.
        segment_mask: (B, H, Jt, V − 1) bool, valid segments of ``lifted_paths``.
        intervals, trajectory_mask: as in :func:`trajectory_energy_2d`.
        s_3d: (B,) metres.
        cfg: supplies τ_seg and the 3D arc-length floor.

    Returns:
        (B,) energy.
    """
    paths = gather_trajectory_joints(positions, joints)  # (B, H, Jt, N, 3)
    dist = soft_polyline_distance(paths, lifted_paths, segment_mask, s_3d, cfg.tau_seg,
                                  cfg.min_arc_length_3d)
    active = trajectory_activity(intervals, trajectory_mask, segment_mask, positions.shape[2])
    return active_mean(dist.square(), active)
