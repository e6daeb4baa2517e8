"""ObjPos-3D, Anchor-Err and Penetration (S56)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from factories import make_clip
from sketch2colab.datasets.skeleton import TOE_JOINT_HEIGHT
from sketch2colab.models.energies import SDFGrid, capsule_axis_samples, capsule_body_sdf, ground_sdf
from sketch2colab.models.energies.sdf import capsule_sample_radii
from sketch2colab.models.metrics import (
    anchor_error, object_position_error, penetration, penetration_from_motion,
)


def _poses(batch: int = 1, objects: int = 2, frames: int = 3) -> torch.Tensor:
    poses = torch.zeros(batch, objects, frames, 7, dtype=torch.float64)
    poses[..., 3] = 1.0
    return poses


def test_objpos_hand_computed_ignores_rotation_and_padding():
    target = _poses()
    generated = target.clone()
    generated[:, 0, :, :3] += torch.tensor([0.3, 0.4, 0.0], dtype=torch.float64)  # 0.5 m
    generated[:, 0, :, 3:] = torch.tensor([0.0, 1.0, 0.0, 0.0], dtype=torch.float64)  # rotated
    generated[:, 1, :, 0] += 9.0  # a padding object
    mask = torch.tensor([[True, False]])
    assert float(object_position_error(generated, target, mask)[0]) == pytest.approx(0.5)
    both = object_position_error(generated, target)
    assert float(both[0]) == pytest.approx((0.5 + 9.0) / 2)


def test_anchor_error_hand_computed_with_designated_anchors():
    target = torch.zeros(1, 1, 2, 3, 3, dtype=torch.float64)
    generated = target.clone()
    generated[0, 0, :, 0, 0] = 0.1
    generated[0, 0, :, 1, 1] = 0.2
    generated[0, 0, :, 2, 2] = 3.0
    assert float(anchor_error(generated, target)[0]) == pytest.approx(3.3 / 3)
    designated = torch.tensor([[[True, True, False]]])
    assert float(anchor_error(generated, target, anchor_mask=designated)[0]) == pytest.approx(0.15)


def test_objects_zero_on_ground_truth_and_nan_without_objects():
    clip = make_clip(num_frames=8, objects=2)
    poses = torch.from_numpy(clip.object_poses)[None]
    anchors = torch.from_numpy(clip.object_anchors)[None]
    assert float(object_position_error(poses, poses)[0]) == 0.0
    assert float(anchor_error(anchors, anchors)[0]) == 0.0
    none = object_position_error(_poses(objects=1), _poses(objects=1), torch.tensor([[False]]))
    assert math.isnan(float(none[0]))


def test_penetration_s56_hand_computed():
    scene = torch.tensor([[[0.10, -0.02], [-0.03, 0.00]]])  # (1, N=2, P_s=2)
    body = torch.tensor([[[-0.01], [0.50]]])  # (1, N=2, P_b=1)
    # Z = the 4 surface samples over time; body samples are among them, counted once
    expected = (0.02 ** 2 + 0.03 ** 2 + 0.01 ** 2) / 4
    assert float(penetration(scene, body)[0]) == pytest.approx(expected)
    masked = penetration(scene, body, scene_mask=torch.tensor([[[True, False], [True, True]]]))
    assert float(masked[0]) == pytest.approx((0.03 ** 2 + 0.01 ** 2) / 3)
    no_body = penetration(scene, body, body_mask=torch.zeros(1, 2, 1, dtype=torch.bool))
    assert float(no_body[0]) == pytest.approx((0.02 ** 2 + 0.03 ** 2) / 4)
    single_human = penetration(scene, torch.zeros(1, 2, 0))
    assert float(single_human[0]) == pytest.approx((0.02 ** 2 + 0.03 ** 2) / 4)


def test_penetration_with_ground_plane_on_lowered_clip():
    clip = make_clip(num_frames=6, humans=2)
    joints = torch.from_numpy(clip.positions).double()  # (H, N, 22, 3)
    lowered = joints - torch.tensor([0.0, 0.1, 0.0], dtype=torch.float64)
    samples = lowered.permute(1, 0, 2, 3).reshape(1, 6, -1, 3)  # (1, N, H*22, 3)
    sdf = ground_sdf(samples)
    depth = np.clip(-samples[..., 1].numpy(), 0.0, None)
    expected = float((depth ** 2).mean())
    assert expected > 0.0
    assert float(penetration(sdf, torch.zeros(1, 6, 0))[0]) == pytest.approx(expected)


def test_penetration_from_motion_equals_sdf_value_form():
    clip = make_clip(num_frames=5, humans=2, seed=4)
    first = torch.from_numpy(clip.positions[0]).double() - torch.tensor([0.0, 0.05, 0.0], dtype=torch.float64)
    second = first + torch.tensor([0.05, 0.0, 0.0], dtype=torch.float64)  # overlapping bodies
    positions = torch.stack([first, second])[None]  # (1, 2, N, 22, 3)
    samples_per_bone = 2
    samples = capsule_axis_samples(positions, samples_per_bone)  # (1, 2, N, M, 3)
    radii = capsule_sample_radii(samples_per_bone, positions)[:, :, None]  # (1, 2, 1, M), per body
    scene = (ground_sdf(samples) - radii).transpose(1, 2).flatten(2)  # (1, N, 2M)
    body = torch.cat([capsule_body_sdf(samples[:, 0], positions[:, 1]) - radii[:, 0],
                      capsule_body_sdf(samples[:, 1], positions[:, 0]) - radii[:, 1]], dim=2)  # (1, N, 2M)
    from_values = penetration(scene, body)
    from_motion = penetration_from_motion(positions, capsule_samples=samples_per_bone)
    assert float(from_values[0]) > 0.0
    torch.testing.assert_close(from_motion, from_values)


def _box_grid(half: float = 0.2, points: int = 5) -> SDFGrid:
    """Analytic SDF grid of a cube of half-extent ``half`` centred at its origin."""
    axis = torch.linspace(-half, half, points, dtype=torch.float64)
    zz, yy, xx = torch.meshgrid(axis, axis, axis, indexing="ij")
    q = torch.stack([xx, yy, zz], -1).abs() - half
    values = q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)  # (D, H, W)
    return SDFGrid(values[None, None], torch.full((1, 1, 3), -half, dtype=torch.float64),
                   torch.full((1, 1), 2 * half / (points - 1), dtype=torch.float64))


def test_penetration_from_motion_with_an_object_sunk_into_the_floor():
    clip = make_clip(num_frames=2, humans=2)
    positions = torch.from_numpy(clip.positions).double()[None] + torch.tensor([0.0, 2.0, 0.0])
    positions[:, 1] += torch.tensor([3.0, 0.0, 0.0])  # bodies apart, 2 m up: no human term
    poses = torch.zeros(1, 1, 2, 7, dtype=torch.float64)
    poses[..., 0], poses[..., 1], poses[..., 3] = -5.0, 0.1, 1.0  # bottom face at y = -0.1
    corners = torch.tensor([[x, y, z] for x in (-0.2, 0.2) for y in (-0.2, 0.2) for z in (-0.2, 0.2)],
                           dtype=torch.float64)[None, None]  # (1, 1, 8, 3)
    value = penetration_from_motion(positions, poses, corners, _box_grid(), capsule_samples=1)
    humans, objects = 2 * 2 * 21, 2 * 8  # samples over time: H N M and O N P
    # the floor people stand on: TOE_JOINT_HEIGHT below the rest-size bodies' toe joints
    depth = 0.1 - TOE_JOINT_HEIGHT
    assert float(value[0]) == pytest.approx(2 * 4 * depth ** 2 / (humans + objects))
    assert float(penetration_from_motion(positions, capsule_samples=1)[0]) == 0.0


def test_batched_equals_loop():
    gen = torch.Generator().manual_seed(1)
    poses, target = (torch.randn(3, 2, 5, 7, generator=gen, dtype=torch.float64) for _ in range(2))
    anchors, target_anchors = (torch.randn(3, 2, 5, 4, 3, generator=gen, dtype=torch.float64) for _ in range(2))
    scene, body = torch.randn(3, 5, 7, generator=gen), torch.randn(3, 5, 4, generator=gen)
    batched = (object_position_error(poses, target), anchor_error(anchors, target_anchors), penetration(scene, body))
    for b in range(3):
        s = slice(b, b + 1)
        looped = (object_position_error(poses[s], target[s]), anchor_error(anchors[s], target_anchors[s]),
                  penetration(scene[s], body[s]))
        for whole, part in zip(batched, looped):
            torch.testing.assert_close(whole[s], part)


def test_bad_inputs():
    with pytest.raises(ValueError, match="poses must have shape"):
        object_position_error(torch.zeros(1, 1, 3, 6), torch.zeros(1, 1, 3, 6))
    with pytest.raises(ValueError, match="with K = 3"):
        anchor_error(torch.zeros(1, 1, 2, 3, 3), torch.zeros(1, 1, 2, 4, 3))
    with pytest.raises(ValueError, match="shape of its SDF values"):
        penetration(torch.zeros(1, 2, 3), torch.zeros(1, 2, 1), scene_mask=torch.ones(1, 2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="with N = 2"):
        penetration(torch.zeros(1, 2, 3), torch.zeros(1, 3, 1))
