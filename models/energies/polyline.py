"""Soft closest-point distance to a polyline (Supp. S2.5.2, Eqs. S20–S21), 2D or 3D.

A polyline is a padded vertex tensor (..., V, D) plus a segment mask (..., V − 1): segment s
joins vertices s and s + 1 and is valid where the mask is True. A multi-stroke sketch is one
vertex list with the segment between two strokes marked invalid (a break); padding vertices
have invalid segments too. Zero-length (degenerate) segments are valid and measure the
distance to their single point.

Notation (code -> paper): ``scale`` -> s_2D (or s_3D for Eq. S25), ``arc_length`` -> L_{h,j}
(measured on the normalised vertices, so s cancels and d_s is the distance as a fraction of
the polyline's length), ``tau`` -> τ_seg.
"""

from __future__ import annotations

import torch

from sketch2colab.models.energies.normalization import safe_norm

_DEGENERATE_LENGTH2 = 1e-18


def point_segment_distances(points: torch.Tensor, starts: torch.Tensor,
                            ends: torch.Tensor) -> torch.Tensor:
    """‖x − Proj_[a, b](x)‖₂ for every point and segment (inside Eq. S20).

    Computed coordinate by coordinate on (..., P, S) planes (no reductions over the tiny
    coordinate axis, which dominate the cost on CPU). The norm is clamped below at
    sqrt(finfo.tiny) (≈ 1e-19 in float32) so its gradient at 0 is 0.

    Args:
        points: (..., P, D).
        starts, ends: (..., S, D) segment end points a_s, b_s.

    Returns:
        (..., P, S) Euclidean distances; a zero-length segment gives ‖x − a‖.
    """
    x, a = points.unbind(-1), starts.unbind(-1)  # D tensors (..., P) and (..., S)
    along = [b_d - a_d for a_d, b_d in zip(a, ends.unbind(-1))]  # D x (..., S)
    length2 = sum(v * v for v in along)  # (..., S)
    degenerate = length2 <= _DEGENERATE_LENGTH2
    inverse = torch.where(degenerate, 0.0, 1.0 / torch.where(degenerate, 1.0, length2))
    along = [v[..., None, :] for v in along]  # D x (..., 1, S)
    rel = [x_d[..., :, None] - a_d[..., None, :] for x_d, a_d in zip(x, a)]  # D x (..., P, S)
    dot = sum(r * v for r, v in zip(rel, along))
    t = (dot * inverse[..., None, :]).clamp(0.0, 1.0)  # 0 on a zero-length segment
    squared = sum((r - t * v).square() for r, v in zip(rel, along))  # (..., P, S)
    return squared.clamp_min(torch.finfo(squared.dtype).tiny).sqrt()


def soft_polyline_distance(points: torch.Tensor, vertices: torch.Tensor,
                           segment_mask: torch.Tensor, scale: torch.Tensor, tau: float,
                           min_arc_length: float = 1e-6) -> torch.Tensor:
    """dist(x, P) of Eq. (S21) with the normalised segment distances d_s of Eq. (S20).

    dist = −τ log Σ_s exp(−d_s/τ), a stable log-sum-exp over valid segments. It is a soft
    minimum: min_s d_s − τ log S_valid <= dist <= min_s d_s, → min_s d_s as τ → 0; note it can
    be negative when a point lies on a many-segment polyline (the paper's definition).

    Args:
        points: (B, ..., P, D) query points x (pixels or metres).
        vertices: (B, ..., V, D) polyline vertices, same units.
        segment_mask: (B, ..., V − 1) bool, valid segments.
        scale: (B,) s_2D or s_3D, same units.
        tau: τ_seg.
        min_arc_length: floor on the normalised arc length L.

    Returns:
        (B, ..., P) dimensionless distances; 0 for a polyline without valid segments.
    """
    shape = (-1,) + (1,) * (vertices.dim() - 1)
    scale = scale.view(shape)  # (B, 1, ..., 1)
    x_bar = points / scale
    v_bar = vertices / scale
    starts, ends = v_bar[..., :-1, :], v_bar[..., 1:, :]  # (B, ..., S, D)
    has_segment = segment_mask.any(-1)  # (B, ...)
    mask = segment_mask | ~has_segment[..., None]  # keep empty polylines finite, zeroed below
    seg_len = safe_norm(ends - starts) * mask  # (B, ..., S)
    arc_length = seg_len.sum(-1).clamp_min(min_arc_length)  # L, (B, ...)
    bias = torch.zeros_like(seg_len).masked_fill(~mask, float("-inf"))[..., None, :]  # (B,...,1,S)
    factor = (-1.0 / (tau * arc_length))[..., None, None]  # −1/(τ L), (B, ..., 1, 1)
    logits = torch.addcmul(bias, point_segment_distances(x_bar, starts, ends), factor)  # −d_s/τ
    dist = -tau * torch.logsumexp(logits, -1)  # (B, ..., P)
    return torch.where(has_segment[..., None], dist, torch.zeros_like(dist))
