"""Time-dependent energy weights and the total raw-space energy (Supp. S4.3, S2.5.6).

This is the one call site where energy weights are applied (DESIGN.md). The total is

    Σ_r λ_r(t) E_r = λ_key(t) (E_key^2D + λ_key^3D E_key^3D)
                   + λ_tr(t)  (E_tr^2D  + λ_tr^3D  E_tr^3D)            (S22)–(S25)
                   + λ_int    (g_ctmc E_cnt + λ_sp E_sp)                (S29), (S45)
                   + λ_phys(t) (E_pen + E_foot + E_gnd + E_sm)          (S30)–(S33)

with λ_key, λ_tr, λ_phys of (S50)–(S52). The paper's "phys" group names E_foot, E_gnd and
E_sm; we add E_pen to it and give E_int the constant ``cfg.lambda_int`` (no schedule is given).
"""

from __future__ import annotations

from typing import Mapping, NamedTuple

import torch

from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig

TERM_NAMES: tuple[str, ...] = ("key_2d", "key_3d", "tr_2d", "tr_3d", "cnt", "sp", "pen", "foot",
                               "gnd", "sm")
_PHYSICS_TERMS = ("pen", "foot", "gnd", "sm")


class TimeWeights(NamedTuple):
    """λ_key(t), λ_tr(t), λ_phys(t), each shaped like t."""

    key: torch.Tensor
    tr: torch.Tensor
    phys: torch.Tensor


def time_weights(t: torch.Tensor, cfg: EnergyConfig = DEFAULT_CONFIG) -> TimeWeights:
    """Eqs. (S50)–(S52) at flow time t ∈ [0, 1] (t = 1 noise, t = 0 data).

    Args:
        t: (B,) or scalar tensor.
        cfg: supplies the three maxima (default 1.0, 1.0, 0.1).

    Returns:
        the three weights.
    """
    key = cfg.lambda_key_max * (1.0 - t).square()  # (S50)
    tr = cfg.lambda_tr_max * 4.0 * t * (1.0 - t)  # (S51)
    phys = cfg.lambda_phys_max * torch.sigmoid(10.0 * (t - 0.6))  # (S52)
    return TimeWeights(key, tr, phys)


def total_energy(terms: Mapping[str, torch.Tensor], t: torch.Tensor,
                 cfg: EnergyConfig = DEFAULT_CONFIG,
                 contact_gate: torch.Tensor | None = None) -> torch.Tensor:
    """Σ_r λ_r(t) E_r of (S36) from per-clip energies (formula in the module docstring).

    Args:
        terms: name -> (B,) energy, names from :data:`TERM_NAMES`; missing terms count 0.
        t: (B,) or scalar flow time.
        cfg: the weights.
        contact_gate: (B,) CTMC multiplier of E_cnt (S45), or None (no gating).

    Returns:
        (B,) total energy.
    """
    unknown = sorted(set(terms) - set(TERM_NAMES))
    if unknown:
        raise ValueError(f"unknown energy terms {unknown}; expected names from {TERM_NAMES}")
    if not terms:
        raise ValueError("total_energy needs at least one energy term")
    zero = torch.zeros_like(next(iter(terms.values())))

    def term(name: str) -> torch.Tensor:
        return terms.get(name, zero)

    lam = time_weights(torch.as_tensor(t, dtype=zero.dtype, device=zero.device), cfg)
    contact = term("cnt") if contact_gate is None else contact_gate * term("cnt")
    return (lam.key * (term("key_2d") + cfg.lambda_key_3d * term("key_3d"))
            + lam.tr * (term("tr_2d") + cfg.lambda_tr_3d * term("tr_3d"))
            + cfg.lambda_int * (contact + cfg.lambda_sp * term("sp"))
            + lam.phys * sum(term(name) for name in _PHYSICS_TERMS))
