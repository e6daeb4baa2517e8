"""Sketch2Anim-INT (adapted), the baseline of Supp. S4.6: a frozen latent diffusion backbone
steered by a trajectory ControlNet F_tr and a keypose adapter F_kf shared across entities.

    ε̂(z_τ, τ | C) = ε_θ^frozen(z_τ, τ; + F_kf(K_3D, ids) at each encoder level,
                                       + F_tr(T_3D, ids) residuals on every skip and the bottleneck)
    L = ‖ε̂ − ε‖² + λ_tr L_tr + λ_key L_key + λ_cnt E_cnt + λ_pen E_pen

How it differs from our teacher (``models/teacher.py``, the "COLLAGE Teacher"), exactly as
S4.6 describes the baseline:

1. **Backbone frozen.** The backbone is the teacher run's U-Net (``backbone_checkpoint``, a
   ``s2c train teacher`` run on the same VQ-VAE): its input projection, type and time
   embeddings, every encoder/decoder level (temporal res-blocks, local temporal attention and
   the entity attention of S12 at each resolution — the "entity-attention block at each UNet
   resolution") and its output head, all with ``requires_grad = False``. It always runs
   *unconditioned* (``cond=None``, the branch the teacher's 10 % condition dropout trained),
   so none of the teacher's storyboard routes (S13 adapter, path-phase route, temporal bias,
   silhouettes, s_y^2D clip route) act. The latent is the same multi-entity VQ-VAE latent, the
   two humans and the object (pose + anchors) concatenated along the entity axis.
2. **Conditions through F_tr and F_kf only, shared across entities.** F_kf embeds each
   human's 3D keypose (pelvis + pelvis-relative joints) plus a per-entity id embedding, gates
   it in time with δ_σ of (S13) and adds it through zero-initialised projections at the start
   of every encoder level (a T2I-Adapter-style keypose adapter). F_tr is a ControlNet: a
   trainable copy of the backbone encoder, initialised from the frozen one, whose input adds
   each human's trajectory points (the path point at each latent step, its active flag, a
   joint one-hot and the entity id); its per-level outputs enter the frozen U-Net through
   zero-initialised projections on the skips and the bottleneck. The same weights serve every
   human; only the id embedding tells them apart. There is no object condition.
3. **3D conditions from motion in training.** Training feeds the storyboard's stored 3D
   keyposes and trajectories (measured on the clip's motion, ``oracle=True`` in
   ``build_conditions``) as surrogates for the sketches, as Sketch2Anim does; sampling sees only
   the 2D storyboard and uses the frozen aligner's lifts K̂_3D, T̂_3D in their place
   (Sketch2Anim's 2D→3D mapping).
4. **Losses of [13] plus soft HOH terms.** Besides the noise reconstruction, a trajectory loss
   (trajectory joints of the decoded clean estimate vs the clip over each trajectory's active
   interval) and a keyframe loss (all joints at the keyframes vs the 3D keyposes), both mean
   squared metres, and the soft contact / penetration losses of ``interaction.py``. Deviation:
   the decoded losses are weighted per clip by ᾱ_τ, since ẑ_0 = (z_τ − √(1−ᾱ) ε̂)/√ᾱ explodes
   near τ = 1 (√ᾱ_1 ≈ 0.006) and its decode would dominate the gradient with noise.
5. **Sampler:** ancestral DDPM over all 1000 steps (as the teacher's), classifier-free guidance
   ω between the controlled and the bare backbone (controls dropped for 10 % of training clips).

Notation: ``z`` -> z_τ, ``tau`` -> τ, ``cond`` -> C (3D keyposes/trajectories), ``ids`` -> the
per-entity id embedding e_h.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import NUM_JOINTS, PELVIS, TRAJECTORY_JOINTS
from sketch2colab.models.baselines.interaction import soft_contact_loss, soft_penetration_loss
from sketch2colab.models.denoiser import Conditions, DenoiserConfig, keyframe_gate, path_phase
from sketch2colab.models.denoiser.blocks import pool_time, zero_module
from sketch2colab.models.denoiser.distances import distances_from_estimate
from sketch2colab.models.denoiser.unet import ControlResiduals, Encoder, LatentUNet, proj_like
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.models.teacher import TAU_MIN, Decode, DiffusionTeacher, masked_mse


@dataclass(frozen=True)
class Sketch2AnimConfig:
    """``[sketch2anim_int.model]``: the trainable controls and the loss weights.

    Attributes:
        control_dim: width of F_kf / F_tr features before the per-level projections.
        keyframe_sigma: σ of the δ_σ keyframe gate, normalised clip time (as the teacher's).
        cond_dropout: share of training clips with controls dropped (CFG).
        lambda_traj, lambda_key: weights of the trajectory and keyframe losses of [13].
        lambda_contact, lambda_pen: weights of the soft contact and penetration losses.
    """

    control_dim: int = 64
    keyframe_sigma: float = 0.025
    cond_dropout: float = 0.1
    lambda_traj: float = 1.0
    lambda_key: float = 1.0
    lambda_contact: float = 0.1
    lambda_pen: float = 0.1

    def __post_init__(self) -> None:
        if self.control_dim < 1 or self.keyframe_sigma <= 0:
            raise ConfigError(f"sketch2anim_int.model: need control_dim >= 1 and keyframe_sigma > 0, got "
                              f"{self.control_dim}, {self.keyframe_sigma}")
        if not 0.0 <= self.cond_dropout <= 1.0:
            raise ConfigError(f"sketch2anim_int.model.cond_dropout must be in [0, 1], got {self.cond_dropout}")
        for name in ("lambda_traj", "lambda_key", "lambda_contact", "lambda_pen"):
            if getattr(self, name) < 0:
                raise ConfigError(f"sketch2anim_int.model.{name} must be >= 0, got {getattr(self, name)}")


class EntityControls(nn.Module):
    """F_kf (keypose adapter) and F_tr (trajectory ControlNet), shared across humans."""

    def __init__(self, cfg: Sketch2AnimConfig, backbone: DenoiserConfig, encoder: Encoder,
                 max_humans: int, max_objects: int) -> None:
        super().__init__()
        r, w, jt = cfg.control_dim, backbone.widths, len(TRAJECTORY_JOINTS)
        self.cfg, self.max_humans, self.max_objects = cfg, max_humans, max_objects
        self.ids = nn.Embedding(max_humans, r)  # e_h, the per-entity id
        self.kf_in = nn.Linear(3 + NUM_JOINTS * 3, r)  # pelvis (3) + pelvis-relative pose (66)
        self.kf_out = nn.Sequential(nn.SiLU(), nn.Linear(r, r))
        self.kf_proj = nn.ModuleList(zero_module(nn.Linear(r, c, bias=False)) for c in w)
        self.tr_in = nn.Linear(3 + 1 + jt, r)  # path point (3), active (1), joint one-hot
        self.tr_out = nn.Sequential(nn.SiLU(), nn.Linear(r, r))
        self.control = Encoder(backbone)
        self.control.load_state_dict(encoder.state_dict())  # ControlNet: start as the frozen encoder
        self.control_in = nn.ModuleList(zero_module(nn.Linear(r, c, bias=False)) for c in w)
        self.control_out = proj_like(w)

    def _place(self, per_human: torch.Tensor) -> torch.Tensor:
        """(B, T, H, R) -> (B, T, V, R) with zero object slots."""
        b, t, _, r = per_human.shape
        return torch.cat([per_human, per_human.new_zeros(b, t, self.max_objects, r)], 2)

    def keyposes(self, cond: Conditions, steps: int) -> torch.Tensor:
        """F_kf: (B, T, V, R) keypose features on the latent clock (δ_σ-gated as in S13)."""
        pose = cond.keyposes_3d  # (B, K, H, 22, 3)
        pelvis = pose[..., PELVIS, :]
        x = self.kf_in(torch.cat([pelvis, (pose - pelvis[..., None, :]).flatten(-2)], -1)) + self.ids.weight
        feats = self.kf_out(x) * cond.human_mask[:, None, :, None].to(x.dtype)  # (B, K, H, R)
        gate = keyframe_gate(cond.keyframe_time, cond.keyframe_mask, steps, self.cfg.keyframe_sigma)
        return self._place(torch.einsum("btk,bkhr->bthr", gate, feats))

    def trajectories(self, cond: Conditions, steps: int) -> torch.Tensor:
        """F_tr's input: (B, T, V, R) trajectory features, summed over each human's joints."""
        b, s = cond.paths_3d.shape[:2]
        jt, h = len(TRAJECTORY_JOINTS), self.max_humans
        phase = path_phase(cond.paths_3d, cond.path_interval, steps)
        on = (phase.inside & cond.path_mask[..., None]).to(cond.paths_3d.dtype)[..., None]  # (B, S, T, 1)
        joint = torch.eye(jt, device=on.device).repeat(h, 1)[None, :, None].expand(b, s, steps, jt)
        ids = self.ids.weight.repeat_interleave(jt, 0)[None, :, None]  # (1, S, 1, R): slot s is human s // jt
        x = self.tr_out(self.tr_in(torch.cat([phase.position, on, joint], -1)) + ids) * on  # (B, S, T, R)
        per_human = x.reshape(b, h, jt, steps, -1).sum(2).transpose(1, 2)  # (B, T, H, R)
        return self._place(per_human)

    def forward(self, net: LatentUNet, z: torch.Tensor, time: torch.Tensor, cond: Conditions,
                entity_mask: torch.Tensor, distances: torch.Tensor | None) -> ControlResiduals:
        """What F_kf and F_tr add to the frozen ``net`` for latents z (B, T, V, d) at ``time``."""
        steps = z.shape[1]
        keep = cond.keep.to(z.dtype)[:, None, None, None]  # a dropped clip's controls add nothing
        kf = self.keyposes(cond, steps) * keep
        tr = self.trajectories(cond, steps) * keep
        emb = net.time(time)
        base = (net.in_proj(z) + net.type_embed(net.slot_types)[None, None]) * entity_mask[:, None, :, None].to(z.dtype)
        c_skips, c_mid = self.control(base, emb, entity_mask, distances,
                                      lambda i, n: self.control_in[i](pool_time(tr, n)))
        skips = [out(c) * keep for out, c in zip(self.control_out, c_skips)]
        return ControlResiduals(inject=lambda i, n: self.kf_proj[i](pool_time(kf, n)), skips=skips,
                                mid=self.control_out[-1](c_mid) * keep)


class Sketch2AnimINT(DiffusionTeacher):
    """The frozen backbone (``self.net``) plus :class:`EntityControls` (``self.controls``).

    Sampling, CFG and the PF velocity are the teacher's (this class only changes ε̂ and the loss).
    Call :meth:`freeze_backbone` after loading the backbone's weights.
    """

    def __init__(self, cfg: Sketch2AnimConfig, backbone: DenoiserConfig, vp: VPConfig, latent_dim: int,
                 max_humans: int, max_objects: int, silhouette_dim: int, embed_dim: int) -> None:
        super().__init__(backbone, vp, latent_dim, max_humans, max_objects, silhouette_dim, embed_dim)
        self.baseline = cfg
        self.controls = EntityControls(cfg, backbone, self.net.encoder, max_humans, max_objects)

    def freeze_backbone(self) -> None:
        """requires_grad = False on every backbone weight; re-initialise F_tr from its encoder."""
        self.controls.control.load_state_dict(self.net.encoder.state_dict())
        for p in self.net.parameters():
            p.requires_grad_(False)

    def prediction(self, z: torch.Tensor, tau: torch.Tensor, cond: Conditions | None, entity_mask: torch.Tensor,
                   distances: torch.Tensor | None = None) -> torch.Tensor:
        """ε̂ (or v̂, as the backbone was trained) at z_τ: the frozen backbone run unconditioned,
        steered by the controls (B, T, V, d)."""
        control = None if cond is None else self.controls(self.net, z, tau, cond, entity_mask, distances)
        return self.net(z, tau, None, entity_mask, distances, control)[:, 0]

    def loss(self, z0: torch.Tensor, cond: Conditions, entity_mask: torch.Tensor, decode: Decode,
             truth: dict[str, torch.Tensor] | None = None, batch: dict | None = None,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """Noise reconstruction + the decoded losses (module docstring, item 4).

        Args:
            z0: (B, T, V, d) standardised latents; cond: the clips' 3D conditions.
            entity_mask: (B, V); decode: the frozen decoder's ``decode`` (differentiable).
            truth: the clips' motion (``positions`` (B, H, N, 22, 3), ``object_anchors``).
            batch: the collated batch (``kf_*``, ``tr_*`` for the keyframe/trajectory losses).
            generator: optional torch generator (tests).
        """
        b, device = z0.shape[0], z0.device
        rand = lambda *s: torch.rand(*s, generator=generator, device="cpu").to(device)  # noqa: E731
        cond = cond.dropped(rand(b) >= self.baseline.cond_dropout)
        tau = TAU_MIN + (1.0 - TAU_MIN) * rand(b)
        noise = torch.randn(z0.shape, generator=generator, device="cpu").to(device)
        z_tau = self.schedule.add_noise(z0, noise, tau).to(z0.dtype) * entity_mask[:, None, :, None].to(z0.dtype)
        distances = None  # self-conditioned D_q of S12 as the teacher trains and samples (``self.cfg``)
        if float(rand(1)) < self.cfg.self_condition:
            with torch.no_grad():
                first = self.eps(z_tau, tau, cond, entity_mask, None)
                distances = distances_from_estimate(decode, self.schedule.predict_z0(z_tau, first, tau).float(),
                                                    entity_mask)
        out = self.prediction(z_tau, tau, cond, entity_mask, distances)
        eps = self.schedule.eps_from_prediction(z_tau, out, tau)
        rec = masked_mse(*self.schedule.prediction_loss(z_tau, out, z0, noise, tau), entity_mask)
        parts = {f"{self.schedule.config.loss}_mse": float(rec.detach())}
        if truth is None or batch is None:
            return rec, parts
        motion = decode(self.schedule.predict_z0(z_tau, eps, tau).float(), entity_mask)
        weight = self.schedule.alpha_bar(tau).float()  # (B,) item 4's deviation
        h = truth["positions"].shape[1]
        terms = {"traj": trajectory_loss(motion["positions"], truth["positions"], batch),
                 "key": keyframe_loss(motion["positions"], batch),
                 "contact": soft_contact_loss(motion, truth, entity_mask),
                 "pen": soft_penetration_loss(motion["positions"], truth["positions"], entity_mask[:, :h])}
        total = rec
        for name, value in terms.items():
            total = total + getattr(self.baseline, f"lambda_{name}") * (weight * value).mean()
            parts[name] = float(value.detach().mean())
        return total, parts


def trajectory_loss(positions: torch.Tensor, truth: torch.Tensor, batch: dict) -> torch.Tensor:
    """Mean squared error (m²) of the trajectory joints over each trajectory's active interval.

    Args:
        positions, truth: (B, H, N, 22, 3) predicted and ground-truth motion.
        batch: ``tr_mask`` (B, S) and ``tr_interval`` (B, S, 2) frames, S = H · |TRAJECTORY_JOINTS|.

    Returns:
        (B,); 0 for clips without trajectories.
    """
    b, h, n = positions.shape[:3]
    joints = list(TRAJECTORY_JOINTS)
    err = (positions[:, :, :, joints] - truth[:, :, :, joints]).square().sum(-1)  # (B, H, N, Jt)
    err = err.permute(0, 1, 3, 2).reshape(b, h * len(joints), n)  # (B, S, N), slots human-major
    frame = torch.arange(n, device=positions.device)[None, None]
    interval = batch["tr_interval"]
    active = (batch["tr_mask"][..., None] & (frame >= interval[..., :1]) & (frame <= interval[..., 1:])).to(err.dtype)
    return (err * active).sum((1, 2)) / active.sum((1, 2)).clamp_min(1.0)


def keyframe_loss(positions: torch.Tensor, batch: dict) -> torch.Tensor:
    """Mean squared error (m²) of all joints at the keyframes against the 3D keyposes.

    Args:
        positions: (B, H, N, 22, 3) predicted motion.
        batch: ``kf_3d`` (B, K, H, 22, 3), ``kf_time`` (B, K) = frame / (N − 1), ``kf_mask``,
            ``kf_human_mask``.

    Returns:
        (B,); 0 for clips without keyframes.
    """
    n = positions.shape[2]
    frames = (batch["kf_time"] * (n - 1)).round().long().clamp(0, n - 1)  # (B, K)
    index = frames[:, None, :, None, None].expand(-1, positions.shape[1], -1, *positions.shape[3:])
    at_keys = positions.gather(2, index).transpose(1, 2)  # (B, K, H, 22, 3)
    err = (at_keys - batch["kf_3d"].to(positions.dtype)).square().sum(-1).mean(-1)  # (B, K, H)
    mask = (batch["kf_mask"][:, :, None] & batch["kf_human_mask"][:, None, :]).to(err.dtype)
    return (err * mask).sum((1, 2)) / mask.sum((1, 2)).clamp_min(1.0)

