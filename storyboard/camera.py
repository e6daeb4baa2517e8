"""The sketch camera Π_cam (Supp. S2.5.1, S4.1 step 1).

Convention (one place): OpenCV pinhole. Camera frame x right, y down, z forward (looking
along +z); ``world_to_camera`` (4, 4) maps homogeneous world points (Y up, metres) to the
camera frame; ``intrinsics`` K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] in pixels; pixel (0, 0)
is the top-left corner of a ``width`` × ``height`` canvas (so pixel i covers [i, i + 1)).

:func:`fit_camera_to_clip` fits one such camera per clip (perspective or orthographic).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import HIPS, PELVIS

if TYPE_CHECKING:
    from sketch2colab.datasets.motion import MotionClip
    from sketch2colab.storyboard.types import Camera

_MIN_DEPTH = 1e-6
_SCORE_STRIDE = 8  # frames between those whose extent scores a candidate view
_UP = np.array([0.0, 1.0, 0.0])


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


def project_points_numpy(points: np.ndarray, intrinsics: np.ndarray, world_to_camera: np.ndarray,
                         model: str = "perspective") -> np.ndarray:
    """The numpy fast path of :data:`PROJECTIONS`: the same formulas, no autograd.

    Used by ``Camera.project`` and the storyboard synthesis, where torch's per-call overhead
    would dominate. Tested equal to :func:`project_points` / :func:`project_points_orthographic`.

    Args:
        points: (..., 3) world points, metres.
        intrinsics: (3, 3) K.
        world_to_camera: (4, 4) extrinsics.
        model: "perspective" or "orthographic".

    Returns:
        (..., 2) float64 pixels.
    """
    k = np.asarray(intrinsics, np.float64)
    e = np.asarray(world_to_camera, np.float64)
    pts = np.asarray(points, np.float64)
    # Coordinates as rows, (3, P): numpy's strided column slices of (P, 3) are several times
    # slower than contiguous rows, and the matrix products stay single BLAS calls.
    cam = e[:3, :3] @ pts.reshape(-1, 3).T + e[:3, 3:]                          # (3, P)
    if model == "orthographic":
        plane = cam[:2]
    elif model == "perspective":
        plane = cam[:2] / np.maximum(cam[2], _MIN_DEPTH)
    else:
        raise ValueError(f"camera model must be one of {sorted(PROJECTIONS)}, got {model!r}")
    uv = k[:2, :2] @ plane + k[:2, 2:]                                           # (2, P)
    return uv.T.reshape(*pts.shape[:-1], 2)


@dataclass(frozen=True)
class CameraConfig:
    """How the per-clip sketch camera is fitted (Supp. S4.1 step 1).

    Attributes:
        model: "perspective" (pinhole) or "orthographic" (Sketch2Anim's convention).
        canvas_size: square canvas side, pixels.
        elevation_deg: (min, max) camera elevation above the horizon, degrees.
        azimuth_offset_deg: (min, max) |azimuth| offset from the pair's facing, degrees;
            the sign is drawn at random.
        distance_factor: camera distance from the clip's centre, in bounding-sphere radii.
        fill: fraction of the canvas the projected clip spans along its longer side.
        min_radius: floor on the bounding-sphere radius, metres (static single joints).
        views: candidate viewpoints drawn from the ranges above; the one whose keyframe
            figures come out largest is kept (1: the first draw).
    """

    model: str = "perspective"
    canvas_size: int = 512
    elevation_deg: tuple[float, float] = (15.0, 30.0)
    azimuth_offset_deg: tuple[float, float] = (20.0, 60.0)
    distance_factor: float = 3.0
    fill: float = 0.9
    min_radius: float = 0.5
    views: int = 6

    def __post_init__(self) -> None:
        if self.model not in PROJECTIONS:
            raise ConfigError(f"camera.model must be one of {sorted(PROJECTIONS)}, got {self.model!r}")
        if not (isinstance(self.canvas_size, int) and self.canvas_size >= 16):
            raise ConfigError(f"camera.canvas_size must be an int >= 16, got {self.canvas_size!r}")
        lo, hi = float_range(self, "elevation_deg")
        if not -89.0 <= lo <= hi <= 89.0:
            raise ConfigError(f"camera.elevation_deg must lie in [-89, 89], got {(lo, hi)}")
        lo, hi = float_range(self, "azimuth_offset_deg")
        if not 0.0 <= lo <= hi <= 180.0:
            raise ConfigError(f"camera.azimuth_offset_deg must lie in [0, 180], got {(lo, hi)}")
        if not self.distance_factor >= 1.5:
            raise ConfigError(f"camera.distance_factor must be >= 1.5, got {self.distance_factor}")
        if not 0.0 < self.fill <= 1.0:
            raise ConfigError(f"camera.fill must be in (0, 1], got {self.fill}")
        if not self.min_radius > 0.0:
            raise ConfigError(f"camera.min_radius must be > 0, got {self.min_radius}")
        if not (isinstance(self.views, int) and 1 <= self.views <= 64):
            raise ConfigError(f"camera.views must be an int in [1, 64], got {self.views!r}")


def float_range(config: object, name: str) -> tuple[float, float]:
    """Validate a (min, max) field of a frozen config and store it back as a float tuple."""
    value = getattr(config, name)
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a (min, max) pair, got {value!r}") from None
    if not lo <= hi:
        raise ConfigError(f"{name} must have min <= max, got {value!r}")
    object.__setattr__(config, name, (lo, hi))
    return lo, hi


def pair_facing(positions: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The horizontal direction the camera looks at the pair from, a unit (x, z) vector.

    Each body's facing is ``across × up`` with ``across`` = left hip − right hip (rest pose:
    +Z). For two people more than 10 cm apart the view axis is perpendicular to the line
    joining their mean pelvis positions (both stay in profile, neither hides the other), on
    the side their summed facing points to; a coin from ``rng`` breaks the tie when they face
    each other. One person: their mean facing.

    Args:
        positions: (H, N, 22, 3) joint positions, metres.
        rng: draws exactly one number, whatever the branch (so the draw order is fixed).
    """
    coin = 1.0 if rng.random() < 0.5 else -1.0
    across = positions[:, :, HIPS[0]] - positions[:, :, HIPS[1]]        # (H, N, 3)
    facing = np.stack([-across[..., 2], across[..., 0]], -1).mean(1)    # (H, 2) in (x, z)
    total = facing.sum(0)
    if positions.shape[0] >= 2:
        pelvis = positions[:, :, PELVIS][:, :, [0, 2]].mean(1)          # (H, 2)
        link = pelvis[1] - pelvis[0]
        if np.linalg.norm(link) > 0.1:
            side = np.array([-link[1], link[0]]) / np.linalg.norm(link)
            agree = float(side @ total)
            return side * (np.sign(agree) if abs(agree) > 1e-3 * len(facing) else coin)
    norm = np.linalg.norm(total)
    return total / norm if norm > 1e-6 else np.array([0.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (``np.cross`` costs ten times more on a few vectors)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """OpenCV world_to_camera (..., 4, 4) for cameras at ``eye`` (..., 3) looking at ``target``
    (3,) (Y up)."""
    forward = target - eye
    forward = forward / np.sqrt((forward * forward).sum(-1, keepdims=True))
    right = _cross(forward, np.broadcast_to(_UP, forward.shape))
    right = right / np.sqrt((right * right).sum(-1, keepdims=True))
    down = _cross(forward, right)
    rot = np.stack([right, down, forward], -2)                          # rows: camera axes
    extrinsics = np.zeros((*np.shape(eye)[:-1], 4, 4))
    extrinsics[..., :3, :3] = rot
    extrinsics[..., :3, 3] = -(rot @ eye[..., None])[..., 0]
    extrinsics[..., 3, 3] = 1.0
    return extrinsics


def _view_directions(facing: np.ndarray, config: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """(V, 3) unit directions from the clip's centre to the candidate cameras: elevation and
    signed azimuth offset from :func:`pair_facing` drawn from the config's ranges."""
    elevation = np.deg2rad(rng.uniform(*config.elevation_deg, config.views))
    offset = rng.uniform(-1.0, 1.0, config.views)
    lo, hi = np.deg2rad(config.azimuth_offset_deg)
    azimuth = np.arctan2(facing[0], facing[1]) + np.sign(offset) * (lo + np.abs(offset) * (hi - lo))
    return np.stack([np.cos(elevation) * np.sin(azimuth), np.sin(elevation),
                     np.cos(elevation) * np.cos(azimuth)], -1)


def _image_plane(rotations: np.ndarray, translations: np.ndarray, points: np.ndarray,
                 model: str) -> np.ndarray:
    """Normalised image-plane coordinates (V, 2, P) of world points (3, P) in V cameras."""
    # One (3V, 3) @ (3, P) BLAS product: numpy's batched matmul of small matrices is slower.
    cam = rotations.reshape(-1, 3) @ points + translations.reshape(-1, 1)      # (3V, P)
    cam = cam.reshape(len(rotations), 3, -1)                                   # (V, 3, P)
    return cam[:, :2] if model == "orthographic" else cam[:, :2] / np.maximum(cam[:, 2:], _MIN_DEPTH)


def fit_camera_to_clip(clip: MotionClip, config: CameraConfig, rng: np.random.Generator,
                       keyframes: np.ndarray | None = None) -> Camera:
    """Fit the clip's one fixed sketch camera so the pair (and objects) fill the canvas.

    ``config.views`` candidate viewpoints are drawn (elevation and azimuth offset from the
    config's ranges, relative to :func:`pair_facing`); each sits ``distance_factor``
    bounding-sphere radii from the centre of the clip's bounding box, looking at it, with the
    focal length (perspective) or pixels-per-metre (orthographic) and principal point set so
    the projected joints and anchors of every frame span ``fill`` of the canvas, centred. The
    candidate kept is the one whose figures read best in the panels: the largest mean, over
    keyframes, of the panel's smallest figure height (its vertical image extent).

    Args:
        clip: the motion clip (all frames of all humans and object anchors are framed).
        config: camera parameters.
        rng: draws 1 + 2 · views numbers (side coin, then elevations, then azimuth offsets).
        keyframes: (K,) frames whose figures are measured (default: every frame).
    """
    from sketch2colab.storyboard.types import Camera  # types imports this module

    points = _framed_points(clip, 1)                                       # (3, P)
    directions = _view_directions(pair_facing(clip.positions, rng), config, rng)  # (V, 3)
    centre = (points.min(1) + points.max(1)) / 2.0
    offsets = points - centre[:, None]
    radius = max(float(np.sqrt(np.einsum("ip,ip->p", offsets, offsets).max())), config.min_radius)
    extrinsics = look_at(centre + config.distance_factor * radius * directions, centre)  # (V, 4, 4)
    best = _best_view(clip, extrinsics, config, keyframes) if len(directions) > 1 else 0
    plane = _image_plane(extrinsics[best:best + 1, :3, :3], extrinsics[best:best + 1, :3, 3],
                         points, config.model)[0]                           # (2, P)
    low, high = plane.min(1), plane.max(1)
    size = config.canvas_size
    scale = config.fill * size / max(float((high - low).max()), 1e-9)
    centre_px = size / 2.0 - scale * (low + high) / 2.0
    intrinsics = np.array([[scale, 0.0, centre_px[0]], [0.0, scale, centre_px[1]], [0.0, 0.0, 1.0]])
    return Camera(intrinsics=intrinsics, world_to_camera=extrinsics[best], width=size, height=size,
                  model=config.model)


def _framed_points(clip: MotionClip, stride: int) -> np.ndarray:
    """(3, P) float64 joints and anchors of every ``stride``-th frame (coordinates as rows:
    numpy reduces contiguous rows much faster)."""
    points = np.concatenate([clip.positions[:, ::stride].reshape(-1, 3),
                             clip.object_anchors[:, ::stride].reshape(-1, 3)])
    return np.ascontiguousarray(points.T, np.float64)


def _best_view(clip: MotionClip, extrinsics: np.ndarray, config: CameraConfig,
               keyframes: np.ndarray | None) -> int:
    """Index of the candidate (extrinsics (V, 4, 4)) with the largest mean, over keyframes, of
    the smallest figure height once framed (framing scored on every 8th frame: the choice,
    not the final framing, rests on it)."""
    rot, trans = extrinsics[:, :3, :3], extrinsics[:, :3, 3]
    plane = _image_plane(rot, trans, _framed_points(clip, _SCORE_STRIDE), config.model)  # (V, 2, P)
    scale = 1.0 / np.maximum((plane.max(2) - plane.min(2)).max(1), 1e-9)     # (V,) per plane unit
    frames = np.arange(clip.num_frames) if keyframes is None else np.asarray(keyframes)
    figures = np.ascontiguousarray(clip.positions[:, frames].reshape(-1, 3).T, np.float64)
    y = _image_plane(rot, trans, figures, config.model)[:, 1]
    y = y.reshape(len(extrinsics), clip.num_humans, len(frames), -1)         # (V, H, K, 22)
    heights = (y.max(-1) - y.min(-1)) * scale[:, None, None]                # (V, H, K)
    return int(np.argmax(heights.min(1).mean(1)))
