"""Raw-space guidance field u_raw (Supp. S2.5.6, Eq. S36).

    u_raw(z, t) = −B ∇_M (Σ_r λ_r(t) E_r),   clipped to ‖u_raw‖₂ <= 5 per clip.

B is the decoder Jacobian transpose (∂D/∂z)ᵀ, passed in as a function from cotangents on the
decoded motion tensors to a latent-space tensor: :func:`exact_vjp` (autograd) now, the
learned surrogate B_ρ (Supp. S3) later, behind the same signature.

Notation (code -> paper): ``motion`` -> M_{1:N} (any tuple of decoded tensors, batch first),
``jacobian_transpose`` -> B_ρ or (∂D/∂z)ᵀ, ``max_norm`` -> 5.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch

JacobianTranspose = Callable[[Sequence[torch.Tensor]], torch.Tensor]


def exact_vjp(latent: torch.Tensor, decoded: Sequence[torch.Tensor]) -> JacobianTranspose:
    """(∂D/∂z)ᵀ as an exact autograd vector–Jacobian product.

    Args:
        latent: (B, ...) z, with ``requires_grad``, that ``decoded`` was computed from.
        decoded: the decoder's outputs D(z), each (B, ...).

    Returns:
        a function mapping cotangents (one per decoded tensor, same shapes) to (B, ...) like z.
    """
    def apply(cotangents: Sequence[torch.Tensor]) -> torch.Tensor:
        grads = torch.autograd.grad(tuple(decoded), latent, tuple(cotangents), retain_graph=True,
                                    allow_unused=True)[0]
        return torch.zeros_like(latent) if grads is None else grads

    return apply


def clip_per_clip_norm(field: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Rescale each clip's (B, ...) field to ‖·‖₂ <= ``max_norm``; smaller ones are unchanged."""
    norm = field.flatten(1).norm(dim=1).view(-1, *([1] * (field.dim() - 1)))  # (B, 1, ...)
    return field * (max_norm / norm.clamp_min(max_norm))


def raw_guidance(total: torch.Tensor, motion: Sequence[torch.Tensor],
                 jacobian_transpose: JacobianTranspose, max_norm: float = 5.0) -> torch.Tensor:
    """u_raw of Eq. (S36).

    Each clip's energy depends only on its own motion, so the gradient of Σ_b total_b gives
    every clip's ∇_M at once.

    Args:
        total: (B,) Σ_r λ_r(t) E_r from :func:`.weights.total_energy`.
        motion: the decoded tensors the energies were computed from, each (B, ...).
        jacobian_transpose: B (see the module docstring).
        max_norm: per-clip clip of ‖u_raw‖₂ (the paper's 5).

    Returns:
        (B, ...) latent-space guidance, shaped like the latent.
    """
    grads = torch.autograd.grad(total.sum(), tuple(motion), retain_graph=True, allow_unused=True)
    grads = [torch.zeros_like(m) if g is None else g for g, m in zip(grads, motion)]
    return clip_per_clip_norm(-jacobian_transpose(grads), max_norm)
