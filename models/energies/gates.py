"""Time, path and quality gates and the effective 2D weights (Supp. S2.5.2, Eqs. S14–S19).

Notation (code -> paper):
    frame index i (0-based)      -> n − 1
    locations (B, K)             -> k ∈ T_key ⊂ [0, N]
    intervals[..., 0 / 1]        -> n_beg, n_end (0-based, inclusive; same shift as n)
    lifted_keyposes (B,K,H,22,3) -> p̂_{ν(k), j}^{(h)} = K̂_3D^{(h)}[k, j]
    lifted_paths (B,H,Jt,N,3)    -> p̂_{n, j}^{(h)} along the lifted trajectory T̂_3D
"""

from __future__ import annotations

import functools

import numpy as np
import torch
import torch.nn.functional as F
from scipy.signal import savgol_coeffs

from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import guard_scale, safe_norm
from sketch2colab.models.energies.sketch_plane import Projection, project_clip_points
from sketch2colab.storyboard.camera import project_points
from sketch2colab.storyboard.scales import MIN_S_2D

_PAD_MODES = {"mirror": "reflect", "nearest": "replicate"}


def time_gate(locations: torch.Tensor, keyframe_mask: torch.Tensor, num_frames: int,
              cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """g_time(n) of Eq. (S14), σ_k = sigma_k_frames / N.

    Args:
        locations: (B, K) keyframe locations k ∈ [0, N].
        keyframe_mask: (B, K) bool, False for padding keyframes.
        num_frames: N (>= 2).
        cfg: supplies σ_k.

    Returns:
        (B, N) gate in [0, 1]; 0 everywhere for a clip without keyframes.
    """
    sigma_k = cfg.sigma_k_frames / num_frames
    frame_time = torch.arange(num_frames, dtype=locations.dtype, device=locations.device)
    frame_time = frame_time / (num_frames - 1)  # (n − 1)/(N − 1), (N,)
    diff = frame_time[None, None, :] - (locations / num_frames)[..., None]  # (B, K, N)
    logits = -diff.square() / (2.0 * sigma_k**2)
    logits = logits.masked_fill(~keyframe_mask[..., None], float("-inf"))
    return logits.amax(1).exp()


def path_gate(intervals: torch.Tensor, num_frames: int,
              cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """g_path(n, h, j) of Eq. (S15): σ((n − n_beg)/σ_n) σ((n_end − n)/σ_n).

    Args:
        intervals: (B, H, Jt, 2) active intervals [n_beg, n_end], 0-based frames.
        num_frames: N.
        cfg: supplies σ_n.

    Returns:
        (B, H, Jt, N) gate in (0, 1); ≈ 0.5 at an interval's ends.
    """
    n = torch.arange(num_frames, dtype=intervals.dtype, device=intervals.device)
    begin, end = intervals[..., :1], intervals[..., 1:]  # (B, H, Jt, 1)
    return torch.sigmoid((n - begin) / cfg.sigma_n) * torch.sigmoid((end - n) / cfg.sigma_n)


def keyframe_quality_gate(lifted_keyposes: torch.Tensor | None, keyposes_2d: torch.Tensor,
                          s_2d: torch.Tensor, intrinsics: torch.Tensor,
                          world_to_camera: torch.Tensor, cfg: EnergyConfig = DEFAULT_CONFIG,
                          projection: Projection = project_points) -> torch.Tensor:
    """g_qual,key(k, h, j) from the 2D→3D→2D cycle error e^cyc of Eq. (S16).

    Args:
        lifted_keyposes: (B, K, H, 22, 3) lifted 3D keyposes (metres), or None when lift
            quality is unavailable (gate = 1).
        keyposes_2d: (B, K, H, 22, 2) sketched keyposes K_2D, pixels.
        s_2d: (B,) pixels (raised to ``storyboard.scales.MIN_S_2D``).
        intrinsics, world_to_camera: (B, 3, 3), (B, 4, 4) sketch camera.
        cfg: supplies σ_cyc.
        projection: Π_cam.

    Returns:
        (B, K, H, 22) gate in (0, 1].
    """
    if lifted_keyposes is None:
        return torch.ones_like(keyposes_2d[..., 0])
    reprojected = project_clip_points(lifted_keyposes, intrinsics, world_to_camera, projection)
    scale = guard_scale(s_2d, MIN_S_2D).view(-1, 1, 1, 1)
    error = safe_norm(reprojected - keyposes_2d) / scale  # e^cyc, (B, K, H, 22)
    return torch.exp(-error.square() / (2.0 * cfg.sigma_cyc**2))


@functools.lru_cache(maxsize=16)
def _savgol_kernels(window: int, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre taps (window,) and edge-fit rows (window//2, window) for the first/last frames."""
    half = window // 2
    centre = savgol_coeffs(window, order, use="dot")
    first = np.stack([savgol_coeffs(window, order, pos=p, use="dot") for p in range(half)])
    last = np.stack([savgol_coeffs(window, order, pos=p, use="dot")
                     for p in range(half + 1, window)])
    return centre, first, last


def savgol_smooth(series: torch.Tensor, window: int = 7, order: int = 2,
                  mode: str = "interp") -> torch.Tensor:
    """Savitzky–Golay filter along time as a conv1d: SG_7 of Eq. (S17); differentiable.

    The taps come from ``scipy.signal.savgol_coeffs`` and the result matches
    ``scipy.signal.savgol_filter(series, window, order, axis=-2, mode=mode)``.
    Edge modes: "interp" (default; the first and last ``window // 2`` outputs evaluate the
    order-``order`` polynomial fitted to the first / last ``window`` samples), "mirror"
    (reflect about the end sample) or "nearest" (repeat the end sample).

    Args:
        series: (..., N, D) samples along time, N >= window.
        window, order: filter size and polynomial order.
        mode: edge mode, as above.

    Returns:
        (..., N, D) smoothed series.
    """
    num = series.shape[-2]
    if num < window:
        raise ValueError(f"savgol_smooth needs at least window={window} frames, got {num}")
    centre, first, last = (torch.as_tensor(k, dtype=series.dtype, device=series.device)
                           for k in _savgol_kernels(window, order))
    half = window // 2
    lead = series.shape[:-2]
    flat = series.movedim(-2, -1).reshape(-1, 1, num)  # (M, 1, N), M = prod(lead) * D
    if mode == "interp":
        interior = F.conv1d(flat, centre.view(1, 1, -1))  # (M, 1, N − 2·half)
        head = flat[..., :window] @ first.T  # (M, 1, half)
        tail = flat[..., -window:] @ last.T
        smoothed = torch.cat([head, interior, tail], -1)
    elif mode in _PAD_MODES:
        padded = F.pad(flat, (half, half), mode=_PAD_MODES[mode])
        smoothed = F.conv1d(padded, centre.view(1, 1, -1))
    else:
        raise ValueError(f"mode must be 'interp', 'mirror' or 'nearest', got {mode!r}")
    return smoothed.reshape(*lead, series.shape[-1], num).movedim(-1, -2)


def trajectory_quality_gate(lifted_paths: torch.Tensor | None, s_3d: torch.Tensor,
                            num_frames: int, cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """g_qual,tr(n, h, j) from the SG_7 residual e^lift of Eq. (S17).

    Args:
        lifted_paths: (B, H, Jt, N, 3) per-frame lifted joint positions p̂ (metres), or None
            when lift quality is unavailable (gate = 1).
        s_3d: (B,) metres.
        num_frames: N (used for the shape of the all-ones gate).
        cfg: supplies σ_lift3D and the SG window, order and edge mode.

    Returns:
        (B, H, Jt, N) gate in (0, 1]; (B, 1, 1, N) of ones when ``lifted_paths`` is None.
    """
    if lifted_paths is None:
        return torch.ones(s_3d.shape[0], 1, 1, num_frames, dtype=s_3d.dtype, device=s_3d.device)
    smooth = savgol_smooth(lifted_paths, cfg.sg_window, cfg.sg_order, cfg.sg_edge_mode)
    error = safe_norm(lifted_paths - smooth) / s_3d.view(-1, 1, 1, 1)  # e^lift, (B, H, Jt, N)
    return torch.exp(-error.square() / (2.0 * cfg.sigma_lift3d**2))


def keyframe_weights_2d(time_gate_values: torch.Tensor, keyframe_frames: torch.Tensor,
                        quality: torch.Tensor, cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """λ_key^2D(k, h, j) = λ̄ g_time(ν(k)) g_qual,key(k, h, j), Eq. (S18).

    Args:
        time_gate_values: (B, N) from :func:`time_gate`.
        keyframe_frames: (B, K) int64 ν(k) − 1.
        quality: (B, K, H, 22) from :func:`keyframe_quality_gate`.
        cfg: supplies λ̄_key^2D.

    Returns:
        (B, K, H, 22).
    """
    at_keys = time_gate_values.gather(1, keyframe_frames)  # (B, K)
    return cfg.lambda_key_2d_bar * at_keys[..., None, None] * quality


def trajectory_weights_2d(path: torch.Tensor, quality: torch.Tensor,
                          cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """λ_tr^2D(n, h, j) = λ̄ g_path(n, h, j) g_qual,tr(n, h, j), Eq. (S19).

    Args:
        path: (B, H, Jt, N) from :func:`path_gate`.
        quality: (B, H, Jt, N) (or broadcastable) from :func:`trajectory_quality_gate`.
        cfg: supplies λ̄_tr^2D.

    Returns:
        (B, H, Jt, N).
    """
    return cfg.lambda_tr_2d_bar * path * quality
