"""The storyboard-conditioned VP diffusion teacher (Supp. S2.2, S4.2, S4.6 "COLLAGE Teacher").

    ε̂_θ(z_τ, τ | C) = LatentUNet(z_τ, τ, C)        ε-prediction on the standardised latent
    L = E_{τ, z_0, ε} ‖ε̂_θ(√ᾱ_τ z_0 + √(1 − ᾱ_τ) ε, τ | C) − ε‖²   (masked to present slots)

or, with ``diffusion.prediction = "v"``, the network predicts v = √ᾱ_τ ε − √(1 − ᾱ_τ) z_0 and
ε̂ = √(1 − ᾱ_τ) z_τ + √ᾱ_τ v̂ everywhere ε̂ is used; ``diffusion.loss = "v"`` trains on ‖v̂ − v‖²
instead (``models/diffusion.py`` VPConfig says why and what each changes).

with 10 % condition dropout for classifier-free guidance (Supp. S4.4) and self-conditioned
entity distances (``models/denoiser/distances``). Sampling: ancestral DDPM over the 1000 grid
steps (the paper's teacher sampler) or DDIM-K, with CFG ω (default 1.6); the PF velocity of
Eq. (S7) for distillation (:meth:`DiffusionTeacher.pf_velocity`).

Optional foot-contact term (not in the paper; ``teacher.foot_contact_weight``, 0 = off, the
paper's loss): λ_foot · mean_b ᾱ_τ L_foot(D(ẑ_0)), with L_foot the foot-contact loss of MDM
(Tevet et al. 2023, "Human Motion Diffusion Model"): the squared per-frame displacement of the contact joints
(ankles, feet) of the decoded clean estimate, over the frames where the ground-truth clip has
them in contact (its contact feature: low and slow, ``models/features.py``). ᾱ_τ weights it
towards the data end, where the decode of ẑ_0 is a motion (as Sketch2Anim-INT's decoded losses
are weighted), and only the clips of a batch with ᾱ_τ >= ``foot_min_alpha_bar`` are decoded
for it (the others count 0; 0 decodes every clip): the decode and its backward are most of the
term's cost. Why it exists: a teacher trained on the ε-loss alone for minutes glides — the
root follows the storyboard's trajectory while the feet slide (``benchmarks/teacher_fit.py``
measures foot-skate against the VQ-VAE reconstruction's).

Notation: ``z0`` -> z_0 (standardised encoding of the clip, Eq. S2), ``tau`` -> τ,
``cond`` -> C (lifted storyboard), ``entity_mask`` -> the present entity slots.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import nn

from sketch2colab.models.denoiser import Conditions, DenoiserConfig, LatentUNet, classifier_free_guidance
from sketch2colab.models.denoiser.distances import distances_from_estimate
from sketch2colab.models.diffusion import VPConfig, VPSchedule, ddim_sample, ddpm_sample
from sketch2colab.models.features import CONTACT_JOINTS

Decode = Callable[[torch.Tensor, torch.Tensor], dict]
TAU_MIN = 1e-3  # training draws τ ~ U(TAU_MIN, 1): ᾱ at τ -> 0 makes ε unidentifiable


def masked_mse(pred: torch.Tensor, target: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over present slots: pred/target (B, T, V, d), entity_mask (B, V)."""
    w = entity_mask[:, None, :, None].to(pred.dtype).expand_as(pred)
    return ((pred - target).square() * w).sum() / w.sum().clamp_min(1.0)


def foot_contact_loss(positions: torch.Tensor, contacts: torch.Tensor, human_mask: torch.Tensor) -> torch.Tensor:
    """MDM's L_foot per clip (module docstring): mean over contact entries of ‖p_{n+1,j} − p_{n,j}‖².

    Args:
        positions: (B, H, N, 22, 3) decoded joints, metres.
        contacts: (B, H, N, 4) ground-truth contacts (0 / 1) of ``features.CONTACT_JOINTS``.
        human_mask: (B, H) present humans.

    Returns:
        (B,) m² per frame², 0 (with a gradient) for a clip without contact.
    """
    feet = positions[:, :, :, list(CONTACT_JOINTS)]  # (B, H, N, 4, 3)
    step = (feet[:, :, 1:] - feet[:, :, :-1]).square().sum(-1)  # (B, H, N-1, 4)
    active = contacts[:, :, :-1].to(step.dtype) * human_mask[:, :, None, None].to(step.dtype)
    return (step * active).flatten(1).sum(1) / active.flatten(1).sum(1).clamp_min(1.0)


def per_clip_normal(shape: Sequence[int], generators: Sequence[torch.Generator],
                    device: torch.device | str = "cpu") -> torch.Tensor:
    """(B, *shape) standard normal noise, clip b drawn from ``generators[b]`` (seeded per clip)."""
    return torch.stack([torch.randn(tuple(shape), generator=g) for g in generators]).to(device)


class DiffusionTeacher(nn.Module):
    """ε_θ on the shared backbone plus the VP schedule (see the module docstring)."""

    def __init__(self, cfg: DenoiserConfig, vp: VPConfig, latent_dim: int, max_humans: int,
                 max_objects: int, silhouette_dim: int, embed_dim: int) -> None:
        super().__init__()
        if cfg.num_phases != 1:
            raise ValueError("the teacher has one field (denoiser.num_phases = 1)")
        self.cfg, self.schedule = cfg, VPSchedule(vp)
        self.net = LatentUNet(cfg, latent_dim, max_humans, max_objects, silhouette_dim, embed_dim)

    def prediction(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditions | None, entity_mask: torch.Tensor,
                   distances: torch.Tensor | None = None) -> torch.Tensor:
        """The network's output at z_τ: ε̂ or v̂ (``VPConfig.prediction``), (B, T, V, d)."""
        return self.net(z, tau, cond, entity_mask, distances)[:, 0]

    def eps(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditions | None, entity_mask: torch.Tensor,
            distances: torch.Tensor | None = None) -> torch.Tensor:
        """ε̂_θ(z_τ, τ | C): (B, T, V, d)."""
        return self.schedule.eps_from_prediction(z, self.prediction(z, tau, cond, entity_mask, distances), tau)

    def guided_eps(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor,
                   distances: torch.Tensor | None, weight: float) -> torch.Tensor:
        """CFG: ε̂_uncond + ω (ε̂_cond − ε̂_uncond), both passes in one batch (ω = 1: conditional only)."""
        if weight == 1.0:
            return self.eps(z, tau, cond, entity_mask, distances)
        both = cond.with_unconditional
        twice = lambda x: None if x is None else torch.cat([x, x])  # noqa: E731
        out = self.eps(twice(z), twice(tau), both, twice(entity_mask), twice(distances))
        c, u = out.chunk(2)
        return classifier_free_guidance(c, u, weight)

    def score(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor,
              distances: torch.Tensor | None = None, weight: float = 1.0) -> torch.Tensor:
        """∇_z log p_τ(z | C) ≈ −ε̂ / √(1 − ᾱ_τ) with this teacher's (guided) ε̂, 0 at absent slots."""
        sigma = self.schedule._expand((1.0 - self.schedule.alpha_bar(tau)).sqrt(), z)
        eps = self.guided_eps(z, tau, cond, entity_mask, distances, weight)
        return -eps / sigma * entity_mask[:, None, :, None].to(z.dtype)

    def pf_velocity(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor,
                    distances: torch.Tensor | None = None, weight: float = 1.0) -> torch.Tensor:
        """Eq. (S7) with this teacher's (guided) ε̂: dz/dτ of the probability-flow ODE."""
        return self.schedule.pf_velocity(z, tau, self.guided_eps(z, tau, cond, entity_mask, distances, weight))

    def loss(self, z0: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor, decode: Decode,
             generator: torch.Generator | None = None, foot_contacts: torch.Tensor | None = None,
             foot_weight: float = 0.0, foot_min_alpha_bar: float = 0.0) -> tuple[torch.Tensor, dict[str, float]]:
        """ε-prediction loss with CFG dropout and self-conditioned distances (module docstring).

        Args:
            z0: (B, T, V, d) standardised latents of the clips.
            cond: their lifted storyboards.
            entity_mask: (B, V).
            decode: the frozen decoder's ``decode`` or ``decode_positions`` (self-conditioning and
                the foot term read positions and object poses only).
            generator: optional torch generator (tests); the harness seeds the global one.
            foot_contacts: (B, H, N, 4) the clips' foot contacts, needed when ``foot_weight`` > 0.
            foot_weight: λ_foot of the optional foot-contact term (module docstring; 0 = off).
            foot_min_alpha_bar: the term decodes only clips with ᾱ_τ at least this (0: all).
        """
        b, device = z0.shape[0], z0.device
        rand = lambda *s: torch.rand(*s, generator=generator, device="cpu").to(device)  # noqa: E731
        cond = cond.dropped(rand(b) >= self.cfg.cond_dropout)
        tau = TAU_MIN + (1.0 - TAU_MIN) * rand(b)
        noise = torch.randn(z0.shape, generator=generator, device="cpu").to(device)
        keep = entity_mask[:, None, :, None].to(z0.dtype)
        z_tau = self.schedule.add_noise(z0, noise, tau).to(z0.dtype) * keep
        distances = None
        if float(rand(1)) < self.cfg.self_condition:
            with torch.no_grad():
                first = self.eps(z_tau, tau, cond, entity_mask, None)
                distances = distances_from_estimate(decode, self.schedule.predict_z0(z_tau, first, tau).float(),
                                                    entity_mask)
        out = self.prediction(z_tau, tau, cond, entity_mask, distances)
        loss = masked_mse(*self.schedule.prediction_loss(z_tau, out, z0, noise, tau), entity_mask)
        parts = {f"{self.schedule.config.loss}_mse": float(loss.detach()),
                 "self_conditioned": float(distances is not None)}
        if foot_weight > 0:
            if foot_contacts is None:
                raise ValueError("foot_weight > 0 needs the clips' foot_contacts")
            ab = self.schedule.alpha_bar(tau)
            near = (ab >= foot_min_alpha_bar).nonzero()[:, 0]  # only these clips are decoded; the others count 0
            parts["foot_contact"] = 0.0
            if near.numel():
                z0_hat = self.schedule.predict_z0(z_tau[near], self.schedule.eps_from_prediction(
                    z_tau[near], out[near], tau[near]), tau[near])
                positions = decode(z0_hat.float(), entity_mask[near])["positions"]
                foot = foot_contact_loss(positions, foot_contacts[near], entity_mask[near, :positions.shape[1]])
                loss = loss + foot_weight * (ab[near].to(foot.dtype) * foot).sum() / b  # the batch mean
                parts["foot_contact"] = float(foot.detach().mean())
        return loss, parts

    @torch.no_grad()
    def sample(self, cond: Conditions, entity_mask: torch.Tensor, shape: Sequence[int], decode: Decode,
               generators: Sequence[torch.Generator], sampler: str = "ddpm", steps: int = 1000,
               guidance_weight: float = 1.6) -> torch.Tensor:
        """Sample standardised latents (B, T, V, d) for the storyboards ``cond``.

        Args:
            cond, entity_mask: conditions and present slots of B clips.
            shape: (T, V, d) of one clip's latent.
            decode: the frozen decoder's ``decode`` (distance cache, see ``distances.py``).
            generators: one seeded torch.Generator per clip (initial noise and DDPM noise).
            sampler: "ddpm" (ancestral, all 1000 grid steps; ``steps`` must be 1000) or "ddim".
            steps: DDIM steps.
            guidance_weight: CFG ω.
        """
        device = entity_mask.device
        keep = entity_mask[:, None, :, None].float()
        cache: dict[str, torch.Tensor | None] = {"distances": None}

        def eps_fn(z: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
            eps = self.guided_eps(z, tau, cond, entity_mask, cache["distances"], guidance_weight)
            if self.schedule.config.clip_z0 > 0:
                eps = self.schedule.clip_eps(z, eps, tau, self.schedule.config.clip_z0)
            cache["distances"] = distances_from_estimate(decode, self.schedule.predict_z0(z, eps, tau).float(),
                                                         entity_mask)
            return eps * keep

        z = per_clip_normal(shape, generators, device) * keep
        if sampler == "ddpm":
            if steps != self.schedule.num_steps:
                raise ValueError(f"ancestral DDPM runs all {self.schedule.num_steps} steps, got --steps {steps}; "
                                 f"use --sampler ddim for fewer")
            z = ddpm_sample(eps_fn, z, self.schedule, lambda: per_clip_normal(shape, generators, device) * keep)
        elif sampler == "ddim":
            z = ddim_sample(eps_fn, z, self.schedule, steps)
        else:
            raise ValueError(f"the teacher samples with 'ddpm' or 'ddim', got {sampler!r}")
        return z * keep
