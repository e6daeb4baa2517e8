"""RetrievAdapt's refinement half (Supp. S4.6): the keyframe-window DDIM tuner, the smooth
overlap blend and the velocity-reweighting MLP, all in motion space (normalised slot features
(B, V, N, D) of ``models/features``).

Tuner: around each storyboard keyframe a window of W frames of the retrieved clip is noised to
diffusion time τ_s (``strength``) and denoised with ``steps`` DDIM steps (5–10 in the paper) by a
small 1D temporal U-Net ε_ψ(x_τ, τ | c), conditioned per frame on the local keypose (the
keyframe's K̂_3D, pelvis + pelvis-relative joints, with a Gaussian gate around its frame), the
trajectories (every slot's path point and active flag at the frame) and the contact flags of the
clip being refined. It is trained like a diffusion model on ground-truth windows (VP schedule of
``models/diffusion.py``, the ε-MSE; the network outputs ε̂ itself or, with the schedule's
``prediction = "v"``, v̂ with ε̂ = √(1 − ᾱ) x_τ + √ᾱ v̂ — needed when the U-Net is narrower than the
V × D motion channels, which cannot carry the i.i.d. noise an ε-output must copy at large τ) plus
the soft contact and penetration penalties of
``interaction.py`` on its clean estimate (weighted by ᾱ_τ, as for Sketch2Anim-INT). With
0 steps nothing is noised or changed.

Blend: window k has Hann weights w_k(n) = sin²(π (n − a_k + ½) / W) (peak 1 at its centre, → 0 at
its ends); the clip is x(n) = (β(n) r(n) + Σ_k w_k(n) x_k(n)) / (β(n) + Σ_k w_k(n)) with the
background weight β = Π_k (1 − w_k): the retrieved motion r away from every keyframe, the
refined windows near them, smooth in between.

Velocity reweighting: a 2-layer MLP (hidden 512) reads per-human speed statistics of the clip
(mean and std of the pelvis's horizontal speed, mean horizontal speed of ankles and feet) and
predicts a global scale s_h ∈ [e^−0.6, e^0.6] of each human's horizontal root displacement,
r'(n) = r(0) + s_h (r(n) − r(0)) (objects follow the humans' mean scale). S4.6 does not say how
it is trained; here it learns to undo a random global speed-up or slow-down (u ~ U[0.6, 1.4]) of
ground-truth clips, i.e. to restore speeds consistent with the feet: L = (log s + log u)².
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from sketch2colab.datasets.anchors import NUM_ANCHORS
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import ANKLES, FEET, NUM_JOINTS, PELVIS
from sketch2colab.models.baselines.interaction import contact_flags, wrist_anchor_distances
from sketch2colab.models.denoiser import Conditions, path_phase
from sketch2colab.models.denoiser.blocks import TimeEmbedding, zero_module
from sketch2colab.models.diffusion import VPSchedule, ddim_sample
from sketch2colab.models.features import HUMAN_ROOT, HUMAN_VEL, OBJECT_ANCHORS

GATE_FRAMES = 2.0  # σ of the keypose gate, frames
SCALE_LOG_RANGE = 0.6


@dataclass(frozen=True)
class TunerConfig:
    """``[retrieval_adapt.model.tuner]``.

    Attributes:
        widths: channels per U-Net level (each divisible by 8); level ℓ runs at W / 2^ℓ frames.
        time_dim: width of the τ embedding.
        window: W, frames per keyframe window (divisible by 2^(levels − 1)).
        steps: DDIM steps at sampling (paper: 5–10; 0 returns the retrieved motion).
        strength: τ_s ∈ (0, 1], the diffusion time the retrieved window is noised to.
        lambda_contact, lambda_pen: weights of the soft contact and penetration penalties.
    """

    widths: tuple[int, ...] = (64, 96)
    time_dim: int = 64
    window: int = 24
    steps: int = 5
    strength: float = 0.5
    lambda_contact: float = 0.1
    lambda_pen: float = 0.1

    def __post_init__(self) -> None:
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        if not self.widths or any(w < 8 or w % 8 for w in self.widths):
            raise ConfigError(f"retrieval_adapt.model.tuner.widths must be multiples of 8, got {self.widths}")
        if self.window < 2 or self.window % 2 ** (len(self.widths) - 1):
            raise ConfigError(f"retrieval_adapt.model.tuner.window must be >= 2 and divisible by "
                              f"{2 ** (len(self.widths) - 1)}, got {self.window}")
        if self.steps < 0 or not 0.0 < self.strength <= 1.0:
            raise ConfigError(f"retrieval_adapt.model.tuner: need steps >= 0 and strength in (0, 1], got "
                              f"{self.steps}, {self.strength}")
        if self.lambda_contact < 0 or self.lambda_pen < 0 or self.time_dim < 2:
            raise ConfigError(f"retrieval_adapt.model.tuner: need lambdas >= 0 and time_dim >= 2, got "
                              f"{self.lambda_contact}, {self.lambda_pen}, {self.time_dim}")


class ResBlock1D(nn.Module):
    """GroupNorm–SiLU–Conv twice with the τ embedding added in between: (B, C_in, W) -> (B, C_out, W)."""

    def __init__(self, c_in: int, c_out: int, time_dim: int) -> None:
        super().__init__()
        self.norm1, self.conv1 = nn.GroupNorm(8, c_in), nn.Conv1d(c_in, c_out, 3, padding=1)
        self.time = nn.Linear(time_dim, c_out)
        self.norm2, self.conv2 = nn.GroupNorm(8, c_out), nn.Conv1d(c_out, c_out, 3, padding=1)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.conv1(F.silu(self.norm1(x))) + self.time(emb)[:, :, None]
        return self.skip(x) + self.conv2(F.silu(self.norm2(h)))


class TemporalUNet1D(nn.Module):
    """ε_ψ(x_τ, τ | c): (B, C, W) motion + (B, C_c, W) conditions -> (B, C, W)."""

    def __init__(self, channels: int, cond_channels: int, cfg: TunerConfig) -> None:
        super().__init__()
        w = cfg.widths
        self.time = TimeEmbedding(cfg.time_dim)
        self.inp = nn.Conv1d(channels + cond_channels, w[0], 3, padding=1)
        self.down = nn.ModuleList(ResBlock1D(c, c, cfg.time_dim) for c in w)
        self.pools = nn.ModuleList(nn.Conv1d(a, b, 3, stride=2, padding=1) for a, b in zip(w[:-1], w[1:]))
        self.mid = ResBlock1D(w[-1], w[-1], cfg.time_dim)
        self.ups = nn.ModuleList(nn.Conv1d(b, a, 3, padding=1) for a, b in zip(w[:-1], w[1:]))
        self.up = nn.ModuleList(ResBlock1D(2 * c, c, cfg.time_dim) for c in w[:-1])
        self.out = nn.Sequential(nn.GroupNorm(8, w[0]), nn.SiLU(), zero_module(nn.Conv1d(w[0], channels, 3, padding=1)))

    def forward(self, x: torch.Tensor, tau: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        emb = self.time(tau)
        h, skips = self.inp(torch.cat([x, cond], 1)), []
        for level, block in enumerate(self.down):
            h = block(h, emb)
            skips.append(h)
            if level < len(self.pools):
                h = self.pools[level](h)
        h = self.mid(h, emb)
        for level in range(len(self.up) - 1, -1, -1):
            h = self.ups[level](F.interpolate(h, size=skips[level].shape[-1], mode="nearest"))
            h = self.up[level](torch.cat([h, skips[level]], 1), emb)
        return self.out(h)


def window_starts(frames: torch.Tensor, window: int, num_frames: int) -> torch.Tensor:
    """First frame of the W-frame window centred on each keyframe, kept inside the clip: (...,) int64."""
    return (frames - window // 2).clamp(0, num_frames - window)


def take_windows(x: torch.Tensor, starts: torch.Tensor, window: int) -> torch.Tensor:
    """x (B, V, N, D), starts (B, K) -> (B, K, V, W, D)."""
    b, v, _, d = x.shape
    idx = (starts[..., None] + torch.arange(window, device=x.device))  # (B, K, W)
    k = starts.shape[1]
    idx = idx[:, :, None, :, None].expand(b, k, v, window, d)
    return x[:, None].expand(b, k, *x.shape[1:]).gather(3, idx)


def hann_weights(window: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """w(i) = sin²(π (i + ½) / W), i = 0..W − 1: (W,) in (0, 1]."""
    return torch.sin(math.pi * (torch.arange(window, device=device) + 0.5) / window).square()


def blend_windows(base: torch.Tensor, windows: torch.Tensor, starts: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """The smooth overlap blend of the module docstring.

    Args:
        base: (B, V, N, D) retrieved motion r; windows: (B, K, V, W, D) refined windows x_k.
        starts: (B, K) window starts a_k; valid: (B, K) bool (padded keyframes have no window).

    Returns:
        (B, V, N, D).
    """
    b, k, v, w, d = windows.shape
    n = base.shape[2]
    idx = starts[..., None] + torch.arange(w, device=base.device)  # (B, K, W)
    weight = hann_weights(w, base.device)[None, None].expand(b, k, w) * valid[..., None].to(base.dtype)
    full_w = base.new_zeros(b, k, n).scatter(2, idx, weight)  # (B, K, N)
    full_x = base.new_zeros(b, k, v, n, d).scatter(3, idx[:, :, None, :, None].expand(b, k, v, w, d), windows)
    background = (1.0 - full_w).prod(1)  # (B, N)
    acc = (full_w[:, :, None, :, None] * full_x).sum(1) + background[:, None, :, None] * base
    return acc / (background + full_w.sum(1)).clamp_min(1e-8)[:, None, :, None]


def window_conditions(cond: Conditions, starts: torch.Tensor, key_frames: torch.Tensor, window: int,
                      num_frames: int, positions: torch.Tensor, anchors: torch.Tensor,
                      entity_mask: torch.Tensor) -> torch.Tensor:
    """Per-frame conditions c of each window (module docstring): (B, K, C_c, W).

    Args:
        cond: (lifted or motion-measured) 3D conditions of the clips.
        starts, key_frames: (B, K) window starts and keyframe frames.
        window, num_frames: W and N.
        positions, anchors: (B, H, N, 22, 3), (B, O, N, K_o, 3) of the motion being refined
            (its contact flags condition the tuner).
        entity_mask: (B, H + O).
    """
    b, k = starts.shape
    h = positions.shape[1]
    frames = starts[..., None] + torch.arange(window, device=starts.device)  # (B, K, W)
    pose = cond.keyposes_3d  # (B, K, H, 22, 3)
    pelvis = pose[..., PELVIS, :]
    key = torch.cat([pelvis, (pose - pelvis[..., None, :])[..., 1:, :].flatten(-2)], -1).flatten(2)  # (B, K, H·66)
    gate = torch.exp(-0.5 * ((frames - key_frames[..., None]).to(pose.dtype) / GATE_FRAMES).square())  # (B, K, W)
    phase = path_phase(cond.paths_3d, cond.path_interval, num_frames)
    on = (phase.inside & cond.path_mask[..., None]).to(pose.dtype)[..., None]  # (B, S, N, 1)
    paths = torch.cat([phase.position * on, on], -1).permute(0, 2, 1, 3).flatten(2)  # (B, N, S·4)
    flags = contact_flags(wrist_anchor_distances(positions, anchors, entity_mask[:, h:])).to(pose.dtype)
    flags = flags.flatten(1, 3).transpose(1, 2)  # (B, N, H·2·O)
    per_frame = torch.cat([paths, flags], -1)  # (B, N, C_f)
    gathered = per_frame[:, None].expand(b, k, *per_frame.shape[1:]).gather(
        2, frames[..., None].expand(b, k, window, per_frame.shape[-1]))  # (B, K, W, C_f)
    keys = key[:, :, None].expand(b, k, window, key.shape[-1])
    return torch.cat([keys, gate[..., None], gathered], -1).transpose(2, 3)  # (B, K, C_c, W)


def condition_channels(max_humans: int, max_objects: int, slots: int) -> int:
    """C_c of :func:`window_conditions`."""
    return max_humans * 66 + 1 + slots * 4 + max_humans * 2 * max_objects


class KeyframeTuner(nn.Module):
    """ε_ψ over windows of V slots × D channels, with the VP schedule and partial DDIM."""

    def __init__(self, cfg: TunerConfig, slots: int, width: int, cond_channels: int, schedule: VPSchedule) -> None:
        super().__init__()
        if schedule.config.loss != "eps":  # S4.6's noise reconstruction
            raise ConfigError(f"the RetrievAdapt tuner is trained on ε (S4.6's noise reconstruction); "
                              f"diffusion.loss = {schedule.config.loss!r} is a teacher option")
        self.cfg, self.slots, self.width, self.schedule = cfg, slots, width, schedule
        self.net = TemporalUNet1D(slots * width, cond_channels, cfg)

    def eps(self, x: torch.Tensor, tau: torch.Tensor, cond: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (B, V, W, D), tau (B,), cond (B, C_c, W), mask (B, V) -> ε̂ (B, V, W, D)."""
        b, v, w, d = x.shape
        flat = x.permute(0, 1, 3, 2).reshape(b, v * d, w)  # (B, V·D, W)
        out = self.net(flat, tau, cond).reshape(b, v, d, w).permute(0, 1, 3, 2)
        out = self.schedule.eps_from_prediction(x, out, tau).to(out.dtype)  # v: ε̂ = √(1 − ᾱ) x + √ᾱ v̂
        return out * mask[:, :, None, None].to(out.dtype)

    @torch.no_grad()
    def refine(self, x: torch.Tensor, cond: torch.Tensor, mask: torch.Tensor, noise: torch.Tensor,
               steps: int) -> torch.Tensor:
        """Noise windows x (B, V, W, D) to τ_s and run ``steps`` DDIM steps back (0: x unchanged)."""
        if steps == 0:
            return x
        start = max(1, round(self.cfg.strength * self.schedule.num_steps))
        keep = mask[:, :, None, None].to(x.dtype)
        tau = torch.full((x.shape[0],), start / self.schedule.num_steps, device=x.device)
        z = self.schedule.add_noise(x, noise, tau).to(x.dtype) * keep
        return ddim_sample(lambda z_, t_: self.eps(z_, t_, cond, mask), z, self.schedule, min(steps, start),
                           start=start) * keep


class VelocityReweighter(nn.Module):
    """The 2-layer MLP (hidden 512) global velocity reweighting (module docstring)."""

    def __init__(self, max_humans: int, hidden: int = 512) -> None:
        super().__init__()
        self.max_humans = max_humans
        self.mlp = nn.Sequential(nn.Linear(6 * max_humans, hidden), nn.SiLU(), zero_module(nn.Linear(hidden, max_humans)))

    def features(self, raw: torch.Tensor, human_mask: torch.Tensor) -> torch.Tensor:
        """raw slot features (B, V, N, D) -> (B, 6 H) speed statistics (m/frame, m/s)."""
        hum = raw[:, :self.max_humans]
        root = hum[..., HUMAN_ROOT][..., [0, 2]]  # (B, H, N, 2)
        speed = (root[:, :, 1:] - root[:, :, :-1]).norm(dim=-1)  # (B, H, N − 1) m/frame
        vel = hum[..., HUMAN_VEL].reshape(*hum.shape[:3], NUM_JOINTS, 3)[..., list(ANKLES + FEET), :][..., [0, 2]]
        feet = vel.norm(dim=-1).mean(2)  # (B, H, 4) m/s
        stats = torch.cat([speed.mean(-1, keepdim=True), speed.std(-1, keepdim=True), feet], -1)
        return (stats * human_mask[..., None].to(stats.dtype)).flatten(1)

    def forward(self, raw: torch.Tensor, human_mask: torch.Tensor) -> torch.Tensor:
        """(B, H) scales s_h."""
        return torch.exp(SCALE_LOG_RANGE * torch.tanh(self.mlp(self.features(raw, human_mask))))


def apply_velocity_scale(raw: torch.Tensor, scale: torch.Tensor, human_mask: torch.Tensor, max_humans: int) -> torch.Tensor:
    """Scale horizontal root displacement of each human by s_h (objects by their mean): raw (B, V, N, D)."""
    xz = torch.tensor([1.0, 0.0, 1.0], dtype=raw.dtype, device=raw.device)
    s = torch.where(human_mask, scale, torch.ones_like(scale))  # (B, H)
    hum, obj = raw[:, :max_humans], raw[:, max_humans:]
    root = hum[..., HUMAN_ROOT]
    moved = root + (s[:, :, None, None] - 1.0) * (root - root[:, :, :1]) * xz  # r(0) + s (r − r(0)) in x, z
    vel = hum[..., HUMAN_VEL].reshape(*hum.shape[:3], NUM_JOINTS, 3)
    vel = vel + (s[:, :, None, None, None] - 1.0) * vel[..., PELVIS:PELVIS + 1, :] * xz
    hum = torch.cat([moved, hum[..., HUMAN_ROOT.stop:HUMAN_VEL.start], vel.flatten(-2), hum[..., HUMAN_VEL.stop:]], -1)
    mean = (s * human_mask).sum(1) / human_mask.sum(1).clamp_min(1)  # (B,)
    grow = (mean - 1.0)[:, None, None, None]
    t = obj[..., :3]
    t = t + grow * (t - t[:, :, :1]) * xz
    anchors = obj[..., OBJECT_ANCHORS].reshape(*obj.shape[:3], NUM_ANCHORS, 3)
    anchors = anchors + grow[..., None] * (anchors - anchors[:, :, :1]) * xz
    obj = torch.cat([t, obj[..., 3:OBJECT_ANCHORS.start], anchors.flatten(-2), obj[..., OBJECT_ANCHORS.stop:]], -1)
    return torch.cat([hum, obj], 1)
