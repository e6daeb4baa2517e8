"""Contact F1, reliability bins, ECE and Brier score (Fig. 4 diagnostics, Supp. S4.5)."""

from __future__ import annotations

import math

import pytest
import torch

from sketch2colab.models.metrics import (
    brier_score, contact_f1, contact_f1_pooled, expected_calibration_error, reliability_bins,
)


def test_contact_f1_hand_computed_per_clip_and_pooled():
    pred = torch.tensor([[1, 1, 0, 0], [1, 1, 1, 0], [0, 0, 0, 0]], dtype=torch.bool)
    target = torch.tensor([[1, 0, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0]], dtype=torch.bool)
    f1 = contact_f1(pred, target)
    assert f1[:2].tolist() == pytest.approx([0.5, 1.0])  # TP 1, FP 1, FN 1 -> 2/4
    assert math.isnan(float(f1[2]))  # no contact in either labelling
    assert contact_f1_pooled(pred, target) == pytest.approx(2 * 4 / (2 * 4 + 1 + 1))


def test_contact_f1_mask_drops_entries():
    pred = torch.tensor([[1, 1, 0, 0]], dtype=torch.bool)
    target = torch.tensor([[1, 0, 1, 0]], dtype=torch.bool)
    mask = torch.tensor([[True, False, False, True]])
    assert float(contact_f1(pred, target, mask)[0]) == 1.0


def test_contact_f1_batched_equals_loop():
    gen = torch.Generator().manual_seed(0)
    pred = torch.rand(5, 6, 3, generator=gen) < 0.4
    target = torch.rand(5, 6, 3, generator=gen) < 0.4
    batched = contact_f1(pred, target)
    looped = torch.cat([contact_f1(pred[b:b + 1], target[b:b + 1]) for b in range(5)])
    torch.testing.assert_close(batched, looped, equal_nan=True)


def test_ece_zero_for_perfectly_calibrated_toy():
    probs = torch.tensor([0.25] * 4 + [0.75] * 4)
    labels = torch.tensor([1, 0, 0, 0, 1, 1, 1, 0], dtype=torch.bool)
    assert expected_calibration_error(probs, labels) == pytest.approx(0.0, abs=1e-12)


def test_ece_known_miscalibration():
    probs = torch.tensor([0.9, 0.9, 0.9, 0.9])
    labels = torch.tensor([1, 0, 1, 0], dtype=torch.bool)
    assert expected_calibration_error(probs, labels) == pytest.approx(0.4)
    # two bins: gap 0.1 (p = 0.9, all positive) and 0.3 (p = 0.3, none), each half the mass
    probs = torch.tensor([[0.9, 0.9], [0.3, 0.3]])
    labels = torch.tensor([[1, 1], [0, 0]], dtype=torch.bool)
    assert expected_calibration_error(probs, labels) == pytest.approx(0.2)


def test_reliability_bins_edges_are_right_closed():
    probs = torch.tensor([0.0, 0.1, 0.1000001, 0.55, 1.0], dtype=torch.float64)  # edges exact in float64
    labels = torch.tensor([0, 0, 1, 1, 1], dtype=torch.bool)
    bins = reliability_bins(probs, labels, num_bins=10)
    assert bins.edges.shape == (11,)
    assert bins.count.tolist() == [2, 1, 0, 0, 0, 1, 0, 0, 0, 1]
    assert float(bins.frequency[1]) == 1.0
    assert math.isnan(float(bins.confidence[2]))
    assert float(bins.confidence[0]) == pytest.approx(0.05)
    third = reliability_bins(torch.tensor([0.3, 0.7], dtype=torch.float64), labels[:2], num_bins=10)
    assert third.count.tolist() == [0, 0, 1, 0, 0, 0, 1, 0, 0, 0]  # 0.3 * 10 rounds above 3


def test_brier_hand_computed_with_mask():
    probs = torch.tensor([[0.9, 0.2, 0.5]])
    labels = torch.tensor([[1, 0, 1]], dtype=torch.bool)
    mask = torch.tensor([[True, True, False]])
    assert brier_score(probs, labels, mask) == pytest.approx((0.01 + 0.04) / 2)
    assert brier_score(probs, labels) == pytest.approx((0.01 + 0.04 + 0.25) / 3)


def test_bad_inputs():
    labels = torch.tensor([1, 0], dtype=torch.bool)
    with pytest.raises(ValueError, match=r"lie in \[0, 1\]"):
        brier_score(torch.tensor([1.2, 0.0]), labels)
    with pytest.raises(ValueError, match="bool mask"):
        contact_f1(torch.tensor([[1, 0]]), torch.tensor([[True, False]]))
    with pytest.raises(ValueError, match="num_bins"):
        expected_calibration_error(torch.tensor([0.2, 0.3]), labels, num_bins=0)
    with pytest.raises(ValueError, match="no entry selected"):
        brier_score(torch.tensor([0.2, 0.3]), labels, torch.zeros(2, dtype=torch.bool))
    with pytest.raises(ValueError, match="NaN"):
        brier_score(torch.tensor([float("nan"), 0.3]), labels)
    with pytest.raises(ValueError, match="with d0 = 2"):
        brier_score(torch.tensor([0.2, 0.3]), torch.tensor([True, False, True]))
