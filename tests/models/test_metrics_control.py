"""Key-3D/2D, Traj-3D/2D and OmniControl failure rates (Supp. S4.5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from factories import make_clip
from sketch2colab.datasets.skeleton import NUM_JOINTS, PELVIS, REST_POSE, WRISTS
from sketch2colab.models.metrics import (
    failure_rates, gather_keyframes, keypose_error_2d, keypose_error_3d, masked_mean, mean_over_clips,
    project_joints, summarize, trajectory_error_2d, trajectory_error_3d,
)

LEFT_WRIST = WRISTS[0]


def _flat_pose() -> torch.Tensor:
    """Rest pose with every joint at z = 0, so all joints share one camera depth."""
    pose = torch.tensor(REST_POSE)
    pose[:, 2] = 0.0
    return pose


def _motion(num_frames: int = 4) -> torch.Tensor:
    """(1, 1, N, 22, 3) the flat rest pose standing still."""
    return _flat_pose().expand(1, 1, num_frames, NUM_JOINTS, 3).clone()


def _perspective_camera(focal: float = 500.0, depth: float = 5.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(1, 3, 3) K and (1, 4, 4) extrinsics: camera looking along +z at the origin from z = -depth."""
    k_mat = torch.tensor([[focal, 0.0, 256.0], [0.0, focal, 256.0], [0.0, 0.0, 1.0]])[None]
    extrinsics = torch.eye(4)[None].clone()
    extrinsics[0, 2, 3] = depth
    return k_mat.double(), extrinsics.double()


def test_key3d_is_pelvis_aligned_and_hand_computed():
    target = _motion()
    generated = target + torch.tensor([1.0, 0.0, 0.0])  # the whole body shifted 1 m
    generated[0, 0, 1, LEFT_WRIST, 0] += 0.22  # one joint 22 cm off at keyframe frame 1
    keyposes = gather_keyframes(target, torch.tensor([[1, 0]]))  # (1, 2, 1, 22, 3)
    keyframes = torch.tensor([[1, -7]])  # second row is padding with a junk index
    mask = torch.tensor([[True, False]])
    aligned = keypose_error_3d(generated, keyposes, keyframes, mask)
    assert aligned.shape == (1,)
    assert float(aligned[0]) == pytest.approx(0.22 / NUM_JOINTS)
    unaligned = keypose_error_3d(generated, keyposes, keyframes, mask, align_pelvis=False)
    expected = (21 * 1.0 + 1.22) / NUM_JOINTS
    assert float(unaligned[0]) == pytest.approx(expected)


def test_key3d_joint_mask_and_empty_clip_is_nan():
    target = _motion()
    generated = target.clone()
    generated[0, 0, 2, LEFT_WRIST, 1] += 0.3
    keyposes = gather_keyframes(target, torch.tensor([[2]]))
    visible = torch.zeros(1, 1, 1, NUM_JOINTS, dtype=torch.bool)
    visible[..., [PELVIS, LEFT_WRIST]] = True
    value = keypose_error_3d(generated, keyposes, torch.tensor([[2]]), torch.tensor([[True]]), visible)
    assert float(value[0]) == pytest.approx(0.15)
    empty = keypose_error_3d(generated, keyposes, torch.tensor([[2]]), torch.tensor([[False]]))
    assert math.isnan(float(empty[0]))


def test_key2d_perspective_pixels_and_normalised():
    k_mat, extrinsics = _perspective_camera()
    target = _motion()
    generated = target.clone()
    generated[0, 0, 3, LEFT_WRIST, 0] += 0.22  # 500 px * 0.22 m / 5 m = 22 px
    pose = _flat_pose().double()
    target_2d = (500.0 * pose[:, :2] / 5.0 + 256.0)[None, None, None]  # (1, 1, 1, 22, 2) by hand
    result = keypose_error_2d(generated, target_2d, torch.tensor([[3]]), torch.tensor([[True]]),
                              k_mat, extrinsics, s_2d=torch.tensor([50.0]))
    assert float(result.pixels[0]) == pytest.approx(22.0 / NUM_JOINTS)
    assert float(result.normalized[0]) == pytest.approx(22.0 / NUM_JOINTS / 50.0)


def test_key2d_orthographic_projection_is_selected():
    k_mat = torch.tensor([[[100.0, 0.0, 256.0], [0.0, 100.0, 256.0], [0.0, 0.0, 1.0]]])
    extrinsics = torch.eye(4)[None]
    generated = _motion()
    generated[0, 0, 0, LEFT_WRIST, 0] += 0.11  # 11 px at 100 px/m
    target_2d = (100.0 * _flat_pose()[:, :2] + 256.0)[None, None, None]
    result = keypose_error_2d(generated, target_2d, torch.tensor([[0]]), torch.tensor([[True]]),
                              k_mat, extrinsics, s_2d=10.0, projection="orthographic")
    assert float(result.pixels[0]) == pytest.approx(11.0 / NUM_JOINTS)
    assert float(result.normalized[0]) == pytest.approx(1.1 / NUM_JOINTS)


def _errors_clip(offsets: list[float], num_frames: int = 5) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A clip whose controlled left wrist is off by ``offsets[n]`` metres at frame n."""
    target = _motion(num_frames)
    generated = target.clone()
    mask = torch.zeros(1, 1, num_frames, NUM_JOINTS, dtype=torch.bool)
    for frame, offset in enumerate(offsets):
        generated[0, 0, frame, LEFT_WRIST, 2] += offset
        mask[0, 0, frame, LEFT_WRIST] = True
    generated[0, 0, :, PELVIS, 1] += 3.0  # uncontrolled joint far off: must not count
    return generated, target, mask


def test_traj3d_and_failure_rates_on_constructed_errors():
    clips = [_errors_clip([0.1, 0.3, 0.6]), _errors_clip([0.1, 0.1, 0.1]), _errors_clip([])]
    generated, target, mask = (torch.cat(parts) for parts in zip(*clips))
    traj = trajectory_error_3d(generated, target, mask)
    assert traj[:2].tolist() == pytest.approx([1.0 / 3.0, 0.1])
    assert math.isnan(float(traj[2]))
    rates = failure_rates(generated, target, mask)
    assert sorted(rates) == ["kps_fail_20cm", "kps_fail_50cm", "traj_fail_20cm", "traj_fail_50cm"]
    assert rates["traj_fail_20cm"][:2].tolist() == [1.0, 0.0]
    assert rates["traj_fail_50cm"][:2].tolist() == [1.0, 0.0]
    assert rates["kps_fail_20cm"][:2].tolist() == pytest.approx([2.0 / 3.0, 0.0])
    assert rates["kps_fail_50cm"][:2].tolist() == pytest.approx([1.0 / 3.0, 0.0])
    assert all(math.isnan(float(v[2])) for v in rates.values())
    mean, count = mean_over_clips(rates["traj_fail_20cm"])
    assert (mean, count) == (0.5, 2)
    assert summarize({"traj3d": traj})["traj3d"] == pytest.approx((1.0 / 3.0 + 0.1) / 2)


def test_masked_mean_ignores_masked_out_non_finite_entries():
    values = torch.tensor([[1.0, float("inf"), 3.0], [5.0, 6.0, 7.0]])
    mask = torch.tensor([[True, False, True], [False, False, False]])
    result = masked_mean(values, mask)
    assert float(result[0]) == 2.0 and math.isnan(float(result[1]))


def test_traj2d_hand_computed():
    k_mat, extrinsics = _perspective_camera()
    generated, target, mask = _errors_clip([0.0, 0.0])
    generated[0, 0, 0, LEFT_WRIST, 0] += 0.05  # 5 px at f = 500, depth 5
    generated[0, 0, 1, LEFT_WRIST, 1] += 0.15  # 15 px
    target_2d = project_joints(target, k_mat, extrinsics)
    result = trajectory_error_2d(generated, target_2d, mask, k_mat, extrinsics, s_2d=20.0)
    assert float(result.pixels[0]) == pytest.approx(10.0)
    assert float(result.normalized[0]) == pytest.approx(0.5)


def test_zero_on_ground_truth_clip():
    clip = make_clip(num_frames=12, humans=2)
    pos = torch.from_numpy(clip.positions)[None].double()
    frames = torch.tensor([[0, 5, 11]])
    keyposes = gather_keyframes(pos, frames)
    assert float(keypose_error_3d(pos, keyposes, frames, torch.ones(1, 3, dtype=torch.bool))[0]) == 0.0
    mask = torch.ones(pos.shape[:-1], dtype=torch.bool)
    assert float(trajectory_error_3d(pos, pos, mask)[0]) == 0.0


def _random_batch(batch: int, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    pos = torch.randn(batch, 2, 10, NUM_JOINTS, 3, generator=gen, dtype=torch.float64)
    pos[..., 2] += 6.0  # in front of the camera
    target = pos + 0.3 * torch.randn(pos.shape, generator=gen, dtype=torch.float64)
    mask = torch.rand(pos.shape[:-1], generator=gen) < 0.3
    frames = torch.randint(0, 10, (batch, 3), generator=gen)
    kf_mask = torch.rand(batch, 3, generator=gen) < 0.7
    kf_mask[:, 0] = True
    k_mat = torch.tensor([[400.0, 0, 256], [0, 400.0, 256], [0, 0, 1]]).expand(batch, 3, 3).double()
    extrinsics = torch.eye(4).expand(batch, 4, 4).clone().double()
    extrinsics[:, 0, 3] = torch.randn(batch, generator=gen).double()
    s_2d = 100.0 + 50.0 * torch.rand(batch, generator=gen).double()
    return pos, target, mask, frames, kf_mask, k_mat, extrinsics, s_2d


def test_batched_equals_per_clip_loop():
    pos, target, mask, frames, kf_mask, k_mat, extrinsics, s_2d = _random_batch(4)
    keyposes = gather_keyframes(target, frames)
    keyposes_2d = project_joints(keyposes, k_mat, extrinsics)
    target_2d = project_joints(target, k_mat, extrinsics)
    batched = {
        "key3d": keypose_error_3d(pos, keyposes, frames, kf_mask),
        "key2d": keypose_error_2d(pos, keyposes_2d, frames, kf_mask, k_mat, extrinsics, s_2d).normalized,
        "traj3d": trajectory_error_3d(pos, target, mask),
        "traj2d": trajectory_error_2d(pos, target_2d, mask, k_mat, extrinsics, s_2d).pixels,
        **failure_rates(pos, target, mask),
    }
    for b in range(4):
        s = slice(b, b + 1)
        looped = {
            "key3d": keypose_error_3d(pos[s], keyposes[s], frames[s], kf_mask[s]),
            "key2d": keypose_error_2d(pos[s], keyposes_2d[s], frames[s], kf_mask[s], k_mat[s],
                                      extrinsics[s], s_2d[s]).normalized,
            "traj3d": trajectory_error_3d(pos[s], target[s], mask[s]),
            "traj2d": trajectory_error_2d(pos[s], target_2d[s], mask[s], k_mat[s], extrinsics[s],
                                          s_2d[s]).pixels,
            **failure_rates(pos[s], target[s], mask[s]),
        }
        for name, values in batched.items():
            torch.testing.assert_close(values[b:b + 1], looped[name], msg=name)
    assert all(bool(torch.isfinite(v).all()) for v in batched.values())


def test_numpy_inputs_are_accepted():
    pos, target, mask, *_ = _random_batch(2)
    from_numpy = trajectory_error_3d(pos.numpy(), target.numpy(), mask.numpy())
    torch.testing.assert_close(from_numpy, trajectory_error_3d(pos, target, mask))


def test_bad_inputs_raise_one_line_errors():
    pos, target, mask, frames, kf_mask, k_mat, extrinsics, s_2d = _random_batch(2)
    with pytest.raises(ValueError, match=r"positions must have shape"):
        trajectory_error_3d(pos[..., :21, :], target, mask)
    with pytest.raises(ValueError, match=r"with B = 2"):
        trajectory_error_3d(pos, target[:1], mask)
    with pytest.raises(ValueError, match="bool mask"):
        trajectory_error_3d(pos, target, mask.double())
    bad = pos.clone()
    bad[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        trajectory_error_3d(bad, target, mask)
    with pytest.raises(ValueError, match="s_2d must be finite and > 0"):
        trajectory_error_2d(pos, project_joints(target, k_mat, extrinsics), mask, k_mat, extrinsics,
                            torch.tensor([1.0, 0.0]))
    with pytest.raises(ValueError, match="integers"):
        keypose_error_3d(pos, gather_keyframes(target, frames), frames.double(), kf_mask)
    with pytest.raises(ValueError, match="projection must be one of"):
        project_joints(pos, k_mat, extrinsics, projection="fisheye")
    with pytest.raises(ValueError, match="failure thresholds"):
        failure_rates(pos, target, mask, thresholds=(0.0,))


def test_project_joints_matches_camera_formula():
    k_mat, extrinsics = _perspective_camera(focal=300.0, depth=4.0)
    points = torch.tensor([[[0.4, -0.2, 1.0]]], dtype=torch.float64)  # (1, 1, 3)
    pixels = project_joints(points, k_mat, extrinsics)
    np.testing.assert_allclose(pixels.numpy(), [[[256 + 300 * 0.4 / 5, 256 - 300 * 0.2 / 5]]])
