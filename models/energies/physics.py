"""Physics energies: foot skating, ground-plane consistency, smoothness (Supp. S2.5.4).

The world is Y up (DESIGN.md), so the paper's height "z" is our y and its horizontal "xy"
velocity is our (x, z). Velocities are per frame: v_n = p_{n+1} − p_n, n = 0..N − 2.
With the 22-joint body the heel/toe points of (S31) are the ankles (heels) and the foot
joints (toes): :data:`FOOT_CONTACT_JOINTS`.
"""

from __future__ import annotations

import torch

from sketch2colab.datasets.skeleton import ANKLES, FEET
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import active_mean

FOOT_CONTACT_JOINTS: tuple[int, ...] = ANKLES + FEET  # L/R heel, L/R toe
_UP = 1
_HORIZONTAL = (0, 2)


def foot_skating_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                        cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """E_foot of Eq. (S31): ‖ṽ^xy‖² during stance, Z = all foot-time samples.

    Stance at (n, f): ỹ_{n,f} < ε_z and |ṽ^y_{n,f}| < ε_v, with ỹ = y/s_3D and velocities in
    s_3D per frame. The stance indicator is a step function, so it carries no gradient.

    Args:
        positions: (B, H, N, 22, 3) metres, N >= 2.
        s_3d: (B,) metres.
        cfg: supplies ε_z, ε_v.

    Returns:
        (B,) energy.
    """
    scale = s_3d.view(-1, 1, 1, 1, 1)
    feet = positions[..., list(FOOT_CONTACT_JOINTS), :] / scale  # (B, H, N, 4, 3)
    velocity = feet[:, :, 1:] - feet[:, :, :-1]  # (B, H, N − 1, 4, 3)
    with torch.no_grad():
        stance = (feet[:, :, :-1, :, _UP] < cfg.eps_z) & (velocity[..., _UP].abs() < cfg.eps_v)
    slide = velocity[..., list(_HORIZONTAL)].square().sum(-1)  # (B, H, N − 1, 4)
    return active_mean(slide * stance, torch.ones_like(stance))


def ground_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                  anchors: torch.Tensor | None = None,
                  support_mask: torch.Tensor | None = None) -> torch.Tensor:
    """E_gnd of Eq. (S32): [−y/s_3D]_+² over feet and designated object support anchors.

    The feet are :data:`FOOT_CONTACT_JOINTS`; Z = (feet + support anchors) × frames.

    Args:
        positions: (B, H, N, 22, 3) metres.
        s_3d: (B,) metres.
        anchors: (B, O, N, K_o, 3) world anchors, or None.
        support_mask: (B, O, K_o) bool, the designated support anchors.

    Returns:
        (B,) energy.
    """
    scale = s_3d.view(-1, 1, 1, 1)
    feet = positions[..., list(FOOT_CONTACT_JOINTS), _UP]  # (B, H, N, 4)
    terms = (-feet / scale).clamp_min(0.0).square()
    total = terms.flatten(1).sum(1)
    count = torch.full_like(s_3d, float(terms[0].numel()))
    if anchors is not None:
        below = (-anchors[..., _UP] / scale).clamp_min(0.0).square()  # (B, O, N, K_o)
        chosen = support_mask[:, :, None, :].to(below.dtype)
        total = total + (below * chosen).flatten(1).sum(1)
        count = count + chosen.expand_as(below).flatten(1).sum(1)
    return total / count


def smoothness_energy(positions: torch.Tensor, s_3d: torch.Tensor,
                      rotations_6d: torch.Tensor | None = None) -> torch.Tensor:
    """E_sm of Eq. (S33): ‖Δ²P/s_3D‖² + ‖Δ²R‖², Z = H · (N − 2) · 22 joint-frames.

    Args:
        positions: (B, H, N, 22, 3) metres, N >= 3.
        s_3d: (B,) metres.
        rotations_6d: (B, H, N, 22, 6) global 6D rotations, or None (position term only).

    Returns:
        (B,) energy.
    """
    def second_difference(x: torch.Tensor) -> torch.Tensor:
        return x[:, :, 2:] - 2.0 * x[:, :, 1:-1] + x[:, :, :-2]  # (B, H, N − 2, 22, C)

    terms = second_difference(positions / s_3d.view(-1, 1, 1, 1, 1)).square().sum(-1)
    if rotations_6d is not None:
        terms = terms + second_difference(rotations_6d).square().sum(-1)
    return active_mean(terms, torch.ones_like(terms, dtype=torch.bool))
