"""FID, R-Precision, MM Dist, Diversity and MultiModality (T2M / InterGen conventions)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.distance import cdist
import torch

from sketch2colab.models.metrics import (
    diversity, embedding_statistics, euclidean_distance_matrix, fid, frechet_distance, multimodality,
    text_motion_alignment, trace_sqrt_product,
)


def _random_spd(rng: np.random.Generator, dim: int) -> np.ndarray:
    a = rng.normal(size=(dim, dim))
    return a @ a.T + 0.1 * np.eye(dim)


def test_fid_of_identical_embeddings_is_zero():
    emb = np.random.default_rng(0).normal(size=(200, 16))
    assert fid(emb, emb) == pytest.approx(0.0, abs=1e-9)


def test_frechet_distance_closed_forms():
    # 1D: (mu1 - mu2)^2 + (s1 - s2)^2
    assert frechet_distance(np.array([1.0]), np.array([[4.0]]), np.array([-2.0]), np.array([[1.0]])) \
        == pytest.approx(9.0 + 1.0)
    # diagonal: |mu1 - mu2|^2 + sum (sqrt(a) - sqrt(b))^2
    a, b = np.array([1.0, 4.0, 9.0]), np.array([4.0, 1.0, 0.25])
    mu1, mu2 = np.array([0.0, 1.0, 2.0]), np.array([1.0, 1.0, 0.0])
    expected = 5.0 + ((np.sqrt(a) - np.sqrt(b)) ** 2).sum()
    assert frechet_distance(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(expected)


def test_trace_sqrt_matches_scipy_sqrtm_on_non_commuting_covariances():
    rng = np.random.default_rng(1)
    s1, s2 = _random_spd(rng, 6), _random_spd(rng, 6)
    reference = np.trace(scipy.linalg.sqrtm(s1 @ s2)).real
    assert trace_sqrt_product(s1, s2) == pytest.approx(reference, rel=1e-9)


def test_fid_is_stable_for_singular_covariances():
    # 10 samples in 32 dimensions: rank-deficient covariances (the reference code needs eps*I)
    emb = np.random.default_rng(2).normal(size=(10, 32))
    value = fid(emb, emb + 1e-12)
    assert np.isfinite(value) and value == pytest.approx(0.0, abs=1e-6)
    shifted = fid(emb, emb + 3.0)
    assert shifted == pytest.approx(32 * 9.0, rel=1e-6)  # same covariance, mean moved by 3 per axis


def test_fid_of_sampled_gaussians_approaches_closed_form():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(20000, 2)) * np.array([1.0, 2.0])
    y = rng.normal(size=(20000, 2)) * np.array([3.0, 2.0]) + np.array([1.0, 0.0])
    assert fid(x, y) == pytest.approx(1.0 + (1.0 - 3.0) ** 2, abs=0.1)


def test_embedding_statistics_follow_np_cov():
    emb = torch.randn(50, 4, generator=torch.Generator().manual_seed(0))
    mean, cov = embedding_statistics(emb)
    np.testing.assert_allclose(cov, np.cov(emb.numpy().astype(np.float64), rowvar=False))
    np.testing.assert_allclose(mean, emb.numpy().mean(0), rtol=1e-6)


def test_r_precision_is_one_for_identical_separated_embeddings():
    emb = 10.0 * np.eye(64)
    result = text_motion_alignment(emb, emb, np.random.default_rng(0))
    np.testing.assert_allclose(result.r_precision, [1.0, 1.0, 1.0])
    assert result.mm_dist == 0.0
    assert result.num_samples == 64


def test_r_precision_hand_computed_second_rank():
    # motion i = 0.4 e_i + 0.6 e_p(i) (scaled 10) with p swapping neighbours: for text i, motion
    # p(i) is at 4*sqrt(2), its own at 6*sqrt(2), every other at sqrt(152): own rank is 2.
    size = 32
    text = 10.0 * np.eye(size)
    partner = np.arange(size) ^ 1
    motion = 0.4 * text + 0.6 * text[partner]
    result = text_motion_alignment(text, motion, np.random.default_rng(5), group_size=size)
    np.testing.assert_allclose(result.r_precision, [0.0, 1.0, 1.0])
    assert result.mm_dist == pytest.approx(6.0 * np.sqrt(2.0))


def _t2m_reference(text: np.ndarray, motion: np.ndarray, order: np.ndarray, top_k: int = 3):
    """T2M's loop: per batch, euclidean matrix, argsort per text row, calculate_top_k."""
    counts, match, size = np.zeros(top_k), 0.0, 0
    for rows in order:
        dist = cdist(text[rows], motion[rows])
        match += dist.trace()
        ranks = np.argsort(dist, axis=1, kind="stable")
        correct = np.zeros(len(rows), dtype=bool)
        for k in range(top_k):
            correct = correct | (ranks[:, k] == np.arange(len(rows)))
            counts[k] += correct.sum()
        size += len(rows)
    return counts / size, match / size


def test_r_precision_equals_t2m_loop_and_drops_last_group():
    rng = np.random.default_rng(7)
    text = rng.normal(size=(100, 8))
    motion = text + rng.normal(scale=1.5, size=text.shape)
    result = text_motion_alignment(text, motion, np.random.default_rng(11))
    order = np.random.default_rng(11).permutation(100)[:96].reshape(3, 32)
    expected_rp, expected_mm = _t2m_reference(text, motion, order)
    np.testing.assert_allclose(result.r_precision, expected_rp)
    assert result.mm_dist == pytest.approx(expected_mm)
    assert result.num_samples == 96
    assert 0.0 < result.r_precision[0] < result.r_precision[2] < 1.0


def test_euclidean_distance_matrix_matches_cdist():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(7, 3))
    np.testing.assert_allclose(euclidean_distance_matrix(a, b), cdist(a, b), atol=1e-12)


def test_diversity_hand_checks():
    assert diversity(np.ones((300, 4)), np.random.default_rng(0)) == 0.0
    # E|x - y| for x, y ~ N(0, I_D) is close to sqrt(2 D) for large D
    emb = np.random.default_rng(1).normal(size=(1000, 512))
    assert diversity(emb, np.random.default_rng(2)) == pytest.approx(np.sqrt(2 * 512), rel=0.02)
    first = diversity(emb, np.random.default_rng(3))
    assert first == diversity(emb, np.random.default_rng(3))
    rng = np.random.default_rng(3)
    i, j = rng.choice(1000, 300, replace=False), rng.choice(1000, 300, replace=False)
    assert first == pytest.approx(np.linalg.norm(emb[i] - emb[j], axis=1).mean())


def test_multimodality_hand_checks():
    same = np.repeat(np.random.default_rng(0).normal(size=(4, 1, 8)), 12, axis=1)
    assert multimodality(same, np.random.default_rng(0)) == 0.0
    emb = np.random.default_rng(1).normal(size=(20, 30, 512))
    assert multimodality(emb, np.random.default_rng(2)) == pytest.approx(np.sqrt(2 * 512), rel=0.02)


def test_bad_inputs():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="at least 300 samples"):
        diversity(np.zeros((299, 4)), rng)
    with pytest.raises(ValueError, match="at least 10 generations"):
        multimodality(np.zeros((3, 9, 4)), rng)
    with pytest.raises(ValueError, match="at least group_size=32"):
        text_motion_alignment(np.zeros((31, 4)), np.zeros((31, 4)), rng)
    with pytest.raises(ValueError, match="one shape"):
        text_motion_alignment(np.zeros((64, 4)), np.zeros((64, 5)), rng)
    with pytest.raises(ValueError, match="NaN"):
        fid(np.full((5, 2), np.nan), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="at least 2 embeddings"):
        fid(np.zeros((1, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="one D"):
        frechet_distance(np.zeros(2), np.eye(2), np.zeros(3), np.eye(3))
