"""Standardised latents z̃ for the generative stages (after Supp. S1 Eq. S2, S2.3).

The teacher and the student model z = Σ_ℓ z^(ℓ) (Eq. S2) with processes that assume data of
N(0, I) scale (the VP prior of S2.2, z_1 ~ N(0, I) of Eq. S3). The raw latents of a trained
VQ-VAE are not: their per-dimension std and mean spread over an order of magnitude. So the
VQ-VAE checkpoint stores per-dimension statistics of z over the training set and later
stages work on

    z̃ = (z - μ) / σ          at present entity slots, z̃ = 0 at absent ones,

with μ, σ ∈ R^d per entity type (human tokens and object tokens come from different input
projections and type embeddings, so their latents have different statistics). This
standardisation is not in the paper, which leaves the latent scale unstated; it is the
usual latent-diffusion practice (Rombach et al. 2022 scale z by 1 / σ).

Notation: ``human_mean`` / ``human_std`` -> μ, σ of human tokens; ``object_*`` of object tokens.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from sketch2colab.models.features import ENTITY_HUMAN, slot_types

MIN_LATENT_STD = 1e-3


@dataclass(frozen=True)
class LatentStats:
    """Per-dimension mean/std of z for human and object tokens, each (d,) float32."""

    human_mean: np.ndarray
    human_std: np.ndarray
    object_mean: np.ndarray
    object_std: np.ndarray

    def __post_init__(self) -> None:
        shapes = set()
        for name in ("human_mean", "human_std", "object_mean", "object_std"):
            arr = np.asarray(getattr(self, name), np.float32)
            if arr.ndim != 1 or not np.all(np.isfinite(arr)):
                raise ValueError(f"latent {name} must be a finite (d,) vector, got shape {arr.shape}")
            shapes.add(arr.shape)
            object.__setattr__(self, name, arr)
        if len(shapes) != 1:
            raise ValueError(f"latent statistics must share one shape (d,), got {sorted(shapes)}")
        if (self.human_std <= 0).any() or (self.object_std <= 0).any():
            raise ValueError("latent std must be > 0 in every dimension")

    @property
    def latent_dim(self) -> int:
        return len(self.human_mean)

    @classmethod
    def from_latents(cls, z: torch.Tensor, mask: torch.Tensor, max_humans: int) -> "LatentStats":
        """Statistics of z (M, T_lat, V, d) over present tokens (mask (M, V)), per entity type.

        A type with no present token (an InterHuman-only training set has no objects) gets
        mean 0 / std 1, i.e. it is left unscaled. Stds are floored at ``MIN_LATENT_STD``.
        """
        is_human = torch.arange(z.shape[2], device=z.device) < max_humans  # (V,)
        out = []
        for kind in (is_human, ~is_human):
            tok = (mask & kind[None])[:, None, :].expand(z.shape[:3])  # (M, T, V)
            x = z[tok].double()  # (tokens, d)
            if len(x) == 0:
                out += [np.zeros(z.shape[-1]), np.ones(z.shape[-1])]
                continue
            out += [x.mean(0).cpu().numpy(), np.maximum(x.std(0, unbiased=False).cpu().numpy(), MIN_LATENT_STD)]
        return cls(*out)

    def to_dict(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in ("human_mean", "human_std", "object_mean", "object_std")}

    @classmethod
    def from_dict(cls, d: dict) -> "LatentStats":
        keys = ("human_mean", "human_std", "object_mean", "object_std")
        return cls(**{k: np.asarray(d[k], np.float32) for k in keys})

    def slot_tensors(self, max_humans: int, max_objects: int,
                     device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor]:
        """μ and σ per slot: two (V, d) tensors, humans first."""
        human = slot_types(max_humans, max_objects) == ENTITY_HUMAN  # (V,)
        mean = torch.where(human[:, None], torch.from_numpy(self.human_mean), torch.from_numpy(self.object_mean))
        std = torch.where(human[:, None], torch.from_numpy(self.human_std), torch.from_numpy(self.object_std))
        return mean.to(device), std.to(device)


def standardize(z: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """z̃ = (z - μ) / σ at present slots, 0 at absent ones. z (B, T, V, d), μ/σ (V, d), mask (B, V)."""
    return (z - mean) / std * mask[:, None, :, None].to(z.dtype)


def destandardize(z_std: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """z = z̃ σ + μ at present slots, 0 at absent ones (what the VQ-VAE's quantiser gives there)."""
    return (z_std * std + mean) * mask[:, None, :, None].to(z_std.dtype)
