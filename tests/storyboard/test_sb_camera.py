"""Camera: Π_cam on known points, the numpy fast path, and the per-clip fit (S4.1 step 1)."""

import numpy as np
import pytest
import torch

from factories import make_clip
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import HIPS, PELVIS
from sketch2colab.storyboard.camera import (PROJECTIONS, CameraConfig, fit_camera_to_clip, look_at,
                                            pair_facing, project_points_numpy)
from sketch2colab.storyboard.types import Camera

K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])


def test_known_point_both_models():
    point = np.array([[1.0, 2.0, 4.0]])
    # perspective: u = 100 * 1/4 + 50 = 75, v = 100 * 2/4 + 40 = 90
    assert np.allclose(project_points_numpy(point, K, np.eye(4)), [[75.0, 90.0]])
    # orthographic: u = 100 * 1 + 50 = 150, v = 100 * 2 + 40 = 240
    assert np.allclose(project_points_numpy(point, K, np.eye(4), "orthographic"), [[150.0, 240.0]])


@pytest.mark.parametrize("model", sorted(PROJECTIONS))
def test_numpy_fast_path_equals_torch(model):
    rng = np.random.default_rng(0)
    points = rng.normal(size=(3, 7, 3)) + [0.0, 0.0, 5.0]
    extr = look_at(np.array([1.0, 2.0, -3.0]), np.array([0.2, 0.1, 4.0]))
    ref = PROJECTIONS[model](torch.from_numpy(points), torch.from_numpy(K), torch.from_numpy(extr))
    assert np.allclose(project_points_numpy(points, K, extr, model), ref.numpy(), atol=1e-9)
    assert np.allclose(Camera(K, extr, 100, 100, model).project(points), ref.numpy(), atol=1e-9)


def test_look_at_orientation():
    extr = look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3))  # looking along -Z
    cam = Camera(K, extr, 100, 80)
    uv = cam.project(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert np.allclose(uv[0], [50.0, 40.0])
    assert uv[1, 0] > uv[0, 0] and np.isclose(uv[1, 1], 40.0)  # +X to the right
    assert uv[2, 1] < uv[0, 1] and np.isclose(uv[2, 0], 50.0)  # +Y up the image
    assert np.isclose(cam.depth(np.zeros(3)), 5.0)
    assert np.allclose(extr[:3, :3] @ extr[:3, :3].T, np.eye(3))


def _camera_centre(camera: Camera) -> np.ndarray:
    e = camera.world_to_camera
    return -e[:3, :3].T @ e[:3, 3]


@pytest.mark.parametrize("model", ["perspective", "orthographic"])
def test_fitted_camera_frames_the_pair(model):
    config = CameraConfig(model=model)
    clip = make_clip(num_frames=60, speed=0.5)
    for seed in range(5):
        camera = fit_camera_to_clip(clip, config, np.random.default_rng(seed))
        uv = camera.project(clip.positions)
        assert camera.width == camera.height == 512
        assert (uv >= 0).all() and (uv < 512).all()
        span = uv.reshape(-1, 2).max(0) - uv.reshape(-1, 2).min(0)
        assert span.max() > 0.6 * 512  # fills the canvas (anchors can add a little)
        assert (camera.depth(clip.positions) > 0).all()


def test_fitted_camera_angles_within_ranges():
    clip = make_clip(num_frames=30, speed=0.0)
    points = np.concatenate([clip.positions.reshape(-1, 3), clip.object_anchors.reshape(-1, 3)])
    centre = (points.min(0) + points.max(0)) / 2
    for seed in range(10):
        rng = np.random.default_rng(seed)
        camera = fit_camera_to_clip(clip, CameraConfig(), rng)
        facing = pair_facing(clip.positions, np.random.default_rng(seed))
        view = _camera_centre(camera) - centre
        elevation = np.degrees(np.arcsin(view[1] / np.linalg.norm(view)))
        assert 15.0 - 1e-6 <= elevation <= 30.0 + 1e-6
        offset = np.degrees(np.arctan2(view[0], view[2]) - np.arctan2(facing[0], facing[1]))
        offset = abs((offset + 180.0) % 360.0 - 180.0)
        assert 20.0 - 1e-6 <= offset <= 60.0 + 1e-6


def _figure_score(camera, clip, frames):
    """Mean over frames of the smallest figure's vertical extent, pixels (the fit's criterion)."""
    y = camera.project(clip.positions[:, frames])[..., 1]                    # (H, K, 22)
    return float((y.max(-1) - y.min(-1)).min(0).mean())


def test_kept_view_is_the_best_candidate():
    clip = make_clip(num_frames=60, speed=1.5)  # a pass along +X: the union is wide
    frames = np.array([5, 30, 55])
    config = CameraConfig(views=6)
    camera = fit_camera_to_clip(clip, config, np.random.default_rng(4), frames)
    # re-derive every candidate from the same draws; the choice frames every 8th frame
    rng = np.random.default_rng(4)
    facing = pair_facing(clip.positions, rng)
    elevation = np.deg2rad(rng.uniform(15.0, 30.0, 6))
    offset = rng.uniform(-1.0, 1.0, 6)
    azimuth = np.arctan2(facing[0], facing[1]) + np.sign(offset) * np.deg2rad(20.0 + np.abs(offset) * 40.0)
    points = np.concatenate([clip.positions.reshape(-1, 3), clip.object_anchors.reshape(-1, 3)])
    sparse = np.concatenate([clip.positions[:, ::8].reshape(-1, 3), clip.object_anchors[:, ::8].reshape(-1, 3)])
    centre = (points.min(0) + points.max(0)) / 2
    radius = max(np.linalg.norm(points - centre, axis=1).max(), 0.5)
    scores, extrinsics = [], []
    for el, az in zip(elevation, azimuth):
        eye = centre + 3.0 * radius * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        extr = look_at(eye, centre)
        cam = sparse @ extr[:3, :3].T + extr[:3, 3]
        scale = 0.9 * 512 / np.ptp(cam[:, :2] / cam[:, 2:], 0).max()
        intr = np.array([[scale, 0, 0], [0, scale, 0], [0, 0, 1.0]])
        scores.append(_figure_score(Camera(intr, extr, 512, 512), clip, frames))
        extrinsics.append(extr)
    assert np.allclose(camera.world_to_camera, extrinsics[int(np.argmax(scores))])
    assert max(scores) > min(scores) * 1.05  # the choice matters on this clip
    uv = camera.project(points)
    assert np.isclose(np.ptp(uv, 0).max(), 0.9 * 512) and (uv >= 0).all() and (uv < 512).all()


def test_more_views_give_larger_figures():
    clip = make_clip(num_frames=60, speed=1.5)
    frames = np.array([5, 30, 55])
    one = [_figure_score(fit_camera_to_clip(clip, CameraConfig(views=1), np.random.default_rng(s), frames),
                         clip, frames) for s in range(10)]
    many = [_figure_score(fit_camera_to_clip(clip, CameraConfig(views=8), np.random.default_rng(s), frames),
                          clip, frames) for s in range(10)]
    assert np.mean(many) > 1.05 * np.mean(one)


def test_pair_facing_is_perpendicular_to_the_pair():
    clip = make_clip(num_frames=10)
    facing = pair_facing(clip.positions, np.random.default_rng(0))
    link = (clip.positions[1, :, PELVIS] - clip.positions[0, :, PELVIS]).mean(0)[[0, 2]]
    assert np.isclose(np.linalg.norm(facing), 1.0) and abs(facing @ link) < 1e-6
    single = pair_facing(clip.positions[:1], np.random.default_rng(0))
    across = (clip.positions[0, :, HIPS[0]] - clip.positions[0, :, HIPS[1]]).mean(0)
    assert single[1] > 0.9 and across[0] > 0  # human 0 faces +Z (rest-pose convention)


@pytest.mark.parametrize("kwargs", [dict(model="fisheye"), dict(canvas_size=8),
                                    dict(elevation_deg=(30.0, 15.0)), dict(fill=1.5),
                                    dict(distance_factor=1.0), dict(azimuth_offset_deg=(10, 200)),
                                    dict(views=0)])
def test_bad_camera_config(kwargs):
    with pytest.raises(ConfigError, match=str(list(kwargs)[0])):
        CameraConfig(**kwargs)
