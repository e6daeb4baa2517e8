"""The text–motion evaluator's parts: fps resampling, features, texts, the encoders and the loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from evaluator_factories import FakeSentenceEncoder
from factories import make_clip
from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.align import info_nce
from sketch2colab.models.evaluator import (EvaluatorConfig, TextMotionEvaluator, alignment_figures,
                                           contrastive_loss, shared_text_mask)
from sketch2colab.models.evaluator_features import (collate_clip_features, feature_stats, pack_clip,
                                                    raw_clip_features, resample_clip, resample_times)
from sketch2colab.models.evaluator_text import TextEmbeddingCache, split_descriptions

torch.set_num_threads(1)
SMALL = EvaluatorConfig(width=32, layers=1, heads=2, embed_dim=16, text_hidden=32, dropout=0.0)


def test_resample_times_hand_cases():
    np.testing.assert_allclose(resample_times(120, 30.0, 15.0), np.arange(60) * 2.0)  # 3.93 s -> 60 samples
    np.testing.assert_allclose(resample_times(120, 15.0, 15.0), np.arange(120))
    np.testing.assert_allclose(resample_times(5, 15.0, 30.0), np.arange(9) * 0.5)  # upsampling interleaves
    np.testing.assert_allclose(resample_times(7, 20.0, 15.0), [0.0, 4 / 3, 8 / 3, 4.0, 16 / 3])  # 0.3 s


def test_resample_clip_halves_30fps_exactly_and_interpolates_linear_motion():
    clip = make_clip(num_frames=20, fps=30.0)
    half = resample_clip(clip, 15.0)
    np.testing.assert_array_equal(half["positions"], clip.positions[:, ::2])
    np.testing.assert_allclose(half["rotations_6d"], clip.rotations_6d[:, ::2], atol=1e-6)
    np.testing.assert_allclose(half["object_poses"], clip.object_poses[:, ::2], atol=1e-6)
    # make_clip's object moves at speed * t along x: at 20 fps -> 15 Hz, x(t_k) = k / 15 exactly
    fast = make_clip(num_frames=7, fps=20.0, speed=1.0)
    x = resample_clip(fast, 15.0)["object_poses"][0, :, 0]
    np.testing.assert_allclose(x, np.arange(5) / 15.0, atol=1e-6)
    q = resample_clip(fast, 15.0)["object_poses"][0, :, 3:]
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    assert (q[:, 0] >= 0).all()


def test_features_of_one_motion_agree_at_15_and_30_fps():
    """A 30 fps clip and its every-other-frame 15 fps copy give the same features (velocities in m/s)."""
    clip30 = make_clip(num_frames=40, fps=30.0, speed=1.3)
    clip15 = clip30.replace(positions=clip30.positions[:, ::2], rotations_6d=clip30.rotations_6d[:, ::2],
                            object_poses=clip30.object_poses[:, ::2], object_anchors=clip30.object_anchors[:, ::2],
                            fps=15.0)
    h30, o30 = raw_clip_features(clip30, 15.0)
    h15, o15 = raw_clip_features(clip15, 15.0)
    assert h30.shape == h15.shape == (2, 20, h30.shape[-1])
    np.testing.assert_allclose(h30, h15, atol=1e-5)
    np.testing.assert_allclose(o30, o15, atol=1e-5)
    # the pelvis velocity channel reads the clip's speed along x in m/s
    from sketch2colab.models.features import HUMAN_VEL
    np.testing.assert_allclose(h15[0, :-1, HUMAN_VEL][:, 0], 1.3, atol=1e-4)


def test_split_descriptions():
    assert split_descriptions("two people hug\n\n  they let go \n") == ("two people hug", "they let go")
    assert split_descriptions("move1_carry_together") == ("move1 carry together",)
    assert split_descriptions("pass2") == ("pass2",)
    with pytest.raises(InputFormatError, match="empty clip text"):
        split_descriptions(" \n ")


def test_text_cache_encodes_each_description_once():
    fake = FakeSentenceEncoder()
    cache = TextEmbeddingCache(fake)
    a = cache.embed(["x", "y", "x"])
    b = cache.embed(["y", "z"])
    assert fake.encoded == ["x", "y", "z"]
    np.testing.assert_array_equal(a[1], b[0])
    assert a.shape == (3, 384) and cache.embed([]).shape == (0, 384)


def test_contrastive_loss_hand_cases():
    e = torch.eye(2)
    # orthogonal unit pairs, scale 1: -log(e / (e + 1)) = log(1 + 1/e)
    assert math.isclose(float(contrastive_loss(e, e, torch.eye(2, dtype=torch.bool), 1.0)), math.log(1 + math.exp(-1)),
                        rel_tol=1e-6)
    # both clips share a text: targets 1/2 each, logits [[1, 0], [0, 1]] -> -(log p + log(1 - p)) / 2
    p = math.exp(1) / (math.exp(1) + 1)
    shared = contrastive_loss(e, e, torch.ones(2, 2, dtype=torch.bool), 1.0)
    assert math.isclose(float(shared), -(math.log(p) + math.log(1 - p)) / 2, rel_tol=1e-6)


def test_contrastive_loss_with_distinct_texts_is_clip_infonce():
    g = torch.Generator().manual_seed(0)
    a = torch.nn.functional.normalize(torch.randn(6, 8, generator=g), dim=-1)
    b = torch.nn.functional.normalize(torch.randn(6, 8, generator=g), dim=-1)
    ours = contrastive_loss(a, b, shared_text_mask(torch.arange(6)), 1 / 0.07)
    torch.testing.assert_close(ours, info_nce(a, b, 0.07))


def test_shared_text_mask_combines_keys():
    m = shared_text_mask(torch.tensor([0, 1, 2, 1]), torch.tensor([5, 6, 5, 7]))
    expected = torch.tensor([[1, 0, 1, 0], [0, 1, 0, 1], [1, 0, 1, 0], [0, 1, 0, 1]], dtype=torch.bool)
    assert torch.equal(m, expected)


def test_alignment_figures_perfect_and_shuffled():
    rng = np.random.default_rng(0)
    emb = np.eye(8)
    out = alignment_figures(emb, emb, np.arange(8), rng)
    assert out["r_precision_group"] == 8
    assert out["r_precision_top1"] == 1.0 and out["mm_dist"] == 0.0 and out["own_text_closer"] == 1.0
    assert out["r_precision_top1_shuffled"] < 1.0 and out["mm_dist_shuffled"] > 0.0
    same_text = alignment_figures(emb, emb, np.zeros(8), np.random.default_rng(0))
    assert math.isnan(same_text["own_text_closer"])  # every shuffled text equals the own one


def _encode(model, clips, stats):
    batch = collate_clip_features([pack_clip(*raw_clip_features(c, SMALL.feature_fps), stats, 2, 1) for c in clips])
    with torch.no_grad():
        return model.encode_motion(batch["features"], batch["entity_mask"], batch["frame_mask"])


def test_motion_encoder_unit_norm_person_order_and_padding_invariance():
    torch.manual_seed(0)
    model = TextMotionEvaluator(SMALL).eval()
    long, short = make_clip(num_frames=24, fps=15.0, seed=1), make_clip(num_frames=24, fps=30.0, seed=2)
    stats = feature_stats([long, short], SMALL.feature_fps)
    both = _encode(model, [long, short], stats)  # 24 and 12 samples at 15 Hz: the second is padded
    alone = torch.cat([_encode(model, [long], stats), _encode(model, [short], stats)])
    torch.testing.assert_close(both, alone, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(both.norm(dim=-1), torch.ones(2))
    swapped = long.replace(positions=long.positions[::-1], rotations_6d=long.rotations_6d[::-1])
    torch.testing.assert_close(_encode(model, [swapped], stats), both[:1], atol=1e-5, rtol=1e-5)
    without = make_clip(num_frames=24, fps=15.0, seed=1, objects=0)
    assert not torch.allclose(_encode(model, [without], stats), both[:1], atol=1e-4)  # the object counts


def test_encode_descriptions_averages_projections():
    torch.manual_seed(0)
    model = TextMotionEvaluator(SMALL).eval()
    frozen = torch.randn(1, 3, SMALL.text_dim)
    with torch.no_grad():
        got = model.encode_descriptions(frozen, torch.tensor([[True, True, False]]))
        parts = model.encode_text(frozen[0, :2])
    torch.testing.assert_close(got[0], torch.nn.functional.normalize(parts.sum(0), dim=0))


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="feature_fps must be > 0 Hz, got 0"):
        EvaluatorConfig(feature_fps=0)
    with pytest.raises(ValueError, match=r"width \(30\) must be divisible by heads \(4\)"):
        EvaluatorConfig(width=30)
