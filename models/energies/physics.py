"""Physics energies: foot skating, ground-plane consistency, smoothness (Supp. S2.5.4).

The world is Y up (DESIGN.md), so the paper's height "z" is our y and its horizontal "xy"
velocity is our (x, z). Velocities are per frame: v_n = p_{n+1} − p_n, n = 0..N − 2.
With the 22-joint body the heel/toe points of (S31) are the ankles (heels) and the foot
joints (toes): :data:`FOOT_CONTACT_JOINTS`; their stance heights are those of the sole
points (:func:`stance_mask`).
"""

from __future__ import annotations

import torch

from sketch2colab.datasets.skeleton import ANKLES, FEET
from sketch2colab.models.energies.body import floor_depth, sole_heights
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import active_mean

FOOT_CONTACT_JOINTS: tuple[int, ...] = ANKLES + FEET  # L/R heel, L/R toe
_UP = 1
_HORIZONTAL = (0, 2)


def _human_rows(mask: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    """(B, H, 1, 1) bool of real humans for (B, H, ...) terms; all True when ``mask`` is None."""
    if mask is None:
        return torch.ones(like.shape[:2] + (1, 1), dtype=torch.bool, device=like.device)
    return mask[:, :, None, None]


def stance_mask(positions: torch.Tensor, s_3d: torch.Tensor,
                cfg: EnergyConfig = DEFAULT_CONFIG,
                human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """The stance indicator of Eq. (S31): ỹ_{n,f} < ε_z and |ṽ^y_{n,f}| < ε_v (no gradient).

    ỹ = y/s_3D is the height of f's sole point above the floor (:func:`.body.sole_heights`).
    Deviation: (S31) writes the joint height z; for the heel that is the ankle, which never
    comes within ε_z s_3D ≈ 4 mm of the floor (it rests h_heel ≈ 6 cm above it), so heels
    never counted; and a toe joint rests above y = 0 by its foot's thickness less the
    thinnest foot's (up to 6 mm between the built-in generator's people), so the thicker-
    footed person's toes never counted either. Velocities are in s_3D per frame.

    Args:
        positions: (B, H, N, 22, 3) metres, N >= 2.
        s_3d: (B,) metres.
        cfg: supplies ε_z, ε_v.
        human_mask: (B, H) bool, real humans (default: all); padded ones do not move the floor.

    Returns:
        (B, H, N − 1, 4) bool, feet in :data:`FOOT_CONTACT_JOINTS` order, frames n = 0..N − 2.
    """
    with torch.no_grad():
        scale = s_3d.view(-1, 1, 1, 1)
        height = sole_heights(positions, human_mask)[:, :, :-1] / scale  # (B, H, N − 1, 4)
        up = positions[..., list(FOOT_CONTACT_JOINTS), _UP]  # (B, H, N, 4)
        rise = (up[:, :, 1:] - up[:, :, :-1]) / scale
        return (height < cfg.eps_z) & (rise.abs() < cfg.eps_v)


def foot_skating_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                        cfg: EnergyConfig = DEFAULT_CONFIG,
                        human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """E_foot of Eq. (S31): ‖ṽ^xy‖² in stance (:func:`stance_mask`), Z = foot-time samples.

    The stance indicator is a step function, so it carries no gradient.

    Args:
        positions: (B, H, N, 22, 3) metres, N >= 2.
        s_3d: (B,) metres.
        cfg: supplies ε_z, ε_v.
        human_mask: (B, H) bool, real humans (default: all); Z counts theirs.

    Returns:
        (B,) energy.
    """
    feet = positions[..., list(FOOT_CONTACT_JOINTS), :] / s_3d.view(-1, 1, 1, 1, 1)  # (B,H,N,4,3)
    velocity = feet[:, :, 1:] - feet[:, :, :-1]  # (B, H, N − 1, 4, 3)
    stance = stance_mask(positions, s_3d, cfg, human_mask)
    slide = velocity[..., list(_HORIZONTAL)].square().sum(-1)  # (B, H, N − 1, 4)
    real = _human_rows(human_mask, slide).expand_as(stance)
    return active_mean(slide * stance, real)


def ground_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                  anchors: torch.Tensor | None = None,
                  support_mask: torch.Tensor | None = None,
                  human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """E_gnd of Eq. (S32): [−y/s_3D]_+² over feet and designated object support anchors.

    The feet are :data:`FOOT_CONTACT_JOINTS` (their joints stay above y = 0, the lowest
    joint's level). Deviation for the support anchors: y is measured from the floor people
    stand on, :func:`.body.floor_depth` below y = 0 (an object resting on the floor is that
    far below the lowest joint, ≈ 3 cm). Z = (feet + support anchors) × frames.

    Args:
        positions: (B, H, N, 22, 3) metres.
        s_3d: (B,) metres.
        anchors: (B, O, N, K_o, 3) world anchors, or None.
        support_mask: (B, O, K_o) bool, the designated support anchors.
        human_mask: (B, H) bool, real humans (default: all).

    Returns:
        (B,) energy.
    """
    scale = s_3d.view(-1, 1, 1, 1)
    feet = positions[..., list(FOOT_CONTACT_JOINTS), _UP]  # (B, H, N, 4)
    real = _human_rows(human_mask, feet).expand_as(feet)  # (B, H, N, 4)
    terms = torch.where(real, (-feet / scale).clamp_min(0.0).square(), 0.0)
    total = terms.flatten(1).sum(1)
    count = real.flatten(1).sum(1).to(terms.dtype)
    if anchors is not None:
        floor = floor_depth(positions, human_mask).view(-1, 1, 1, 1)
        below = (-(anchors[..., _UP] + floor) / scale).clamp_min(0.0).square()  # (B, O, N, K_o)
        chosen = support_mask[:, :, None, :].expand_as(below)
        total = total + torch.where(chosen, below, 0.0).flatten(1).sum(1)
        count = count + chosen.flatten(1).sum(1)
    return total / count.clamp_min(1.0)


def smoothness_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                      rotations_6d: torch.Tensor | None = None,
                      human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """E_sm of Eq. (S33): ‖Δ²P/s_3D‖² + ‖Δ²R‖², Z = H · (N − 2) · 22 joint-frames.

    Args:
        positions: (B, H, N, 22, 3) metres, N >= 3.
        s_3d: (B,) metres.
        rotations_6d: (B, H, N, 22, 6) global 6D rotations, or None (position term only).
        human_mask: (B, H) bool, real humans (default: all); Z counts theirs.

    Returns:
        (B,) energy.
    """
    def second_difference(x: torch.Tensor) -> torch.Tensor:
        return x[:, :, 2:] - 2.0 * x[:, :, 1:-1] + x[:, :, :-2]  # (B, H, N − 2, 22, C)

    terms = second_difference(positions / s_3d.view(-1, 1, 1, 1, 1)).square().sum(-1)
    if rotations_6d is not None:
        terms = terms + second_difference(rotations_6d).square().sum(-1)
    return active_mean(terms, _human_rows(human_mask, terms).expand_as(terms))
