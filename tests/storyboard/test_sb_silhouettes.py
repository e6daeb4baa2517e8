"""Object silhouettes (S4.1 step 6): the renderers, their agreement, sizes, decimation."""

import cv2
import numpy as np
import pytest
import trimesh
from skimage.measure import points_in_poly

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.camera import look_at
from sketch2colab.storyboard.silhouettes import (SilhouetteConfig, fill_triangles,
                                                 object_silhouettes, posed_points, prepare_mesh,
                                                 pyrender_unavailable, render_opencv, render_pyrender,
                                                 render_scanline, stamp_anchors)
from sketch2colab.storyboard.types import Camera


def _pyrender_or_skip():
    # Probe with the module's cached renderer: creating and deleting a throw-away one would
    # terminate the EGL display that every renderer of the process shares.
    reason = pyrender_unavailable()
    if reason:
        pytest.skip(f"pyrender offscreen rendering unavailable: {reason}")


def _iou(a, b):
    a, b = a > 127, b > 127
    return (a & b).sum() / max((a | b).sum(), 1)


def _camera(model, side=256):
    focal = 400.0 if model == "perspective" else 150.0
    return Camera(np.array([[focal, 0, side / 2], [0, focal, side / 2], [0, 0, 1.0]]),
                  look_at(np.array([1.5, 1.0, 2.0]), np.zeros(3)), side, side, model)


MESHES = {"box": trimesh.creation.box((0.6, 0.4, 0.4)),
          "torus": trimesh.creation.torus(0.3, 0.1)}  # non-convex, with a hole


def _plate_view(model="orthographic", principal=128.0):
    # A 1.0 x 0.5 x 0.2 m box seen head-on from 5 m: at 100 px/m (orthographic) its 1.0 x 0.5
    # face spans u in [78, 178], v in [103, 153] on a 256 px canvas.
    mesh = prepare_mesh("plate", *_box_arrays((1.0, 0.5, 0.2)), 256)
    camera = Camera(np.array([[100.0, 0, principal], [0, 100.0, principal], [0, 0, 1]]),
                    look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3)), 256, 256, model)
    return posed_points(mesh.vertices, np.eye(3)[None], np.zeros((1, 3))), mesh, camera


def _bounds(mask):
    rows, cols = np.nonzero(mask)
    return cols.min(), cols.max(), rows.min(), rows.max()


def test_orthographic_box_area_hand_computed():
    # Pixel i covers [i, i + 1) and is set when its centre i + 1/2 is inside: cols 78..177,
    # rows 103..152, a 100 x 50 px rectangle.
    mask = render_scanline(*_plate_view())[0]
    assert (mask > 0).sum() == 5000 and _bounds(mask) == (78, 177, 103, 152)
    # Shifted by 1/4 px the face spans [78.25, 178.25] x [103.25, 153.25]: the same centres;
    # by 3/4 px, [78.75, 178.75] x [103.75, 153.75]: centre 78.5 drops out, 178.5 comes in.
    mask = render_scanline(*_plate_view(principal=128.25))[0]
    assert _bounds(mask) == (78, 177, 103, 152)
    mask = render_scanline(*_plate_view(principal=128.75))[0]
    assert (mask > 0).sum() == 5000 and _bounds(mask) == (79, 178, 104, 153)


def test_opencv_fill_covers_half_a_pixel_more():
    # OpenCV draws rather than samples: it rounds span ends (78 - 0.5 + 0.5 -> 78, 178 -> 178)
    # and fills both ends, one extra column and row: 101 x 51 px.
    mask = render_opencv(*_plate_view())[0]
    assert (mask > 0).sum() == 101 * 51 and _bounds(mask) == (78, 178, 103, 153)


def test_pyrender_samples_pixel_centres():
    _pyrender_or_skip()
    for principal, expected in ((128.0, (78, 177, 103, 152)), (128.75, (79, 178, 104, 153))):
        mask = render_pyrender(*_plate_view(principal=principal))[0]
        assert (mask > 0).sum() == 5000 and _bounds(mask) == expected


def test_pyrender_survives_another_renderer_being_deleted():
    # pyrender's EGL delete_context terminates the display all renderers share; the cached
    # renderer must notice its dead context and start a new one.
    _pyrender_or_skip()
    import pyrender
    before = render_pyrender(*_plate_view())
    pyrender.OffscreenRenderer(8, 8).delete()
    assert np.array_equal(render_pyrender(*_plate_view()), before)


def test_fill_triangles_matches_point_in_triangle_tests():
    rng = np.random.default_rng(0)
    centres = np.stack(np.meshgrid(np.arange(40) + 0.5, np.arange(32) + 0.5), -1).reshape(-1, 2)
    triangles = rng.uniform(-8, 48, (60, 3, 2)) * [1.0, 0.8]                # some off the canvas
    triangles[:20] = triangles[:20, :1] + rng.normal(0, 1.5, (20, 3, 2))   # some sub-pixel small
    image = rng.integers(0, 3, 60)
    masks = fill_triangles(triangles, image, (3, 32, 40))
    for m in range(3):
        expected = np.zeros(32 * 40, bool)
        for tri in triangles[image == m]:
            expected |= points_in_poly(centres, tri)
        assert np.array_equal(masks[m].reshape(-1) > 0, expected)


def test_fill_triangles_tiles_without_cracks_or_overlap_counting():
    # A fan of triangles over a convex polygon fills exactly the polygon's pixels.
    angles = np.linspace(0, 2 * np.pi, 13)[:-1] + 0.1
    ring = np.stack([30 + 21.3 * np.cos(angles), 25 + 17.7 * np.sin(angles)], -1)
    fan = np.stack([np.broadcast_to([30.2, 24.9], (12, 2)), ring, np.roll(ring, -1, 0)], 1)
    mask = fill_triangles(fan, np.zeros(12, int), (1, 50, 60))[0]
    centres = np.stack(np.meshgrid(np.arange(60) + 0.5, np.arange(50) + 0.5), -1).reshape(-1, 2)
    assert np.array_equal(mask.reshape(-1) > 0, points_in_poly(centres, ring))
    doubled = fill_triangles(np.concatenate([fan, fan]), np.zeros(24, int), (1, 50, 60))[0]
    assert np.array_equal(doubled, mask) and set(np.unique(mask)) == {0, 255}


def test_anchor_disc_hand_computed():
    # A disc of radius 1.5 px around the centre of pixel (10, 20) holds the 3 x 3 pixels
    # whose centres are within sqrt(2) < 1.5 px; (±2, 0) is 2 px away.
    camera = Camera(np.array([[100.0, 0, 10.5], [0, 100.0, 20.5], [0, 0, 1]]),
                    look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3)), 32, 32, "orthographic")
    masks = np.zeros((1, 32, 32), np.uint8)
    stamp_anchors(masks, np.zeros((1, 1, 3)), camera, 1.5)
    rows, cols = np.nonzero(masks[0])
    assert len(rows) == 9 and (rows.min(), rows.max(), cols.min(), cols.max()) == (19, 21, 9, 11)


def _box_arrays(extents):
    box = trimesh.creation.box(extents)
    return np.asarray(box.vertices), np.asarray(box.faces)


# The bar is IoU >= 0.95 at 256 px; the scanline fill samples pixel centres as GL
# does, so it must agree far better (only centres exactly on an edge may differ).
@pytest.mark.parametrize("render, min_iou", [(render_scanline, 0.995), (render_opencv, 0.95)],
                         ids=["scanline", "opencv"])
@pytest.mark.parametrize("model", ["perspective", "orthographic"])
@pytest.mark.parametrize("name", sorted(MESHES))
def test_renderers_agree_at_256(name, model, render, min_iou):
    _pyrender_or_skip()
    mesh = prepare_mesh(name, np.asarray(MESHES[name].vertices), np.asarray(MESHES[name].faces), 256)
    rot = np.stack([np.eye(3), trimesh.transformations.rotation_matrix(0.7, [0, 1, 1])[:3, :3]])
    verts = posed_points(mesh.vertices, rot, np.array([[0, 0, 0], [0.1, 0.05, 0.0]]))
    camera = _camera(model)
    ours, gl = render(verts, mesh, camera), render_pyrender(verts, mesh, camera)
    for k in range(2):
        assert 0.02 < (gl[k] > 0).mean() < 0.6  # a real silhouette, not empty or full
        assert _iou(ours[k], gl[k]) >= min_iou


@pytest.mark.parametrize("render", [render_scanline, render_opencv, render_pyrender],
                         ids=["scanline", "opencv", "pyrender"])
def test_torus_hole_stays_empty(render):
    if render is render_pyrender:
        _pyrender_or_skip()
    mesh = prepare_mesh("torus", np.asarray(MESHES["torus"].vertices), np.asarray(MESHES["torus"].faces), 256)
    # trimesh's torus turns about +Z; lay it flat (axis +Y, world up) and look from above.
    flat = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])[:3, :3]
    camera = Camera(np.array([[300.0, 0, 128], [0, 300.0, 128], [0, 0, 1]]),
                    look_at(np.array([0.0, 3.0, 0.001]), np.zeros(3)), 256, 256)
    mask = render(posed_points(mesh.vertices, flat[None], np.zeros((1, 3))), mesh, camera)[0]
    # 3 m away at f = 300: the hole (r < 0.2 m) is < 20 px, the ring (0.2..0.4 m) 20..40 px.
    assert mask[128, 128] == 0 and mask[128, 128 + 12] == 0
    assert mask[128, 128 + 30] == 255 and mask[128 - 30, 128] == 255 and mask[128, 128 + 45] == 0


def test_output_size_dtype_blur_and_anchors():
    mesh = prepare_mesh("box", *_box_arrays((0.6, 0.4, 0.4)), 256)
    camera = _camera("perspective", 512)
    rot, trans = np.eye(3)[None].repeat(3, 0), np.zeros((3, 3))
    far_anchor = np.array([[[0.9, 0.0, 0.0]]]).repeat(3, 0)  # outside the box
    plain = object_silhouettes(mesh, rot, trans, far_anchor, camera,
                               SilhouetteConfig(draw_anchors=False))
    with_anchor = object_silhouettes(mesh, rot, trans, far_anchor, camera,
                                     SilhouetteConfig(anchor_radius=3.0))
    blurred = object_silhouettes(mesh, rot, trans, far_anchor, camera,
                                 SilhouetteConfig(draw_anchors=False, blur_sigma=1.5))
    assert plain.shape == (3, 64, 64) and plain.dtype == np.uint8
    assert with_anchor.astype(int).sum() > plain.astype(int).sum()
    # The blur is a Gaussian of the downsampled mask: it spreads the edges and keeps the mass
    # (the interior of a silhouette wider than the kernel stays at 255).
    assert np.array_equal(blurred, np.stack([cv2.GaussianBlur(p, (0, 0), 1.5) for p in plain]))
    assert (blurred > 0).sum() > (plain > 0).sum()
    assert abs(int(blurred.astype(int).sum()) - int(plain.astype(int).sum())) < 0.05 * plain.astype(int).sum()
    assert object_silhouettes(mesh, rot, trans, far_anchor, camera,
                              SilhouetteConfig(size=(32, 48))).shape == (3, 32, 48)


def test_decimation_and_cache():
    sphere = trimesh.creation.icosphere(4)  # 5120 faces
    prepared = prepare_mesh("ball", np.asarray(sphere.vertices), np.asarray(sphere.faces), 200)
    assert len(prepared.faces) <= 200 and prepared.cull
    again = prepare_mesh("ball", np.asarray(sphere.vertices), np.asarray(sphere.faces), 200)
    assert again is prepared


@pytest.mark.parametrize("kwargs", [dict(size=(0, 64)), dict(renderer="blender"), dict(internal_size=32),
                                    dict(blur_sigma=-1.0), dict(max_faces=2)])
def test_bad_silhouette_config(kwargs):
    with pytest.raises(ConfigError, match=str(list(kwargs)[0])):
        SilhouetteConfig(**kwargs)
