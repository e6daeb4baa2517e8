"""RetrievAdapt's temporal alignment of a retrieved clip to the storyboard (Supp. S4.6 "DTW and
re-timing").

    path  = DTW(target, source)                   dtaidistance.dtw_ndim.warping_path (C code)
    m(n)  = mean of the source frames matched to target frame n   (monotone, fractional; a
            discrete warping path fixes it to within one source frame: a clip played at half
            speed maps back to 2n ± 1)
    x'(n) = x(m(n)) by linear interpolation; velocities scaled by dm/dn (a clip played k times
            slower has 1/k of the speed)

Before re-timing the retrieved clip is placed rigidly: turned about the vertical so its trajectory
joints best match the proxy's on the floor plane (:func:`floor_yaw`, 2D Kabsch), then moved so
its mean pelvis is the proxy's (the floor stays at y = 0).

DTW comes from ``dtaidistance`` (maintained, C implementation, multivariate series through
``dtw_ndim``), run per clip on the CPU: N = 120 frames cost well under a millisecond.
"""

from __future__ import annotations

import numpy as np
import torch
from dtaidistance import dtw_ndim

from sketch2colab.models.features import HUMAN_VEL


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


def floor_yaw(source: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """The turn about +Y that best maps ``source`` onto ``target`` (radians, in the convention of
    ``models.features.turn_about_y`` and ``rotate_translate``).

    The 2D Kabsch solution on the floor plane: with centred (x, z) coordinates written as complex
    numbers p, q, the rotation e^{iφ} minimising Σ w |e^{iφ} p − q|² has φ = arg Σ w p̄ q, and
    ``turn_about_y`` by yaw multiplies by e^{−i yaw}, so yaw = −φ.

    Args:
        source, target: (B, M, 3) corresponding points (metres); weight: (B, M) >= 0.

    Returns:
        (B,) yaw; 0 where the points carry no direction (all weights 0 or all points coincide).
    """
    w = weight.to(source.dtype)[..., None]  # (B, M, 1)
    total = w.sum(1, keepdim=True).clamp_min(1e-12)

    def centred(x: torch.Tensor) -> torch.Tensor:  # (x, z) about the weighted mean, (B, M, 2)
        return x[..., [0, 2]] - (x[..., [0, 2]] * w).sum(1, keepdim=True) / total

    p, q, w = centred(source), centred(target), w[..., 0]
    dot = (w * (p * q).sum(-1)).sum(1)
    cross = (w * (p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0])).sum(1)
    return -torch.atan2(cross, dot)

