"""Closest-point distance to a polyline (Supp. S2.5.2, Eqs. S20–S21), 2D or 3D.

A polyline is a padded vertex tensor (..., V, D) plus a segment mask (..., V − 1): segment s
joins vertices s and s + 1 and is valid where the mask is True. A multi-stroke sketch is one
vertex list with the segment between two strokes marked invalid (a break); padding vertices
have invalid segments too. Zero-length (degenerate) segments are valid and measure the
distance to their single point. Invalid segments are never evaluated: the valid ones of the
whole batch are packed into one list first (padding is ≈ 40 % of a batch of drawn strokes).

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
    return _squared_distance_planes([x_d[..., :, None] for x_d in x],
                                    [a_d[..., None, :] for a_d in a],
                                    [v[..., None, :] for v in along]).sqrt()


def _squared_distance_planes(x: list[torch.Tensor], a: list[torch.Tensor],
                             along: list[torch.Tensor]) -> torch.Tensor:
    """Squared point–segment distance from per-coordinate planes that broadcast to one shape,
    clamped below at finfo.tiny (so its square root and log have finite gradients)."""
    length2 = sum(v * v for v in along)
    degenerate = length2 <= _DEGENERATE_LENGTH2
    inverse = torch.where(degenerate, 0.0, 1.0 / torch.where(degenerate, 1.0, length2))
    rel = [x_d - a_d for x_d, a_d in zip(x, a)]
    t = (sum(r * v for r, v in zip(rel, along)) * inverse).clamp(0.0, 1.0)  # 0 if zero-length
    squared = sum((r - t * v).square() for r, v in zip(rel, along))
    return squared.clamp_min(torch.finfo(squared.dtype).tiny)


def _packed_log_distances(x_bar: torch.Tensor, v_bar: torch.Tensor, segment_mask: torch.Tensor,
                          arc_length: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """log d_s (Eq. S20) for every point and *valid* segment, packed.

    Args:
        x_bar: (Q, P, D) normalised points; v_bar: (Q, V, D) normalised vertices.
        segment_mask: (Q, V − 1) bool; arc_length: (Q,) L.

    Returns:
        ``polyline`` (K,) int64 index q of each valid segment and (K, P) log d_s.
    """
    polyline, segment = segment_mask.nonzero(as_tuple=True)  # (K,) each
    a = v_bar[polyline, segment]  # (K, D)
    along = (v_bar[polyline, segment + 1] - a).unbind(-1)  # D x (K,)
    x = x_bar.movedim(-1, 0)[:, polyline]  # (D, K, P): point planes, gathered per segment
    squared = _squared_distance_planes(list(x), [a_d[:, None] for a_d in a.unbind(-1)],
                                       [v[:, None] for v in along])  # (K, P)
    return polyline, 0.5 * squared.log() - arc_length.log()[polyline, None]


def soft_polyline_distance(points: torch.Tensor, vertices: torch.Tensor,
                           segment_mask: torch.Tensor, scale: torch.Tensor, tau: float,
                           min_arc_length: float = 1e-6) -> torch.Tensor:
    """dist(x, P): the soft minimum of Eq. (S21) taken over log d_s, Eq. (S20).

    Deviation from the printed Eq. (S21), which is −τ log Σ_s exp(−d_s/τ): that soft minimum
    lies below min_s d_s by up to τ log S, so it is negative on the stroke and its square is
    smallest a few pixels beside it (on a straight 300 px line of 10–120 segments the printed
    dist is −0.014 to −0.035 on the line). We apply the same log-sum-exp with the same τ to
    log d_s instead:

        dist = exp(−τ log Σ_s exp(−log(d_s)/τ)) = (Σ_s d_s^(−1/τ))^(−τ),

    a soft minimum in relative rather than absolute terms. It keeps smooth gradients with
    respect to the point and the vertices, is exactly 0 on the polyline and positive off it,
    and min_s d_s · S^(−τ) <= dist <= min_s d_s (within 9 % of the exact distance for S = 120
    segments, typically within 2 %); → min_s d_s as τ → 0. Near the stroke one segment
    dominates, so dist² ≈ min_s d_s², smooth (C¹) across the stroke.

    Args:
        points: (B, ..., P, D) query points x (pixels or metres).
        vertices: (B, ..., V, D) polyline vertices, same units.
        segment_mask: (B, ..., V − 1) bool, valid segments.
        scale: (B,) s_2D or s_3D, same units.
        tau: τ_seg.
        min_arc_length: floor on the normalised arc length L. Deviation from (S20), which
            divides by L itself: the stroke of a joint that does not move is a dot (L ≈ 0;
            28 of 252 trajectories of the built-in InterHuman-format clips), and dividing by
            it turned a 1 cm deviation into E_tr ≈ 10⁹; ``EnergyConfig`` floors L at 0.05
            s_2D (2D) and 1 s_3D (3D), about a fifth of a typical stroke.

    Returns:
        (B, ..., P) dimensionless distances; 0 for a polyline without valid segments.
    """
    shape = (-1,) + (1,) * (vertices.dim() - 1)
    scale = scale.view(shape)  # (B, 1, ..., 1)
    lead, p, dim = points.shape[:-2], points.shape[-2], points.shape[-1]
    x_bar = (points / scale).reshape(-1, p, dim)  # (Q, P, D)
    v_bar = (vertices / scale).reshape(-1, vertices.shape[-2], dim)  # (Q, V, D)
    mask = segment_mask.reshape(-1, segment_mask.shape[-1])  # (Q, S)
    seg_len = safe_norm(v_bar[:, 1:] - v_bar[:, :-1]) * mask  # (Q, S)
    arc_length = seg_len.sum(-1).clamp_min(min_arc_length)  # L, (Q,)
    polyline, log_d = _packed_log_distances(x_bar, v_bar, mask, arc_length)  # (K,), (K, P)
    logits = -log_d / tau  # (K, P)
    q = x_bar.shape[0]
    with torch.no_grad():  # the max only steadies the log-sum-exp; its gradient cancels
        index = polyline[:, None].expand(-1, p)  # (K, P)
        peak = logits.new_full((q, p), float("-inf")).scatter_reduce_(0, index, logits, "amax")
    has_segment = mask.any(-1)[:, None]  # (Q, 1)
    peak = torch.where(has_segment, peak, 0.0)
    total = logits.new_zeros(q, p).index_add(0, polyline, (logits - peak[polyline]).exp())
    lse = peak + torch.where(has_segment, total, 1.0).log()  # (Q, P)
    dist = torch.where(has_segment, (-tau * lse).exp(), 0.0)
    return dist.reshape(*lead, p)
