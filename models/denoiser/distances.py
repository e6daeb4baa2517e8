"""Where the entity distances D_q of Eq. (S12) come from: cached decodes of the clean estimate.

S12 needs, at every latent step q, the pairwise distance of the entities — the humans'
pelvises and the objects' centres — "computed from cached low-resolution decodes". The source
must exist identically at training and at sampling time and must not leak ground truth, so we
use **self-conditioning on the model's own clean estimate**:

- at sampling time, after each network evaluation the current clean estimate ẑ_0 (teacher:
  (z_τ − √(1 − ᾱ) ε̂) / √ᾱ; student: z_t − t v) is decoded once, without gradients, by the
  frozen VQ-VAE decoder; its entity positions, averaged over the frames of each latent step,
  give D for the next evaluation (the conditional and unconditional CFG passes share it). The
  teacher's samplers evaluate once per solver step; the student's Heun sampler twice, so its
  predictor's estimate gives the corrector's D and the corrector's the next step's predictor's
  (``models/sampler.py``). The first evaluation has no estimate yet and runs with D = 0.
  With ``guidance.raw_energy_at = "estimate"`` the raw energies decode that same clamped
  estimate, so the sampler takes D from their decode (:func:`distances_from_decode`) instead of
  decoding it twice.
- at training time, with probability ``self_condition`` a first no-grad pass (D = 0) gives
  ẑ_0, decoded the same way; otherwise D = 0 — the same two situations the sampler meets.

Lifted proxies were the alternative; they give positions only at keyframes and along
untimed strokes (no per-step timing) and none for objects, so the estimate is the better
source. The decode is the full-rate decode pooled to T_lat (the "low-resolution" part).
"""

from __future__ import annotations

import torch

from sketch2colab.datasets.skeleton import PELVIS


def entity_positions(motion: dict[str, torch.Tensor]) -> torch.Tensor:
    """Humans' pelvises then objects' translations: (B, V, N, 3) metres from a decoded motion dict."""
    humans = motion["positions"][:, :, :, PELVIS]  # (B, H, N, 3)
    objects = motion["object_poses"][..., :3]  # (B, O, N, 3)
    return torch.cat([humans, objects], dim=1)


def entity_distances(positions: torch.Tensor, num_steps: int) -> torch.Tensor:
    """D_q: (B, V, N, 3) entity positions -> (B, T_lat, V, V) pairwise distances (zero diagonal).

    Positions are averaged over the frames of each latent step (adaptive pooling N -> T_lat).
    """
    b, v, n, _ = positions.shape
    pooled = torch.nn.functional.adaptive_avg_pool1d(
        positions.permute(0, 1, 3, 2).reshape(b, v * 3, n), num_steps)  # (B, V*3, T)
    pooled = pooled.reshape(b, v, 3, num_steps).permute(0, 3, 1, 2)  # (B, T, V, 3)
    diff = pooled[:, :, :, None, :] - pooled[:, :, None, :, :]
    return diff.norm(dim=-1)


ESTIMATE_CLAMP = 5.0  # standardised units; the estimate a D_q decodes is clamped to ± this


@torch.no_grad()
def distances_from_estimate(decode, z0_hat: torch.Tensor, entity_mask: torch.Tensor,
                            clamp: float = ESTIMATE_CLAMP) -> torch.Tensor:
    """D_q of a clean-latent estimate: decode (no grad), entity positions, pooled distances.

    Args:
        decode: ``FrozenDecoder.decode`` (standardised z -> motion dict).
        z0_hat: (B, T_lat, V, d) estimate; clamped to ±``clamp`` (standardised units), since
            estimates at high noise can be far outside the data.
        entity_mask: (B, V).
    """
    motion = decode(z0_hat.clamp(-clamp, clamp), entity_mask)
    return distances_from_decode(motion, z0_hat.shape[1])


@torch.no_grad()
def distances_from_decode(motion: dict[str, torch.Tensor], num_steps: int) -> torch.Tensor:
    """D_q (B, T_lat, V, V) of an estimate already decoded (``decode(clamped ẑ_0)``'s motion dict):
    what :func:`distances_from_estimate` returns for it, without decoding it again."""
    return entity_distances(entity_positions(motion), num_steps)
