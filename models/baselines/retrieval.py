"""RetrievAdapt's retrieval half (Supp. S4.6): a MotionCLIP-style motion encoder with object-aware
features pooled to a 1280-d descriptor, the storyboard's proxy motion, and cosine retrieval.

Per frame n the encoder reads, for each human h, the pelvis-relative joints (21 × 3) and the
pelvis relative to the pair's mean pelvis over the clip in x, z (height kept), plus the
object-aware block of ``interaction.py``: every wrist's distance to each object (H · 2 · O,
metres, capped at 2 m) and its contact flag (H · 2 · O), and one bit saying whether the block is
observed. A linear embedding, sinusoidal positions and a Transformer encoder (MotionCLIP's
motion branch) run over the N frames; a masked mean over frames and a linear head give the
descriptor, L2-normalised (so cosine similarity is a dot product).

The proxy motion of a storyboard (:func:`proxy_motion`): the lifted keyposes K̂_3D interpolated
linearly in time between keyframes (held before the first and after the last), then each lifted
trajectory T̂_3D imposed over its active interval at uniform progress (``path_phase``): the
pelvis path moves the whole body, other joints' paths move that joint. A storyboard shows no 3D
object motion, so a proxy's object-aware block is unobserved (zeros, bit 0); training pairs
proxies with real clips (triplet loss), so the encoder learns to match the two views.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import PELVIS, TRAJECTORY_JOINTS
from sketch2colab.models.baselines.interaction import contact_flags, wrist_anchor_distances
from sketch2colab.models.denoiser import Conditions, path_phase
from sketch2colab.models.denoiser.blocks import sinusoidal_embedding

DESCRIPTOR_DIM = 1280
MAX_DISTANCE_M = 2.0


@dataclass(frozen=True)
class EncoderConfig:
    """``[retrieval_adapt.model.encoder]``: sizes of the motion encoder (descriptor fixed at 1280)."""

    width: int = 128
    layers: int = 2
    heads: int = 4
    triplet_margin: float = 0.2

    def __post_init__(self) -> None:
        if self.width < 1 or self.layers < 1 or self.heads < 1 or self.width % self.heads:
            raise ConfigError(f"retrieval_adapt.model.encoder: need width, layers, heads >= 1 and width divisible "
                              f"by heads, got {self.width}, {self.layers}, {self.heads}")
        if not 0.0 < self.triplet_margin <= 2.0:
            raise ConfigError(f"retrieval_adapt.model.encoder.triplet_margin must be in (0, 2], got "
                              f"{self.triplet_margin}")


def frame_inputs(positions: torch.Tensor, human_mask: torch.Tensor, anchors: torch.Tensor | None,
                 object_mask: torch.Tensor | None) -> torch.Tensor:
    """The encoder's per-frame input (module docstring).

    Args:
        positions: (B, H, N, 22, 3) metres.
        human_mask: (B, H) bool.
        anchors: (B, O, N, K_o, 3) object anchors, or None (unobserved: a proxy).
        object_mask: (B, O) bool (with ``anchors``).

    Returns:
        (B, N, H · 66 + 2 · H · 2 · O + 1); O is ``anchors``' (or ``object_mask``'s) slot count.
    """
    b, h, n = positions.shape[:3]
    keep = human_mask[:, :, None, None, None].to(positions.dtype)
    pelvis = positions[:, :, :, PELVIS]  # (B, H, N, 3)
    centre = (pelvis * keep[..., 0]).sum((1, 2)) / (keep[..., 0].sum((1, 2)) * n).clamp_min(1.0)  # (B, 3)
    centre = centre * torch.tensor([1.0, 0.0, 1.0], device=positions.device)
    local = (positions[:, :, :, 1:] - pelvis[:, :, :, None]) * keep  # (B, H, N, 21, 3)
    root = (pelvis - centre[:, None, None]) * keep[..., 0]
    body = torch.cat([root, local.flatten(-2)], -1).permute(0, 2, 1, 3).reshape(b, n, -1)  # (B, N, H·66)
    o = 0 if object_mask is None else object_mask.shape[1]
    if anchors is None or o == 0:
        block = positions.new_zeros(b, n, 2 * h * 2 * o + 1)
    else:
        d = wrist_anchor_distances(positions, anchors, object_mask)  # (B, H, 2, O, N)
        real = object_mask[:, None, None, :, None] & human_mask[:, :, None, None, None]
        dist = torch.where(real, d.clamp(max=MAX_DISTANCE_M), torch.zeros_like(d))
        flag = (contact_flags(d) & real).to(positions.dtype)
        ones = positions.new_ones(b, n, 1)
        block = torch.cat([dist.flatten(1, 3).transpose(1, 2), flag.flatten(1, 3).transpose(1, 2), ones], -1)
    return torch.cat([body, block], -1)


class MotionDescriptorEncoder(nn.Module):
    """Per-frame inputs (B, N, C) -> unit descriptors (B, 1280) (module docstring)."""

    def __init__(self, cfg: EncoderConfig, max_humans: int, max_objects: int) -> None:
        super().__init__()
        self.cfg = cfg
        c_in = max_humans * 66 + 2 * max_humans * 2 * max_objects + 1
        self.embed = nn.Linear(c_in, cfg.width)
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.heads, 2 * cfg.width, dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.head = nn.Linear(cfg.width, DESCRIPTOR_DIM)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        frames = torch.arange(inputs.shape[1], device=inputs.device) / 1000.0  # sinusoidal_embedding scales by 1000
        h = self.embed(inputs) + sinusoidal_embedding(frames, self.cfg.width)[None]
        pooled = self.encoder(h).mean(1)  # (B, width)
        return F.normalize(self.head(pooled), dim=-1)

    def triplet_loss(self, anchor: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor) -> torch.Tensor:
        """max(0, d(a, p) − d(a, n) + margin) with the cosine distance d = 1 − cos (unit inputs)."""
        d_pos = 1.0 - (anchor * positive).sum(-1)
        d_neg = 1.0 - (anchor * negative).sum(-1)
        return F.relu(d_pos - d_neg + self.cfg.triplet_margin).mean()


def _interpolate_keyposes(cond: Conditions, num_frames: int) -> torch.Tensor:
    """K̂_3D linear in time between keyframes, held outside them: (B, H, N, 22, 3)."""
    times = torch.where(cond.keyframe_mask, cond.keyframe_time, torch.full_like(cond.keyframe_time, 2.0))
    order = times.argsort(1)
    times = times.gather(1, order)  # (B, K) real keyframes first, in time order
    poses = cond.keyposes_3d[torch.arange(order.shape[0])[:, None], order]  # (B, K, H, 22, 3)
    last = (cond.keyframe_mask.sum(1) - 1).clamp_min(0)[:, None]  # (B, 1)
    clock = torch.linspace(0.0, 1.0, num_frames, device=times.device)[None].expand(times.shape[0], -1)
    hi = torch.searchsorted(times.contiguous(), clock.contiguous()).clamp(max=last.expand_as(clock))
    lo = (hi - 1).clamp_min(0)
    t_lo, t_hi = times.gather(1, lo), times.gather(1, hi)
    w = ((clock - t_lo) / (t_hi - t_lo).clamp_min(1e-6)).clamp(0.0, 1.0)  # (B, N)
    w = torch.where(hi == lo, torch.zeros_like(w), w)
    pick = lambda i: poses[torch.arange(i.shape[0])[:, None], i]  # noqa: E731  (B, N, H, 22, 3)
    out = torch.lerp(pick(lo), pick(hi), w[..., None, None, None])
    any_key = cond.keyframe_mask.any(1).to(out.dtype)[:, None, None, None, None]
    return (out * any_key).transpose(1, 2)


def proxy_motion(cond: Conditions, num_frames: int) -> torch.Tensor:
    """The storyboard's proxy motion (module docstring): (B, H, N, 22, 3) metres.

    Args:
        cond: lifted conditions (``build_conditions``; any H, S = H · |TRAJECTORY_JOINTS| slots).
        num_frames: N.
    """
    pos = _interpolate_keyposes(cond, num_frames)
    b, h, n = pos.shape[:3]
    jt = len(TRAJECTORY_JOINTS)
    phase = path_phase(cond.paths_3d, cond.path_interval, n)
    on = (phase.inside & cond.path_mask[..., None]).reshape(b, h, jt, n)  # (B, H, Jt, N)
    path = phase.position.reshape(b, h, jt, n, 3)
    pelvis = TRAJECTORY_JOINTS.index(PELVIS)
    shift = torch.where(on[:, :, pelvis, :, None], path[:, :, pelvis] - pos[:, :, :, PELVIS], 0.0)  # (B, H, N, 3)
    pos = pos + shift[:, :, :, None]
    for slot, joint in enumerate(TRAJECTORY_JOINTS):
        if joint != PELVIS:
            pos[:, :, :, joint] = torch.where(on[:, :, slot, :, None], path[:, :, slot], pos[:, :, :, joint])
    return pos


def retrieve(query: torch.Tensor, index: torch.Tensor, query_mask: torch.Tensor | None = None,
             index_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Cosine nearest neighbour of each query among the index entries with the same entities.

    Args:
        query: (B, E) unit descriptors; index: (M, E) unit descriptors.
        query_mask, index_mask: (B, V) / (M, V) present slots; entries whose slots differ are
            skipped unless no entry matches.

    Returns:
        (B,) int64 index rows and (B,) their cosine similarities.
    """
    sim = query @ index.T  # (B, M)
    if query_mask is not None and index_mask is not None:
        same = (query_mask[:, None, :] == index_mask[None, :, :]).all(-1)  # (B, M)
        same = same | ~same.any(1, keepdim=True)
        sim = sim.masked_fill(~same, float("-inf"))
    best = sim.argmax(1)
    return best, sim.gather(1, best[:, None])[:, 0]
