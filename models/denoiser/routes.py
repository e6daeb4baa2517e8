"""The conditioning routes of the latent denoiser (Supp. S2.4, Eq. S13).

From the lifted conditions (:class:`~.conditions.Conditions`) the routes build per-entity
feature sequences on the latent time axis, (B, T_lat, V, R); the U-Net projects them to each
resolution with zero-initialised layers, so an untrained route adds nothing:

- keyframe adapter (Eq. S13): r_kf[q] = Σ_k δ_σ((q − 1)/(T_lat − 1) − k/N) F_kf^3D(K̂_3D[k]),
  added to the keyframe's human;
- trajectory route: per trajectory and latent step q, the lifted path's point at the path
  phase φ_q = [s_q, ṡ_q, κ_q] (:func:`path_phase`), embedded and summed into its human's
  token (r_tr), plus the temporal bias b_tr[q] from φ_q alone (switch ``temporal_bias``);
- object route: each object's silhouette features at the keyframes, time-gated like S13,
  plus its silhouette embedding s_o^2D at every step (association and scale);
- clip route: the three storyboard embeddings s_y^2D, added to the time embedding;
- text route (optional, ``text_route``): the clip's frozen sentence embedding, added to the time
  embedding through its own zero-initialised MLP; nothing for clips without text.

Notation (code -> paper): ``gate`` -> δ_σ, ``k/N`` -> the keyframe's frame ν(k) − 1 over
N − 1 (the clock on which latent steps (q − 1)/(T_lat − 1) live; equal to k/N up to the
rounding of Eq. S1).

Sketches carry no timing inside a stroke, so the path phase assumes uniform progress over the
trajectory's active interval: s_q is the elapsed share of [n_beg, n_end] (clamped to [0, 1]),
ṡ_q = L / (n_end − n_beg) the implied speed (metres per clip duration) inside the interval
and 0 outside, κ_q the path's curvature (1/m) at arc length s_q L.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from sketch2colab.datasets.skeleton import NUM_JOINTS, PELVIS, TRAJECTORY_JOINTS
from sketch2colab.models.denoiser.blocks import zero_module
from sketch2colab.models.denoiser.conditions import Conditions
from sketch2colab.models.denoiser.config import DenoiserConfig
from sketch2colab.models.evaluator_text import TEXT_EMBED_DIM


class PathPhase(NamedTuple):
    """Per trajectory and latent step: position (B, S, T, 3) m, phase (B, S, T, 3) = [s, ṡ, κ],
    inside (B, S, T) bool (the step lies in the active interval)."""

    position: torch.Tensor
    phase: torch.Tensor
    inside: torch.Tensor


def latent_clock(num_steps: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """(q − 1) / (T_lat − 1) for q = 1..T_lat: (T_lat,) in [0, 1]."""
    return torch.linspace(0.0, 1.0, num_steps, device=device)


def keyframe_gate(times: torch.Tensor, mask: torch.Tensor, num_steps: int, sigma: float) -> torch.Tensor:
    """δ_σ((q − 1)/(T_lat − 1) − k/N) of Eq. (S13) with δ_σ(x) = exp(−x² / 2σ²) (peak 1).

    Args:
        times: (B, K) keyframe times k/N in [0, 1].
        mask: (B, K) real keyframes.
        num_steps: T_lat.
        sigma: σ.

    Returns:
        (B, T_lat, K); 0 for padded keyframes.
    """
    clock = latent_clock(num_steps, times.device)
    diff = clock[None, :, None] - times[:, None, :]  # (B, T, K)
    return torch.exp(-0.5 * (diff / sigma).square()) * mask[:, None, :].to(times.dtype)


def menger_curvature(points: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Curvature at each vertex of a polyline, 1/length: κ = 4 Area / (|a| |b| |c|).

    Args:
        points: (..., P, 3), P >= 3 for non-zero values.

    Returns:
        (..., P); end vertices copy their neighbours; 0 where the polyline is degenerate.
    """
    if points.shape[-2] < 3:
        return points.new_zeros(points.shape[:-1])
    e1 = points[..., 1:-1, :] - points[..., :-2, :]
    e2 = points[..., 2:, :] - points[..., 1:-1, :]
    cross = torch.linalg.cross(e1, e2, dim=-1).norm(dim=-1)  # 2 Area
    denom = e1.norm(dim=-1) * e2.norm(dim=-1) * (e1 + e2).norm(dim=-1)
    inner = torch.where(denom > eps, 2.0 * cross / denom.clamp_min(eps), torch.zeros_like(denom))
    return torch.cat([inner[..., :1], inner, inner[..., -1:]], dim=-1)


def _interpolate_along(values: torch.Tensor, cum: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Piecewise-linear values at arc lengths ``target``.

    Args:
        values: (..., P, C) per vertex; cum (..., P) cumulative arc length (non-decreasing);
        target: (..., T) arc lengths.

    Returns:
        (..., T, C).
    """
    p = cum.shape[-1]
    hi = torch.searchsorted(cum.contiguous(), target.contiguous()).clamp(1, p - 1)  # (..., T)
    lo = hi - 1
    c_lo, c_hi = cum.gather(-1, lo), cum.gather(-1, hi)
    w = ((target - c_lo) / (c_hi - c_lo).clamp_min(1e-9)).clamp(0.0, 1.0)[..., None]
    idx = lambda i: i[..., None].expand(*i.shape, values.shape[-1])  # noqa: E731
    return torch.lerp(values.gather(-2, idx(lo)), values.gather(-2, idx(hi)), w)


def path_phase(paths: torch.Tensor, interval: torch.Tensor, num_steps: int) -> PathPhase:
    """Path phase φ_q = [s_q, ṡ_q, κ_q] and the path point at each latent step (Supp. S2.4).

    Args:
        paths: (B, S, P, 3) lifted paths, metres (P >= 2).
        interval: (B, S, 2) [n_beg, n_end] in normalised clip time [0, 1].
        num_steps: T_lat.

    Returns:
        :class:`PathPhase` (see the module docstring for the uniform-progress reading).
    """
    seg = (paths[..., 1:, :] - paths[..., :-1, :]).norm(dim=-1)  # (B, S, P-1)
    cum = F.pad(seg.cumsum(-1), (1, 0))  # (B, S, P)
    length = cum[..., -1:]  # (B, S, 1)
    clock = latent_clock(num_steps, paths.device)[None, None]  # (1, 1, T)
    beg, end = interval[..., :1], interval[..., 1:]
    span = (end - beg).clamp_min(1e-6)
    s = ((clock - beg) / span).clamp(0.0, 1.0)  # (B, S, T)
    inside = (clock >= beg - 1e-6) & (clock <= end + 1e-6)
    speed = torch.where(inside, (length / span).expand_as(s), torch.zeros_like(s))
    target = s * length
    position = _interpolate_along(paths, cum, target)  # (B, S, T, 3)
    kappa = _interpolate_along(menger_curvature(paths)[..., None], cum, target)[..., 0]
    return PathPhase(position, torch.stack([s, speed, kappa], -1), inside)


def _mlp(c_in: int, width: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(c_in, width), nn.SiLU(), nn.Linear(width, width))


def _phase_features(phase: torch.Tensor) -> torch.Tensor:
    """[s, ṡ, log(1 + κ)]: curvature of noisy lifted paths can be large; compress it."""
    return torch.cat([phase[..., :2], torch.log1p(phase[..., 2:].clamp_min(0.0))], -1)


class RouteFeatures(NamedTuple):
    """Per-entity feature sequences (B, T_lat, V, R) per condition, and the clip vector (B, E).

    ``tr_bias`` is None without the temporal bias."""

    kf: torch.Tensor
    tr: torch.Tensor
    tr_bias: torch.Tensor | None
    o: torch.Tensor
    clip: torch.Tensor


class ConditioningRoutes(nn.Module):
    """Keyframe adapter (S13), trajectory route with temporal bias, object and clip routes."""

    def __init__(self, cfg: DenoiserConfig, max_humans: int, max_objects: int, silhouette_dim: int,
                 embed_dim: int, clip_dim: int) -> None:
        super().__init__()
        self.cfg, self.max_humans, self.max_objects = cfg, max_humans, max_objects
        r, jt = cfg.route_dim, len(TRAJECTORY_JOINTS)
        self.kf = _mlp(3 + NUM_JOINTS * 3, r)  # F_kf^3D: pelvis (3) + pelvis-relative pose (66)
        self.tr = _mlp(3 + 3 + 1 + jt, r)  # point (3), φ (3), inside (1), joint one-hot
        self.tr_bias = _mlp(3 + 1, r) if cfg.temporal_bias else None
        self.obj = _mlp(silhouette_dim, r)
        self.obj_global = nn.Linear(embed_dim, r)
        self.clip = nn.Sequential(nn.Linear(3 * embed_dim, clip_dim), nn.SiLU(),
                                  zero_module(nn.Linear(clip_dim, clip_dim, bias=False)))
        self.text = (nn.Sequential(nn.Linear(TEXT_EMBED_DIM, clip_dim), nn.SiLU(),
                                   zero_module(nn.Linear(clip_dim, clip_dim, bias=False)))
                     if cfg.text_route else None)

    def _keyframes(self, cond: Conditions, gate: torch.Tensor) -> torch.Tensor:
        """Eq. (S13): (B, T, H, R)."""
        pose = cond.keyposes_3d  # (B, K, H, 22, 3)
        pelvis = pose[..., PELVIS, :]
        feats = self.kf(torch.cat([pelvis, (pose - pelvis[..., None, :]).flatten(-2)], -1))  # (B, K, H, R)
        feats = feats * cond.human_mask[:, None, :, None].to(feats.dtype)
        return torch.einsum("btk,bkhr->bthr", gate, feats)

    def _joint_ids(self, batch: int, slots: int, device: torch.device) -> torch.Tensor:
        jt = len(TRAJECTORY_JOINTS)
        return torch.eye(jt, device=device).repeat(slots // jt, 1)[None].expand(batch, slots, jt)

    def _trajectories(self, cond: Conditions, steps: int) -> tuple[torch.Tensor, torch.Tensor | None]:
        """r_tr and b_tr: (B, T, H, R) each (b_tr None without the temporal bias)."""
        b, s = cond.paths_3d.shape[:2]
        phase = path_phase(cond.paths_3d, cond.path_interval, steps)
        on = (phase.inside & cond.path_mask[..., None]).to(cond.paths_3d.dtype)[..., None]  # (B, S, T, 1)
        ids = self._joint_ids(b, s, cond.paths_3d.device)[:, :, None].expand(b, s, steps, -1)
        pf = _phase_features(phase.phase)
        r = self.tr(torch.cat([phase.position, pf, on, ids], -1)) * on  # (B, S, T, R)
        per_human = lambda x: x.reshape(b, self.max_humans, s // self.max_humans, steps, -1).sum(2).transpose(1, 2)  # noqa: E731
        bias = None if self.tr_bias is None else per_human(self.tr_bias(torch.cat([pf, on], -1)) * on)
        return per_human(r), bias

    def _keyframes_as_points(self, cond: Conditions, gate: torch.Tensor) -> torch.Tensor:
        """``trajectory_only``: keyposes enter as time-stamped trajectory-joint points, (B, T, H, R)."""
        pts = cond.keyposes_3d[:, :, :, list(TRAJECTORY_JOINTS)]  # (B, K, H, Jt, 3)
        b, k, h, jt, _ = pts.shape
        ids = torch.eye(jt, device=pts.device).expand(b, k, h, jt, jt)
        zeros, ones = pts.new_zeros(b, k, h, jt, 3), pts.new_ones(b, k, h, jt, 1)
        feats = self.tr(torch.cat([pts, zeros, ones, ids], -1)).sum(3)  # (B, K, H, R)
        feats = feats * cond.human_mask[:, None, :, None].to(feats.dtype)
        return torch.einsum("btk,bkhr->bthr", gate, feats)

    def _objects(self, cond: Conditions, gate: torch.Tensor, steps: int) -> torch.Tensor:
        """(B, T, O, R): silhouettes at the keyframes, time-gated, plus s_o^2D at every step."""
        local = self.obj(cond.silhouette_features)  # (B, O, K, R)
        out = torch.einsum("btk,bokr->btor", gate, local)
        glob = self.obj_global(cond.embeddings[:, 2]) * cond.embedding_mask[:, 2:3].to(local.dtype)  # (B, R)
        out = out + glob[:, None, None, :]
        return out * cond.object_mask[:, None, :, None].to(out.dtype)

    def forward(self, cond: Conditions, steps: int) -> RouteFeatures:
        """All routes at T_lat = ``steps``, zero for clips with ``keep`` False."""
        gate = keyframe_gate(cond.keyframe_time, cond.keyframe_mask, steps, self.cfg.keyframe_sigma)
        humans_tr, bias = self._trajectories(cond, steps)
        if self.cfg.routes == "trajectory_only":
            humans_tr = humans_tr + self._keyframes_as_points(cond, gate)
            humans_kf = torch.zeros_like(humans_tr)
        else:
            humans_kf = self._keyframes(cond, gate)
        objects = self._objects(cond, gate, steps)
        keep = cond.keep.to(humans_tr.dtype)[:, None, None, None]
        b, t = humans_tr.shape[:2]
        empty_o = humans_tr.new_zeros(b, t, self.max_objects, humans_tr.shape[-1])
        empty_h = humans_tr.new_zeros(b, t, self.max_humans, humans_tr.shape[-1])
        place_h = lambda x: torch.cat([x, empty_o], 2) * keep  # noqa: E731
        emb = (cond.embeddings * cond.embedding_mask[..., None].to(cond.embeddings.dtype)).flatten(1)
        clip = self.clip(emb)
        if self.text is not None:
            clip = clip + self.text(cond.text) * cond.text_mask[:, None].to(clip.dtype)
        return RouteFeatures(kf=place_h(humans_kf), tr=place_h(humans_tr),
                             tr_bias=None if bias is None else place_h(bias),
                             o=torch.cat([empty_h, objects], 2) * keep,
                             clip=clip * keep[:, 0, 0])
