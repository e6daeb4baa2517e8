"""Object and collision metrics (Supp. S4.5): ObjPos-3D, Anchor-Err and Penetration (S56).

- **ObjPos-3D** (m): L2 between generated and ground-truth object root positions (the
  translation part of the (O, N, 7) pose), averaged over objects and time.
- **Anchor-Err** (m): L2 between generated and ground-truth anchors, averaged over designated
  anchors, objects and time.
- **Penetration** (m², Eq. S56): squared negative signed distances summed over time and
  surface samples, divided by the number of samples.

S56 as printed normalises by "1/z_min", a symbol it never defines; its differentiable twin
S30 divides by Z_pen, "the total number of samples over time and surfaces". We read z_min
as that count: every surface sample at every frame counts once (a body sample enters both the
scene term and the cross-body term but is one sample), so Penetration is S30 with s_3D = 1
and λ_hh = 1, in metres².

Two entry points:

- :func:`penetration` takes signed distances already evaluated at the surface samples, so it
  works with any body model:

      scene_sdf   D_scene(p) for p ∈ S_st, every surface sample (both bodies and the objects)
                  against the static scene (ground plane, plus static object SDFs on CORE4D)
      body_sdf    D_body^(2)(p) for p ∈ S_body^(1),n  followed by  D_body^(1)(p) for p ∈ S_body^(2),n

- :func:`penetration_from_motion` evaluates the capsule bodies, ground plane and object SDF
  grids of :mod:`sketch2colab.models.energies` (the S30 implementation) with s_3D = 1, λ_hh = 1;
  objects meet the floor people stand on, ``energies.floor_depth`` below y = 0.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from sketch2colab.datasets.skeleton import NUM_JOINTS
from sketch2colab.models.energies import DEFAULT_CONFIG, SDFGrid, penetration_energy
from sketch2colab.models.metrics.aggregate import masked_mean
from sketch2colab.models.metrics.validation import as_bool, as_float


def object_position_error(poses: torch.Tensor, target_poses: torch.Tensor,
                          object_mask: torch.Tensor | None = None) -> torch.Tensor:
    """ObjPos-3D per clip.

    Args:
        poses: (B, O, N, 7) generated object poses, translation (m) + quaternion (wxyz).
        target_poses: (B, O, N, 7) ground truth.
        object_mask: optional (B, O) bool, False for padding objects.

    Returns:
        (B,) metres; NaN for clips without an object.
    """
    sizes: dict[str, int] = {}
    gen = as_float("poses", poses, ("B", "O", "N", 7), sizes)
    ref = as_float("target_poses", target_poses, ("B", "O", "N", 7), sizes)
    error = torch.linalg.vector_norm(gen[..., :3] - ref[..., :3], dim=-1)  # (B, O, N)
    return masked_mean(error, _object_entries(object_mask, error.shape, sizes))


def anchor_error(anchors: torch.Tensor, target_anchors: torch.Tensor,
                 object_mask: torch.Tensor | None = None,
                 anchor_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Anchor-Err per clip.

    Args:
        anchors: (B, O, N, K_o, 3) generated world-space anchors, metres.
        target_anchors: (B, O, N, K_o, 3) ground truth.
        object_mask: optional (B, O) bool, False for padding objects.
        anchor_mask: optional (B, O, K_o) bool, the designated anchors (default all).

    Returns:
        (B,) metres; NaN for clips without an object.
    """
    sizes: dict[str, int] = {}
    gen = as_float("anchors", anchors, ("B", "O", "N", "K", 3), sizes)
    ref = as_float("target_anchors", target_anchors, ("B", "O", "N", "K", 3), sizes)
    error = torch.linalg.vector_norm(gen - ref, dim=-1)  # (B, O, N, K)
    mask = _object_entries(object_mask, error.shape[:3], sizes)[..., None].expand(error.shape)
    if anchor_mask is not None:
        designated = as_bool("anchor_mask", anchor_mask, ("B", "O", "K"), sizes)
        mask = mask & designated[:, :, None, :]
    return masked_mean(error, mask)


def penetration(scene_sdf: torch.Tensor, body_sdf: torch.Tensor,
                scene_mask: torch.Tensor | None = None,
                body_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Penetration per clip, Eq. (S56), from signed distances at surface samples.

    Notation: ``scene_sdf`` -> D_scene(p), p ∈ S_st; ``body_sdf`` -> the two cross-body terms
    D_body^(2)(p), p ∈ S_body^(1),n and D_body^(1)(p), p ∈ S_body^(2),n, concatenated; z_min ->
    the number of valid scene samples, i.e. of surface samples over time (module docstring).
    Negative = inside.

    Args:
        scene_sdf: (B, N, P_s) signed distances of all surface samples to the scene, metres.
        body_sdf: (B, N, P_b) signed distances of each body's samples to the other body, metres
            (P_b may be 0 for single-human clips).
        scene_mask: optional (B, N, P_s) bool, valid samples (default all).
        body_mask: optional (B, N, P_b) bool.

    Returns:
        (B,) metres²; NaN for clips without a sample.
    """
    sizes: dict[str, int] = {}
    scene = as_float("scene_sdf", scene_sdf, ("B", "N", None), sizes)
    body = as_float("body_sdf", body_sdf, ("B", "N", None), sizes)
    scene_valid = _sample_mask("scene_mask", scene_mask, scene, sizes).to(torch.float64)
    body_valid = _sample_mask("body_mask", body_mask, body, sizes).to(torch.float64)
    scene_sq = scene.neg().clamp_min(0.0).square() * scene_valid  # (B, N, P_s)
    body_sq = body.neg().clamp_min(0.0).square() * body_valid  # (B, N, P_b)
    total = scene_sq.flatten(1).sum(1) + body_sq.flatten(1).sum(1)
    count = scene_valid.flatten(1).sum(1)
    return torch.where(count > 0, total / count.clamp_min(1), torch.nan)


def penetration_from_motion(positions: torch.Tensor, object_poses: torch.Tensor | None = None,
                            object_points: torch.Tensor | None = None, grids: SDFGrid | None = None,
                            object_mask: torch.Tensor | None = None,
                            capsule_samples: int = DEFAULT_CONFIG.capsule_samples) -> torch.Tensor:
    """Penetration (S56) of decoded motion with the energies' capsule bodies and SDFs.

    With ``grids`` None the scene is the ground plane only (InterHuman, Supp. S4.5).

    Args:
        positions: (B, H, N, 22, 3) joints, metres.
        object_poses: (B, O, N, 7) world-from-object poses (with ``grids``).
        object_points: (B, O, P, 3) object-frame surface samples
            (``energies.sample_object_surface``).
        grids: the objects' :class:`~sketch2colab.models.energies.SDFGrid`.
        object_mask: (B, O) bool, False for padding objects.
        capsule_samples: axis samples per bone of the capsule body.

    Returns:
        (B,) metres², mean squared penetration depth per surface sample.
    """
    pos = as_float("positions", positions, (None, None, None, NUM_JOINTS, 3))
    cfg = replace(DEFAULT_CONFIG, lambda_hh=1.0, capsule_samples=capsule_samples)
    unit_scale = torch.ones(pos.shape[0], dtype=pos.dtype, device=pos.device)
    with torch.no_grad():
        return penetration_energy(pos, unit_scale, object_poses=object_poses, object_points=object_points,
                                  grids=grids, object_mask=object_mask, cfg=cfg)


def _object_entries(object_mask: torch.Tensor | None, shape: tuple[int, ...],
                    sizes: dict[str, int]) -> torch.Tensor:
    """(B, O, N) mask of the object entries that count."""
    if object_mask is None:
        return torch.ones(shape, dtype=torch.bool)
    mask = as_bool("object_mask", object_mask, ("B", "O"), sizes)
    return mask[:, :, None].expand(*shape)


def _sample_mask(name: str, mask: torch.Tensor | None, values: torch.Tensor,
                 sizes: dict[str, int]) -> torch.Tensor:
    if mask is None:
        return torch.ones(values.shape, dtype=torch.bool, device=values.device)
    checked = as_bool(name, mask, ("B", "N", None), sizes)
    if checked.shape != values.shape:
        raise ValueError(f"{name} must have the shape of its SDF values {tuple(values.shape)}, "
                         f"got {tuple(checked.shape)}")
    return checked
