"""Signed distance fields for penetration and surface contact (Supp. S2.5.4, Eq. S30).

Three fields, all in metres, negative inside:

* the ground plane y = 0 (world frame is Y up, so the paper's height "z" is our y);
* object SDF grids, sampled trilinearly with ``torch.nn.functional.grid_sample``;
* a capsule body per human (:data:`BONE_RADII`), since no body mesh is available.

SDF grid layout (:class:`SDFGrid`): ``values[b, o, iz, iy, ix]`` is the signed distance at the
object-frame point ``origin[b, o] + voxel_size[b, o] * (ix, iy, iz)``. Points outside the grid
get the value at the nearest grid point plus their distance to the grid box (a cheap
outside extension; exact for a box-shaped object whose grid has no margin).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F

from sketch2colab.datasets.rotations import Q2R
from sketch2colab.datasets.skeleton import BONES, JOINT_NAMES
from sketch2colab.models.energies.normalization import safe_norm
from sketch2colab.models.energies.polyline import point_segment_distances

# Capsule radius (metres) of the bone ending at each joint: rough half-thicknesses of the
# SMPL neutral body, hand-set (not fitted). The root has no bone.
BONE_RADII: dict[str, float] = {
    "left_hip": 0.08, "right_hip": 0.08, "spine1": 0.10, "left_knee": 0.07,
    "right_knee": 0.07, "spine2": 0.10, "left_ankle": 0.05, "right_ankle": 0.05,
    "spine3": 0.10, "left_foot": 0.03, "right_foot": 0.03, "neck": 0.05, "left_collar": 0.05,
    "right_collar": 0.05, "head": 0.09, "left_shoulder": 0.05, "right_shoulder": 0.05,
    "left_elbow": 0.045, "right_elbow": 0.045, "left_wrist": 0.035, "right_wrist": 0.035,
}
BONE_RADIUS_LIST: tuple[float, ...] = tuple(BONE_RADII[JOINT_NAMES[c]] for _, c in BONES)


class SDFGrid(NamedTuple):
    """Object SDF grids, one per (clip, object) slot (layout in the module docstring).

    Attributes:
        values: (B, O, D, H, W) metres.
        origin: (B, O, 3) object-frame position of voxel (0, 0, 0), metres.
        voxel_size: (B, O) metres.
    """

    values: torch.Tensor
    origin: torch.Tensor
    voxel_size: torch.Tensor


def ground_sdf(points: torch.Tensor) -> torch.Tensor:
    """Signed distance (...,) of world points (..., 3) to the ground plane y = 0."""
    return points[..., 1]


def world_to_object(points: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """Object-frame coordinates R(q)ᵀ (x − t) of world points.

    Args:
        points: (..., P, 3) world, metres.
        poses: (..., 7) world-from-object translation + quaternion (w first).

    Returns:
        (..., P, 3) object frame.
    """
    rot = Q2R(poses[..., 3:])  # (..., 3, 3)
    return (points - poses[..., None, :3]) @ rot  # row vectors: (x − t) R = (Rᵀ (x − t))ᵀ


def grid_sdf(points: torch.Tensor, values: torch.Tensor, origin: torch.Tensor,
             voxel_size: torch.Tensor) -> torch.Tensor:
    """Trilinear SDF lookup with the outside extension of the module docstring.

    Args:
        points: (G, M, 3) object-frame points, metres.
        values: (G, D, H, W) grids.
        origin: (G, 3).
        voxel_size: (G,).

    Returns:
        (G, M) signed distances, metres.
    """
    depth, height, width = values.shape[1:]
    extent = torch.tensor([width - 1, height - 1, depth - 1], dtype=points.dtype,
                          device=points.device) * voxel_size[:, None]  # (G, 3) x, y, z
    lo, hi = origin[:, None, :], (origin + extent)[:, None, :]  # (G, 1, 3)
    inside = torch.minimum(torch.maximum(points, lo), hi)  # nearest point of the grid box
    unit = 2.0 * (inside - lo) / extent[:, None, :] - 1.0  # align_corners=True coordinates
    sampled = F.grid_sample(values[:, None], unit[:, None, None], mode="bilinear",
                            padding_mode="border", align_corners=True)  # (G, 1, 1, 1, M)
    return sampled[:, 0, 0, 0] + safe_norm(points - inside)


def object_sdf(points: torch.Tensor, poses: torch.Tensor, grids: SDFGrid) -> torch.Tensor:
    """Every object's SDF at world points, per frame.

    Args:
        points: (B, N, P, 3) world points, metres.
        poses: (B, O, N, 7).
        grids: the objects' SDF grids.

    Returns:
        (B, O, N, P) signed distances, metres.
    """
    b, o, n = poses.shape[:3]
    local = world_to_object(points[:, None], poses)  # (B, O, N, P, 3)
    flat = local.reshape(b * o, -1, 3)  # (B·O, N·P, 3)
    dist = grid_sdf(flat, grids.values.flatten(0, 1), grids.origin.flatten(0, 1),
                    grids.voxel_size.flatten(0, 1))
    return dist.reshape(b, o, n, -1)


def capsule_axis_samples(positions: torch.Tensor, samples_per_bone: int) -> torch.Tensor:
    """Points along every bone axis at fractions (i + ½)/S, S = ``samples_per_bone``.

    Args:
        positions: (..., 22, 3).
        samples_per_bone: S.

    Returns:
        (..., 21·S, 3), bone-major; radii are :func:`capsule_sample_radii`.
    """
    parent = [p for p, _ in BONES]
    child = [c for _, c in BONES]
    frac = (torch.arange(samples_per_bone, dtype=positions.dtype, device=positions.device)
            + 0.5) / samples_per_bone  # (S,)
    start, end = positions[..., parent, :], positions[..., child, :]  # (..., 21, 3)
    points = start[..., None, :] + frac[:, None] * (end - start)[..., None, :]  # (..., 21, S, 3)
    return points.flatten(-3, -2)


def capsule_sample_radii(samples_per_bone: int, like: torch.Tensor) -> torch.Tensor:
    """(21·S,) radius of each axis sample of :func:`capsule_axis_samples`, metres."""
    radii = torch.tensor(BONE_RADIUS_LIST, dtype=like.dtype, device=like.device)
    return radii.repeat_interleave(samples_per_bone)


def capsule_body_sdf(points: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """SDF of one capsule body: min over bones of dist(x, bone) − r_bone.

    Args:
        points: (..., P, 3) world points, metres.
        positions: (..., 22, 3) the body's joints.

    Returns:
        (..., P) signed distances, metres.
    """
    parent = [p for p, _ in BONES]
    child = [c for _, c in BONES]
    radii = torch.tensor(BONE_RADIUS_LIST, dtype=points.dtype, device=points.device)
    dist = point_segment_distances(points, positions[..., parent, :], positions[..., child, :])
    return (dist - radii).amin(-1)  # (..., P, 21) -> (..., P)
