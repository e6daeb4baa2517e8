"""The CTMC features h_t of Supp. S2.6 ("Features"), per latent step, from what sampling has:
the latent z_t, its decode D(z_t) and the storyboard.

For each latent step q (T_lat of them; r = N / T_lat frames each), in this order:

    [0, d)            latent mean over the present entity tokens of z_q           "global latent statistics"
    [d, 2d)           latent std over the present entity tokens (population std)
    [2d, 3d)          mean_q − mean_{q−1} (0 at q = 0)                             "temporal differences"
    [3d, 4d)          std_q − std_{q−1}
    4d + 2h + w       hand w (left, right) of human h to the nearest anchor of any present object, m
    4d + 2H + 2h + w  hand w of human h to the other people's nearest wrist, m     (two-person contact)
    4d + 4H + 2h + f  foot side f (left, right) of human h above the ground y = 0: the lower of
                      its ankle and foot joint, m                                  "feet to ground"
    4d + 6H + 2h + w  storyboard contact window of hand w of human h: share of the step's frames
                      between a contact onset and offset                           "contact windows"

so F = 4 d + 8 H. Decoded quantities are per frame and averaged over the r frames of each step.
Distances are clipped to [0, ``distance_clip``] and heights to ±``distance_clip`` (a decode of a
noisy latent can put joints anywhere); an absent human, or a clip without objects, reads
``distance_clip`` (far) for its distances, 0 for its heights and windows. "Normalized" (S2.6) is
the per-dimension standardisation with training-set statistics (:func:`statistics_from_moments`),
which the CTMC checkpoint stores; the raw features stay in metres.

Contact windows come from ``Storyboard.events`` (its ``contact_onset`` / ``contact_offset``
events) through :func:`storyboard_contact_windows`, the one place that reads them.
"""

from __future__ import annotations

import numpy as np
import torch

from sketch2colab.datasets.skeleton import ANKLES, FEET, WRISTS
from sketch2colab.models.energies.targets import contact_windows
from sketch2colab.storyboard.types import Storyboard

MIN_FEATURE_STD = 1e-2


def storyboard_contact_windows(storyboard: Storyboard, max_humans: int) -> np.ndarray:
    """The storyboard's intended hand contacts, (max_humans, 2, N) bool (absent humans False)."""
    return contact_windows(storyboard.events, max_humans, storyboard.num_frames)


def feature_width(latent_dim: int, max_humans: int) -> int:
    """F = 4 d + 8 H (module docstring)."""
    return 4 * latent_dim + 8 * max_humans


def feature_names(latent_dim: int, max_humans: int) -> list[str]:
    """One name per feature dimension, in the module docstring's order."""
    names = [f"{kind}_{i}" for kind in ("latent_mean", "latent_std", "d_latent_mean", "d_latent_std")
             for i in range(latent_dim)]
    for kind, parts in (("hand_object", ("left", "right")), ("hand_person", ("left", "right")),
                        ("foot_ground", ("left", "right")), ("contact_window", ("left", "right"))):
        names += [f"{kind}_h{h}_{p}" for h in range(max_humans) for p in parts]
    return names


def _latent_statistics(z: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
    """(B, T, V, d), mask (B, V) -> (B, T, 4 d): mean, std over present tokens and their differences."""
    w = entity_mask[:, None, :, None].to(z.dtype)                            # (B, 1, V, 1)
    count = w.sum(2).clamp_min(1.0)                                           # (B, 1, 1)
    mean = (z * w).sum(2) / count                                             # (B, T, d)
    var = ((z - mean[:, :, None]).square() * w).sum(2) / count
    std = var.clamp_min(1e-12).sqrt()
    stats = torch.cat([mean, std], -1)                                        # (B, T, 2 d)
    diff = torch.cat([torch.zeros_like(stats[:, :1]), stats[:, 1:] - stats[:, :-1]], 1)
    return torch.cat([stats, diff], -1)


def _hand_distances(positions: torch.Tensor, anchors: torch.Tensor, human_mask: torch.Tensor,
                    object_mask: torch.Tensor, clip: float) -> torch.Tensor:
    """Hand–anchor and hand–other-wrist distances, (B, 4 H, N): [object (H, 2), person (H, 2)]."""
    b, h, n = positions.shape[:3]
    wrists = positions[:, :, :, list(WRISTS)]                                 # (B, H, N, 2, 3)
    far = torch.full((b, h, 2, n), clip, dtype=positions.dtype, device=positions.device)
    to_object = far
    if anchors.shape[1] and anchors.shape[3]:
        gap = wrists.permute(0, 1, 3, 2, 4)[:, :, :, None, :, None] - anchors[:, None, None]  # (B, H, 2, O, N, K_o, 3)
        dist = gap.norm(dim=-1)                                               # (B, H, 2, O, N, K_o)
        dist = dist.masked_fill(~object_mask[:, None, None, :, None, None], float("inf"))
        to_object = dist.amin((3, 5)).clamp(max=clip)                         # (B, H, 2, N)
    other = wrists.permute(0, 1, 3, 2, 4)                                     # (B, H, 2, N, 3)
    pair = (other[:, :, :, None, None] - other[:, None, None]).norm(dim=-1)   # (B, H, 2, H', 2', N)
    valid = human_mask[:, None, None, :, None] & ~torch.eye(h, dtype=torch.bool, device=positions.device)[None, :, None, :, None]
    pair = pair.masked_fill(~valid[..., None], float("inf"))
    to_person = pair.amin((3, 4)).clamp(max=clip)                             # (B, H, 2, N)
    dists = torch.cat([to_object, to_person], 1)                              # (B, 2 H, 2, N)
    absent = ~torch.cat([human_mask, human_mask], 1)[:, :, None, None]
    return dists.masked_fill(absent, clip).reshape(b, 4 * h, n)               # (B, 4 H, N)


def _foot_heights(positions: torch.Tensor, human_mask: torch.Tensor, clip: float) -> torch.Tensor:
    """Lower of ankle and foot joint per side above y = 0, (B, 2 H, N)."""
    y = positions[..., 1]                                                     # (B, H, N, 22)
    left, right = (torch.minimum(y[..., ANKLES[i]], y[..., FEET[i]]) for i in (0, 1))
    heights = torch.stack([left, right], 2).clamp(-clip, clip)                # (B, H, 2, N)
    heights = heights * human_mask[:, :, None, None].to(heights.dtype)
    return heights.flatten(1, 2)


def raw_features(z: torch.Tensor, motion: dict[str, torch.Tensor], entity_mask: torch.Tensor,
                 contact_window: torch.Tensor, distance_clip: float = 2.0) -> torch.Tensor:
    """The unnormalised h_t of every latent step (module docstring).

    Args:
        z: (B, T_lat, V, d) latent at the solver time (the sampler's state, or z_t on the path).
        motion: its decode D(z): ``positions`` (B, H, N, 22, 3) and ``object_anchors``
            (B, O, N, K_o, 3), metres.
        entity_mask: (B, V) present slots, humans first (V = H + O).
        contact_window: (B, H, 2, N) bool or float, the storyboard's contact windows.
        distance_clip: metres.

    Returns:
        (B, T_lat, F) float, F = 4 d + 8 H.
    """
    positions, anchors = motion["positions"], motion["object_anchors"]
    b, t_lat = z.shape[:2]
    h, n = positions.shape[1], positions.shape[2]
    if n % t_lat:
        raise ValueError(f"decoded motion has {n} frames, not a multiple of T_lat = {t_lat}")
    if tuple(contact_window.shape) != (b, h, 2, n):
        raise ValueError(f"contact_window must be (B, H, 2, N) = {(b, h, 2, n)}, got {tuple(contact_window.shape)}")
    human_mask, object_mask = entity_mask[:, :h], entity_mask[:, h:h + anchors.shape[1]]
    per_frame = torch.cat([
        _hand_distances(positions, anchors, human_mask, object_mask, distance_clip),
        _foot_heights(positions, human_mask, distance_clip),
        contact_window.to(positions.dtype).flatten(1, 2) * human_mask.repeat_interleave(2, 1)[..., None],
    ], 1)                                                                     # (B, 8 H, N)
    pooled = per_frame.reshape(b, -1, t_lat, n // t_lat).mean(-1)             # (B, 8 H, T_lat, r) -> (B, 8 H, T_lat)
    return torch.cat([_latent_statistics(z, entity_mask), pooled.transpose(1, 2).to(z.dtype)], -1)


def moments(features: torch.Tensor) -> torch.Tensor:
    """(count, Σ x, Σ x²) per dimension of features (..., F) as one (3, F) float64 tensor (add them up)."""
    flat = features.reshape(-1, features.shape[-1]).double()
    return torch.stack([torch.full_like(flat[0], flat.shape[0]), flat.sum(0), flat.square().sum(0)])


def statistics_from_moments(total: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-dimension mean and std (floored at ``MIN_FEATURE_STD``) from summed :func:`moments`."""
    count = total[0].clamp_min(1.0)
    mean = total[1] / count
    var = (total[2] / count - mean.square()).clamp_min(0.0)
    return mean.float(), var.sqrt().clamp_min(MIN_FEATURE_STD).float()
