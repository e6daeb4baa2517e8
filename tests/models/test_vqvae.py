"""models/features.py, models/vqvae.py, models/latents.py."""

import copy
import math

import numpy as np
import pytest
import torch

from factories import make_clip
from sketch2colab.datasets.rotations import Q2R, R2Q, R2six, six2R, yaw_rotation
from sketch2colab.models.features import (FEATURE_WIDTH, HUMAN_CONTACT, HUMAN_LOCAL, HUMAN_ROOT, HUMAN_VEL,
                                          HUMAN_WIDTH, OBJECT_WIDTH, FeatureStats, foot_contacts, human_features,
                                          normalize, object_features, pack_entities, rotate_translate,
                                          unpack_motion, unpack_positions)
from sketch2colab.models.latents import LatentStats, destandardize, standardize
from sketch2colab.models.vqvae import (MOTION_UNIT_M, WORLD_UNIT_M, MotionVQVAE, VQVAEConfig, codebook_statistics,
                                       reconstruction_losses, world_losses)
from sketch2colab.pipelines.training.stage_vqvae import mean_acceleration, mean_errors_mm

TINY = VQVAEConfig(width=16, latent_dim=8, entity_heads=2, codebook_sizes=(16, 8), kmeans_iters=2)


def _raw(clip):
    hum = human_features(torch.from_numpy(clip.positions), torch.from_numpy(clip.rotations_6d), clip.fps)
    obj = object_features(torch.from_numpy(clip.object_poses), torch.from_numpy(clip.object_anchors))
    return hum, obj


def _clip_batch(clip, stats, max_humans=2, max_objects=1):
    feats, mask = pack_entities(*_raw(clip), max_humans, max_objects)
    mean, std = stats.slot_tensors(max_humans, max_objects)
    return normalize(feats[None], mean, std, mask[None]), mask[None], mean, std


def _stats(clips):
    hum, obj = zip(*(_raw(c) for c in clips))
    return FeatureStats.from_features(torch.cat([h.reshape(-1, h.shape[-1]) for h in hum]).numpy(),
                                      torch.cat([o.reshape(-1, o.shape[-1]) for o in obj]).numpy())


def test_pack_unpack_round_trip():
    clip = make_clip(num_frames=8)
    stats = _stats([clip])
    feats, mask, mean, std = _clip_batch(clip, stats)
    out = unpack_motion(feats, mean, std, max_humans=2)
    np.testing.assert_allclose(out["positions"][0].numpy(), clip.positions, atol=1e-5)
    np.testing.assert_allclose(out["rotations_6d"][0].numpy(), clip.rotations_6d, atol=1e-4)
    np.testing.assert_allclose(out["object_poses"][0].numpy(), clip.object_poses, atol=1e-5)
    np.testing.assert_allclose(out["object_anchors"][0].numpy(), clip.object_anchors, atol=1e-5)
    # velocities are the forward differences of the positions (last frame repeated), m/s
    vel = np.diff(clip.positions, axis=1) * clip.fps
    np.testing.assert_allclose(out["velocities"][0, :, :-1].numpy(), vel, atol=1e-4)
    np.testing.assert_allclose(out["velocities"][0, :, -1].numpy(), vel[:, -1], atol=1e-4)
    positions, anchors = unpack_positions(feats, mean, std, 2)
    torch.testing.assert_close(positions, out["positions"])
    torch.testing.assert_close(anchors, out["object_anchors"])
    assert feats.shape == (1, 3, 8, FEATURE_WIDTH)


def test_human_features_hand_case():
    # one person, two frames; the whole body moves +1 cm in x between them at 10 fps
    pos = torch.zeros(1, 2, 22, 3)
    pos[0, :, :, 1] = torch.arange(22.0) / 10  # joint j is j / 10 m above the pelvis
    pos[0, :, 0] = torch.tensor([1.0, 0.9, 2.0])
    pos[0, :, 1:] += pos[0, :, :1]
    pos[0, 1] += torch.tensor([0.01, 0.0, 0.0])
    rot = R2six(torch.eye(3).expand(1, 2, 22, 3, 3))
    f = human_features(pos, rot, 10.0)[0]  # (2, HUMAN_WIDTH)
    assert f.shape == (2, HUMAN_WIDTH)
    torch.testing.assert_close(f[0, HUMAN_ROOT], torch.tensor([1.0, 0.9, 2.0]))  # pelvis, world
    local = f[0, HUMAN_LOCAL].reshape(21, 3)
    torch.testing.assert_close(local[:, 1], torch.arange(1.0, 22.0) / 10)  # relative to the pelvis
    torch.testing.assert_close(local[:, [0, 2]], torch.zeros(21, 2))
    vel = f[:, HUMAN_VEL].reshape(2, 22, 3)
    torch.testing.assert_close(vel[..., 0], torch.full((2, 22), 0.1))  # 1 cm per frame at 10 fps
    torch.testing.assert_close(vel[..., 1:], torch.zeros(2, 22, 2))


def test_foot_contacts_hand_case():
    pos = torch.zeros(2, 22, 3)
    pos[:, :, 1] = 1.0
    pos[:, 7, 1] = 0.05       # left ankle low and still -> contact
    pos[:, 8, 1] = 0.05       # right ankle low but moving 1 m/s -> no contact
    vel = torch.zeros(2, 22, 3)
    vel[:, 8, 0] = 1.0
    np.testing.assert_array_equal(foot_contacts(pos, vel).numpy(), [[1, 0, 0, 0]] * 2)


def test_stats_keep_contacts_binary_and_reject_bad_shapes():
    stats = _stats([make_clip(num_frames=8)])
    assert (stats.human_mean[HUMAN_CONTACT] == 0).all() and (stats.human_std[HUMAN_CONTACT] == 1).all()
    assert FeatureStats.from_dict(stats.to_dict()).human_std.tolist() == stats.human_std.tolist()
    with pytest.raises(ValueError, match="human_mean"):
        FeatureStats(np.zeros(3), stats.human_std, stats.object_mean, stats.object_std)


def test_clips_without_objects_have_full_width_object_features():
    # InterHuman clips store O = 0 objects with K_o = 0 anchors; their object features must still
    # be OBJECT_WIDTH wide so they stack (and share statistics) with CORE4D clips.
    hh = make_clip(num_frames=8, objects=0).replace(object_anchors=np.zeros((0, 8, 0, 3), np.float32))
    hoh = make_clip(num_frames=8, seed=3)
    assert hh.object_anchors.shape == (0, 8, 0, 3)  # as the InterHuman loader stores them
    assert _raw(hh)[1].shape == (0, 8, OBJECT_WIDTH)
    stats = _stats([hh, hoh])  # raised a broadcasting error before
    only_hh = _stats([hh])
    assert (only_hh.object_mean == 0).all() and (only_hh.object_std == 1).all()
    np.testing.assert_allclose(stats.object_mean, _stats([hoh]).object_mean)


def test_rotate_translate_equals_the_features_of_the_moved_clip():
    clip = make_clip(num_frames=8)
    yaw, shift = 0.7, torch.tensor([0.3, 5.0, -0.4])  # the y of the shift is ignored
    rot = torch.tensor(yaw_rotation(yaw), dtype=torch.float32)
    flat = torch.tensor([0.3, 0.0, -0.4])
    pose = torch.tensor(clip.object_poses).clone()
    pose[..., :3] = pose[..., :3] @ rot.T + flat
    pose[..., 3:] = R2Q(rot @ Q2R(pose[..., 3:]))
    moved = (human_features(torch.tensor(clip.positions) @ rot.T + flat,
                            R2six(rot @ six2R(torch.tensor(clip.rotations_6d))), clip.fps),
             object_features(pose, torch.tensor(clip.object_anchors) @ rot.T + flat))
    expected, _ = pack_entities(*moved, 2, 1)
    packed, _ = pack_entities(*_raw(clip), 2, 1)
    out = rotate_translate(packed[None], torch.tensor([yaw]), shift[None], max_humans=2)[0]
    torch.testing.assert_close(out, expected, atol=2e-5, rtol=1e-5)


def test_shapes_masks_and_indices_with_padded_entities():
    torch.manual_seed(0)
    hh = make_clip(num_frames=16, objects=0, seed=1)
    hoh = make_clip(num_frames=16, seed=2)
    stats = _stats([hoh])
    f1, m1, *_ = _clip_batch(hh, stats)
    f2, m2, *_ = _clip_batch(hoh, stats)
    feats, mask = torch.cat([f1, f2]), torch.cat([m1, m2])
    assert mask.tolist() == [[True, True, False], [True, True, True]]
    model = MotionVQVAE(TINY)
    out = model(feats, mask)
    assert out["z"].shape == (2, 4, 3, 8) and out["codes"].shape == (2, 2, 4, 3, 8)
    assert out["indices"].shape == (2, 4, 3, 2) and out["recon"].shape == feats.shape
    for level, size in enumerate(TINY.codebook_sizes):
        idx = out["indices"][..., level][mask[:, None].expand(2, 4, 3)]
        assert idx.min() >= 0 and idx.max() < size
    assert out["z"][0, :, 2].abs().max() == 0 and out["recon"][0, 2].abs().max() == 0
    # Eq. (S2): z = sum of the per-level codes (on present slots)
    torch.testing.assert_close(out["codes"].sum(0)[mask[:, None].expand(2, 4, 3)],
                               out["z"][mask[:, None].expand(2, 4, 3)], atol=1e-5, rtol=1e-5)


def test_codebook_statistics_hand_case():
    idx = torch.tensor([0, 0, 1, 3]).reshape(1, 4, 1, 1)
    stats = codebook_statistics(idx, torch.ones(1, 1, dtype=torch.bool), (4,))
    p = np.array([0.5, 0.25, 0.25])
    assert stats["usage"] == [0.75]
    assert stats["perplexity"][0] == pytest.approx(np.exp(-(p * np.log(p)).sum()))


def test_world_losses_hand_case():
    # ground truth moves at constant velocity (Δ²p = 0); the decode adds +e / -e on alternate frames
    n, e = 6, 0.002
    target = torch.zeros(1, 1, n, 22, 3)
    target[..., 0] = torch.arange(n, dtype=torch.float32)[:, None] * 0.05
    recon = target.clone()
    recon[..., 0] += e * torch.tensor([(-1.0) ** i for i in range(n)])[:, None]
    anchors = torch.zeros(1, 1, n, 10, 3)
    mask = torch.tensor([[True, False]])  # one human, the object slot absent
    out = world_losses((recon, anchors), (target, anchors), mask, max_humans=1)
    # positions: e² on one of three coordinates; Δp: (2e)²; Δ²p: (4e)², in their units
    assert float(out["world"]) == pytest.approx(e ** 2 / 3 / WORLD_UNIT_M ** 2, rel=1e-4)
    assert float(out["velocity_consistency"]) == pytest.approx((2 * e) ** 2 / 3 / MOTION_UNIT_M ** 2, rel=1e-4)
    assert float(out["acceleration_consistency"]) == pytest.approx((4 * e) ** 2 / 3 / MOTION_UNIT_M ** 2, rel=1e-4)
    smooth = target + 0.01  # a constant offset: only the position term sees it
    out = world_losses((smooth, anchors), (target, anchors), mask, max_humans=1)
    assert float(out["velocity_consistency"]) == pytest.approx(0.0, abs=1e-8)
    assert float(out["acceleration_consistency"]) == pytest.approx(0.0, abs=1e-8)


def test_mean_acceleration_and_jitter_ratio_hand_case():
    pos = torch.zeros(1, 1, 4, 1, 3)
    pos[0, 0, :, 0, 0] = torch.tensor([0.0, 0.0, 0.003, 0.0])  # Δ² = 3, -6 mm
    assert float(mean_acceleration(pos)[0, 0]) == pytest.approx(0.0045)
    mask = torch.ones(1, 1, dtype=torch.bool)
    errors = [{"accel": torch.tensor([[0.006]]), "accel_gt": torch.tensor([[0.004]]), "human_mask": mask}]
    out = mean_errors_mm(errors)
    assert out["accel_mm"] == pytest.approx(6.0) and out["accel_ratio"] == pytest.approx(1.5)


def test_reconstruction_loss_is_zero_on_target_and_ignores_padding():
    clip = make_clip(num_frames=8)
    stats = _stats([clip])
    x, _, mean, std = _clip_batch(clip, stats)
    mask = torch.tensor([[True, True, False]])
    y = x.clone()
    y[:, 2] += 5.0  # a padded object slot may hold anything
    losses = reconstruction_losses(y, x, mask, TINY, mean, std)
    assert float(losses["recon"]) == 0.0
    y[:, 0, :, HUMAN_ROOT] += 0.1
    assert float(reconstruction_losses(y, x, mask, TINY, mean, std)["world"]) > 0


def test_training_reduces_loss_on_tiny_fixture():
    torch.manual_seed(0)
    clips = [make_clip(num_frames=16, seed=i) for i in range(4)]
    stats = _stats(clips)
    batch = [_clip_batch(c, stats) for c in clips]
    feats, mask = torch.cat([b[0] for b in batch]), torch.cat([b[1] for b in batch])
    mean, std = batch[0][2], batch[0][3]
    model = MotionVQVAE(TINY)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    history = []
    for _ in range(50):
        out = model(feats, mask)
        loss = reconstruction_losses(out["recon"], feats, mask, TINY, mean, std)["recon"] + out["commit_loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
    assert np.mean(history[-5:]) < 0.8 * np.mean(history[:5])


def test_latent_stats_hand_case_and_standardisation():
    z = torch.zeros(2, 1, 3, 2)
    z[0, 0, 0] = torch.tensor([1.0, 5.0])
    z[1, 0, 1] = torch.tensor([3.0, 5.0])
    z[0, 0, 2] = torch.tensor([7.0, 9.0])
    mask = torch.tensor([[True, False, True], [False, True, False]])
    stats = LatentStats.from_latents(z, mask, max_humans=2)
    # human tokens: (1, 5) and (3, 5) -> mean (2, 5), std (1, 0 -> floored); one object token (7, 9)
    np.testing.assert_allclose(stats.human_mean, [2.0, 5.0])
    np.testing.assert_allclose(stats.human_std, [1.0, 1e-3])
    np.testing.assert_allclose(stats.object_mean, [7.0, 9.0])
    assert LatentStats.from_dict(stats.to_dict()).to_dict() == stats.to_dict()
    mean, std = stats.slot_tensors(2, 1)
    z_std = standardize(z, mean, std, mask)
    torch.testing.assert_close(z_std[0, 0, 0], torch.tensor([-1.0, 0.0]))
    assert z_std[0, 0, 1].abs().max() == 0 and z_std[1, 0, 2].abs().max() == 0  # absent slots: exactly 0
    back = destandardize(z_std, mean, std, mask)
    torch.testing.assert_close(back, z)
    none = LatentStats.from_latents(z, torch.zeros(2, 3, dtype=torch.bool), max_humans=2)
    assert none.human_std.tolist() == [1.0, 1.0]  # no tokens: left unscaled
    with pytest.raises(ValueError, match="share one shape"):
        LatentStats(np.zeros(2), np.ones(2), np.zeros(3), np.ones(3))


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="codebook_sizes"):
        VQVAEConfig(codebook_sizes=())
    with pytest.raises(ValueError, match="divisible"):
        VQVAEConfig(latent_dim=10, entity_heads=4)
    with pytest.raises(ValueError, match="num_frames must be divisible"):
        TINY.num_latent(10)
    with pytest.raises(ValueError, match="weights must be >= 0"):
        VQVAEConfig(weight_world=-1.0)
    assert math.isfinite(TINY.weight_acceleration_consistency)


def test_a_batch_with_every_slot_present_quantises_as_the_masked_library_call():
    """quantize() skips the library's masked path when nothing is padded: same codes, loss, codebooks."""
    torch.manual_seed(0)
    model = MotionVQVAE(VQVAEConfig(width=32, latent_dim=16, codebook_sizes=(16, 16, 16))).train()
    twin = copy.deepcopy(model)
    b, t, v, d = 4, 10, 3, 16
    mask = torch.ones(b, v, dtype=torch.bool)
    for step in range(3):  # k-means init, then EMA updates and dead-code replacement
        x = torch.randn(b, t, v, d, generator=torch.Generator().manual_seed(step)) * (1 + step)
        torch.manual_seed(step)
        out = model.quantize(x, mask)
        torch.manual_seed(step)
        z, indices, commit = twin.quantizer(x.reshape(b, t * v, d), mask=torch.ones(b, t * v, dtype=torch.bool))
        assert torch.equal(out["z"].reshape(b, t * v, d), z)
        assert torch.equal(out["indices"].reshape(b, t * v, -1), indices)
        assert float(out["commit_loss"].detach()) == pytest.approx(float(commit.sum().detach()))
    mine, theirs = model.state_dict(), twin.state_dict()
    assert all(torch.equal(mine[k], theirs[k]) for k in mine)
