"""Foot-skate ratio (Supp. S4.5, OmniControl's calculate_skating_ratio with the clip's fps)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import uniform_filter1d

from factories import make_clip
from sketch2colab.datasets.skeleton import FEET, NUM_JOINTS
from sketch2colab.models.metrics import foot_skate_energy, foot_skate_ratio, moving_average


def _sliding_feet(num_frames: int, step_m: float, height_m: float, humans: int = 1) -> torch.Tensor:
    """(1, H, T, 22, 3): every joint 1 m up except both feet at ``height_m``, sliding +x by ``step_m``/frame."""
    pos = torch.zeros(1, humans, num_frames, NUM_JOINTS, 3, dtype=torch.float64)
    pos[..., 1] = 1.0
    pos[:, :, :, list(FEET), 1] = height_m
    pos[:, :, :, list(FEET), 0] = step_m * torch.arange(num_frames, dtype=torch.float64)[:, None]
    return pos


def test_foot_sliding_at_known_speed_hand_computed():
    # 0.02 m/frame at 30 fps = 0.6 m/s > 0.5 on all 9 steps; the zero-padded 5-sample average is
    # 0.36, 0.48, 0.6 x5, 0.48, 0.36, so exactly the 5 middle steps skate.
    pos = _sliding_feet(10, 0.02, 0.02)
    assert float(foot_skate_ratio(pos, 30.0)[0]) == pytest.approx(5.0 / 9.0)
    assert float(foot_skate_ratio(pos, 30.0, avg_window=1)[0]) == pytest.approx(1.0)
    # same path at 15 fps is 0.3 m/s: below the speed threshold
    assert float(foot_skate_ratio(pos, 15.0)[0]) == 0.0
    # 0.4 m/s at 30 fps: below the threshold
    assert float(foot_skate_ratio(_sliding_feet(10, 0.4 / 30.0, 0.02), 30.0)[0]) == 0.0
    # feet 6 cm up: not in contact
    assert float(foot_skate_ratio(_sliding_feet(10, 0.02, 0.06), 30.0)[0]) == 0.0


def test_contact_needs_two_consecutive_low_frames():
    pos = _sliding_feet(10, 0.05, 0.02)  # 1.5 m/s, fast enough everywhere
    pos[0, 0, 4, list(FEET), 1] = 0.10  # lifted at frame 4: steps 3->4 and 4->5 are not contact
    ratio = foot_skate_ratio(pos, 30.0, avg_window=1)
    assert float(ratio[0]) == pytest.approx(7.0 / 9.0)


def test_either_foot_counts_once_and_humans_average():
    pos = _sliding_feet(6, 0.05, 0.02, humans=2)
    pos[0, 0, :, FEET[1], 1] = 0.5  # human 0: only the left foot on the ground, still skating
    pos[0, 1, :, list(FEET), 0] = 0.0  # human 1: feet still
    ratio = foot_skate_ratio(pos, 30.0, avg_window=1)
    assert float(ratio[0]) == pytest.approx(0.5)


def _omnicontrol_reference(motion: np.ndarray, fps: float) -> float:
    """OmniControl's calculate_skating_ratio for one human (T, 22, 3), fps not fixed to 20."""
    feet = motion[:, list(FEET)].transpose(1, 2, 0)[None]  # (1, 2, 3, T)
    vel = np.linalg.norm(feet[:, :, [0, 2], 1:] - feet[:, :, [0, 2], :-1], axis=2) * fps
    vel_avg = uniform_filter1d(vel, axis=-1, size=5, mode="constant", origin=0)
    height = feet[:, :, 1, :]
    contact = np.logical_and(height[:, :, :-1] < 0.05, height[:, :, 1:] < 0.05)
    skating = np.logical_and(np.logical_and(contact, vel > 0.5), vel_avg > 0.5)
    skating = np.logical_or(skating[:, 0], skating[:, 1])
    return float(skating.sum(axis=1)[0] / skating.shape[1])


def test_matches_scipy_reference_and_batched_equals_loop():
    rng = np.random.default_rng(3)
    pos = rng.normal(0.0, 0.02, size=(3, 2, 24, NUM_JOINTS, 3)).cumsum(axis=2)
    pos[..., 1] = rng.uniform(0.0, 0.09, size=pos.shape[:-1])
    fps = np.array([30.0, 15.0, 20.0])
    batched = foot_skate_ratio(torch.from_numpy(pos), torch.from_numpy(fps))
    for b in range(3):
        expected = np.mean([_omnicontrol_reference(pos[b, h], fps[b]) for h in range(2)])
        assert float(batched[b]) == pytest.approx(expected)
        assert float(foot_skate_ratio(pos[b:b + 1], fps[b])[0]) == pytest.approx(float(batched[b]))
    assert float(batched.max()) > 0.0  # the fixture does contain skating


@pytest.mark.parametrize("window", [1, 2, 3, 4, 5, 6])
def test_moving_average_equals_scipy(window):
    values = torch.from_numpy(np.random.default_rng(window).normal(size=(2, 3, 11)))
    expected = uniform_filter1d(values.numpy(), size=window, axis=-1, mode="constant", origin=0)
    np.testing.assert_allclose(moving_average(values, window).numpy(), expected, atol=1e-12)


def test_factory_clip_ratio_is_a_share():
    clip = make_clip(num_frames=20, speed=2.0)
    ratio = foot_skate_ratio(torch.from_numpy(clip.positions)[None], clip.fps)
    assert ratio.shape == (1,)
    assert 0.0 <= float(ratio[0]) <= 1.0


def test_s31_energy_form_hand_computed():
    # toes on the floor sliding d per frame, ankles 1 m up: 2 of the 4 heel/toe joints in stance
    pos = _sliding_feet(6, 0.02, 0.0)
    assert float(foot_skate_energy(pos, 1.0)[0]) == pytest.approx(0.02 ** 2 * 2 / 4)
    assert float(foot_skate_energy(pos, 0.5)[0]) == pytest.approx((0.02 / 0.5) ** 2 * 2 / 4)
    assert float(foot_skate_energy(_sliding_feet(6, 0.02, 0.05), 1.0)[0]) == 0.0  # above ε_z
    clip = torch.from_numpy(make_clip(num_frames=8).positions)[None]
    assert foot_skate_energy(clip).shape == (1,)


def test_bad_inputs():
    with pytest.raises(ValueError, match="at least 2 frames"):
        foot_skate_ratio(_sliding_feet(1, 0.0, 0.0), 30.0)
    with pytest.raises(ValueError, match="fps must be finite and > 0"):
        foot_skate_ratio(_sliding_feet(4, 0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="fps must be a scalar or have shape"):
        foot_skate_ratio(_sliding_feet(4, 0.0, 0.0), torch.tensor([30.0, 30.0]))
    with pytest.raises(ValueError, match="avg_window"):
        foot_skate_ratio(_sliding_feet(4, 0.0, 0.0), 30.0, avg_window=0)
