"""Factories for the generation models' tests: tiny denoisers and batched storyboard conditions."""

from __future__ import annotations

import torch

from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS
from sketch2colab.models.denoiser import Conditions, DenoiserConfig, LatentUNet
from sketch2colab.models.evaluator_text import TEXT_EMBED_DIM

B, T, H, O, D_LAT, K, P, SIL, EMB = 2, 30, 2, 1, 16, 3, 12, 32, 32
SMALL = dict(widths=(16, 24), heads=2, time_dim=32, route_dim=32, temporal_window=3)


def make_conditions(batch: int = B, seed: int = 0) -> Conditions:
    g = torch.Generator().manual_seed(seed)
    s = H * len(TRAJECTORY_JOINTS)
    return Conditions(
        keyposes_3d=torch.randn(batch, K, H, 22, 3, generator=g), keyframe_time=torch.rand(batch, K, generator=g),
        keyframe_mask=torch.ones(batch, K, dtype=torch.bool), human_mask=torch.ones(batch, H, dtype=torch.bool),
        paths_3d=torch.randn(batch, s, P, 3, generator=g).cumsum(2) * 0.1,
        path_interval=torch.tensor([0.1, 0.8]).expand(batch, s, 2).clone(),
        path_mask=torch.ones(batch, s, dtype=torch.bool), silhouette_features=torch.randn(batch, O, K, SIL, generator=g),
        object_mask=torch.ones(batch, O, dtype=torch.bool), embeddings=torch.randn(batch, 3, EMB, generator=g),
        embedding_mask=torch.ones(batch, 3, dtype=torch.bool), keep=torch.ones(batch, dtype=torch.bool),
        text=torch.nn.functional.normalize(torch.randn(batch, TEXT_EMBED_DIM, generator=g), dim=-1),
        text_mask=torch.ones(batch, dtype=torch.bool))


def make_net(seed: int = 0, **overrides) -> LatentUNet:
    torch.manual_seed(seed)
    return LatentUNet(DenoiserConfig(**{**SMALL, **overrides}), D_LAT, H, O, SIL, EMB)


def randomize(net: torch.nn.Module, seed: int = 1) -> torch.nn.Module:
    """Give every zero-initialised layer random weights (so every route really acts)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            if p.abs().max() == 0:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
    return net


def fake_decode(z: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """A stand-in decoder: entity positions are a fixed linear map of the latent."""
    b, t, v, _ = z.shape
    pos = z[..., :3].repeat_interleave(4, dim=1)  # (B, N = 4 T, V, 3)
    return {"positions": pos[:, :, :H].permute(0, 2, 1, 3)[:, :, :, None].expand(b, H, 4 * t, 22, 3),
            "object_poses": torch.cat([pos[:, :, H:].permute(0, 2, 1, 3), torch.ones(b, O, 4 * t, 4)], -1)}
