"""datasets/rotations.py: conversions round-trip, the 6D convention, FK."""

import numpy as np
import pytest
import torch

from sketch2colab.datasets import rotations as rot
from sketch2colab.datasets.skeleton import NUM_JOINTS, PARENTS, REST_OFFSETS, REST_POSE


def random_axis_angles(shape, seed=0, max_angle=3.0):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(*shape, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(*shape, 1))


def test_rodrigues_hand_computed():
    # 90 degrees about +Z maps +X to +Y.
    r = rot.A2R(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(r @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(rot.A2Q(np.array([0.0, 0.0, np.pi / 2])),
                               [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-12)


def test_six_d_convention_is_first_two_columns_row_major():
    r = rot.A2R(random_axis_angles((1,), seed=3))[0]
    six = rot.R2six(r)
    np.testing.assert_allclose(six, [r[0, 0], r[0, 1], r[1, 0], r[1, 1], r[2, 0], r[2, 1]])
    np.testing.assert_allclose(six, r[:, :2].reshape(6))


@pytest.mark.parametrize("shape", [(), (5,), (2, 3, 4)])
def test_round_trips_any_batch_shape(shape):
    a = random_axis_angles(shape or (1,), seed=1).reshape(*shape, 3)
    r = rot.A2R(a)
    assert r.shape == (*shape, 3, 3)
    np.testing.assert_allclose(rot.A2R(rot.R2A(r)), r, atol=1e-9)
    np.testing.assert_allclose(rot.six2R(rot.R2six(r)), r, atol=1e-12)
    np.testing.assert_allclose(rot.Q2R(rot.R2Q(r)), r, atol=1e-12)
    np.testing.assert_allclose(rot.Q2R(rot.A2Q(a)), r, atol=1e-12)
    q = rot.R2Q(r)
    assert np.all(q[..., 0] >= 0) and np.allclose(np.linalg.norm(q, axis=-1), 1)


def test_angles_near_zero_and_pi():
    for angle in (0.0, 1e-9, np.pi - 1e-7, np.pi):
        a = np.array([0.0, angle, 0.0])
        np.testing.assert_allclose(rot.A2R(rot.R2A(rot.A2R(a))), rot.A2R(a), atol=1e-6)


def test_six2r_orthonormalises_noisy_input():
    r = rot.A2R(random_axis_angles((10,), seed=2))
    noisy = rot.R2six(r) + np.random.default_rng(0).normal(0, 1e-3, (10, 6))
    out = rot.six2R(noisy)
    np.testing.assert_allclose(out @ np.swapaxes(out, -1, -2), np.broadcast_to(np.eye(3), out.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


def test_torch_path_is_differentiable_and_float32_stays_float32():
    a = torch.tensor(random_axis_angles((4,)), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: rot.R2six(rot.A2R(x)), (a,))
    assert rot.A2R(np.zeros((2, 3), np.float32)).dtype == np.float32


def test_forward_kinematics_rest_pose_and_local_global_round_trip():
    eye = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3))
    glob, pos = rot.forward_kinematics(eye, REST_POSE[0], REST_OFFSETS)
    np.testing.assert_allclose(pos, REST_POSE, atol=1e-12)
    local = rot.A2R(random_axis_angles((7, NUM_JOINTS), seed=4, max_angle=1.0))
    glob, pos = rot.forward_kinematics(local, np.zeros((7, 3)), REST_OFFSETS)
    np.testing.assert_allclose(rot.global_to_local(glob), local, atol=1e-10)
    # Bone lengths are preserved by FK.
    for j, p in enumerate(PARENTS[1:], start=1):
        np.testing.assert_allclose(np.linalg.norm(pos[:, j] - pos[:, p], axis=-1),
                                   np.linalg.norm(REST_OFFSETS[j]), atol=1e-10)


def test_yaw_rotation_turns_plus_z_towards_plus_x():
    np.testing.assert_allclose(rot.yaw_rotation(np.pi / 2) @ np.array([0, 0, 1.0]), [1, 0, 0], atol=1e-12)


def test_qmul_matches_matrix_product():
    q1, q2 = rot.A2Q(random_axis_angles((5,), seed=5)), rot.A2Q(random_axis_angles((5,), seed=6))
    np.testing.assert_allclose(rot.Q2R(rot.Qmul(q1, q2)), rot.Q2R(q1) @ rot.Q2R(q2), atol=1e-12)
