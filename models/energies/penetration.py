"""Penetration energy E_pen (Supp. S2.5.4, Eq. S30).

Surfaces and fields (see :mod:`.sdf`):

* humans: ``cfg.capsule_samples`` points along each of the 21 bone axes of the capsule body.
  A sample c of radius r stands for its cross-section sphere; its signed distance to a field
  D is taken at the sphere's deepest point, D(c) − r (exact when D is a distance field).
* objects: surface points sampled once from each mesh in the object frame
  (:func:`sample_object_surface`) and moved by the object's pose every frame.
* D_scene = min(ground plane, object SDFs); an object's own SDF is left out for its samples.
* D_body^(h): the capsule body of human h; each body's samples are tested against every
  other body (ordered pairs h ≠ h').

Z_pen = N · (H · 21 · S + number of real objects · P): every surface sample at every frame.

Both human terms use an exact broadphase (bounding boxes, see :func:`_human_human_total` and
:func:`.sdf.nearest_object_sdf`): samples that provably cannot touch a body or an object are
not measured against it, which leaves the energy and its gradient unchanged (tested against
the brute force) and makes the usual case of bodies apart cheap.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from sketch2colab.datasets.rotations import Q2R
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import safe_norm
from sketch2colab.models.energies.sdf import (
    BONE_RADIUS_LIST, BROADPHASE_SLACK, SDFGrid, capsule_axis_samples, capsule_body_sdf,
    capsule_sample_radii, ground_sdf, nearest_object_sdf, object_sdf,
)


def sample_object_surface(vertices: np.ndarray, faces: np.ndarray, count: int,
                          rng: np.random.Generator) -> np.ndarray:
    """Area-uniform surface samples of a mesh in its own (canonical) frame.

    Args:
        vertices: (V, 3) metres; faces: (F, 3) int.
        count: number of samples P.
        rng: source of randomness.

    Returns:
        (P, 3) float32.
    """
    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces),
                           process=False)
    seed = int(rng.integers(0, 2**31 - 1))
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return points.astype(np.float32)


def _squared_depth(signed: torch.Tensor, s_3d: torch.Tensor) -> torch.Tensor:
    """[−D/s_3D]_+² for (B, ...) signed distances in metres."""
    shape = (-1,) + (1,) * (signed.dim() - 1)
    return (-signed / s_3d.view(shape)).clamp_min(0.0).square()


def _object_world_points(object_poses: torch.Tensor, object_points: torch.Tensor) -> torch.Tensor:
    """(B, O, N, P, 3) world points of canonical samples (B, O, P, 3) under poses (B, O, N, 7)."""
    rot = Q2R(object_poses[..., 3:])  # (B, O, N, 3, 3)
    return object_points[:, :, None] @ rot.transpose(-1, -2) + object_poses[..., None, :3]


def _human_scene_depth(samples: torch.Tensor, radii: torch.Tensor,
                       object_poses: torch.Tensor | None, grids: SDFGrid | None,
                       object_mask: torch.Tensor | None) -> torch.Tensor:
    """Scene SDF (B, H, N, M) at the deepest points of the human samples (B, H, N, M, 3).

    Object SDFs are looked up only within reach of each sample's radius
    (:func:`.sdf.nearest_object_sdf`); farther objects cannot be the scene's negative minimum.
    """
    scene = ground_sdf(samples)
    if grids is not None:
        b, h, n, m, _ = samples.shape
        flat = samples.transpose(1, 2).reshape(b, n, h * m, 3)  # (B, N, H·M, 3)
        nearest = nearest_object_sdf(flat, object_poses, grids, radii.repeat(h), object_mask)
        scene = torch.minimum(scene, nearest.reshape(b, n, h, m).transpose(1, 2))  # (B, H, N, M)
    return scene - radii


def _human_human_total(samples: torch.Tensor, radii: torch.Tensor, positions: torch.Tensor,
                       s_3d: torch.Tensor) -> torch.Tensor:
    """Σ over ordered pairs h ≠ h' of [−(D_body^(h')(c) − r_c)/s_3D]_+² per clip, (B,).

    Exact broadphase: every bone of body h' lies in the axis-aligned box of its joints, so a
    sample farther than r_c + max r_bone (+ 1 mm slack) from that box is outside body h' and
    adds 0; only the remaining samples are measured against the 21 bones.
    """
    b, h = positions.shape[:2]
    total = positions.new_zeros(b)
    reach = radii + max(BONE_RADIUS_LIST) + BROADPHASE_SLACK  # (M,)
    for shift in range(1, h):  # ordered pairs (h, h + shift mod H); loops over humans only
        other = positions.roll(shift, dims=1)  # body h + shift for the samples of body h
        with torch.no_grad():
            lo, hi = other.amin(3, keepdim=True), other.amax(3, keepdim=True)  # (B, H, N, 1, 3)
            gap = safe_norm(samples - torch.minimum(torch.maximum(samples, lo), hi))  # (B,H,N,M)
            near = (gap <= reach).nonzero(as_tuple=True)  # (K,) each: b, h, n, m
        if near[0].numel() == 0:
            continue
        points = samples[near][:, None]  # (K, 1, 3)
        depth = capsule_body_sdf(points, other[near[:3]])[:, 0] - radii[near[3]]  # (K,)
        terms = (-depth / s_3d[near[0]]).clamp_min(0.0).square()
        total = total.index_add(0, near[0], terms)
    return total


def _object_scene_depth(points: torch.Tensor, object_poses: torch.Tensor, grids: SDFGrid,
                        object_mask: torch.Tensor | None) -> torch.Tensor:
    """Scene SDF (B, O, N, P) at object samples (B, O, N, P, 3), own object excluded."""
    b, o, n, p, _ = points.shape
    scene = ground_sdf(points)
    if o > 1:
        flat = points.permute(0, 2, 1, 3, 4).reshape(b, n, o * p, 3)  # (B, N, O·P, 3)
        other = object_sdf(flat, object_poses, grids).reshape(b, o, n, o, p)  # field, ., sample
        other = other.permute(0, 3, 2, 1, 4)  # (B, O_sample, N, O_field, P)
        exclude = torch.eye(o, dtype=torch.bool, device=points.device)[None, :, None, :, None]
        if object_mask is not None:
            exclude = exclude | ~object_mask[:, None, None, :, None]
        scene = torch.minimum(scene, other.masked_fill(exclude, float("inf")).amin(3))
    return scene


def penetration_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                       object_poses: torch.Tensor | None = None,
                       object_points: torch.Tensor | None = None,
                       grids: SDFGrid | None = None, object_mask: torch.Tensor | None = None,
                       cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """E_pen of Eq. (S30): mean squared relative penetration depth over all surface samples.

    With no objects (``grids`` None) the scene is the ground plane only (InterHuman).

    Args:
        positions: (B, H, N, 22, 3) metres.
        s_3d: (B,) metres.
        object_poses: (B, O, N, 7) world-from-object poses.
        object_points: (B, O, P, 3) object-frame surface samples.
        grids: the objects' SDF grids.
        object_mask: (B, O) bool, False for padding objects.
        cfg: supplies λ_hh and the capsule sampling.

    Returns:
        (B,) energy.
    """
    b, h, n = positions.shape[:3]
    samples = capsule_axis_samples(positions, cfg.capsule_samples)  # (B, H, N, M, 3)
    radii = capsule_sample_radii(cfg.capsule_samples, positions)  # (M,)
    total = _squared_depth(_human_scene_depth(samples, radii, object_poses, grids, object_mask),
                           s_3d).flatten(1).sum(1)
    count = torch.full_like(s_3d, float(h * n * samples.shape[3]))
    if cfg.lambda_hh > 0:
        total = total + cfg.lambda_hh * _human_human_total(samples, radii, positions, s_3d)
    if grids is not None:
        points = _object_world_points(object_poses, object_points)  # (B, O, N, P, 3)
        terms = _squared_depth(_object_scene_depth(points, object_poses, grids, object_mask),
                               s_3d)  # (B, O, N, P)
        real = (torch.ones_like(terms[:, :, 0, 0], dtype=torch.bool) if object_mask is None
                else object_mask)
        total = total + (terms * real[:, :, None, None]).flatten(1).sum(1)
        count = count + real.sum(1) * n * points.shape[3]
    return total / count.clamp_min(1.0)
