"""The temporal U-Net over the entity latent shared by the teacher and the student (Supp. S2.3, S2.4).

    LatentUNet(z, time, conditions, entity_mask, distances) -> (B, S, T_lat, V, d)

z (B, T_lat, V, d) is the standardised VQ-VAE latent (``models/decoder_api``); ``time`` is τ
for the diffusion teacher (output: ε̂) or t for the flow student (output: v), both in [0, 1]
with 1 = noise; S is the number of phase sub-fields of Eq. (S44) (1 for the teacher). At each
resolution level ℓ (T_lat / 2^ℓ steps, width ``widths[ℓ]``) a stack of per-entity temporal
res-blocks, local temporal self-attention and the distance-biased entity attention of
Eq. (S12) runs; the encoder's levels feed the decoder through skip connections.

Conditioning (``routes``):
- ``unified`` (default): the keyframe, trajectory and object routes are summed per entity and
  injected at every level of both halves through zero-initialised projections; the temporal
  bias through its own projections; the storyboard embeddings through the time embedding.
- ``parallel_controlnets``: one ControlNet-style copy of the encoder per condition
  (keyframes, trajectories, objects) takes that condition's route and adds its level outputs
  to the main U-Net's skips and bottleneck through zero-initialised projections.
- ``trajectory_only``: as unified, but keyframes enter only as trajectory points.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import torch
from torch import nn

from sketch2colab.models.denoiser.blocks import (Downsample, EntityAttention, LocalTemporalAttention,
                                                 TemporalResBlock, TimeEmbedding, Upsample, pool_time,
                                                 zero_module)
from sketch2colab.models.denoiser.conditions import Conditions
from sketch2colab.models.denoiser.config import DenoiserConfig
from sketch2colab.models.denoiser.routes import ConditioningRoutes, RouteFeatures
from sketch2colab.models.features import slot_types


class Level(nn.Module):
    """``res_blocks`` × (temporal res-block, local temporal attention, entity attention S12)."""

    def __init__(self, width: int, cfg: DenoiserConfig) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(nn.ModuleList([
            TemporalResBlock(width, cfg.time_dim), LocalTemporalAttention(width, cfg.heads, cfg.temporal_window),
            EntityAttention(width, cfg.heads, cfg.distance_bias)]) for _ in range(cfg.res_blocks))

    def forward(self, h: torch.Tensor, emb: torch.Tensor, mask: torch.Tensor,
                distances: torch.Tensor | None) -> torch.Tensor:
        keep = mask[:, None, :, None].to(h.dtype)
        for res, temporal, entity in self.blocks:
            h = entity(temporal(res(h, emb)), mask, distances) * keep
        return h


Injection = Callable[[int, int], torch.Tensor]


class ControlResiduals(NamedTuple):
    """What a model outside the U-Net adds to it (Sketch2Anim-INT's adapter and ControlNet,
    ``models/baselines/sketch2anim.py``): ``inject(level, length)`` at the start of each encoder
    level (as the routes do), and ControlNet residuals added to each skip (B, T_ℓ, V, C_ℓ) and to
    the bottleneck. Any part may be None."""

    inject: Injection | None = None
    skips: Sequence[torch.Tensor] | None = None
    mid: torch.Tensor | None = None


def _pooled(x: torch.Tensor | None, length: int) -> torch.Tensor | None:
    return None if x is None else pool_time(x, length)


class Encoder(nn.Module):
    """The U-Net's down path and bottleneck; also the body of each ControlNet copy."""

    def __init__(self, cfg: DenoiserConfig) -> None:
        super().__init__()
        w = cfg.widths
        self.levels = nn.ModuleList(Level(c, cfg) for c in w)
        self.downs = nn.ModuleList(Downsample(a, b) for a, b in zip(w[:-1], w[1:]))
        self.mid = Level(w[-1], cfg)

    def forward(self, h: torch.Tensor, emb: torch.Tensor, mask: torch.Tensor, distances: torch.Tensor | None,
                inject: Injection | None = None) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Returns the per-level outputs (skips) and the bottleneck output; ``inject(level,
        length)`` gives what the conditioning adds at the start of each level."""
        skips = []
        for index, level in enumerate(self.levels):
            if inject is not None:
                h = h + inject(index, h.shape[1])
            h = level(h, emb, mask, _pooled(distances, h.shape[1]))
            skips.append(h)
            if index < len(self.downs):
                h = self.downs[index](h)
        return skips, self.mid(h, emb, mask, _pooled(distances, h.shape[1]))


class PhaseHeads(nn.Module):
    """Output projection to d channels: one shared head plus a small zero-initialised adapter per
    phase sub-field v^(s) of Eq. (S44) (the sub-fields "share most weights and differ through
    small adapters"); S = 1 has no adapter."""

    def __init__(self, width: int, latent_dim: int, num_phases: int, adapter_dim: int) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(8, width)
        self.base = zero_module(nn.Linear(width, latent_dim))
        self.adapters = nn.ModuleList(
            nn.Sequential(nn.Linear(width, adapter_dim), nn.SiLU(), zero_module(nn.Linear(adapter_dim, latent_dim)))
            for _ in range(num_phases)) if num_phases > 1 else None

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """(B, T, V, C) -> (B, S, T, V, d)."""
        b, t, v, c = h.shape
        x = torch.nn.functional.silu(self.norm(h.reshape(b * t * v, c)).reshape(b, t, v, c))
        base = self.base(x)
        if self.adapters is None:
            return base[:, None]
        return torch.stack([base + a(x) for a in self.adapters], 1)


class LatentUNet(nn.Module):
    """See the module docstring."""

    def __init__(self, cfg: DenoiserConfig, latent_dim: int, max_humans: int, max_objects: int,
                 silhouette_dim: int, embed_dim: int) -> None:
        super().__init__()
        self.cfg, self.latent_dim = cfg, latent_dim
        self.max_humans, self.max_objects = max_humans, max_objects
        w, r = cfg.widths, cfg.route_dim
        self.register_buffer("slot_types", slot_types(max_humans, max_objects), persistent=False)
        self.in_proj = nn.Linear(latent_dim, w[0])
        self.type_embed = nn.Embedding(3, w[0])
        self.time = TimeEmbedding(cfg.time_dim)
        self.routes = ConditioningRoutes(cfg, max_humans, max_objects, silhouette_dim, embed_dim, cfg.time_dim)
        self.encoder = Encoder(cfg)
        self.ups = nn.ModuleList(Upsample(b, a) for a, b in zip(w[:-1], w[1:]))
        self.merges = nn.ModuleList(nn.Linear(2 * c, c) for c in w[:-1])
        self.dec_levels = nn.ModuleList(Level(c, cfg) for c in w[:-1])
        self.head = PhaseHeads(w[0], latent_dim, cfg.num_phases, cfg.phase_adapter_dim)
        unified = cfg.routes != "parallel_controlnets"
        # Bias-free and zero-initialised: zero route features (dropped conditions) add exactly 0.
        proj = lambda widths: nn.ModuleList(zero_module(nn.Linear(r, c, bias=False)) for c in widths)  # noqa: E731
        self.route_down = proj(w) if unified else None
        self.route_up = proj(w[:-1]) if unified else None
        self.bias_down = proj(w) if cfg.temporal_bias else None
        self.bias_up = proj(w[:-1]) if cfg.temporal_bias else None
        if not unified:
            self.controls = nn.ModuleDict({y: Encoder(cfg) for y in ("kf", "tr", "o")})
            self.control_in = nn.ModuleDict({y: proj(w) for y in ("kf", "tr", "o")})
            self.control_out = nn.ModuleDict({y: proj_like(w) for y in ("kf", "tr", "o")})

    def forward(self, z: torch.Tensor, time: torch.Tensor, cond: Conditions | None, entity_mask: torch.Tensor,
                distances: torch.Tensor | None = None, control: ControlResiduals | None = None) -> torch.Tensor:
        """z (B, T, V, d), time (B,), cond or None (unconditional), entity_mask (B, V),
        distances (B, T, V, V) metres or None, control: additions from outside (None: none)
        -> (B, S, T, V, d), zero at absent slots."""
        t = z.shape[1]
        emb = self.time(time)
        routes = self.route_features(cond, t) if cond is not None else None
        if routes is not None:
            emb = emb + routes.clip
        h = self.in_proj(z) + self.type_embed(self.slot_types)[None, None]
        h = h * entity_mask[:, None, :, None].to(h.dtype)
        bias = routes.tr_bias if routes is not None else None
        summed = routes.kf + routes.tr + routes.o if routes is not None and self.route_down is not None else None
        inject = _combined(self._injection(summed, bias), control.inject if control is not None else None)
        skips, h = self.encoder(h, emb, entity_mask, distances, inject)
        if routes is not None and self.route_down is None:
            skips, h = self._add_controls(routes, cond.keep, z, emb, entity_mask, distances, skips, h)
        if control is not None and control.skips is not None:
            skips = [s + c for s, c in zip(skips, control.skips)]
        if control is not None and control.mid is not None:
            h = h + control.mid
        for index in range(len(self.dec_levels) - 1, -1, -1):
            skip = skips[index]
            h = self.merges[index](torch.cat([self.ups[index](h, skip.shape[1]), skip], -1))
            if summed is not None:
                h = h + self.route_up[index](pool_time(summed, h.shape[1]))
            if bias is not None:
                h = h + self.bias_up[index](pool_time(bias, h.shape[1]))
            h = self.dec_levels[index](h, emb, entity_mask, _pooled(distances, h.shape[1]))
        return self.head(h) * entity_mask[:, None, None, :, None].to(h.dtype)

    def route_features(self, cond: Conditions, steps: int) -> RouteFeatures:
        """The conditioning routes of ``cond`` at ``steps`` latent steps.

        They depend on the conditions and the route weights only, not on z or the time, so
        without autograd (sampling, validation) they are computed once per ``Conditions`` object
        and reused by every later call — a solver's 30 or 1000 steps. The entry is keyed by this
        module, T_lat and each route weight's storage and version counter, so loading or
        updating weights in place (``load_state_dict``, an optimizer step) recomputes them. With
        autograd on (training) they are always recomputed, so gradients reach the routes.
        """
        if torch.is_grad_enabled():
            return self.routes(cond, steps)
        weights = tuple((p.data_ptr(), p._version) for p in self.routes.parameters())
        cache = cond.__dict__.setdefault("_route_features", {})  # a frozen dataclass: bypass __setattr__
        key = (id(self.routes), steps)
        if key not in cache or cache[key][0] != weights:
            cache[key] = (weights, self.routes(cond, steps))
        return cache[key][1]

    def _injection(self, summed: torch.Tensor | None, bias: torch.Tensor | None) -> Injection | None:
        """The encoder-side route and temporal-bias projections (None without conditions)."""
        if summed is None and bias is None:
            return None

        def inject(index: int, length: int) -> torch.Tensor:
            out = 0.0
            if summed is not None:
                out = out + self.route_down[index](pool_time(summed, length))
            if bias is not None:
                out = out + self.bias_down[index](pool_time(bias, length))
            return out
        return inject

    def _add_controls(self, routes, keep, z, emb, mask, distances, skips, h):
        """``parallel_controlnets``: each condition's encoder copy adds to skips and bottleneck."""
        base = self.in_proj(z) + self.type_embed(self.slot_types)[None, None]
        keep = keep.to(h.dtype)[:, None, None, None]  # a dropped clip's controls add nothing
        skips = list(skips)
        for y, feats in (("kf", routes.kf), ("tr", routes.tr), ("o", routes.o)):
            proj = self.control_in[y]
            c_skips, c_mid = self.controls[y](base, emb, mask, distances,
                                              lambda i, n, f=feats, p=proj: p[i](pool_time(f, n)))
            outs = self.control_out[y]
            for index, c in enumerate(c_skips):
                skips[index] = skips[index] + outs[index](c) * keep
            h = h + outs[-1](c_mid) * keep
        return skips, h


def _combined(first: Injection | None, second: Injection | None) -> Injection | None:
    """Both injections summed (either may be None)."""
    if first is None or second is None:
        return first if second is None else second
    return lambda index, length: first(index, length) + second(index, length)


def proj_like(widths: tuple[int, ...]) -> nn.ModuleList:
    """Zero-initialised width-preserving projections: one per level, then one for the bottleneck."""
    return nn.ModuleList([zero_module(nn.Linear(c, c)) for c in widths] + [zero_module(nn.Linear(widths[-1], widths[-1]))])


def classifier_free_guidance(cond_out: torch.Tensor, uncond_out: torch.Tensor, weight: float) -> torch.Tensor:
    """v = v_uncond + ω (v_cond − v_uncond) (Supp. S4.4; ω = 1 gives the conditional output)."""
    return uncond_out + weight * (cond_out - uncond_out)
