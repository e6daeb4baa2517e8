"""The sketch camera Π_cam (Supp. S2.5.1, S4.1 step 1).

Convention (one place): OpenCV pinhole. Camera frame x right, y down, z forward (looking
along +z); ``world_to_camera`` (4, 4) maps homogeneous world points (Y up, metres) to the
camera frame; ``intrinsics`` K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] in pixels; pixel (0, 0)
is the top-left corner of a ``width`` × ``height`` canvas.
"""

from __future__ import annotations

import torch

_MIN_DEPTH = 1e-6


def project_points(points: torch.Tensor, intrinsics: torch.Tensor,
                   world_to_camera: torch.Tensor) -> torch.Tensor:
    """Π_cam: world points (..., P, 3) -> pixels (..., P, 2). Differentiable.

    ``intrinsics`` (..., 3, 3) and ``world_to_camera`` (..., 4, 4) broadcast against the
    points' leading batch shape (one camera per clip: shape (B, 3, 3) with points (B, P, 3)).
    Depths are clamped to a small positive value so points behind the camera stay finite.
    """
    rot = world_to_camera[..., :3, :3]
    trans = world_to_camera[..., :3, 3]
    cam = points @ rot.transpose(-1, -2) + trans[..., None, :]  # (..., P, 3)
    depth = cam[..., 2:3].clamp_min(_MIN_DEPTH)
    uv1 = (cam / depth) @ intrinsics.transpose(-1, -2)          # (..., P, 3)
    return uv1[..., :2]


def project_points_orthographic(points: torch.Tensor, intrinsics: torch.Tensor,
                                world_to_camera: torch.Tensor) -> torch.Tensor:
    """Orthographic Π_cam (Sketch2Anim's convention): pixels = K[:2,:2] @ (x_c, y_c) + c.

    Here ``K[0, 0]`` and ``K[1, 1]`` are pixels per metre rather than a focal length.
    """
    rot = world_to_camera[..., :3, :3]
    trans = world_to_camera[..., :3, 3]
    cam = points @ rot.transpose(-1, -2) + trans[..., None, :]  # (..., P, 3)
    return cam[..., :2] @ intrinsics[..., :2, :2].transpose(-1, -2) + intrinsics[..., None, :2, 2]


PROJECTIONS = {"perspective": project_points, "orthographic": project_points_orthographic}
