"""Floor and canonical start: hand-computed facings, rigidity, and invariance properties."""

from __future__ import annotations

import numpy as np
import pytest

from factories import make_box_asset, make_clip
from sketch2colab.datasets.anchors import transform_points
from sketch2colab.datasets.canonicalize import (body_forward, canonical_start_transform,
                                                canonicalize_start, floor_clip, floor_height,
                                                pair_facing, transform_clip)
from sketch2colab.datasets.rotations import six2R, yaw_rotation
from sketch2colab.datasets.skeleton import HIPS, PELVIS, SHOULDERS


def _stick_body(yaw: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(22, 3): hips and shoulders at x = +-0.1 (left = +X, faces +Z), turned by ``yaw``."""
    body = np.zeros((22, 3))
    body[HIPS[0]], body[HIPS[1]] = [0.1, 0.9, 0.0], [-0.1, 0.9, 0.0]
    body[SHOULDERS[0]], body[SHOULDERS[1]] = [0.2, 1.4, 0.0], [-0.2, 1.4, 0.0]
    body[PELVIS] = [0.0, 0.9, 0.0]
    return body @ yaw_rotation(yaw).T + np.asarray(centre)


def test_body_forward_hand_computed():
    np.testing.assert_allclose(body_forward(_stick_body(0.0)), [0, 0, 1], atol=1e-12)
    # yaw_rotation(pi/2) turns +Z into +X
    np.testing.assert_allclose(body_forward(_stick_body(np.pi / 2)), [1, 0, 0], atol=1e-12)
    batch = np.stack([_stick_body(0.0), _stick_body(np.pi)])
    np.testing.assert_allclose(body_forward(batch), [[0, 0, 1], [0, 0, -1]], atol=1e-12)


def test_pair_facing_rules():
    facing_each_other = np.stack([_stick_body(0.3), _stick_body(0.3 + np.pi)])
    np.testing.assert_allclose(pair_facing(facing_each_other), body_forward(_stick_body(0.3)),
                               atol=1e-12)  # person 1's forward
    side_by_side = np.stack([_stick_body(0.0), _stick_body(np.pi / 3)])  # 60 degrees apart
    want = [np.sin(np.pi / 6), 0.0, np.cos(np.pi / 6)]  # the bisector
    np.testing.assert_allclose(pair_facing(side_by_side), want, atol=1e-12)
    np.testing.assert_allclose(pair_facing(_stick_body(1.0)[None]),
                               [np.sin(1.0), 0, np.cos(1.0)], atol=1e-12)


def test_canonical_transform_hand_case():
    # Person 1 at (2, ., 3) facing +X, person 2 at (4, ., 3) facing -X (they face each other).
    positions = np.stack([_stick_body(np.pi / 2, (2.0, 0.0, 3.0)),
                          _stick_body(-np.pi / 2, (4.0, 0.0, 3.0))])[:, None]  # (2, 1, 22, 3)
    clip = make_clip(1, objects=0).replace(positions=positions.astype(np.float32))
    rotation, translation = canonical_start_transform(clip)
    np.testing.assert_allclose(rotation, yaw_rotation(-np.pi / 2), atol=1e-12)
    # centre (3, 0, 3) -> origin: t = -R c = -(-3, 0, 3)
    np.testing.assert_allclose(translation, [3.0, 0.0, -3.0], atol=1e-12)
    out = canonicalize_start(clip)  # person 1 now faces +Z, looking at person 2 ahead
    np.testing.assert_allclose(out.positions[0, 0, PELVIS], [0.0, 0.9, -1.0], atol=1e-6)
    np.testing.assert_allclose(out.positions[1, 0, PELVIS], [0.0, 0.9, 1.0], atol=1e-6)


def test_floor_puts_lowest_joint_at_zero_and_moves_objects_along():
    clip = transform_clip(make_clip(12), np.eye(3), np.array([0.0, 0.37, 0.0]))
    assert floor_height(clip.positions) == pytest.approx(make_clip(12).positions[..., 1].min()
                                                         + 0.37, abs=1e-6)
    floored = floor_clip(clip)
    assert floored.positions[..., 1].min() == pytest.approx(0.0, abs=1e-6)
    shift = floored.object_poses[..., 1] - clip.object_poses[..., 1]
    np.testing.assert_allclose(shift, -floor_height(clip.positions), atol=1e-6)


@pytest.mark.parametrize("yaw,offset", [(0.0, (0, 0, 0)), (2.5, (3, 0, -1)), (-1.2, (-4, 0, 7))])
def test_canonical_start_is_invariant_to_the_starting_frame(yaw, offset):
    clip = make_clip(10, seed=4)
    moved = transform_clip(clip, yaw_rotation(yaw), np.array(offset, float))
    a, b = canonicalize_start(clip), canonicalize_start(moved)
    for name in ("positions", "object_poses", "object_anchors"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=2e-5)
    np.testing.assert_allclose(six2R(a.rotations_6d), six2R(b.rotations_6d), atol=2e-5)


def test_canonical_start_result_properties():
    clip = transform_clip(make_clip(10, seed=5), yaw_rotation(0.9), np.array([1.0, 0.0, 2.0]))
    out = canonicalize_start(clip)
    first = out.positions[:, 0]
    np.testing.assert_allclose(first[:, PELVIS].mean(0)[[0, 2]], 0.0, atol=1e-5)
    np.testing.assert_allclose(pair_facing(first), [0, 0, 1], atol=1e-5)
    np.testing.assert_allclose(out.positions[..., 1], clip.positions[..., 1], atol=1e-5)
    # Rigid: joint-to-joint distances unchanged.
    d = lambda p: np.linalg.norm(p[:, :, :, None] - p[:, :, None], axis=-1)  # noqa: E731
    np.testing.assert_allclose(d(out.positions), d(clip.positions), atol=1e-5)
    # Rotations turn with the body: R' = R_yaw R.
    rot, _ = canonical_start_transform(clip)
    np.testing.assert_allclose(six2R(out.rotations_6d), rot @ six2R(clip.rotations_6d), atol=1e-5)
    # Poses and anchors stay consistent: anchors = pose applied to the canonical anchors.
    anchors = transform_points(out.object_poses, make_box_asset().anchors[None])
    np.testing.assert_allclose(out.object_anchors, anchors, atol=1e-5)
    assert np.all(out.object_poses[..., 3] >= 0)
    np.testing.assert_allclose(canonicalize_start(out).positions, out.positions, atol=1e-5)
