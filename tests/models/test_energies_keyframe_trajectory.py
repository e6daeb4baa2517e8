"""Keyframe and trajectory energies, Eqs. (S22)–(S25)."""

import math

import pytest
import torch

from factories import make_energy_batch
from sketch2colab.models.energies import (
    EnergyConfig, gather_trajectory_joints, keyframe_energy_2d, keyframe_energy_3d,
    keyframe_frame_index, trajectory_energy_2d, trajectory_energy_3d,
)


def _key2d(b, positions=None, keyposes=None, weights=None):
    weights = torch.ones_like(b["keyposes_2d"][..., 0]) if weights is None else weights
    return keyframe_energy_2d(
        b["positions"] if positions is None else positions,
        b["keyposes_2d"] if keyposes is None else keyposes, b["locations"], b["keyframe_mask"],
        b["joint_mask"], weights, b["s_2d"], b["intrinsics"], b["world_to_camera"])


def _key3d(b, positions=None):
    return keyframe_energy_3d(b["positions"] if positions is None else positions,
                              b["keyposes_3d"], b["locations"], b["keyframe_mask"],
                              b["joint_mask"], b["s_3d"])


def _tr2d(b, positions=None, cfg=EnergyConfig()):
    weights = torch.ones(*b["segment_mask"].shape[:-1], b["positions"].shape[2],
                         dtype=b["s_2d"].dtype)
    return trajectory_energy_2d(
        b["positions"] if positions is None else positions, b["joints"], b["polylines"],
        b["segment_mask"], b["intervals"], b["trajectory_mask"], weights, b["s_2d"],
        b["intrinsics"], b["world_to_camera"], cfg)


def _tr3d(b, positions=None, cfg=EnergyConfig()):
    return trajectory_energy_3d(
        b["positions"] if positions is None else positions, b["joints"], b["lifted_paths"],
        b["segment_mask"], b["intervals"], b["trajectory_mask"], b["s_3d"], cfg)


def test_keyframe_energies_are_zero_on_ground_truth():
    b = make_energy_batch()
    assert torch.allclose(_key2d(b), torch.zeros(2, dtype=torch.float64), atol=1e-20)
    assert torch.allclose(_key3d(b), torch.zeros(2, dtype=torch.float64), atol=1e-20)


def test_keyframe_energy_2d_hand_computed():
    b = make_energy_batch(clips=1)
    keyposes = b["keyposes_2d"].clone()
    keyposes[0, 1, 0, 20] += torch.tensor([30.0, 40.0], dtype=torch.float64)  # 50 px, s_2D 300
    weights = torch.ones_like(keyposes[..., 0])
    weights[0, 1, 0, 20] = 0.5
    mask = b["joint_mask"].clone()
    mask[0, 0, 1] = False  # human 1 not drawn in keyframe 0: 22 fewer active elements
    b["joint_mask"] = mask
    z = 2 * 2 * 22 - 22  # two real keyframes (the third is padding) x 2 humans x 22 joints
    expected = 0.5 * (50.0 / 300.0) ** 2 / z
    assert _key2d(b, keyposes=keyposes, weights=weights).item() == pytest.approx(expected)
    keyposes[0, 2] += 1000.0  # the padded keyframe does not count
    assert _key2d(b, keyposes=keyposes, weights=weights).item() == pytest.approx(expected)


def test_keyframe_energy_3d_hand_computed():
    b = make_energy_batch(clips=1)
    moved = b["keyposes_3d"].clone()
    moved[0, 0, 1, 7, 1] += 0.1  # 10 cm at one joint of keyframe 0
    b["keyposes_3d"] = moved
    expected = (0.1 / b["s_3d"].item()) ** 2 / (2 * 2 * 22)
    assert _key3d(b).item() == pytest.approx(expected)


def test_trajectory_energies_vanish_on_ground_truth_as_tau_goes_to_zero():
    b = make_energy_batch()
    sharp = EnergyConfig(tau_seg=1e-6)
    assert _tr2d(b, cfg=sharp).abs().max().item() < 1e-9
    assert _tr3d(b, cfg=sharp).abs().max().item() < 1e-9
    # with τ_seg = 0.02 the log-sum-exp soft-min is below 0 on the path, so E_tr > 0 (S21)
    assert (_tr3d(b) > 0).all()


def test_trajectory_energy_3d_hand_computed_and_interval_masking():
    b = make_energy_batch(clips=1, num_frames=16, humans=1)
    b["segment_mask"][:] = False
    b["segment_mask"][..., 0] = True  # each trajectory is its first segment only
    b["trajectory_mask"][0, 0, 1:] = False  # keep the pelvis trajectory
    b["intervals"] = torch.tensor([[[[0.0, 0.0], [0.0, 15.0], [0.0, 15.0]]]], dtype=torch.float64)
    path = b["lifted_paths"][0, 0, 0]
    seg = path[1] - path[0]
    normal = torch.linalg.cross(seg, torch.tensor([0.0, 1.0, 0.3], dtype=torch.float64))
    offset = 0.02 * normal / normal.norm()
    positions = b["positions"].clone()
    positions[0, 0, 0, 0] = (path[0] + path[1]) / 2 + offset  # 2 cm off the segment's middle
    expected = (0.02 / seg.norm().item()) ** 2  # d_s = (0.02/s)/(|seg|/s); one active element
    printed = EnergyConfig(tau_seg=1e-8, min_arc_length_3d=1e-6)  # L as printed in (S20)
    assert _tr3d(b, positions, printed).item() == pytest.approx(expected)
    # the default floors L at 1 s_3D: this 3 cm path is shorter, so d_s = (0.02/s_3D) / 1
    s_3d = b["s_3d"].item()
    assert seg.norm().item() < s_3d
    floored = (0.02 / s_3d) ** 2
    assert _tr3d(b, positions, EnergyConfig(tau_seg=1e-8)).item() == pytest.approx(floored)


def test_batched_equals_per_clip_loop():
    b = make_energy_batch(clips=3, num_frames=12)
    positions = b["positions"] + 0.02 * torch.randn(b["positions"].shape, dtype=torch.float64,
                                                    generator=torch.Generator().manual_seed(0))
    fns = (_key2d, _key3d, _tr2d, _tr3d)
    batched = [fn(b, positions) for fn in fns]
    for c in range(3):
        single = {k: v[c:c + 1] for k, v in b.items()}
        for fn, full in zip(fns, batched):
            assert fn(single, positions[c:c + 1]).item() == pytest.approx(full[c].item())


def test_gather_trajectory_joints_shape_and_values():
    b = make_energy_batch(clips=1)
    paths = gather_trajectory_joints(b["positions"], b["joints"])
    assert paths.shape == (1, 2, 3, 16, 3)
    assert torch.equal(paths[0, 1, 2], b["positions"][0, 1, :, 21])


@pytest.mark.parametrize("energy", [_key2d, _key3d, _tr2d, _tr3d])
def test_gradcheck(energy):
    b = make_energy_batch(clips=1, num_frames=6, humans=1, keyframes=2)
    gen = torch.Generator().manual_seed(2)
    start = (b["positions"] + 0.03 * torch.randn(b["positions"].shape, generator=gen,
                                                 dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: energy(b, p), (start,))


def test_keyframe_energy_2d_uses_the_projected_decoded_joint():
    # S22 read as ‖(Π_cam(p_ν(k)) − K_2D[k]) / s_2D‖²: moving the *decoded* joint by 10 cm along
    # world x at depth 6 − z moves its projection by 500 · 0.1 / (6 − z) px.
    b = make_energy_batch(clips=1)
    frame = keyframe_frame_index(b["locations"], b["positions"].shape[2])[0, 1].item()
    positions = b["positions"].clone()
    depth = 6.0 - positions[0, 0, frame, 20, 2].item()
    positions[0, 0, frame, 20, 0] += 0.1
    z = 2 * 2 * 22  # two real keyframes x 2 humans x 22 joints, all weights 1
    expected = (500.0 * 0.1 / depth / 300.0) ** 2 / z
    assert _key2d(b, positions=positions).item() == pytest.approx(expected)
    b["keyposes_3d"] = b["keyposes_3d"] + 1.0  # the lifted proxies do not enter E_key^2D
    assert _key2d(b, positions=positions).item() == pytest.approx(expected)


def _single_trajectory_batch(vertices, valid_segments, interval):
    """One human, only the pelvis trajectory real, drawn as ``vertices`` (pixels)."""
    b = make_energy_batch(clips=1, num_frames=16, humans=1)
    polylines = torch.zeros_like(b["polylines"])
    polylines[0, 0, 0, :len(vertices)] = torch.tensor(vertices, dtype=torch.float64)
    b["polylines"] = polylines
    b["segment_mask"][:] = False
    b["segment_mask"][0, 0, 0, :valid_segments] = True
    b["trajectory_mask"][0, 0, 1:] = False
    b["intervals"] = torch.tensor([[[interval, [0.0, 15.0], [0.0, 15.0]]]], dtype=torch.float64)
    return b


def _tr2d_weighted(b, positions, weight, cfg=EnergyConfig()):
    weights = torch.full((1, 1, 3, 16), weight, dtype=torch.float64)
    return trajectory_energy_2d(positions, b["joints"], b["polylines"], b["segment_mask"],
                                b["intervals"], b["trajectory_mask"], weights, b["s_2d"],
                                b["intrinsics"], b["world_to_camera"], cfg)


def test_trajectory_energy_2d_hand_computed():
    # factory camera: f = 500 px, c = 256, at (0, 1, 6) looking along −Z, so (x, y, z) projects
    # to (256 + 500 x / (6 − z), 256 + 500 (1 − y) / (6 − z)).
    # The pelvis at frame 3 projects to (276, 316) px: 30 px below the 200 px segment
    # (176, 286)-(376, 286); s_2D = 300 -> d = (30/300) / (200/300) = 0.15 (S20); one valid
    # segment, so the log-sum-exp of (S21) is exact even at τ_seg = 0.02
    b = _single_trajectory_batch([[176.0, 286.0], [376.0, 286.0]], 1, [3.0, 3.0])
    positions = b["positions"].clone()
    positions[0, 0, 3, 0] = torch.tensor([0.2, 0.4, 1.0], dtype=torch.float64)
    assert _tr2d_weighted(b, positions, 0.5).item() == pytest.approx(0.5 * 0.15**2)
    # frame 4 joins the interval with the pelvis on the segment: Z = 2, its term is 0
    b["intervals"][0, 0, 0] = torch.tensor([3.0, 4.0], dtype=torch.float64)
    positions[0, 0, 4, 0] = torch.tensor([0.2, 0.7, 1.0], dtype=torch.float64)  # (276, 286) px
    assert _tr2d_weighted(b, positions, 0.5).item() == pytest.approx(0.5 * 0.15**2 / 2)


def test_trajectory_energy_2d_two_segment_soft_min_hand_computed():
    # add the segment (376, 286)-(376, 486): L = 400 px. The pelvis projects to (346, 316) px,
    # 30 px from both segments (d_s = 30/400 each), so the soft minimum over log d_s is
    # (2 d^(−1/τ))^(−τ) = d · 2^(−τ)
    b = _single_trajectory_batch([[176.0, 286.0], [376.0, 286.0], [376.0, 486.0]], 2, [3.0, 3.0])
    positions = b["positions"].clone()
    positions[0, 0, 3, 0] = torch.tensor([0.9, 0.4, 1.0], dtype=torch.float64)
    dist = (30.0 / 400.0) * 2.0 ** -0.02
    assert _tr2d_weighted(b, positions, 1.0).item() == pytest.approx(dist**2)
    # 30 px and 100 px away: (d1^(−50) + d2^(−50))^(−0.02), hand-computed in log form
    positions[0, 0, 3, 0] = torch.tensor([0.2, 0.4, 1.0], dtype=torch.float64)
    d1, d2 = 30.0 / 400.0, 100.0 / 400.0
    dist = math.exp(-0.02 * math.log(d1 ** -50 + d2 ** -50))
    assert _tr2d_weighted(b, positions, 1.0).item() == pytest.approx(dist**2)
