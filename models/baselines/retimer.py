"""RetrievAdapt's temporal alignment of a retrieved clip to the storyboard (Supp. S4.6 "DTW and
re-timing").

    path  = DTW(target, source)                   dtaidistance.dtw_ndim.warping_path (C code)
    m(n)  = mean of the source frames matched to target frame n   (monotone, fractional; a
            discrete warping path fixes it to within one source frame: a clip played at half
            speed maps back to 2n ± 1)
    x'(n) = x(m(n)) by linear interpolation; velocities scaled by dm/dn (a clip played k times
            slower has 1/k of the speed)

DTW comes from ``dtaidistance`` (maintained, C implementation, multivariate series through
``dtw_ndim``), run per clip on the CPU: N = 120 frames cost well under a millisecond.
"""

from __future__ import annotations

import numpy as np
import torch
from dtaidistance import dtw_ndim

from sketch2colab.models.features import HUMAN_VEL, rotate_translate


def dtw_source_index(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """For each target frame, the (fractional) source frame DTW aligns it with.

    Args:
        source: (Ns, C) the series to re-time; target: (Nt, C) the timing to follow.

    Returns:
        (Nt,) float64 non-decreasing indices into [0, Ns − 1].
    """
    path = dtw_ndim.warping_path(np.ascontiguousarray(target, np.float64),
                                 np.ascontiguousarray(source, np.float64), use_c=True)
    pairs = np.asarray(path, np.int64)  # (L, 2) rows [target frame, source frame]
    sums = np.bincount(pairs[:, 0], weights=pairs[:, 1].astype(np.float64), minlength=len(target))
    counts = np.bincount(pairs[:, 0], minlength=len(target))
    return np.maximum.accumulate(sums / np.maximum(counts, 1))


def resample_frames(raw: torch.Tensor, index: torch.Tensor, max_humans: int) -> torch.Tensor:
    """Raw slot features at fractional frames, velocities rescaled to the new timing.

    Args:
        raw: (V, Ns, D) raw (unnormalised) slot features.
        index: (Nt,) fractional source frames (non-decreasing).
        max_humans: human slots (their velocity channels are rescaled).

    Returns:
        (V, Nt, D).
    """
    lo = index.floor().long().clamp(0, raw.shape[1] - 1)
    hi = (lo + 1).clamp(max=raw.shape[1] - 1)
    w = (index - lo.to(index.dtype)).to(raw.dtype)[None, :, None]  # (1, Nt, 1)
    out = torch.lerp(raw[:, lo], raw[:, hi], w)
    rate = torch.gradient(index.to(raw.dtype))[0] if len(index) > 1 else torch.ones_like(index, dtype=raw.dtype)
    hum = out[:max_humans]
    vel = hum[..., HUMAN_VEL] * rate[None, :, None]  # (H, Nt, 66)
    hum = torch.cat([hum[..., :HUMAN_VEL.start], vel, hum[..., HUMAN_VEL.stop:]], -1)
    return torch.cat([hum, out[max_humans:]], 0)


def shift_to(raw: torch.Tensor, offset: torch.Tensor, max_humans: int) -> torch.Tensor:
    """Raw slot features (B, V, N, D) moved by ``offset`` (B, 3) metres in x and z (floor kept)."""
    return rotate_translate(raw, torch.zeros(raw.shape[0], dtype=raw.dtype, device=raw.device), offset, max_humans)

