"""RetrievAdapt (Supp. S4.6): DTW re-timing, cosine retrieval, proxy motion, the tuner, the
overlap blend and the velocity reweighting, on hand cases."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from generation_factories import make_conditions
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import PELVIS, TRAJECTORY_JOINTS
from sketch2colab.models.baselines.retimer import dtw_source_index, floor_yaw, resample_frames
from sketch2colab.models.baselines.retrieval import EncoderConfig, MotionDescriptorEncoder, proxy_motion, retrieve
from sketch2colab.models.baselines.retrieval_adapt import MotionIndex, RetrievalAdapt, RetrievalAdaptConfig
from sketch2colab.models.baselines.tuner import (TunerConfig, apply_velocity_scale, blend_windows, hann_weights,
                                                 take_windows)
from sketch2colab.models.diffusion import VPSchedule, ddim_sample
from sketch2colab.models.features import FEATURE_WIDTH, HUMAN_ROOT, HUMAN_VEL, rotate_translate, turn_about_y

H, O, N = 2, 1, 120
SMALL = RetrievalAdaptConfig(encoder=EncoderConfig(width=32, layers=1, heads=2),
                             tuner=TunerConfig(widths=(16, 24), time_dim=16, window=24, steps=5))


def _features(batch: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, H + O, N, FEATURE_WIDTH, generator=g) * 0.3


def _stats() -> tuple[torch.Tensor, torch.Tensor]:
    return torch.zeros(H + O, FEATURE_WIDTH), torch.ones(H + O, FEATURE_WIDTH)


def test_dtw_aligns_a_clip_played_at_half_speed_back():
    t = np.linspace(0, 1, 60)
    target = np.stack([np.sin(2 * np.pi * t), np.cos(3 * np.pi * t), t ** 2], -1)  # (60, 3)
    slow_t = np.linspace(0, 1, 119)  # the same motion over twice the frames
    source = np.stack([np.sin(2 * np.pi * slow_t), np.cos(3 * np.pi * slow_t), slow_t ** 2], -1)
    index = dtw_source_index(source, target)
    assert np.all(np.diff(index) >= 0)
    assert np.abs(index - 2 * np.arange(60)).max() <= 1.0  # frame n of the target is frame 2n of the source
    raw = torch.zeros(H + O, 119, FEATURE_WIDTH, dtype=torch.float64)
    raw[:, :, :3] = torch.from_numpy(source)
    raw[:H, :, HUMAN_VEL] = 1.0
    back = resample_frames(raw, torch.from_numpy(index), H)
    # within one source frame: |Δ| <= max |d/dt| · (1/118) = 3π/118 for the cos(3πt) channel
    np.testing.assert_allclose(back[0, :, :3].numpy(), target, atol=3 * np.pi / 118)
    assert np.abs(back[0, :, :3].numpy() - target).mean() < 0.02
    # velocities follow the new timing: twice as fast
    assert back[0, 5:-5, HUMAN_VEL].mean().item() == pytest.approx(2.0, abs=0.05)


def test_retrieval_returns_the_query_when_it_is_in_the_index():
    torch.manual_seed(0)
    model = RetrievalAdapt(SMALL, H, O, FEATURE_WIDTH).eval()
    feats, mask = _features(6), torch.ones(6, H + O, dtype=torch.bool)
    with torch.no_grad():
        index = model.describe_motion(feats, mask, *_stats())
        rows, sims = retrieve(index[[4, 1]], index)
    assert rows.tolist() == [4, 1] and torch.allclose(sims, torch.ones(2), atol=1e-5)
    # entries with other entities are skipped (clip 4 without its object only matches clip 5)
    mask_index = mask.clone()
    mask_index[5, 2] = False
    rows, _ = retrieve(index[[4]], index, mask_index[[5]], mask_index)
    assert rows.tolist() == [5]


def test_triplet_loss_hand_case():
    enc = MotionDescriptorEncoder(EncoderConfig(width=32, layers=1, heads=2, triplet_margin=0.2), H, O)
    a = torch.tensor([[1.0, 0.0]])
    p, n = torch.tensor([[0.6, 0.8]]), torch.tensor([[0.8, 0.6]])  # d(a,p) = 0.4, d(a,n) = 0.2
    assert enc.triplet_loss(a, p, n).item() == pytest.approx(0.4 - 0.2 + 0.2)
    assert enc.triplet_loss(a, n, p).item() == pytest.approx(0.0, abs=1e-6)  # 0.2 − 0.4 + 0.2 = 0
    assert enc.triplet_loss(a, a, p).item() == 0.0  # 0 − 0.4 + 0.2 < 0


def test_proxy_interpolates_keyposes_and_follows_the_pelvis_path():
    cond = make_conditions(batch=1)
    k = cond.keyposes_3d.shape[1]
    poses = torch.zeros_like(cond.keyposes_3d)
    poses[0, 0] = 0.0
    poses[0, 1] = 1.0  # every joint of both humans at 1 m at the second keyframe
    s = H * len(TRAJECTORY_JOINTS)
    cond = replace(cond, keyposes_3d=poses, keyframe_time=torch.tensor([[0.0, 0.5, 1.0]])[:, :k],
                   keyframe_mask=torch.tensor([[True, True, False]])[:, :k],
                   path_mask=torch.zeros(1, s, dtype=torch.bool))
    pos = proxy_motion(cond, 101)
    assert pos[0, :, 25].allclose(torch.full((H, 22, 3), 0.5), atol=1e-5)  # halfway between keyframes
    assert pos[0, :, 80].allclose(torch.ones(H, 22, 3))  # held after the last real keyframe
    mask = torch.zeros(1, s, dtype=torch.bool)
    mask[0, TRAJECTORY_JOINTS.index(PELVIS)] = True  # human 0's pelvis path: a straight line
    path = torch.zeros_like(cond.paths_3d)
    path[..., 0] = torch.linspace(0.0, 4.0, path.shape[2])
    cond = replace(cond, paths_3d=path, path_interval=torch.tensor([0.0, 1.0]).expand(1, s, 2), path_mask=mask)
    moved = proxy_motion(cond, 101)
    assert moved[0, 0, 50, PELVIS].allclose(torch.tensor([2.0, 0.0, 0.0]), atol=1e-4)
    offset = moved[0, 0, 50] - pos[0, 0, 50]  # the whole body moved with its pelvis
    assert offset.allclose(offset[PELVIS].expand(22, 3), atol=1e-5) and moved[0, 1].equal(pos[0, 1])


def test_tuner_with_zero_steps_returns_the_retrieved_motion_unchanged():
    torch.manual_seed(0)
    model = RetrievalAdapt(SMALL, H, O, FEATURE_WIDTH).eval()
    for p in model.parameters():  # an output layer that is not zero: refinement would change things
        p.data.add_(0.05 * torch.randn_like(p))
    feats, mask, cond = _features(2), torch.ones(2, H + O, dtype=torch.bool), make_conditions()
    k = cond.keyframe_time.shape[1]
    noise = torch.randn(2, k, H + O, SMALL.tuner.window, FEATURE_WIDTH)
    same = model.refine(feats, mask, cond, *_stats(), noise, steps=0)
    torch.testing.assert_close(same, feats, rtol=0, atol=1e-6)
    changed = model.refine(feats, mask, cond, *_stats(), noise, steps=5)
    assert not torch.allclose(changed, feats, atol=1e-3)
    # ... and only near the keyframes: frames outside every window are the retrieved ones
    frames = (cond.keyframe_time * (N - 1)).round().long()
    covered = torch.zeros(2, N, dtype=torch.bool)
    for b in range(2):
        for f in frames[b]:
            start = int((f - 12).clamp(0, N - 24))
            covered[b, start:start + 24] = True
    for b in range(2):
        torch.testing.assert_close(changed[b][:, ~covered[b]], feats[b][:, ~covered[b]], rtol=0, atol=1e-6)


def test_blend_is_the_window_at_its_centre_and_the_base_outside():
    base = torch.zeros(1, 1, 40, 2)
    windows = torch.ones(1, 1, 1, 10, 2)
    out = blend_windows(base, windows, torch.tensor([[10]]), torch.tensor([[True]]))
    w = hann_weights(10)
    assert out[0, 0, :10].abs().max() == 0 and out[0, 0, 20:].abs().max() == 0
    # one window: x = (β r + w x_k) / (β + w) with β = 1 − w, r = 0, x_k = 1 -> w
    torch.testing.assert_close(out[0, 0, 10:20, 0], w)
    padded = blend_windows(base, windows, torch.tensor([[10]]), torch.tensor([[False]]))
    assert padded.abs().max() == 0
    x = torch.arange(40.0).reshape(1, 1, 40, 1)
    torch.testing.assert_close(take_windows(x, torch.tensor([[3, 30]]), 10)[0, 1, 0, :, 0], torch.arange(30.0, 40.0))


def test_velocity_scale_hand_case_and_inverse():
    raw = torch.zeros(1, H + O, 5, FEATURE_WIDTH)
    raw[:, 0, :, 0] = torch.arange(5.0)  # human 0 walks 1 m per frame in x
    raw[:, 0, :, 1] = 0.9  # pelvis height
    raw[:, 0, :, HUMAN_VEL.start] = 15.0  # pelvis x velocity, m/s
    humans = torch.ones(1, H, dtype=torch.bool)
    out = apply_velocity_scale(raw, torch.tensor([[2.0, 1.0]]), humans, H)
    torch.testing.assert_close(out[0, 0, :, HUMAN_ROOT], torch.stack([2 * torch.arange(5.0), torch.full((5,), 0.9),
                                                                         torch.zeros(5)], -1))
    assert out[0, 0, 0, HUMAN_VEL.start].item() == 30.0
    back = apply_velocity_scale(out, torch.tensor([[0.5, 1.0]]), humans, H)
    torch.testing.assert_close(back, raw)
    model = RetrievalAdapt(SMALL, H, O, FEATURE_WIDTH)
    assert model.velocity(raw, humans).equal(torch.ones(1, H))  # zero-initialised: no change before training


def test_loss_has_every_part_and_reaches_every_module():
    torch.manual_seed(0)
    model = RetrievalAdapt(SMALL, H, O, FEATURE_WIDTH)
    feats, mask = _features(2), torch.ones(2, H + O, dtype=torch.bool)
    loss, parts = model.loss(feats, mask, make_conditions(), *_stats(), torch.Generator().manual_seed(0))
    loss.backward()
    assert {"triplet", "tuner_eps_mse", "contact", "pen", "velocity"} <= set(parts) and torch.isfinite(loss)
    for part in (model.encoder, model.tuner, model.velocity):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())


def test_sample_runs_the_whole_chain_and_keeps_shapes():
    torch.manual_seed(0)
    model = RetrievalAdapt(SMALL, H, O, FEATURE_WIDTH).eval()
    feats, mask = _features(4), torch.ones(4, H + O, dtype=torch.bool)
    with torch.no_grad():
        index = MotionIndex(model.describe_motion(feats, mask, *_stats()), feats, mask, list("abcd"))
    cond = make_conditions()
    k = cond.keyframe_time.shape[1]
    noise = torch.randn(2, k, H + O, SMALL.tuner.window, FEATURE_WIDTH)
    motion, rows = model.sample(cond, mask[:2], index, *_stats(), noise, steps=3)
    assert motion["positions"].shape == (2, H, N, 22, 3) and rows.shape == (2,)
    assert torch.isfinite(motion["positions"]).all() and motion["object_anchors"].shape[:3] == (2, O, N)


def test_partial_ddim_starts_at_its_grid_index():
    schedule = VPSchedule()
    seen = []
    ddim_sample(lambda z, tau: (seen.append(float(tau[0])), torch.zeros_like(z))[1], torch.ones(1, 3), schedule, 4,
                start=500)
    assert seen == pytest.approx([0.5, 0.375, 0.25, 0.125])
    with pytest.raises(ConfigError, match="5"):
        ddim_sample(lambda z, tau: z, torch.ones(1, 3), schedule, 5, start=4)


def test_config_errors_show_the_value():
    with pytest.raises(ConfigError, match="25"):
        TunerConfig(window=25)
    with pytest.raises(ConfigError, match="-1"):
        TunerConfig(steps=-1)
    with pytest.raises(ConfigError, match="30"):
        EncoderConfig(width=30, heads=4)


def test_the_tuner_refuses_the_v_loss():
    from sketch2colab.models.baselines.tuner import KeyframeTuner
    from sketch2colab.models.diffusion import VPConfig
    for options in ({"loss": "v"}, {"prediction": "v", "loss": "v"}):
        with pytest.raises(ConfigError, match="RetrievAdapt tuner"):
            KeyframeTuner(TunerConfig(), 3, 4, 5, VPSchedule(VPConfig(**options)))


def test_a_v_parameterised_tuner_gives_eps_by_the_identity():
    """prediction = "v": ε̂ = √(1 − ᾱ_τ) x_τ + √ᾱ_τ v̂ (hand case with v̂ = 0 and v̂ = 1), masked slots 0."""
    from sketch2colab.models.baselines.tuner import KeyframeTuner
    from sketch2colab.models.diffusion import VPConfig
    schedule = VPSchedule(VPConfig(prediction="v"))
    tuner = KeyframeTuner(TunerConfig(widths=(8,), window=4), 2, 3, 5, schedule)
    x, tau, cond = torch.randn(2, 2, 4, 3), torch.tensor([0.9, 0.2]), torch.zeros(2, 5, 4)
    mask = torch.tensor([[True, True], [True, False]])
    ab = schedule.alpha_bar(tau)[:, None, None, None]
    for value in (0.0, 1.0):
        tuner.net.forward = lambda flat, t, c, value=value: torch.full_like(flat, value)  # v̂ = value
        expected = (((1 - ab).sqrt() * x + ab.sqrt() * value) * mask[:, :, None, None]).float()
        torch.testing.assert_close(tuner.eps(x, tau, cond, mask), expected)


def test_floor_yaw_hand_case_and_recovers_a_known_turn():
    # (1, 0, 0) onto (0, 0, 1): turn_about_y maps x = 1 to (cos y, 0, −sin y), so yaw = −π/2
    yaw = floor_yaw(torch.tensor([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]]), torch.tensor([[[0.0, 5.0, 1.0],
                                                                                       [0.0, 5.0, -1.0]]]),
                    torch.ones(1, 2))
    torch.testing.assert_close(yaw, torch.tensor([-math.pi / 2]))
    torch.testing.assert_close(turn_about_y(torch.tensor([[1.0, 2.0, 0.0]]), yaw), torch.tensor([[0.0, 2.0, 1.0]]),
                               atol=1e-6, rtol=0)
    g = torch.Generator().manual_seed(4)
    points, turn = torch.randn(3, 40, 3, generator=g), torch.tensor([0.3, -2.0, 2.9])
    target = turn_about_y(points, turn) + torch.tensor([0.5, 0.0, -1.0])  # turned, then shifted
    weight = torch.ones(3, 40)
    weight[:, 30:] = 0.0  # left-out points must not count: scramble them in the target
    target[:, 30:] = 10 * torch.randn(3, 10, 3, generator=g)
    torch.testing.assert_close(floor_yaw(points, target, weight), turn, atol=1e-5, rtol=0)


def test_alignment_does_not_depend_on_where_the_retrieved_clip_stood():
    """The retrieved clip is placed rigidly on the proxy (heading and mean pelvis), so turning and
    moving it first changes nothing (the old placement only moved it, keeping its heading)."""
    model = RetrievalAdapt(SMALL, H, O, FEATURE_WIDTH).eval()
    feats, mask, cond = _features(2, seed=5), torch.ones(2, H + O, dtype=torch.bool), make_conditions()
    turn, shift = torch.tensor([1.2, -2.5]), torch.tensor([[3.0, 0.0, -2.0], [-1.0, 0.0, 4.0]])
    elsewhere = rotate_translate(feats, turn, shift, H)
    placed, placed_elsewhere = model.align(feats, mask, cond, *_stats()), model.align(elsewhere, mask, cond, *_stats())
    torch.testing.assert_close(placed_elsewhere, placed, atol=2e-4, rtol=0)
