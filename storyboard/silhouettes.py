"""Object silhouettes S_2D^(o)[k] (Supp. S4.1 step 6).

Each object's (decimated) mesh, posed at the keyframe's frame, is rasterised with the clip's
camera at a small internal resolution covering the whole canvas, its anchors are stamped as
small discs, and the mask is downsampled to H_s × W_s with ``cv2.INTER_AREA`` and optionally
blurred. Three renderers produce the internal-resolution mask:

- ``"scanline"`` (default): every projected triangle of every keyframe is scan-converted at
  once in numpy — per pixel row a span of pixel centres, all spans written in one indexed
  assignment — so a pixel is set exactly when its centre lies in a triangle (OpenGL's rule,
  up to centres exactly on an edge); triangles sharing an edge evaluate it identically, so
  they tile without cracks.
  ``benchmarks/storyboard_throughput.py`` measures it about as fast as ``"opencv"`` on the
  built-in 12–96-face meshes (within run-to-run noise) and about 1.8× faster at the 256-face
  ``max_faces`` budget;
- ``"opencv"``: the same triangles filled one by one with ``cv2.fillConvexPoly``
  (sub-pixel, ``shift=4``). OpenCV draws rather than samples: span ends are rounded and
  the outline is drawn too, so it also sets pixels whose centre lies up to about half a pixel
  outside a triangle (a silhouette ~1 raster pixel wider and taller);
- ``"pyrender"``: an offscreen OpenGL depth render (``PYOPENGL_PLATFORM=egl``); one
  ``OffscreenRenderer`` per process and size is created lazily and reused. pyrender resolves
  depth from one sample of a 4× multisample buffer, off the pixel centre; the projection is
  moved by that sample's queried offset so that it, too, samples pixel centres.

For the rasterisers, back faces are culled by their screen-space winding when the mesh is
watertight with consistent winding (the front faces then cover the silhouette).

Pixel convention: canvas coordinate u covers pixel floor(u) (camera.py), so pixel i's centre
is at i + 0.5; OpenCV's raster puts pixel centres at integer coordinates, hence its −0.5 shift.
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
        renderer: "scanline", "opencv" or "pyrender" (see the module docstring).
        blur_sigma: Gaussian blur std at the output size, pixels (0: none).
        draw_anchors: stamp the object's anchors as discs.
        anchor_radius: disc radius at the internal resolution, pixels.
        max_faces: meshes with more faces are decimated (quadric) to this many, once per
            process and object.
    """

    size: tuple[int, int] = (64, 64)
    internal_size: int = 128
    renderer: str = "scanline"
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


def front_triangles(vertices: np.ndarray, mesh: SilhouetteMesh, camera: Camera
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Projected triangles to fill: (T, 3, 2) canvas pixels and (T,) keyframe index.

    vertices: (K, V, 3) world. Zero-area triangles are dropped, and back faces too when the
    mesh may be culled.
    """
    uv = project_points_numpy(vertices, camera.intrinsics, camera.world_to_camera, camera.model)
    tris = uv[:, mesh.faces]                                                     # (K, F, 3, 2)
    edge1, edge2 = tris[..., 1, :] - tris[..., 0, :], tris[..., 2, :] - tris[..., 0, :]
    area = edge1[..., 0] * edge2[..., 1] - edge1[..., 1] * edge2[..., 0]         # (K, F)
    # Outward-wound front faces are clockwise in a y-down image: negative signed area.
    keep = area < 0 if mesh.cull else area != 0
    image, face = np.nonzero(keep)
    return tris[image, face], image


def fill_triangles(triangles: np.ndarray, image: np.ndarray, shape: tuple[int, int, int]
                   ) -> np.ndarray:
    """Scan-convert triangles exactly: pixel (i, j) is set iff its centre (j + ½, i + ½) lies
    in a triangle, edges half-open (a centre on a left/top edge counts, on a right/bottom
    edge not), so triangles sharing an edge tile without gaps. Each triangle's rows become
    spans of pixel columns, and all spans are written in one indexed assignment.

    Args:
        triangles: (T, 3, 2) canvas pixels (x, y), any winding.
        image: (T,) index of the mask each triangle goes to.
        shape: (M, height, width) of the masks.

    Returns:
        (M, height, width) uint8 masks in {0, 255}.
    """
    num_masks, height, width = shape
    order = np.argsort(triangles[..., 1], axis=1)
    top, mid, bottom = np.moveaxis(np.take_along_axis(triangles, order[..., None], 1), 1, 0)
    row0 = np.clip(np.ceil(top[:, 1] - 0.5), 0, height).astype(np.int64)       # first row
    row1 = np.clip(np.ceil(bottom[:, 1] - 0.5), 0, height).astype(np.int64)    # one past last
    rows_per_tri = np.maximum(row1 - row0, 0)
    tri = np.repeat(np.arange(len(triangles)), rows_per_tri)                    # (R,)
    first = np.cumsum(rows_per_tri) - rows_per_tri
    row = row0[tri] + np.arange(len(tri)) - first[tri]                          # (R,)
    centre_y = row + 0.5
    # x on an edge = x(lower-y end) + (y − y(lower-y end)) · dx/dy, the same operations for
    # both triangles that share the edge, hence bit-identical crossings and no cracks.
    def slope(start: np.ndarray, end: np.ndarray) -> np.ndarray:
        rise = end[:, 1] - start[:, 1]
        return (end[:, 0] - start[:, 0]) / np.where(rise > 0, rise, 1.0)

    long_x = top[tri, 0] + (centre_y - top[tri, 1]) * slope(top, bottom)[tri]
    upper = centre_y < mid[tri, 1]
    short_x = np.where(upper, top[tri, 0] + (centre_y - top[tri, 1]) * slope(top, mid)[tri],
                       mid[tri, 0] + (centre_y - mid[tri, 1]) * slope(mid, bottom)[tri])
    col0 = np.clip(np.ceil(np.minimum(long_x, short_x) - 0.5), 0, width).astype(np.int64)
    col1 = np.clip(np.ceil(np.maximum(long_x, short_x) - 0.5), 0, width).astype(np.int64)
    length = np.maximum(col1 - col0, 0)                                          # (R,)
    first_pixel = (image[tri] * height + row) * width + col0                     # flat index
    pixel = np.repeat(first_pixel - (np.cumsum(length) - length), length) + np.arange(length.sum())
    masks = np.zeros(num_masks * height * width, np.uint8)
    masks[pixel] = 255
    return masks.reshape(num_masks, height, width)


def render_scanline(vertices: np.ndarray, mesh: SilhouetteMesh, camera: Camera) -> np.ndarray:
    """Exact pixel-centre fill of the projected triangles (all keyframes in one pass).
    vertices: (K, V, 3) world; returns (K, side, side) uint8."""
    triangles, image = front_triangles(vertices, mesh, camera)
    return fill_triangles(triangles, image, (len(vertices), camera.height, camera.width))


def render_opencv(vertices: np.ndarray, mesh: SilhouetteMesh, camera: Camera) -> np.ndarray:
    """Fill projected triangles with ``cv2.fillConvexPoly``. Same I/O as :func:`render_scanline`."""
    triangles, image = front_triangles(vertices, mesh, camera)
    fixed = np.round((triangles - 0.5) * _SUBPIXEL).astype(np.int32)            # (T, 3, 2)
    masks = np.zeros((len(vertices), camera.height, camera.width), np.uint8)
    for k, tri in zip(image.tolist(), fixed):
        cv2.fillConvexPoly(masks[k], tri, 255, cv2.LINE_8, _SHIFT)
    return masks


_RENDERERS_GL: dict[tuple[int, int], object] = {}
_DEAD_GL: list[object] = []


def gl_renderer(size: tuple[int, int], fresh: bool = False):
    """This process's ``pyrender.OffscreenRenderer`` for a (width, height), created once.

    ``fresh`` drops the cached one first without deleting it: pyrender's EGL
    ``delete_context`` calls ``eglTerminate`` on the display every renderer of the process
    shares, so deleting one renderer (ours or anybody's) kills the contexts of all the others;
    a dead one is only replaced, and kept referenced so its ``__del__`` (which deletes, hence
    terminates the display again) does not run while the process renders.
    """
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender

    if fresh and size in _RENDERERS_GL:
        _DEAD_GL.append(_RENDERERS_GL.pop(size))
    if size not in _RENDERERS_GL:
        renderer = pyrender.OffscreenRenderer(*size)
        empty = pyrender.Scene()
        empty.add(pyrender.OrthographicCamera(1.0, 1.0))
        renderer.render(empty, flags=pyrender.RenderFlags.DEPTH_ONLY)  # creates its framebuffers
        _RENDERERS_GL[size] = renderer
        _GL_SAMPLE_SHIFT[size] = _depth_sample_shift(renderer)
    return _RENDERERS_GL[size]


_GL_SAMPLE_SHIFT: dict[tuple[int, int], np.ndarray] = {}


def _depth_sample_shift(renderer) -> np.ndarray:
    """Where pyrender's depth is sampled, relative to the pixel centre: (du, dv) image pixels.

    pyrender draws into a 4× multisample framebuffer and resolves depth with a nearest blit,
    which keeps one sample (sample 0 on Mesa and NVIDIA), not the pixel centre: Mesa's sample
    0 sits at (0.375, 0.125) of the pixel, GL y up, i.e. 0.375 px off-centre vertically.
    The position is queried from the driver; (0, 0) if pyrender's buffers are not where
    pyrender 0.1.45 keeps them.
    """
    from OpenGL import GL

    framebuffer = getattr(getattr(renderer, "_renderer", None), "_main_fb_ms", None)
    if framebuffer is None:
        return np.zeros(2)
    renderer._platform.make_current()
    GL.glBindFramebuffer(GL.GL_FRAMEBUFFER, framebuffer)
    position = np.zeros(2, np.float32)
    GL.glGetMultisamplefv(GL.GL_SAMPLE_POSITION, 0, position)
    return np.array([position[0] - 0.5, 0.5 - position[1]])                     # y up -> down


def pyrender_unavailable() -> str | None:
    """Why offscreen OpenGL rendering cannot run here (no EGL/OSMesa, no pyrender), or None.

    Probes with the cached renderer rather than a throw-away one (see :func:`gl_renderer`).
    """
    try:
        gl_renderer((8, 8))
    except Exception as exc:  # any failure to load or start OpenGL means "not available"
        return f"{type(exc).__name__}: {exc}"
    return None


def _gl_projection(camera: Camera, znear: float, zfar: float, shift: np.ndarray) -> np.ndarray:
    """OpenGL projection matrix equivalent to the camera's K on its canvas (y up, z back),
    with the principal point moved by ``shift`` so a depth sample ``shift`` off a pixel's
    centre sees what the centre would."""
    k, w, h = np.array(camera.intrinsics, np.float64), camera.width, camera.height
    k[:2, 2] += shift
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
    """Depth-render each posed mesh offscreen; mask = depth > 0. Same I/O as :func:`render_scanline`."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import pyrender

    class _MatrixCamera(pyrender.camera.Camera):
        def __init__(self, matrix: np.ndarray, znear: float, zfar: float) -> None:
            super().__init__(znear=znear, zfar=zfar)
            self.matrix = matrix

        def get_projection_matrix(self, width=None, height=None) -> np.ndarray:
            return self.matrix

    from OpenGL.error import GLError

    extr = np.asarray(camera.world_to_camera, np.float64)
    depth = vertices.reshape(-1, 3) @ extr[2, :3] + extr[2, 3]
    znear, zfar = max(float(depth.min()) * 0.5, 1e-3), float(depth.max()) * 2.0 + 1.0
    cam_pose = np.linalg.inv(extr) @ np.diag([1.0, -1.0, -1.0, 1.0])            # OpenCV -> GL axes
    flags = pyrender.RenderFlags.DEPTH_ONLY | pyrender.RenderFlags.SKIP_CULL_FACES
    size = (camera.width, camera.height)
    renderer = gl_renderer(size)
    projection = _gl_projection(camera, znear, zfar, _GL_SAMPLE_SHIFT[size])
    masks = np.zeros((len(vertices), camera.height, camera.width), np.uint8)
    for k, verts in enumerate(vertices):
        scene = pyrender.Scene()
        scene.add(pyrender.Mesh.from_trimesh(trimesh.Trimesh(verts, mesh.faces, process=False),
                                             smooth=False))
        scene.add(_MatrixCamera(projection, znear, zfar), pose=cam_pose)
        try:
            depth_im = renderer.render(scene, flags=flags)
        except GLError:  # the shared EGL display was terminated elsewhere: start over once
            renderer = gl_renderer(size, fresh=True)
            depth_im = renderer.render(scene, flags=flags)
        masks[k] = np.where(depth_im > 0, 255, 0).astype(np.uint8)
    return masks


RENDERERS: dict[str, Callable[[np.ndarray, SilhouetteMesh, Camera], np.ndarray]] = {
    "scanline": render_scanline, "opencv": render_opencv, "pyrender": render_pyrender}


def posed_points(points: np.ndarray, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """World points (K, P, 3) = R_k p + t_k for canonical (P, 3) points, (K, 3, 3) R, (K, 3) t."""
    return points @ np.swapaxes(rotations, 1, 2) + translations[:, None]


def stamp_anchors(masks: np.ndarray, anchors: np.ndarray, camera: Camera, radius: float) -> None:
    """Draw (K, A, 3) world anchors as filled discs into (K, side, side) masks, in place: the
    pixels whose centre lies within ``radius`` pixels of the projected anchor."""
    uv = project_points_numpy(anchors, camera.intrinsics, camera.world_to_camera, camera.model)
    reach = int(np.ceil(radius)) + 1
    offsets = np.arange(-reach, reach + 1)
    base = np.floor(uv).astype(np.int64)                                        # (K, A, 2)
    cols = base[..., 0, None, None] + offsets[None, :]                          # (K, A, 1, D)
    rows = base[..., 1, None, None] + offsets[:, None]                          # (K, A, D, 1)
    inside = ((cols + 0.5 - uv[..., 0, None, None]) ** 2
              + (rows + 0.5 - uv[..., 1, None, None]) ** 2 <= radius ** 2)      # (K, A, D, D)
    inside &= (cols >= 0) & (cols < masks.shape[2]) & (rows >= 0) & (rows < masks.shape[1])
    k, a, i, j = np.nonzero(inside)
    masks[k, rows[k, a, i, 0], cols[k, a, 0, j]] = 255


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
