"""Π_cam for batches of clips: world points -> sketch pixels (Supp. S2.5.1).

A thin batching layer over :func:`sketch2colab.storyboard.camera.project_points` (the one
camera model of the project); it adds no projection math of its own.
"""

from __future__ import annotations

from typing import Callable

import torch

from sketch2colab.storyboard.camera import project_points

Projection = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def project_clip_points(points: torch.Tensor, intrinsics: torch.Tensor,
                        world_to_camera: torch.Tensor,
                        projection: Projection = project_points) -> torch.Tensor:
    """p̃ = Π_cam(p) with one camera per clip.

    Args:
        points: (B, ..., 3) world points, metres.
        intrinsics: (B, 3, 3) pixels.
        world_to_camera: (B, 4, 4).
        projection: a function of :data:`storyboard.camera.PROJECTIONS`.

    Returns:
        (B, ..., 2) pixels.
    """
    flat = points.reshape(points.shape[0], -1, 3)  # (B, P, 3)
    return projection(flat, intrinsics, world_to_camera).reshape(*points.shape[:-1], 2)
