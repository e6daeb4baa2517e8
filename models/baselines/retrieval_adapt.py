"""RetrievAdapt, the retrieval + diffusion-tuner baseline of Supp. S4.6, assembled.

Sampling one storyboard (its lifted conditions C: K̂_3D, T̂_3D):

1. proxy motion from C (``retrieval.proxy_motion``) -> descriptor q (1280-d, unit);
2. cosine nearest neighbour among the index of training clips with the same entities;
3. the retrieved clip turned about the vertical to the proxy's heading (2D Kabsch on the trajectory
   joints) and moved in x, z so its mean pelvis matches the proxy's, then re-timed to the proxy by
   DTW on the trajectory joints (``retimer.py``);
4. around each keyframe a W-frame window refined by the tuner (``steps`` DDIM steps from τ_s),
   windows blended with Hann overlap weights (``tuner.py``);
5. the velocity MLP's global reweighting of each human's horizontal root displacement.

Training (one objective, as S4.6 trains the three parts jointly): the triplet loss on
(proxy of clip b, clip b, clip b + 1 of the batch) with motion-measured 3D conditions standing
in for the lifts, the tuner's ε-loss + soft contact / penetration penalties on one random
keyframe window per clip, and the velocity MLP's loss.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import torch
from torch import nn

from sketch2colab.datasets.skeleton import PELVIS, TRAJECTORY_JOINTS
from sketch2colab.models.baselines.interaction import soft_contact_loss, soft_penetration_loss
from sketch2colab.models.baselines.retimer import dtw_source_index, floor_yaw, resample_frames
from sketch2colab.models.baselines.retrieval import (EncoderConfig, MotionDescriptorEncoder, frame_inputs,
                                                     proxy_motion, retrieve)
from sketch2colab.models.baselines.tuner import (KeyframeTuner, TunerConfig, VelocityReweighter,
                                                 apply_velocity_scale, blend_windows, condition_channels,
                                                 take_windows, window_conditions, window_starts)
from sketch2colab.models.denoiser import Conditions
from sketch2colab.models.diffusion import VPConfig, VPSchedule
from sketch2colab.models.features import rotate_translate, turn_about_y, unpack_motion, unpack_positions
from sketch2colab.models.teacher import TAU_MIN, masked_mse


@dataclass(frozen=True)
class RetrievalAdaptConfig:
    """``[retrieval_adapt.model]``: ``encoder``, ``tuner``, the tuner's ``diffusion`` schedule."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    tuner: TunerConfig = field(default_factory=TunerConfig)
    diffusion: VPConfig = field(default_factory=VPConfig)


@dataclass
class MotionIndex:
    """The retrieval database: descriptors (M, 1280), normalised slot features (M, V, N, D),
    entity masks (M, V) and clip ids of the training clips."""

    descriptors: torch.Tensor
    features: torch.Tensor
    entity_mask: torch.Tensor
    clip_ids: list[str]

    def to(self, device: torch.device | str) -> "MotionIndex":
        return MotionIndex(self.descriptors.to(device), self.features.to(device), self.entity_mask.to(device),
                           self.clip_ids)


class RetrievalAdapt(nn.Module):
    """Encoder, tuner and velocity MLP; the feature statistics (mean, std) come from the frozen VQ-VAE."""

    def __init__(self, cfg: RetrievalAdaptConfig, max_humans: int, max_objects: int, width: int) -> None:
        super().__init__()
        self.cfg, self.max_humans, self.max_objects = cfg, max_humans, max_objects
        slots = max_humans * len(TRAJECTORY_JOINTS)
        self.encoder = MotionDescriptorEncoder(cfg.encoder, max_humans, max_objects)
        self.tuner = KeyframeTuner(cfg.tuner, max_humans + max_objects, width,
                                   condition_channels(max_humans, max_objects, slots), VPSchedule(cfg.diffusion))
        self.velocity = VelocityReweighter(max_humans)

    def describe_motion(self, features: torch.Tensor, mask: torch.Tensor, mean: torch.Tensor,
                        std: torch.Tensor) -> torch.Tensor:
        """Descriptors (B, 1280) of clips given as normalised slot features (B, V, N, D)."""
        positions, anchors = unpack_positions(features, mean, std, self.max_humans)
        h = self.max_humans
        return self.encoder(frame_inputs(positions, mask[:, :h], anchors, mask[:, h:]))

    def describe_storyboard(self, cond: Conditions, num_frames: int) -> torch.Tensor:
        """Descriptors (B, 1280) of the storyboards' proxy motions (object block unobserved)."""
        mask = torch.zeros(cond.batch_size, self.max_objects, dtype=torch.bool, device=cond.keep.device)
        return self.encoder(frame_inputs(proxy_motion(cond, num_frames), cond.human_mask, None, mask))

    def loss(self, features: torch.Tensor, mask: torch.Tensor, cond: Conditions, mean: torch.Tensor,
             std: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """The joint objective (module docstring).

        Args:
            features: (B, V, N, D) normalised slot features of the clips; mask: (B, V).
            cond: the clips' motion-measured 3D conditions (``build_conditions(..., oracle=True)``).
            mean, std: (V, D) feature statistics.
            generator: optional torch generator (tests).
        """
        n = features.shape[2]
        real = self.describe_motion(features, mask, mean, std)
        proxy = self.describe_storyboard(cond, n)
        triplet = self.encoder.triplet_loss(proxy, real, real.roll(1, 0))
        tuner, parts = self._tuner_loss(features, mask, cond, mean, std, generator)
        velocity = self._velocity_loss(features, mask, mean, std, generator)
        parts.update(triplet=float(triplet.detach()), velocity=float(velocity.detach()))
        return triplet + tuner + velocity, parts

    def _tuner_loss(self, features, mask, cond, mean, std, generator):
        b, v, n, _ = features.shape
        cfg, device = self.cfg.tuner, features.device
        rand = lambda *s: torch.rand(*s, generator=generator, device="cpu").to(device)  # noqa: E731
        count = cond.keyframe_mask.sum(1).clamp_min(1)
        pick = (rand(b) * count).long().clamp(max=count - 1)[:, None]  # (B, 1) one real keyframe per clip
        frames = (cond.keyframe_time.gather(1, pick) * (n - 1)).round().long()
        starts = window_starts(frames, cfg.window, n)
        one = replace(cond, keyposes_3d=cond.keyposes_3d[torch.arange(b, device=device)[:, None], pick])
        positions, anchors = unpack_positions(features, mean, std, self.max_humans)
        c = window_conditions(one, starts, frames, cfg.window, n, positions, anchors, mask)[:, 0]  # (B, C_c, W)
        x0 = take_windows(features, starts, cfg.window)[:, 0]  # (B, V, W, D)
        tau = TAU_MIN + (1.0 - TAU_MIN) * rand(b)
        noise = torch.randn(x0.shape, generator=generator, device="cpu").to(device)
        keep = mask[:, :, None, None].to(x0.dtype)
        x_tau = self.tuner.schedule.add_noise(x0, noise, tau).to(x0.dtype) * keep
        eps = self.tuner.eps(x_tau, tau, c, mask)
        rec = masked_mse(eps.transpose(1, 2), noise.transpose(1, 2), mask)
        clean = unpack_motion(self.tuner.schedule.predict_z0(x_tau, eps, tau).float(), mean, std, self.max_humans)
        truth_pos, truth_anchor = unpack_positions(x0, mean, std, self.max_humans)
        truth = {"positions": truth_pos, "object_anchors": truth_anchor}
        weight = self.tuner.schedule.alpha_bar(tau).float()  # decoded terms weighted by ᾱ_τ (tuner.py)
        contact = soft_contact_loss(clean, truth, mask)
        pen = soft_penetration_loss(clean["positions"], truth_pos, mask[:, :self.max_humans])
        total = rec + (weight * (cfg.lambda_contact * contact + cfg.lambda_pen * pen)).mean()
        return total, {"tuner_eps_mse": float(rec.detach()), "contact": float(contact.detach().mean()),
                       "pen": float(pen.detach().mean())}

    def _velocity_loss(self, features, mask, mean, std, generator):
        h = self.max_humans
        raw = features * std[:, None] + mean[:, None]  # (B, V, N, D)
        u = 0.6 + 0.8 * torch.rand(features.shape[0], h, generator=generator, device="cpu").to(features.device)
        humans = mask[:, :h]
        perturbed = apply_velocity_scale(raw, u, humans, h)
        err = (torch.log(self.velocity(perturbed, humans)) + torch.log(u)).square()
        return (err * humans).sum() / humans.sum().clamp_min(1)

    @torch.no_grad()
    def sample(self, cond: Conditions, mask: torch.Tensor, index: MotionIndex, mean: torch.Tensor,
               std: torch.Tensor, noise: torch.Tensor, steps: int) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Steps 1–5 of the module docstring for B storyboards.

        Args:
            cond: lifted conditions; mask: (B, V) the storyboards' entity slots.
            index: the training clips; mean, std: (V, D) feature statistics.
            noise: (B, K, V, W, D) the tuner's noise per keyframe window (seeded per clip).
            steps: tuner DDIM steps (0: retrieval, alignment and velocity reweighting only).

        Returns:
            (motion in world units as ``unpack_motion`` gives it, (B,) retrieved index rows).
        """
        n = index.features.shape[2]
        rows, _ = retrieve(self.describe_storyboard(cond, n), index.descriptors, mask, index.entity_mask)
        aligned = self.align(index.features[rows], mask, cond, mean, std)
        refined = self.refine(aligned, mask, cond, mean, std, noise, steps)
        raw = refined * std[:, None] + mean[:, None]
        raw = apply_velocity_scale(raw, self.velocity(raw, mask[:, :self.max_humans]), mask[:, :self.max_humans],
                                   self.max_humans)
        out = (raw - mean[:, None]) / std[:, None] * mask[:, :, None, None].to(raw.dtype)
        return unpack_motion(out, mean, std, self.max_humans), rows

    def align(self, features: torch.Tensor, mask: torch.Tensor, cond: Conditions, mean: torch.Tensor,
              std: torch.Tensor) -> torch.Tensor:
        """Step 3: retrieved clips (B, V, N, D) turned to the proxy's heading, moved onto its mean pelvis
        and DTW re-timed to it."""
        h, n = self.max_humans, features.shape[2]
        proxy = proxy_motion(cond, n)  # (B, H, N, 22, 3)
        raw = features * std[:, None] + mean[:, None]
        positions, _ = unpack_positions(features, mean, std, h)
        humans = mask[:, :h, None, None].to(raw.dtype)
        centre = lambda p: (p[:, :, :, PELVIS] * humans).sum((1, 2)) / (humans.sum((1, 2)) * n).clamp_min(1.0)  # noqa: E731
        joints = list(TRAJECTORY_JOINTS)
        weight = humans.expand(-1, -1, n, len(joints)).flatten(1)  # (B, H·N·J) present humans
        yaw = floor_yaw(positions[:, :, :, joints].flatten(1, 3), proxy[:, :, :, joints].flatten(1, 3), weight)
        turned = turn_about_y(positions, yaw)
        offset = (centre(proxy) - centre(turned)) * positions.new_tensor([1.0, 0.0, 1.0])  # the floor stays
        raw = rotate_translate(raw, yaw, offset, h)  # turned about +Y through the origin, then moved
        moved = turned + offset[:, None, None, None]
        series = lambda p: (p[:, :, :, joints] * humans[..., None]).permute(0, 2, 1, 3, 4).flatten(2)  # noqa: E731
        out = []
        for b in range(features.shape[0]):  # DTW per clip (C code, < 1 ms each)
            index = dtw_source_index(series(moved)[b].cpu().numpy(), series(proxy)[b].cpu().numpy())
            out.append(resample_frames(raw[b], torch.as_tensor(index, dtype=raw.dtype, device=raw.device), h))
        raw = torch.stack(out)
        return (raw - mean[:, None]) / std[:, None] * mask[:, :, None, None].to(raw.dtype)

    def refine(self, features: torch.Tensor, mask: torch.Tensor, cond: Conditions, mean: torch.Tensor,
               std: torch.Tensor, noise: torch.Tensor, steps: int) -> torch.Tensor:
        """Step 4: keyframe windows refined by the tuner and blended back, (B, V, N, D)."""
        cfg = self.cfg.tuner
        b, v, n, d = features.shape
        k = cond.keyframe_time.shape[1]
        frames = (cond.keyframe_time * (n - 1)).round().long()
        starts = window_starts(frames, cfg.window, n)  # (B, K)
        positions, anchors = unpack_positions(features, mean, std, self.max_humans)
        c = window_conditions(cond, starts, frames, cfg.window, n, positions, anchors, mask)  # (B, K, C_c, W)
        windows = take_windows(features, starts, cfg.window)  # (B, K, V, W, D)
        flat = lambda x: x.reshape(b * k, *x.shape[2:])  # noqa: E731  (B·K, ...)
        refined = self.tuner.refine(flat(windows), flat(c), mask.repeat_interleave(k, 0), flat(noise), steps)
        return blend_windows(features, refined.reshape(b, k, v, cfg.window, d), starts, cond.keyframe_mask)
