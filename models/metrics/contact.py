"""Contact diagnostics of Fig. 4 (Supp. S4.5): Contact F1, ECE and Brier score.

- **Contact F1** from binary contact labels, per clip (for medians/IQR over clips) and pooled
  over every labelled entry of the test set (micro-averaged).
- **Reliability diagram / ECE**: predicted contact probabilities p are the confidences of the
  *positive* class (a binary reliability diagram plots the observed contact frequency against
  p). Equal-width bins over [0, 1] (default 10): bin b holds p ∈ (b/M, (b+1)/M], and the first
  bin also holds p = 0. ECE = Σ_b (n_b / n) · |freq_b − conf_b|, with conf_b the mean p and
  freq_b the share of positive labels in bin b (a fraction; ×100 for the ECE% of Table S7).
- **Brier score** = mean (p − y)².

Labels and probabilities may have any shape (B, ...), e.g. (B, N, pairs); an optional mask of
the same shape selects the annotated entries.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from sketch2colab.models.metrics.validation import as_bool, as_float

DEFAULT_NUM_BINS = 10


class ReliabilityBins(NamedTuple):
    """Per-bin statistics of a reliability diagram, (M,) each.

    ``confidence`` and ``frequency`` are NaN for empty bins.
    """

    edges: torch.Tensor
    count: torch.Tensor
    confidence: torch.Tensor
    frequency: torch.Tensor


def _select(mask: torch.Tensor | None, reference: torch.Tensor, sizes: dict[str, int]) -> torch.Tensor:
    if mask is None:
        return torch.ones_like(reference, dtype=torch.bool)
    checked = as_bool("mask", mask, tuple(f"d{i}" for i in range(reference.ndim)), sizes)
    return checked


def _confusion(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
    """(B,) true positives, false positives, false negatives over the masked entries."""
    sizes: dict[str, int] = {}
    pred = as_bool("predicted", predicted, tuple(f"d{i}" for i in range(torch.as_tensor(predicted).ndim)), sizes)
    ref = as_bool("target", target, tuple(f"d{i}" for i in range(pred.ndim)), sizes)
    if pred.ndim < 1:
        raise ValueError("contact labels must have a batch axis, got a scalar")
    keep = _select(mask, pred, sizes)
    flat = [x.reshape(x.shape[0], -1) for x in (pred, ref, keep)]  # (B, E) each
    pred_f, ref_f, keep_f = flat
    tp = (pred_f & ref_f & keep_f).sum(1)
    fp = (pred_f & ~ref_f & keep_f).sum(1)
    fn = (~pred_f & ref_f & keep_f).sum(1)
    return tp.to(torch.float64), fp.to(torch.float64), fn.to(torch.float64)


def _f1(tp: torch.Tensor, fp: torch.Tensor, fn: torch.Tensor) -> torch.Tensor:
    """F1 = 2TP / (2TP + FP + FN); NaN when there is no positive in either labelling."""
    denominator = 2 * tp + fp + fn
    return torch.where(denominator > 0, 2 * tp / denominator.clamp_min(1), torch.nan)


def contact_f1(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Contact F1 per clip.

    Args:
        predicted: (B, ...) bool predicted contact labels.
        target: (B, ...) bool ground-truth contact labels.
        mask: optional (B, ...) bool, the annotated entries.

    Returns:
        (B,) F1 in [0, 1]; NaN for a clip where neither labelling has a contact (undefined).
    """
    return _f1(*_confusion(predicted, target, mask))


def contact_f1_pooled(predicted: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Contact F1 over all entries of all clips at once (micro average); arguments as :func:`contact_f1`."""
    tp, fp, fn = (x.sum() for x in _confusion(predicted, target, mask))
    return float(_f1(tp, fp, fn))


def _probabilities(probabilities: torch.Tensor, labels: torch.Tensor,
                   mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat (E,) probabilities and float labels of the selected entries, checked."""
    sizes: dict[str, int] = {}
    prob = as_float("probabilities", probabilities,
                    tuple(f"d{i}" for i in range(torch.as_tensor(probabilities).ndim)), sizes)
    label = as_bool("labels", labels, tuple(f"d{i}" for i in range(prob.ndim)), sizes)
    if bool(((prob < 0) | (prob > 1)).any()):
        raise ValueError(f"probabilities must lie in [0, 1], got range [{float(prob.min())}, {float(prob.max())}]")
    keep = _select(mask, prob, sizes)
    if not bool(keep.any()):
        raise ValueError("no entry selected: calibration needs at least one labelled probability")
    return prob[keep], label[keep].to(torch.float64)


def reliability_bins(probabilities: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor | None = None,
                     num_bins: int = DEFAULT_NUM_BINS) -> ReliabilityBins:
    """Equal-width reliability-diagram bins (see the module docstring).

    Args:
        probabilities: (B, ...) predicted contact probabilities in [0, 1].
        labels: (B, ...) bool ground-truth contacts.
        mask: optional (B, ...) bool, the annotated entries.
        num_bins: M, number of equal-width bins.

    Returns:
        :class:`ReliabilityBins` with (M + 1,) edges and (M,) count, confidence, frequency.
    """
    if num_bins < 1:
        raise ValueError(f"num_bins must be >= 1, got {num_bins}")
    prob, label = _probabilities(probabilities, labels, mask)
    edges = torch.linspace(0.0, 1.0, num_bins + 1, dtype=torch.float64)
    index = torch.bucketize(prob, edges[1:-1], right=False)  # (E,) bin b holds (b/M, (b+1)/M]
    count = torch.zeros(num_bins, dtype=torch.float64).index_add_(0, index, torch.ones_like(prob))
    conf_sum = torch.zeros(num_bins, dtype=torch.float64).index_add_(0, index, prob)
    pos_sum = torch.zeros(num_bins, dtype=torch.float64).index_add_(0, index, label)
    nonempty = count > 0
    confidence = torch.where(nonempty, conf_sum / count.clamp_min(1), torch.nan)
    frequency = torch.where(nonempty, pos_sum / count.clamp_min(1), torch.nan)
    return ReliabilityBins(edges, count, confidence, frequency)


def expected_calibration_error(probabilities: torch.Tensor, labels: torch.Tensor,
                               mask: torch.Tensor | None = None, num_bins: int = DEFAULT_NUM_BINS) -> float:
    """ECE = Σ_b (n_b / n) |freq_b − conf_b| over equal-width bins, a fraction in [0, 1].

    Arguments as :func:`reliability_bins`.
    """
    bins = reliability_bins(probabilities, labels, mask, num_bins)
    nonempty = bins.count > 0
    gap = (bins.frequency[nonempty] - bins.confidence[nonempty]).abs()
    return float((bins.count[nonempty] * gap).sum() / bins.count.sum())


def brier_score(probabilities: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Brier score = mean (p − y)² over the selected entries; arguments as :func:`reliability_bins`."""
    prob, label = _probabilities(probabilities, labels, mask)
    return float((prob - label).square().mean())
