"""Signed distance fields for penetration and surface contact (Supp. S2.5.4, Eq. S30).

Three fields, all in metres, negative inside:

* the ground plane y = 0 (world frame is Y up, so the paper's height "z" is our y);
* object SDF grids, sampled trilinearly with ``torch.nn.functional.grid_sample``;
* a capsule body per human (:mod:`.body`), since no body mesh is available.

SDF grid layout (:class:`SDFGrid`): ``values[b, o, iz, iy, ix]`` is the signed distance at the
object-frame point ``origin[b, o] + voxel_size[b, o] * (ix, iy, iz)``. Points outside the grid
get the value at the nearest grid point plus their distance to the grid box (a cheap
outside extension; exact for a box-shaped object whose grid has no margin).
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from sketch2colab.datasets.object_table import ObjectRecord
from sketch2colab.datasets.rotations import Q2R
from sketch2colab.datasets.skeleton import BONES, JOINT_NAMES
from sketch2colab.models.energies.body import (BONE_RADIUS_LIST, FOOT_BONES, foot_radius_taper,
                                               heel_heights)
from sketch2colab.models.energies.normalization import safe_norm
from sketch2colab.models.energies.polyline import point_segment_distances

BROADPHASE_SLACK = 1e-3  # metres added to broadphase bounds, so rounding never drops a contact
DENSE_FRAME_SHARE = 0.35  # body_gaps measures whole frames above this share of near spheres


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


def sdf_grids_from_records(records: Sequence[Sequence[ObjectRecord | None]],
                           dtype: torch.dtype = torch.float32,
                           device: torch.device | str | None = None) -> SDFGrid:
    """Stack the object table's SDF grids (``meta/objects.parquet``) into a (B, O) SDFGrid.

    The object table stores ``sdf[iz, iy, ix]`` with its ``sdf_origin`` and scalar
    ``sdf_voxel_size``, the layout :class:`SDFGrid` samples, so the arrays are used as they are.

    Args:
        records: per clip, its objects' records in slot order; ``None`` or a shorter list pads
            the slot (a grid of +1 m everywhere; mask it out with ``object_mask``).
        dtype, device: of the returned tensors.

    Returns:
        the grids, O = the longest list; every real grid must share one resolution R.
    """
    real = [r for clip in records for r in clip if r is not None]
    if not real:
        raise ValueError("sdf_grids_from_records needs at least one object record")
    shape = real[0].sdf.shape
    if any(r.sdf.shape != shape for r in real):
        found = sorted({r.sdf.shape for r in real})
        raise ValueError(f"object SDF grids must share one resolution to be batched, got {found}")
    slots = max(len(clip) for clip in records)
    values = np.ones((len(records), slots, *shape), np.float32)  # padding: +1 m (outside)
    origin = np.zeros((len(records), slots, 3), np.float32)
    voxel = np.ones((len(records), slots), np.float32)
    for b, clip in enumerate(records):
        for o, record in enumerate(clip):
            if record is not None:
                values[b, o], origin[b, o] = record.sdf, record.sdf_origin
                voxel[b, o] = record.sdf_voxel_size
    return SDFGrid(*(torch.as_tensor(a, dtype=dtype, device=device)
                     for a in (values, origin, voxel)))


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


def grid_floor(grids: SDFGrid) -> torch.Tensor:
    """(B, O) smallest value on each grid's six boundary faces, metres.

    A point outside a grid box gets at least this plus its distance to the box (the outside
    extension interpolates boundary values only), the bound :func:`nearest_object_sdf` uses.
    """
    v = grids.values
    faces = torch.stack([v[..., 0, :, :].amin((-2, -1)), v[..., -1, :, :].amin((-2, -1)),
                         v[..., :, 0, :].amin((-2, -1)), v[..., :, -1, :].amin((-2, -1)),
                         v[..., :, :, 0].amin((-2, -1)), v[..., :, :, -1].amin((-2, -1))], -1)
    return faces.amin(-1)


def nearest_object_sdf(points: torch.Tensor, poses: torch.Tensor, grids: SDFGrid,
                       reach: torch.Tensor,
                       object_mask: torch.Tensor | None = None) -> torch.Tensor:
    """min over objects of their SDF at world points, looked up only where it can be <= reach.

    Exact broadphase: a point outside an object's grid box whose distance to the box plus the
    grid's boundary floor (:func:`grid_floor`) exceeds its ``reach`` (+ 1 mm slack for
    rounding) is farther than ``reach`` from that object and is not looked up; points inside
    the box always are. Skipped entries and padding objects count as +inf, so the result
    equals ``object_sdf(...).amin(1)`` (value and gradient) wherever that is <= reach, and is
    > reach elsewhere; the penetration terms only need D <= r.

    Args:
        points: (B, N, P, 3) world points, metres.
        poses: (B, O, N, 7).
        grids: the objects' SDF grids.
        reach: (P,) metres, per point.
        object_mask: (B, O) bool, False for padding objects.

    Returns:
        (B, N, P) metres.
    """
    b, o, n = poses.shape[:3]
    local = world_to_object(points[:, None], poses)  # (B, O, N, P, 3)
    with torch.no_grad():
        depth, height, width = grids.values.shape[2:]
        extent = torch.tensor([width - 1, height - 1, depth - 1], dtype=points.dtype,
                              device=points.device) * grids.voxel_size[..., None]  # (B, O, 3)
        lo = grids.origin[:, :, None, None, :]  # (B, O, 1, 1, 3)
        hi = lo + extent[:, :, None, None, :]
        gap = safe_norm(local - torch.minimum(torch.maximum(local, lo), hi))  # (B, O, N, P)
        floor = grid_floor(grids)[:, :, None, None]  # (B, O, 1, 1)
        near = (gap == 0) | (gap + floor <= reach + BROADPHASE_SLACK)  # inside the box: look up
        if object_mask is not None:
            near &= object_mask[:, :, None, None]
        index = near.nonzero(as_tuple=True)  # row-major: sorted by grid (b, o)
    dist = torch.full(local.shape[:-1], float("inf"), dtype=points.dtype, device=points.device)
    if index[0].numel():
        grid = index[0] * o + index[1]  # (K,) flat grid id
        counts = torch.bincount(grid, minlength=b * o)  # (B·O,)
        rank = torch.arange(grid.numel(), device=grid.device) - (counts.cumsum(0) - counts)[grid]
        packed = local.new_zeros(b * o, int(counts.max()), 3)  # (B·O, K_max, 3)
        packed = packed.index_put((grid, rank), local[index])
        looked_up = grid_sdf(packed, grids.values.flatten(0, 1), grids.origin.flatten(0, 1),
                             grids.voxel_size.flatten(0, 1))  # (B·O, K_max)
        dist = dist.index_put(index, looked_up[grid, rank])
    return dist.amin(1)


@functools.lru_cache(maxsize=8)
def _bone_sample_weights(samples_per_bone: int) -> np.ndarray:
    """(21·S, 22) interpolation weights: sample i of bone (p, c) = (1 − f_i) x_p + f_i x_c."""
    frac = (np.arange(samples_per_bone) + 0.5) / samples_per_bone  # (S,)
    weights = np.zeros((len(BONES), samples_per_bone, len(JOINT_NAMES)))
    for bone, (parent, child) in enumerate(BONES):
        weights[bone, :, parent] = 1.0 - frac
        weights[bone, :, child] = frac
    return weights.reshape(-1, len(JOINT_NAMES))


def capsule_axis_samples(positions: torch.Tensor, samples_per_bone: int) -> torch.Tensor:
    """Points along every bone axis at fractions (i + ½)/S, S = ``samples_per_bone``.

    One matrix product with fixed interpolation weights (cheaper to differentiate than
    gathering the bones' end points).

    Args:
        positions: (..., 22, 3).
        samples_per_bone: S.

    Returns:
        (..., 21·S, 3), bone-major; radii are :func:`capsule_sample_radii`.
    """
    weights = torch.as_tensor(_bone_sample_weights(samples_per_bone), dtype=positions.dtype,
                              device=positions.device)  # (21·S, 22)
    return weights @ positions  # (21·S, 22) @ (..., 22, 3) -> (..., 21·S, 3)


def capsule_sample_radii(samples_per_bone: int, positions: torch.Tensor) -> torch.Tensor:
    """Radius of each axis sample of :func:`capsule_axis_samples`, per human, metres.

    :data:`.body.BONE_RADIUS_LIST` per bone, except the foot bones, whose samples taper to the
    sole (:func:`.body.foot_radius_taper`) so a foot resting on the floor does not reach
    below it. The plain foot capsule of the rest table would: its samples near the toe joint
    (which rests at y = 0) would be up to ``r_foot`` under the floor.

    Args:
        samples_per_bone: S.
        positions: (B, H, N, 22, 3) the bodies, for their foot geometry.

    Returns:
        (B, H, 21·S) bone-major, like the samples.
    """
    b, h = positions.shape[:2]
    radii = torch.tensor(BONE_RADIUS_LIST, dtype=positions.dtype, device=positions.device)
    radii = radii[:, None].repeat(1, samples_per_bone).repeat(b, h, 1, 1)  # (B, H, 21, S)
    radii[:, :, list(FOOT_BONES)] = foot_radius_taper(samples_per_bone, heel_heights(positions))
    return radii.flatten(2)


def max_sample_radii(samples_per_bone: int, like: torch.Tensor) -> torch.Tensor:
    """(21·S,) upper bounds of :func:`capsule_sample_radii` (the untapered table), metres."""
    radii = torch.tensor(BONE_RADIUS_LIST, dtype=like.dtype, device=like.device)
    return radii.repeat_interleave(samples_per_bone)


def capsule_body_sdf(points: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    """SDF of one capsule body: min over bones of dist(x, bone) − r_bone.

    Every bone has its table radius here, the foot too: the taper of
    :func:`capsule_sample_radii` shapes the sole against the floor only.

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


def body_gaps(points: torch.Tensor, radii: torch.Tensor, positions: torch.Tensor,
              margin: torch.Tensor | None = None,
              human_mask: torch.Tensor | None = None,
              dense: bool | None = None) -> torch.Tensor:
    """Gap D_body^(h')(x) − r between spheres on body h and the other bodies h' ≠ h.

    Exact broadphase: every bone of body h' lies in the axis-aligned box of its joints, so a
    sphere whose centre is farther than r + max r_bone + ``margin`` (+ 1 mm slack) from that
    box has a gap > ``margin`` to body h' and is not measured (it gets +inf); the others are
    measured against all 21 bones. Loops over humans only.

    The near spheres are measured one by one (each gathers its own copy of body h') while
    they are under :data:`DENSE_FRAME_SHARE` of the spheres in the frames that hold them;
    above that, every sphere of those frames is measured against one copy per frame and the
    far ones are masked back to +inf. Both give the same values and gradients; the second is
    about 2–3× cheaper forward + backward when the bodies overlap, as in a noisy or collapsed
    decode (``benchmarks/body_gaps_speed.py``).

    Args:
        points: (B, H, N, M, 3) sphere centres on each body, metres.
        radii: (B, H, 1, M) their radii (or broadcastable to (B, H, N, M)), metres.
        positions: (B, H, N, 22, 3) the bodies.
        margin: (B,) metres, the largest gap that must be exact (None: 0).
        human_mask: (B, H) bool, real humans (default: all); a padded human's spheres and
            body are left out (+inf).
        dense: force the per-frame (True) or per-sphere (False) measurement; None chooses
            by :data:`DENSE_FRAME_SHARE`.

    Returns:
        (B, H, N, M) min over h' ≠ h of the gaps, metres; exact where <= ``margin``, +inf
        where provably larger; all +inf for a single human.
    """
    b, h = positions.shape[:2]
    radii = radii.expand(points.shape[:-1])
    gaps = torch.full(points.shape[:-1], float("inf"), dtype=points.dtype, device=points.device)
    reach = radii.detach() + max(BONE_RADIUS_LIST) + BROADPHASE_SLACK  # (B, H, N, M)
    if margin is not None:
        reach = reach + margin.detach().view(-1, 1, 1, 1)
    for shift in range(1, h):  # body h + shift for the spheres of body h
        other = positions.roll(shift, dims=1)
        with torch.no_grad():
            lo, hi = other.amin(3, keepdim=True), other.amax(3, keepdim=True)  # (B, H, N, 1, 3)
            box_gap = safe_norm(points - torch.minimum(torch.maximum(points, lo), hi))
            near = box_gap <= reach  # (B, H, N, M)
            if human_mask is not None:
                near &= (human_mask & human_mask.roll(shift, dims=1))[:, :, None, None]
            frames = near.any(-1)  # (B, H, N)
            per_frame = dense if dense is not None else (
                int(near.sum()) > DENSE_FRAME_SHARE * int(frames.sum()) * near.shape[-1])
            index = (frames if per_frame else near).nonzero(as_tuple=True)  # b, h, n (, m)
        if index[0].numel() == 0:
            continue
        if per_frame:  # (F, M): every sphere of a frame that holds a near one, against its body
            gap = capsule_body_sdf(points[index], other[index]) - radii[index]
            gap = torch.where(near[index], gap, float("inf"))
        else:  # (K,): each near sphere against its own gathered body
            gap = capsule_body_sdf(points[index][:, None], other[index[:3]])[:, 0] - radii[index]
        gaps = gaps.index_put(index, torch.minimum(gaps[index], gap))
    return gaps
