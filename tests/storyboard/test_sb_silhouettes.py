"""Object silhouettes (S4.1 step 6): the two renderers, their agreement, sizes, decimation."""

import numpy as np
import pytest
import trimesh

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.camera import look_at
from sketch2colab.storyboard.silhouettes import (SilhouetteConfig, object_silhouettes, posed_points,
                                                 prepare_mesh, render_opencv, render_pyrender)
from sketch2colab.storyboard.types import Camera


def _pyrender_or_skip():
    try:
        import pyrender
        pyrender.OffscreenRenderer(8, 8).delete()
    except Exception as exc:  # no EGL/OSMesa on this machine
        pytest.skip(f"pyrender offscreen rendering unavailable: {exc}")


def _iou(a, b):
    a, b = a > 127, b > 127
    return (a & b).sum() / max((a | b).sum(), 1)


def _camera(model, side=256):
    focal = 400.0 if model == "perspective" else 150.0
    return Camera(np.array([[focal, 0, side / 2], [0, focal, side / 2], [0, 0, 1.0]]),
                  look_at(np.array([1.5, 1.0, 2.0]), np.zeros(3)), side, side, model)


MESHES = {"box": trimesh.creation.box((0.6, 0.4, 0.4)),
          "torus": trimesh.creation.torus(0.3, 0.1)}  # non-convex, with a hole


def test_orthographic_box_area_hand_computed():
    # 1.0 x 0.5 m face seen head-on at 100 px/m: a 100 x 50 px rectangle centred at (128, 128)
    mesh = prepare_mesh("plate", *_box_arrays((1.0, 0.5, 0.2)), 256)
    camera = Camera(np.array([[100.0, 0, 128], [0, 100.0, 128], [0, 0, 1]]),
                    look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3)), 256, 256, "orthographic")
    mask = render_opencv(posed_points(mesh.vertices, np.eye(3)[None], np.zeros((1, 3))), mesh, camera)[0]
    rows, cols = np.nonzero(mask)
    assert abs((mask > 0).sum() - 5000) < 0.04 * 5000
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (78, 177, 103, 152)


def _box_arrays(extents):
    box = trimesh.creation.box(extents)
    return np.asarray(box.vertices), np.asarray(box.faces)


@pytest.mark.parametrize("model", ["perspective", "orthographic"])
@pytest.mark.parametrize("name", sorted(MESHES))
def test_renderers_agree_at_256(name, model):
    _pyrender_or_skip()
    mesh = prepare_mesh(name, np.asarray(MESHES[name].vertices), np.asarray(MESHES[name].faces), 256)
    rot = np.stack([np.eye(3), trimesh.transformations.rotation_matrix(0.7, [0, 1, 1])[:3, :3]])
    verts = posed_points(mesh.vertices, rot, np.array([[0, 0, 0], [0.1, 0.05, 0.0]]))
    camera = _camera(model)
    ours, gl = render_opencv(verts, mesh, camera), render_pyrender(verts, mesh, camera)
    for k in range(2):
        assert 0.02 < (gl[k] > 0).mean() < 0.6  # a real silhouette, not empty or full
        assert _iou(ours[k], gl[k]) >= 0.95


def test_torus_hole_stays_empty():
    mesh = prepare_mesh("torus", np.asarray(MESHES["torus"].vertices), np.asarray(MESHES["torus"].faces), 256)
    camera = Camera(np.array([[300.0, 0, 128], [0, 300.0, 128], [0, 0, 1]]),
                    look_at(np.array([0.0, 3.0, 0.001]), np.zeros(3)), 256, 256)  # from above
    mask = render_opencv(posed_points(mesh.vertices, np.eye(3)[None], np.zeros((1, 3))), mesh, camera)[0]
    assert mask[128, 128] == 0 and mask[128, 128 + 30] == 255  # hole r < 0.2 m, ring at 0.3 m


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
    assert blurred.max() < 255 and abs(int(blurred.astype(int).sum()) - int(plain.astype(int).sum())) \
        < 0.05 * plain.astype(int).sum()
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
