"""Penetration energy E_pen (Supp. S2.5.4, Eq. S30).

Surfaces and fields (see :mod:`.sdf`):

* humans: ``cfg.capsule_samples`` points along each of the 21 bone axes of the capsule body
  (:mod:`.body`; the foot capsules taper to the sole so a resting foot is not under the
  floor). A sample c of radius r stands for its cross-section sphere; its signed distance to
  a field D is taken at the sphere's deepest point, D(c) − r (exact when D is a distance
  field).
* objects: surface points sampled once from each mesh in the object frame
  (:func:`sample_object_surface`) and moved by the object's pose every frame.
* D_scene = min(ground plane, object SDFs); an object's own SDF is left out for its samples.
  The ground plane of the human samples is y = 0 (the lowest joint's level, which the tapered
  feet rest on); that of the object samples is the floor people stand on,
  :func:`.body.floor_depth` below it (deviation: one plane y = 0 put every object resting on
  the floor ≈ 3 cm into it).
* D_body^(h): the capsule body of human h; each body's samples are tested against every
  other body (ordered pairs h ≠ h').

Z_pen = N · (H · 21 · S + number of real objects · P): every surface sample at every frame.

Both human terms use an exact broadphase (bounding boxes, see :func:`.sdf.body_gaps` and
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
from sketch2colab.models.energies.body import BONE_RADIUS_LIST, floor_depth
from sketch2colab.models.energies.sdf import (
    SDFGrid, body_gaps, capsule_axis_samples, capsule_sample_radii, ground_sdf, max_sample_radii,
    nearest_object_sdf, object_sdf,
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

    ``radii`` (B, H, 1, M). Object SDFs are looked up only within reach of each sample's
    largest possible radius (:func:`.sdf.nearest_object_sdf`); farther objects cannot be the
    scene's negative minimum.
    """
    scene = ground_sdf(samples)
    if grids is not None:
        b, h, n, m, _ = samples.shape
        flat = samples.transpose(1, 2).reshape(b, n, h * m, 3)  # (B, N, H·M, 3)
        reach = max_sample_radii(m // len(BONE_RADIUS_LIST), samples).repeat(h)  # (H·M,)
        nearest = nearest_object_sdf(flat, object_poses, grids, reach, object_mask)
        scene = torch.minimum(scene, nearest.reshape(b, n, h, m).transpose(1, 2))  # (B, H, N, M)
    return scene - radii


def _object_scene_depth(points: torch.Tensor, object_poses: torch.Tensor, grids: SDFGrid,
                        object_mask: torch.Tensor | None, floor: torch.Tensor) -> torch.Tensor:
    """Scene SDF (B, O, N, P) at object samples (B, O, N, P, 3), own object excluded; the
    ground plane is ``floor`` (B,) metres below y = 0."""
    b, o, n, p, _ = points.shape
    scene = ground_sdf(points) + floor.view(b, 1, 1, 1)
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
                       cfg: EnergyConfig = DEFAULT_CONFIG,
                       human_mask: torch.Tensor | None = None) -> torch.Tensor:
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
        human_mask: (B, H) bool, real humans (default: all); Z counts only their samples.

    Returns:
        (B,) energy.
    """
    b, h, n = positions.shape[:3]
    samples = capsule_axis_samples(positions, cfg.capsule_samples)  # (B, H, N, M, 3)
    radii = capsule_sample_radii(cfg.capsule_samples, positions)[:, :, None]  # (B, H, 1, M)
    humans = (torch.ones(b, h, dtype=torch.bool, device=positions.device) if human_mask is None
              else human_mask)
    scene = _squared_depth(_human_scene_depth(samples, radii, object_poses, grids, object_mask),
                           s_3d)  # (B, H, N, M)
    total = torch.where(humans[:, :, None, None], scene, 0.0).flatten(1).sum(1)
    count = humans.sum(1).to(s_3d.dtype) * n * samples.shape[3]
    if cfg.lambda_hh > 0 and h > 1:
        gaps = body_gaps(samples, radii, positions, human_mask=human_mask)  # +inf where apart
        total = total + cfg.lambda_hh * _squared_depth(gaps, s_3d).flatten(1).sum(1)
    if grids is not None:
        points = _object_world_points(object_poses, object_points)  # (B, O, N, P, 3)
        floor = floor_depth(positions, human_mask)  # (B,)
        terms = _squared_depth(_object_scene_depth(points, object_poses, grids, object_mask,
                                                   floor), s_3d)  # (B, O, N, P)
        real = (torch.ones_like(terms[:, :, 0, 0], dtype=torch.bool) if object_mask is None
                else object_mask)
        total = total + torch.where(real[:, :, None, None], terms, 0.0).flatten(1).sum(1)
        count = count + real.sum(1) * n * points.shape[3]
    return total / count.clamp_min(1.0)
