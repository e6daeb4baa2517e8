"""Object silhouettes S_2D^(o)[k] (Supp. S4.1 step 6).

Each object's (decimated) mesh, posed at the keyframe's frame, is rasterised with the clip's
camera at a small internal resolution covering the whole canvas, its anchors are stamped as
small discs, and the mask is downsampled to H_s × W_s with ``cv2.INTER_AREA`` and optionally
blurred. Two renderers produce the internal-resolution mask:

- ``"opencv"`` (default, faster): projected triangles filled with ``cv2.fillConvexPoly``
  (sub-pixel, ``shift=4``); back faces are culled by their screen-space winding when the
  mesh is watertight with consistent winding (the front faces then cover the silhouette);
- ``"pyrender"``: an offscreen OpenGL depth render (``PYOPENGL_PLATFORM=egl``); one
  ``OffscreenRenderer`` per process and size is created lazily and reused.

Pixel convention: canvas coordinate u covers pixel floor(u) (camera.py); OpenCV's raster
samples pixel centres at integer coordinates, hence the −0.5 shift before filling.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable, Mapping

import cv2
import numpy as np
import trimesh

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.camera import project_points_numpy
from sketch2colab.storyboard.types import Camera

_SHIFT = 4
_SUBPIXEL = float(1 << _SHIFT)


@dataclass(frozen=True)
class SilhouetteConfig:
    """Silhouette parameters.

    Attributes:
        size: (H_s, W_s) output mask size, pixels.
        internal_size: side of the square internal raster (covers the whole canvas).
        renderer: "opencv" or "pyrender".
        blur_sigma: Gaussian blur std at the output size, pixels (0: none).
        draw_anchors: stamp the object's anchors as discs.
        anchor_radius: disc radius at the internal resolution, pixels.
        max_faces: meshes with more faces are decimated (quadric) to this many, once per
            process and object.
    """

    size: tuple[int, int] = (64, 64)
    internal_size: int = 128
    renderer: str = "opencv"
    blur_sigma: float = 0.0
    draw_anchors: bool = True
    anchor_radius: float = 1.5
    max_faces: int = 256

    def __post_init__(self) -> None:
        size = tuple(int(s) for s in self.size)
        if len(size) != 2 or min(size) < 1:
            raise ConfigError(f"silhouettes.size must be (H_s, W_s) >= 1, got {self.size!r}")
        object.__setattr__(self, "size", size)
        if not (isinstance(self.internal_size, int) and self.internal_size >= max(size)):
            raise ConfigError(f"silhouettes.internal_size must be an int >= max(size) = {max(size)}, "
                              f"got {self.internal_size!r}")
        if self.renderer not in RENDERERS:
            raise ConfigError(f"silhouettes.renderer must be one of {sorted(RENDERERS)}, "
                              f"got {self.renderer!r}")
        if not self.blur_sigma >= 0:
            raise ConfigError(f"silhouettes.blur_sigma must be >= 0, got {self.blur_sigma}")
        if not self.anchor_radius >= 0:
            raise ConfigError(f"silhouettes.anchor_radius must be >= 0, got {self.anchor_radius}")
        if not (isinstance(self.max_faces, int) and self.max_faces >= 4):
            raise ConfigError(f"silhouettes.max_faces must be an int >= 4, got {self.max_faces!r}")


@dataclass(frozen=True)
class SilhouetteMesh:
    """A render-ready mesh: (V, 3) float64 vertices, (F, 3) int32 faces, and whether back
    faces may be culled (watertight, consistently wound, outward normals)."""

    vertices: np.ndarray
    faces: np.ndarray
    cull: bool


_PREPARED: dict[tuple, SilhouetteMesh] = {}


def prepare_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> SilhouetteMesh:
    """Decimate (trimesh quadric decimation) to ``max_faces`` and check culling; cached by
    name, sizes, a vertex checksum and ``max_faces`` for the life of the process."""
    key = (name, vertices.shape, faces.shape, float(np.asarray(vertices, np.float64).sum()), max_faces)
    if key not in _PREPARED:
        mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=True)
        if len(mesh.faces) > max_faces:
            mesh = mesh.simplify_quadric_decimation(face_count=max_faces)
        cull = bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
        _PREPARED[key] = SilhouetteMesh(np.asarray(mesh.vertices, np.float64),
                                        np.asarray(mesh.faces, np.int32), cull)
    return _PREPARED[key]


def scaled_camera(camera: Camera, side: int) -> Camera:
    """The same camera for a ``side`` × ``side`` raster of the whole (square) canvas."""
    scale = np.diag([side / camera.width, side / camera.height, 1.0])
    return Camera(scale @ np.asarray(camera.intrinsics, np.float64), camera.world_to_camera,
                  side, side, camera.model)


def render_opencv(vertices: np.ndarray, mesh: SilhouetteMesh, camera: Camera) -> np.ndarray:
    """Fill projected triangles. vertices: (K, V, 3) world; returns (K, side, side) uint8."""
    uv = project_points_numpy(vertices, camera.intrinsics, camera.world_to_camera, camera.model)
    tris = np.round((uv[:, mesh.faces] - 0.5) * _SUBPIXEL).astype(np.int32)  # (K, F, 3, 2)
    edge1, edge2 = tris[..., 1, :] - tris[..., 0, :], tris[..., 2, :] - tris[..., 0, :]
    area = edge1[..., 0].astype(np.int64) * edge2[..., 1] - edge1[..., 1].astype(np.int64) * edge2[..., 0]
    # Outward-wound front faces are clockwise in a y-down image: negative signed area.
    draw = area < 0 if mesh.cull else area != 0
    masks = np.zeros((len(vertices), camera.height, camera.width), np.uint8)
    for k in range(len(vertices)):
        for tri in tris[k][draw[k]]:
            cv2.fillConvexPoly(masks[k], tri, 255, cv2.LINE_8, _SHIFT)
    return masks


_RENDERERS_GL: dict[tuple[int, int], object] = {}


def _gl_projection(camera: Camera, znear: float, zfar: float) -> np.ndarray:
    """OpenGL projection matrix equivalent to the camera's K on its canvas (y up, z back)."""
    k, w, h = np.asarray(camera.intrinsics, np.float64), camera.width, camera.height
    proj = np.zeros((4, 4))
    proj[0, 0], proj[1, 1] = 2.0 * k[0, 0] / w, 2.0 * k[1, 1] / h
    depth_a, depth_b = -(zfar + znear) / (zfar - znear), -2.0 * zfar * znear / (zfar - znear)
    if camera.model == "orthographic":
        proj[0, 3], proj[1, 3] = 2.0 * k[0, 2] / w - 1.0, 1.0 - 2.0 * k[1, 2] / h
        proj[2, 2], proj[2, 3], proj[3, 3] = -2.0 / (zfar - znear), depth_a, 1.0
    else:
        proj[0, 2], proj[1, 2] = 1.0 - 2.0 * k[0, 2] / w, 2.0 * k[1, 2] / h - 1.0
        proj[2, 2], proj[2, 3], proj[3, 2] = depth_a, depth_b, -1.0
    return proj


def render_pyrender(vertices: np.ndarray, mesh: SilhouetteMesh, camera: Camera) -> np.ndarray:
    """Depth-render each posed mesh offscreen; mask = depth > 0. Same I/O as :func:`render_opencv`."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender

    class _MatrixCamera(pyrender.camera.Camera):
        def __init__(self, matrix: np.ndarray, znear: float, zfar: float) -> None:
            super().__init__(znear=znear, zfar=zfar)
            self.matrix = matrix

        def get_projection_matrix(self, width=None, height=None) -> np.ndarray:
            return self.matrix

    size = (camera.width, camera.height)
    if size not in _RENDERERS_GL:
        _RENDERERS_GL[size] = pyrender.OffscreenRenderer(*size)
    renderer = _RENDERERS_GL[size]
    extr = np.asarray(camera.world_to_camera, np.float64)
    depth = vertices.reshape(-1, 3) @ extr[2, :3] + extr[2, 3]
    znear, zfar = max(float(depth.min()) * 0.5, 1e-3), float(depth.max()) * 2.0 + 1.0
    cam_pose = np.linalg.inv(extr) @ np.diag([1.0, -1.0, -1.0, 1.0])            # OpenCV -> GL axes
    masks = np.zeros((len(vertices), camera.height, camera.width), np.uint8)
    for k, verts in enumerate(vertices):
        scene = pyrender.Scene()
        scene.add(pyrender.Mesh.from_trimesh(trimesh.Trimesh(verts, mesh.faces, process=False),
                                             smooth=False))
        scene.add(_MatrixCamera(_gl_projection(camera, znear, zfar), znear, zfar), pose=cam_pose)
        depth_im = renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY
                                   | pyrender.RenderFlags.SKIP_CULL_FACES)
        masks[k] = np.where(depth_im > 0, 255, 0).astype(np.uint8)
    return masks


RENDERERS: dict[str, Callable[[np.ndarray, SilhouetteMesh, Camera], np.ndarray]] = {
    "opencv": render_opencv, "pyrender": render_pyrender}


def posed_points(points: np.ndarray, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """World points (K, P, 3) = R_k p + t_k for canonical (P, 3) points, (K, 3, 3) R, (K, 3) t."""
    return np.einsum("kij,pj->kpi", rotations, points) + translations[:, None]


def stamp_anchors(masks: np.ndarray, anchors: np.ndarray, camera: Camera, radius: float) -> None:
    """Draw (K, A, 3) world anchors as filled discs into (K, side, side) masks, in place."""
    uv = project_points_numpy(anchors, camera.intrinsics, camera.world_to_camera, camera.model)
    centres = np.round((uv - 0.5) * _SUBPIXEL).astype(np.int32)                 # (K, A, 2)
    r = int(round(radius * _SUBPIXEL))
    for k in range(len(masks)):
        for c in centres[k]:
            cv2.circle(masks[k], (int(c[0]), int(c[1])), r, 255, -1, cv2.LINE_8, _SHIFT)


def finish_masks(masks: np.ndarray, config: SilhouetteConfig) -> np.ndarray:
    """Downsample (K, side, side) masks to (K, H_s, W_s) with INTER_AREA, optionally blurred."""
    height, width = config.size
    out = np.empty((len(masks), height, width), np.uint8)
    for k, mask in enumerate(masks):
        small = cv2.resize(mask, (width, height), interpolation=cv2.INTER_AREA)
        out[k] = cv2.GaussianBlur(small, (0, 0), config.blur_sigma) if config.blur_sigma > 0 else small
    return out


def object_silhouettes(mesh: SilhouetteMesh, rotations: np.ndarray, translations: np.ndarray,
                       anchors: np.ndarray, camera: Camera, config: SilhouetteConfig) -> np.ndarray:
    """S_2D^(o)[k] for one object at K keyframes.

    Args:
        mesh: the prepared (decimated) mesh in the object's canonical frame.
        rotations: (K, 3, 3) and translations (K, 3): world-from-object at each keyframe.
        anchors: (K, A, 3) world anchors at each keyframe.
        camera: the clip's camera (canvas size).
        config: output size, internal size, renderer, blur, anchors.

    Returns:
        (K, H_s, W_s) uint8 in {0..255}.
    """
    raster = scaled_camera(camera, config.internal_size)
    masks = RENDERERS[config.renderer](posed_points(mesh.vertices, rotations, translations),
                                       mesh, raster)
    if config.draw_anchors and anchors.size:
        stamp_anchors(masks, anchors, raster, config.anchor_radius)
    return finish_masks(masks, config)


def clip_meshes(names: tuple[str, ...], objects: Mapping, decimated: Mapping | None,
                max_faces: int) -> list[SilhouetteMesh]:
    """The prepared mesh of each object name; a ``decimated`` mapping entry (an ObjectAsset
    whose mesh is already small) takes precedence over the full asset."""
    meshes = []
    for name in names:
        asset = decimated[name] if decimated is not None and name in decimated else objects[name]
        meshes.append(prepare_mesh(name, asset.vertices, asset.faces, max_faces))
    return meshes
