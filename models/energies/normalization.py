"""Per-sequence scales and active-element normalisation (Supp. S2.5.1).

Every 3D distance is divided by ``s_3d``, every 2D distance by ``s_2d``, and every energy sum
by its number of active elements Z (clamped to >= 1 so a clip without constraints gives 0).
s_2D has one implementation, :func:`sketch2colab.storyboard.scales.s_2d`: the storyboard
stores it and the energies read it from there (``GuidanceTargets.s_2d``); s_3D of decoded
motion is :func:`scale_3d` here, the batched form of ``storyboard.scales.s_3d``.

Axis order everywhere (DESIGN.md): batch B, human H, frame N, joint J, coordinate.
Frames are 0-based in code: paper frame n ∈ {1..N} is index ``n - 1``.
"""

from __future__ import annotations

import torch

from sketch2colab.datasets.skeleton import SCALE_BONES

def safe_norm(vectors: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Exact Euclidean norm whose gradient at v = 0 is 0 instead of NaN.

    Args:
        vectors: (..., D) any units.
        dim: the coordinate axis.

    Returns:
        (...) norms.
    """
    squared = (vectors * vectors).sum(dim)
    positive = squared > 0
    return torch.where(positive, torch.where(positive, squared, 1.0).sqrt(), 0.0)


def active_mean(terms: torch.Tensor, active: torch.Tensor) -> torch.Tensor:
    """(1/Z) Σ terms over active elements, per clip (S2.5.1).

    Args:
        terms: (B, ...) per-element penalties (weights already applied).
        active: (B, ...) bool or {0, 1} mask broadcastable to ``terms``; Z = its count.

    Returns:
        (B,) the normalised sums; 0 for a clip with no active element (Z clamped to 1).
    """
    active = active.to(terms.dtype).expand_as(terms)
    total = torch.where(active > 0, terms, torch.zeros_like(terms)) * active
    z = active.flatten(1).sum(1).clamp_min(1.0)
    return total.flatten(1).sum(1) / z


def scale_3d(positions: torch.Tensor) -> torch.Tensor:
    """s_3D: mean bone length over ``skeleton.SCALE_BONES``, humans and frames (S2.5.1).

    Args:
        positions: (B, H, N, 22, 3) metres.

    Returns:
        (B,) metres.
    """
    parent = torch.tensor([p for p, _ in SCALE_BONES], device=positions.device)
    child = torch.tensor([c for _, c in SCALE_BONES], device=positions.device)
    lengths = safe_norm(positions[..., child, :] - positions[..., parent, :])  # (B, H, N, bones)
    return lengths.flatten(1).mean(1)


def guard_scale(scale: torch.Tensor, floor: float) -> torch.Tensor:
    """A per-clip scale s_2D or s_3D raised to at least ``floor``, for dividing by.

    ``storyboard.scales`` never returns less than the floor; this guards scales from elsewhere
    (a stored or hand-made s = 0 would make every normalised distance inf and, although the
    energy is 0 when nothing is annotated, its gradient NaN).

    Args:
        scale: (B,) pixels or metres.
        floor: the smallest scale allowed, same units.

    Returns:
        (B,) scales >= floor.
    """
    return scale.clamp_min(floor)


def keyframe_frame_index(locations: torch.Tensor, num_frames: int) -> torch.Tensor:
    """ν(k) − 1 of Eq. (S1): storyboard locations k ∈ [0, N] -> 0-based frames.

    ``torch.round`` rounds halves to even, like numpy's ``round``.

    Args:
        locations: (...) keyframe locations k.
        num_frames: N.

    Returns:
        (...) int64 frame indices in [0, N − 1].
    """
    frames = torch.round(locations * (num_frames - 1) / num_frames).long()
    return frames.clamp(0, num_frames - 1)
