"""From per-entry errors to per-clip values, and from per-clip values to test-set figures.

Supp. S4.5: frame-wise metrics are "computed per clip and averaged over the test set". A clip
on which a metric is undefined (e.g. no controlled entry under a protocol) gets NaN and is left
out of the test-set mean, which :func:`mean_over_clips` reports together with the number of
clips that entered it.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch


def masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` over the entries where ``mask`` holds, per clip.

    Args:
        values: (B, ...) float.
        mask: (B, ...) bool, same shape as ``values``.

    Returns:
        (B,) float; NaN for clips with no entry in ``mask``.
    """
    flat_values = values.reshape(values.shape[0], -1)  # (B, E)
    flat_mask = mask.reshape(mask.shape[0], -1)  # (B, E)
    count = flat_mask.sum(1).to(values.dtype)
    total = torch.where(flat_mask, flat_values, 0.0).sum(1)  # masked-out entries may be inf
    return torch.where(count > 0, total / count.clamp_min(1), torch.full_like(total, float("nan")))


def mean_over_clips(per_clip: torch.Tensor) -> tuple[float, int]:
    """Test-set mean of a per-clip metric, ignoring NaN (undefined) clips.

    Args:
        per_clip: (B,) per-clip values.

    Returns:
        (mean, number of clips used); mean is NaN when no clip is defined.
    """
    values = torch.as_tensor(per_clip, dtype=torch.float64).reshape(-1)
    defined = ~torch.isnan(values)
    count = int(defined.sum())
    if count == 0:
        return float("nan"), 0
    return float(values[defined].mean()), count


def summarize(per_clip: Mapping[str, torch.Tensor]) -> dict[str, float]:
    """Test-set means of several per-clip metrics, ``{name: mean}`` (NaN clips skipped)."""
    return {name: mean_over_clips(values)[0] for name, values in per_clip.items()}
