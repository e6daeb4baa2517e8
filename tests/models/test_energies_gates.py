"""Gates and effective 2D weights, Eqs. (S14)–(S19), and the SG_7 filter of (S17)."""

import math

import numpy as np
import pytest
import torch
from scipy.signal import savgol_filter

from factories import make_energy_batch
from sketch2colab.models.energies import (
    EnergyConfig, keyframe_frame_index, keyframe_quality_gate, keyframe_weights_2d, path_gate,
    savgol_smooth, time_gate, trajectory_quality_gate, trajectory_weights_2d,
)


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_keyframe_frame_index_eq_s1():
    # N = 10: ν(k) − 1 = round(k · 9 / 10); k = 0 -> 0, k = 10 -> 9, k = 5 -> round(4.5) = 4
    assert keyframe_frame_index(_t([0.0, 10.0, 5.0, 3.0]), 10).tolist() == [0, 9, 4, 3]


def test_time_gate_is_one_at_a_keyframe_and_hand_computed_nearby():
    n_frames = 11  # k = 11 · i / 10 puts keyframe i exactly on frame i
    locations = _t([[0.0, 5.5, 11.0]])
    gate = time_gate(locations, torch.tensor([[True, True, False]]), n_frames)
    assert gate[0, 0].item() == pytest.approx(1.0) and gate[0, 5].item() == pytest.approx(1.0)
    sigma_k = 3.0 / n_frames
    expected = math.exp(-((2 / 10) ** 2) / (2 * sigma_k**2))  # frame 2: 0.2 from keyframe 0
    assert gate[0, 2].item() == pytest.approx(expected)
    # the padded keyframe on the last frame is ignored: only keyframe 5, 0.5 away, counts
    assert gate[0, 10].item() == pytest.approx(math.exp(-(0.5**2) / (2 * sigma_k**2)))


def test_time_gate_without_keyframes_is_zero():
    gate = time_gate(_t([[3.0]]), torch.tensor([[False]]), 8)
    assert torch.equal(gate, torch.zeros(1, 8, dtype=torch.float64))


def test_path_gate_at_interval_ends_and_centre():
    gate = path_gate(_t([[[[10.0, 30.0]]]]), 41)[0, 0, 0]
    end_value = 0.5 / (1 + math.exp(-20 / 2.0))  # σ(0) σ(20/σ_n)
    assert gate[10].item() == pytest.approx(end_value)
    assert gate[30].item() == pytest.approx(end_value)
    assert gate[20].item() == pytest.approx(1 / (1 + math.exp(-5)) ** 2)
    assert gate[0].item() < 0.01 and gate[40].item() < 0.01


@pytest.mark.parametrize("mode", ["interp", "mirror", "nearest"])
def test_savgol_matches_scipy(mode):
    series = np.random.default_rng(0).normal(size=(2, 3, 15, 3))
    ours = savgol_smooth(torch.from_numpy(series), 7, 2, mode).numpy()
    np.testing.assert_allclose(ours, savgol_filter(series, 7, 2, axis=-2, mode=mode), atol=1e-12)


def test_savgol_keeps_quadratics_and_rejects_short_series():
    n = torch.arange(12, dtype=torch.float64)
    quad = torch.stack([n**2, 3 * n - 1, -0.5 * n**2 + n], -1)
    assert torch.allclose(savgol_smooth(quad), quad, atol=1e-9)
    with pytest.raises(ValueError, match="at least window=7"):
        savgol_smooth(quad[:5])


def test_keyframe_quality_gate_cycle_error():
    batch = make_energy_batch(clips=1, num_frames=8)
    args = (batch["keyposes_2d"], batch["s_2d"], batch["intrinsics"], batch["world_to_camera"])
    assert torch.equal(keyframe_quality_gate(None, *args), torch.ones_like(args[0][..., 0]))
    exact = keyframe_quality_gate(batch["keyposes_3d"], *args)
    assert torch.allclose(exact, torch.ones_like(exact))
    shifted = batch["keyposes_2d"].clone()
    shifted[0, 0, 0, 3] += _t([3.0, 4.0])  # 5 px off, s_2D = 300 -> e = 1/60
    gate = keyframe_quality_gate(batch["keyposes_3d"], shifted, *args[1:])
    assert gate[0, 0, 0, 3].item() == pytest.approx(math.exp(-(1 / 60) ** 2 / (2 * 0.02**2)))


def test_trajectory_quality_gate_sg_residual():
    s_3d = _t([0.5])
    n = torch.arange(9, dtype=torch.float64)
    path = torch.stack([0.1 * n, 0.01 * n**2, torch.zeros(9, dtype=torch.float64)], -1)
    path = path.expand(1, 1, 1, 9, 3).clone()
    assert torch.allclose(trajectory_quality_gate(path, s_3d, 9), torch.ones(1, 1, 1, 9,
                                                                               dtype=torch.float64))
    spiky = path.clone()
    spiky[..., 4, 2] = 0.1  # a 10 cm spike at the centre frame
    residual = 0.1 * (1 - savgol_filter(np.eye(9)[4], 7, 2)[4])  # SG keeps a fraction of it
    expected = math.exp(-(residual / 0.5) ** 2 / (2 * 0.02**2))
    assert trajectory_quality_gate(spiky, s_3d, 9)[0, 0, 0, 4].item() == pytest.approx(expected)
    ones = trajectory_quality_gate(None, s_3d, 9)
    assert ones.shape == (1, 1, 1, 9) and torch.all(ones == 1)


def test_effective_weights_s18_s19():
    cfg = EnergyConfig(lambda_key_2d_bar=2.0, lambda_tr_2d_bar=0.5)
    gate = _t([[0.1, 0.2, 0.3, 0.4]])
    quality = torch.full((1, 2, 1, 22), 0.5, dtype=torch.float64)
    weights = keyframe_weights_2d(gate, torch.tensor([[3, 1]]), quality, cfg)
    assert weights[0, 0, 0, 0].item() == pytest.approx(2.0 * 0.4 * 0.5)
    assert weights[0, 1, 0, 5].item() == pytest.approx(2.0 * 0.2 * 0.5)
    path = torch.full((1, 1, 2, 4), 0.8, dtype=torch.float64)
    assert torch.allclose(trajectory_weights_2d(path, torch.ones(1, 1, 1, 4), cfg), 0.5 * path)


def test_gates_gradcheck():
    batch = make_energy_batch(clips=1, num_frames=8)
    lifted = batch["keyposes_3d"][:, :2, :1, :4].clone().requires_grad_()
    kp = batch["keyposes_2d"][:, :2, :1, :4] + 2.0
    rest = (batch["s_2d"], batch["intrinsics"], batch["world_to_camera"])
    assert torch.autograd.gradcheck(lambda x: keyframe_quality_gate(x, kp, *rest), (lifted,))
    path = (batch["lifted_paths"][:, :1, :1, :8]
            + 0.01 * torch.randn(1, 1, 1, 8, 3, dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda p: trajectory_quality_gate(p, batch["s_3d"], 8), (path,))
    loc = _t([[2.0, 5.0]]).requires_grad_()
    assert torch.autograd.gradcheck(lambda k: time_gate(k, torch.tensor([[True, True]]), 8), (loc,))
    interval = _t([[[[1.5, 6.5]]]]).requires_grad_()
    assert torch.autograd.gradcheck(lambda i: path_gate(i, 8), (interval,))


def test_gates_batched_equal_per_clip_loop():
    b = make_energy_batch(clips=3, num_frames=10)
    gen = torch.Generator().manual_seed(4)
    lifted_keys = b["keyposes_3d"] + 0.01 * torch.randn(b["keyposes_3d"].shape, generator=gen,
                                                        dtype=torch.float64)
    lifted_paths = (b["lifted_paths"][..., :10, :]
                    + 0.01 * torch.randn(3, 2, 3, 10, 3, generator=gen, dtype=torch.float64))
    intervals = torch.rand(3, 2, 3, 2, generator=gen, dtype=torch.float64) * 9
    mask = torch.tensor([[True, True, False], [True, False, False], [False, False, False]])

    def gates(s):
        one = {k: v[s] for k, v in b.items()}
        return (time_gate(one["locations"], mask[s], 10), path_gate(intervals[s], 10),
                keyframe_quality_gate(lifted_keys[s], one["keyposes_2d"], one["s_2d"],
                                      one["intrinsics"], one["world_to_camera"]),
                trajectory_quality_gate(lifted_paths[s], one["s_3d"], 10))

    full = gates(slice(None))
    for c in range(3):
        for looped, batched in zip(gates(slice(c, c + 1)), full):
            torch.testing.assert_close(looped, batched[c:c + 1])


def test_savgol_and_effective_weights_gradcheck():
    gen = torch.Generator().manual_seed(6)
    series = torch.randn(2, 9, 3, generator=gen, dtype=torch.float64).requires_grad_()
    for mode in ("interp", "mirror", "nearest"):
        assert torch.autograd.gradcheck(lambda x: savgol_smooth(x, 7, 2, mode), (series,))
    gate = torch.rand(1, 6, generator=gen, dtype=torch.float64).requires_grad_()
    quality = torch.rand(1, 2, 1, 22, generator=gen, dtype=torch.float64).requires_grad_()
    frames = torch.tensor([[4, 1]])
    assert torch.autograd.gradcheck(lambda g, q: keyframe_weights_2d(g, frames, q), (gate, quality))
    path = torch.rand(1, 1, 2, 6, generator=gen, dtype=torch.float64).requires_grad_()
    tr_quality = torch.rand(1, 1, 2, 6, generator=gen, dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(trajectory_weights_2d, (path, tr_quality))
