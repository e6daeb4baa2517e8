"""models/features.py, models/vqvae.py, models/decoder_api.py."""

import numpy as np
import pytest
import torch

from factories import make_clip
from sketch2colab.models.features import (FEATURE_WIDTH, HUMAN_CONTACT, FeatureStats, foot_contacts,
                                          human_features, normalize, object_features, pack_entities,
                                          unpack_motion)
from sketch2colab.models.vqvae import (MotionVQVAE, VQVAEConfig, codebook_statistics,
                                       reconstruction_losses)

TINY = VQVAEConfig(width=16, latent_dim=8, entity_heads=2, codebook_sizes=(16, 8), kmeans_iters=2)


def _clip_batch(clip, stats, max_humans=2, max_objects=1):
    hum = human_features(torch.from_numpy(clip.positions), torch.from_numpy(clip.rotations_6d), clip.fps)
    obj = object_features(torch.from_numpy(clip.object_poses), torch.from_numpy(clip.object_anchors))
    feats, mask = pack_entities(hum, obj, max_humans, max_objects)
    mean, std = stats.slot_tensors(max_humans, max_objects)
    return normalize(feats[None], mean, std, mask[None]), mask[None], mean, std


def _stats(clips):
    hum = [human_features(torch.from_numpy(c.positions), torch.from_numpy(c.rotations_6d), c.fps) for c in clips]
    obj = [object_features(torch.from_numpy(c.object_poses), torch.from_numpy(c.object_anchors)) for c in clips]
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
    assert feats.shape == (1, 3, 8, FEATURE_WIDTH)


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


def test_reconstruction_loss_is_zero_on_target_and_ignores_padding():
    x = torch.randn(1, 3, 8, FEATURE_WIDTH)
    mask = torch.tensor([[True, True, False]])
    y = x.clone()
    y[:, 2] += 5.0  # a padded object slot may hold anything
    losses = reconstruction_losses(y, x, mask, TINY)
    assert float(losses["recon"]) == 0.0


def test_training_reduces_loss_on_tiny_fixture():
    torch.manual_seed(0)
    clips = [make_clip(num_frames=16, seed=i) for i in range(4)]
    stats = _stats(clips)
    batch = [_clip_batch(c, stats) for c in clips]
    feats, mask = torch.cat([b[0] for b in batch]), torch.cat([b[1] for b in batch])
    model = MotionVQVAE(TINY)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    history = []
    for _ in range(50):
        out = model(feats, mask)
        loss = reconstruction_losses(out["recon"], feats, mask, TINY)["recon"] + out["commit_loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
    assert np.mean(history[-5:]) < 0.8 * np.mean(history[:5])


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="codebook_sizes"):
        VQVAEConfig(codebook_sizes=())
    with pytest.raises(ValueError, match="divisible"):
        VQVAEConfig(latent_dim=10, entity_heads=4)
    with pytest.raises(ValueError, match="num_frames must be divisible"):
        TINY.num_latent(10)
