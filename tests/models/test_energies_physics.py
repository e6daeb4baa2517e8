"""Physics energies, Eqs. (S31)–(S33)."""

import pytest
import torch

from factories import make_energy_batch
from sketch2colab.models.energies import (
    FOOT_CONTACT_JOINTS, foot_skating_energy, ground_energy, smoothness_energy,
)


def _standing(num_frames=5, height=0.0):
    """(1, 1, N, 22, 3): every joint at (0, height, 0)."""
    pos = torch.zeros(1, 1, num_frames, 22, 3, dtype=torch.float64)
    pos[..., 1] = height
    return pos


def test_foot_joints_are_ankles_and_feet():
    assert FOOT_CONTACT_JOINTS == (7, 8, 10, 11)


def test_foot_sliding_at_a_known_speed():
    fps, speed, s_3d = 30.0, 0.6, 0.5  # 0.6 m/s -> 0.02 m/frame -> 0.04 s_3D/frame
    pos = _standing(6)
    pos[..., 0] = speed / fps * torch.arange(6, dtype=torch.float64)[:, None]
    e = foot_skating_energy(pos, torch.tensor([s_3d], dtype=torch.float64))
    assert e.item() == pytest.approx((speed / fps / s_3d) ** 2)


def test_no_penalty_above_the_stance_height_or_when_lifting():
    s_3d = torch.tensor([0.5], dtype=torch.float64)
    high = _standing(6, height=0.015 * 0.5 + 1e-3)  # just above ε_z · s_3D
    high[..., 0] = 0.02 * torch.arange(6, dtype=torch.float64)[:, None]
    assert foot_skating_energy(high, s_3d).item() == 0.0
    lifting = _standing(6)
    lifting[..., 0] = 0.02 * torch.arange(6, dtype=torch.float64)[:, None]
    lifting[..., 1] = 0.0 + 0.03 * torch.arange(6, dtype=torch.float64)[:, None]  # 0.06 s_3D/frame
    assert foot_skating_energy(lifting, s_3d).item() == 0.0
    # half the feet in stance: the heels (ankles) lifted, the toes (feet) sliding on the floor
    half = _standing(6)
    half[..., 0] = 0.02 * torch.arange(6, dtype=torch.float64)[:, None]
    half[..., [7, 8], 1] = 0.2
    assert foot_skating_energy(half, s_3d).item() == pytest.approx(0.5 * (0.02 / 0.5) ** 2)


def test_ground_energy_hand_computed():
    s_3d = torch.tensor([0.5], dtype=torch.float64)
    pos = _standing(2, height=0.1)
    pos[0, 0, 1, 10, 1] = -0.05  # one toe 5 cm under the floor at frame 1
    anchors = torch.full((1, 1, 2, 3, 3), 0.2, dtype=torch.float64)
    anchors[0, 0, :, 0, 1] = -0.1  # anchor 0 below ground at both frames
    anchors[0, 0, :, 1, 1] = -1.0  # anchor 1 far below, but not a support anchor
    support = torch.tensor([[[True, False, True]]])
    e = ground_energy(pos, s_3d, anchors, support)
    z = 2 * 4 + 2 * 2  # (4 feet + 2 support anchors) × 2 frames
    assert e.item() == pytest.approx(((0.05 / 0.5) ** 2 + 2 * (0.1 / 0.5) ** 2) / z)
    assert ground_energy(pos, s_3d).item() == pytest.approx((0.05 / 0.5) ** 2 / 8)


def test_smoothness_zero_for_constant_velocity_and_hand_computed_for_acceleration():
    s_3d = torch.tensor([0.5], dtype=torch.float64)
    n = torch.arange(5, dtype=torch.float64)[:, None]
    pos = _standing(5)
    pos[..., 0] = 0.1 * n
    assert smoothness_energy(pos, s_3d).item() == pytest.approx(0.0, abs=1e-24)
    pos[..., 0] = 0.05 * n**2  # Δ² = 0.1 m per frame² on every joint
    rot = torch.zeros(1, 1, 5, 22, 6, dtype=torch.float64)
    rot[..., 0] = 0.5 * n**2  # Δ² = 1 on one 6D channel
    assert smoothness_energy(pos, s_3d, rot).item() == pytest.approx((0.1 / 0.5) ** 2 + 1.0)


def test_zero_on_ground_truth_where_expected_and_batched_equals_looped():
    b = make_energy_batch(clips=3, num_frames=8)
    pos = b["positions"].clone()
    pos[..., 1] += 0.2  # lifted off the floor: no stance, nothing below ground
    assert torch.equal(foot_skating_energy(pos, b["s_3d"]), torch.zeros(3, dtype=torch.float64))
    assert torch.equal(ground_energy(pos, b["s_3d"]), torch.zeros(3, dtype=torch.float64))
    raw = b["positions"]
    sliding = raw.clone()
    sliding[..., 1] = 0.0
    for fn in (foot_skating_energy, ground_energy, smoothness_energy):
        full = fn(sliding - 0.01, b["s_3d"])
        for c in range(3):
            one = fn(sliding[c:c + 1] - 0.01, b["s_3d"][c:c + 1])
            assert one.item() == pytest.approx(full[c].item())


def test_gradcheck():
    b = make_energy_batch(clips=1, num_frames=5, humans=1)
    pos = b["positions"].clone()
    pos[..., 1] -= pos[..., 1].amin() + 0.001  # feet slightly below the floor: E_gnd
    frames = torch.arange(5, dtype=torch.float64)[:, None]
    pos[0, 0, :, list(FOOT_CONTACT_JOINTS), 1] = -0.001 + 0.0004 * frames  # stance: low, slow in y
    pos = pos.requires_grad_()
    rot = b["rotations_6d"].clone().requires_grad_()
    assert foot_skating_energy(pos, b["s_3d"]).item() > 0  # some stance, so gradients exist
    assert torch.autograd.gradcheck(lambda p: foot_skating_energy(p, b["s_3d"]), (pos,))
    anchors = b["anchors"].clone()
    anchors[..., 1] -= anchors[..., 1].amin() + 0.02  # the lowest anchors 2 cm under the floor
    anchors = anchors.requires_grad_()
    support = torch.ones(anchors.shape[0], anchors.shape[1], anchors.shape[3], dtype=torch.bool)
    assert torch.autograd.gradcheck(lambda p, a: ground_energy(p, b["s_3d"], a, support),
                                    (pos, anchors))
    assert torch.autograd.gradcheck(lambda p, r: smoothness_energy(p, b["s_3d"], r), (pos, rot))
