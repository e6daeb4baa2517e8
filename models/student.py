"""The rectified-flow student (Supp. S2.1, S2.2, S2.6, S4.2): v_φ(z, t | C) on the shared backbone.

    v_φ(z, t | C) = Σ_s π_t(s) v_φ^(s)(z, t | C)                             (S44)

The S sub-fields are the backbone's phase heads (``LatentUNet`` with ``num_phases = S``: a
shared output head plus a small adapter each). π_t is the CTMC occupancy, one distribution
per latent step (B, T_lat, S) — so every latent step mixes the sub-fields by its own phase
(the supplement does not say whether π is per clip or per step; per step gives per-frame
contact probabilities for calibration and per-frame gating in S45). With S = 1 (no CTMC) the
student is a plain conditional flow.

Phase-1 objective (S4.2): L_RF (S6) + λ_dist L_distill (S10) with the teacher's PF velocity
at the student's own z_t and τ = T(t) (``models/flow.py``); the phase-2 terms live in
``models/student_objective.py``.
"""

from __future__ import annotations

import torch
from torch import nn

from sketch2colab.models.denoiser import Conditions, DenoiserConfig, LatentUNet, classifier_free_guidance
from sketch2colab.models.denoiser.distances import distances_from_estimate
from sketch2colab.models.flow import TimeMap, clean_estimate, distill_target, interpolate, rf_loss
from sketch2colab.models.teacher import Decode, DiffusionTeacher, masked_mse

T_MIN = 1e-3  # training draws t ~ U(T_MIN, 1)


def draw_path(z0: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The training draws of one RF path per clip: t ~ U(T_MIN, 1) (B,) and z_1 ~ N(0, I) like z_0 (S3)."""
    t = (T_MIN + (1.0 - T_MIN) * torch.rand(z0.shape[0], generator=generator)).to(z0.device)
    return t, torch.randn(z0.shape, generator=generator).to(z0.device)


def mix_phases(fields: torch.Tensor, pi: torch.Tensor | None) -> torch.Tensor:
    """Eq. (S44): (B, S, T, V, d) sub-fields mixed by π (B, T, S) per latent step -> (B, T, V, d).

    π None means uniform weights (also what S = 1 reduces to).
    """
    if pi is None:
        return fields.mean(1)
    return torch.einsum("bstvd,bts->btvd", fields, pi.to(fields.dtype))


class FlowStudent(nn.Module):
    """v_φ with S phase sub-fields on the shared ``LatentUNet``."""

    def __init__(self, cfg: DenoiserConfig, latent_dim: int, max_humans: int, max_objects: int,
                 silhouette_dim: int, embed_dim: int) -> None:
        super().__init__()
        self.cfg = cfg
        self.net = LatentUNet(cfg, latent_dim, max_humans, max_objects, silhouette_dim, embed_dim)

    @property
    def num_phases(self) -> int:
        return self.cfg.num_phases

    def velocity(self, z: torch.Tensor, t: torch.Tensor, cond: Conditions | None, entity_mask: torch.Tensor,
                 pi: torch.Tensor | None = None, distances: torch.Tensor | None = None) -> torch.Tensor:
        """v_φ(z, t | C) mixed by π (S44): (B, T, V, d)."""
        return mix_phases(self.net(z, t, cond, entity_mask, distances), pi)

    def guided_velocity(self, z: torch.Tensor, t: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor,
                        pi: torch.Tensor | None, distances: torch.Tensor | None, weight: float) -> torch.Tensor:
        """Classifier-free guidance on the mixed field (both passes in one batch; ω = 1: conditional)."""
        if weight == 1.0:
            return self.velocity(z, t, cond, entity_mask, pi, distances)
        twice = lambda x: None if x is None else torch.cat([x, x])  # noqa: E731
        out = self.velocity(twice(z), twice(t), cond.with_unconditional, twice(entity_mask),
                            twice(pi), twice(distances))
        c, u = out.chunk(2)
        return classifier_free_guidance(c, u, weight)

    def phase1_loss(self, z0: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor, decode: Decode,
                    teacher: DiffusionTeacher, time_map: TimeMap, lambda_distill: float = 0.5,
                    scale_by_dtau_dt: bool = False, pi: torch.Tensor | None = None,
                    generator: torch.Generator | None = None, path: tuple[torch.Tensor, torch.Tensor] | None = None
                    ) -> tuple[torch.Tensor, dict]:
        """L_RF + λ_dist L_distill (S6, S10) with CFG dropout and self-conditioned distances.

        Args:
            z0: (B, T, V, d) standardised latents; cond: their lifted storyboards.
            entity_mask: (B, V). decode: the frozen decoder (distances of S12).
            teacher: the frozen diffusion teacher (its PF velocity, S7).
            time_map: T(t) of S8.
            pi: optional (B, T, S) occupancy mixing the sub-fields (S44).
            generator: optional torch generator (tests).
            path: optional (t (B,), z_1 (B, T, V, d)) drawn by the caller (:func:`draw_path`), when
                something else depends on them (the CTMC rollout that gives π); drawn here if None.

        Returns:
            the loss and a dict of its parts (floats) plus the draws ``t`` and ``z_t`` (tensors)
            for phase-2 terms that reuse them.
        """
        b, device = z0.shape[0], z0.device
        rand = lambda *s: torch.rand(*s, generator=generator).to(device)  # noqa: E731
        t, z1 = path if path is not None else (None, None)
        cond = cond.dropped(rand(b) >= self.cfg.cond_dropout)
        if path is None:
            t, z1 = draw_path(z0, generator)
        keep = entity_mask[:, None, :, None].to(z0.dtype)
        zt = interpolate(z0, z1, t) * keep
        distances = None
        if float(rand(1)) < self.cfg.self_condition:
            with torch.no_grad():
                first = self.velocity(zt, t, cond, entity_mask, pi, None)
                distances = distances_from_estimate(decode, clean_estimate(zt, t, first), entity_mask)
        v = self.velocity(zt, t, cond, entity_mask, pi, distances)
        loss_rf = rf_loss(v, z0, z1, entity_mask)
        loss = loss_rf
        parts = {"rf": float(loss_rf.detach())}
        if lambda_distill > 0:
            tau = time_map(t)
            with torch.no_grad():
                pf = teacher.pf_velocity(zt, tau, cond, entity_mask, distances)
            target = distill_target(pf, t, time_map, scale_by_dtau_dt).to(v.dtype) * keep
            loss_distill = masked_mse(v, target, entity_mask)
            loss = loss + lambda_distill * loss_distill
            parts["distill"] = float(loss_distill.detach())
        return loss, {**parts, "t": t, "z_t": zt, "z1": z1, "v": v, "cond": cond, "distances": distances}
