"""Hierarchical (residual) VQ-VAE over entity tokens, COLLAGE-style (Supp. S1, S2.3).

Notation (code -> paper):
    N            -> N, motion frames of a window
    num_latent() -> T_lat = N / 2**num_down
    V            -> V = H + O entity slots (humans first, then objects)
    latent_dim   -> d
    codes[l]     -> z^(l) in R^{T_lat x V x d}, the level-l codebook vectors
    indices      -> c^(l) in {0, ..., K_l - 1}^{T_lat x V} (0-based here)
    z            -> z = sum_l z^(l)  (Eqs. S2, S11)
    decode       -> D : R^{T_lat x V x d} -> R^{N x D_full}

The encoder embeds each entity's per-frame features (``features.py``) with a per-type input
projection plus an entity-type embedding, downsamples time with strided 1D convolutions
(entities share weights, folded into the batch), mixes entities with one attention layer,
and quantises every (step, entity) token with ``vector_quantize_pytorch.ResidualVQ`` (EMA
codebook updates, k-means init, dead-code replacement). The decoder mirrors it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn
from vector_quantize_pytorch import ResidualVQ

from sketch2colab.models.features import (
    FEATURE_WIDTH, HUMAN_CONTACT, HUMAN_LOCAL, HUMAN_ROOT, HUMAN_ROT, HUMAN_VEL,
    HUMAN_WIDTH, OBJECT_WIDTH, slot_types, unpack_positions,
)

# Units of the world-space loss terms: positions in WORLD_UNIT_M, per-frame differences
# (velocity / acceleration consistency) in MOTION_UNIT_M, so every term is O(1) at the start.
WORLD_UNIT_M = 0.1
MOTION_UNIT_M = 0.01


@dataclass(frozen=True)
class VQVAEConfig:
    """Sizes and loss weights of the VQ-VAE (tiny defaults; ``configs/paper.toml`` scales up)."""

    max_humans: int = 2
    max_objects: int = 1
    width: int = 128
    latent_dim: int = 64
    num_down: int = 2
    res_blocks: int = 1
    entity_heads: int = 4
    codebook_sizes: tuple[int, ...] = (256, 256)
    codebook_decay: float = 0.99
    commitment_weight: float = 0.25
    kmeans_init: bool = True
    kmeans_iters: int = 10
    dead_code_ratio: float = 0.1
    rotation_trick: bool = True  # the library's default gradient through the quantiser (Fifty et al.
    # 2024); False = plain straight-through, which trained worse per step here (10 wall min, 2 threads:
    # 55.4 mm in 1962 steps vs 48.4 mm with it, benchmarks/vqvae_recon.py)
    weight_root: float = 1.0
    weight_positions: float = 1.0
    weight_rotations: float = 1.0
    weight_velocities: float = 0.5
    weight_contacts: float = 0.2
    weight_objects: float = 1.0
    weight_world: float = 1.0
    weight_velocity_consistency: float = 1.0
    weight_acceleration_consistency: float = 1.0

    def __post_init__(self) -> None:
        for name in ("max_humans", "width", "latent_dim", "res_blocks", "entity_heads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_objects < 0 or self.num_down < 0:
            raise ValueError(f"max_objects and num_down must be >= 0, got {self.max_objects}, {self.num_down}")
        if not self.codebook_sizes or min(self.codebook_sizes) < 2:
            raise ValueError(f"codebook_sizes needs >= 1 level of >= 2 codes, got {self.codebook_sizes}")
        if self.latent_dim % self.entity_heads:
            raise ValueError(f"latent_dim {self.latent_dim} must be divisible by entity_heads {self.entity_heads}")
        if not 0.0 <= self.dead_code_ratio < 1.0:
            raise ValueError(f"dead_code_ratio must be in [0, 1), got {self.dead_code_ratio}")
        if not 0.0 < self.codebook_decay < 1.0:
            raise ValueError(f"codebook_decay must be in (0, 1), got {self.codebook_decay}")
        negative = {k: v for k, v in vars(self).items() if k.startswith("weight_") and v < 0}
        if negative:
            raise ValueError(f"loss weights must be >= 0, got {negative}")

    @property
    def num_entities(self) -> int:
        return self.max_humans + self.max_objects

    def num_latent(self, num_frames: int) -> int:
        """T_lat for windows of ``num_frames`` frames (which must divide by 2**num_down)."""
        if num_frames % 2 ** self.num_down:
            raise ValueError(f"num_frames must be divisible by 2**num_down = {2 ** self.num_down}, got {num_frames}")
        return num_frames // 2 ** self.num_down

    @property
    def num_levels(self) -> int:
        return len(self.codebook_sizes)


class ResBlock1d(nn.Module):
    """x + conv(gelu(conv(x))) over time; (B, C, T) -> (B, C, T)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.GELU(), nn.Conv1d(channels, channels, 3, padding=1),
                                 nn.GELU(), nn.Conv1d(channels, channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.net(x)


class EntityMixer(nn.Module):
    """Self-attention across the V entity tokens of each time step, ignoring absent slots."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.layer = nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout=0.0, batch_first=True,
                                                norm_first=True)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """x (B, T, V, C), mask (B, V) -> (B, T, V, C)."""
        b, t, v, c = x.shape
        pad = (~mask)[:, None].expand(b, t, v).reshape(b * t, v)  # True = ignore
        y = self.layer(x.reshape(b * t, v, c), src_key_padding_mask=pad)
        return y.reshape(b, t, v, c)


def _temporal_stack(c_in: int, c_out: int, width: int, num_blocks: int, num_down: int, up: bool) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv1d(c_in, width, 3, padding=1)]
    for _ in range(num_down):
        layers += [ResBlock1d(width) for _ in range(num_blocks)]
        if up:
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv1d(width, width, 3, padding=1)]
        else:
            layers.append(nn.Conv1d(width, width, 4, stride=2, padding=1))
    layers += [ResBlock1d(width) for _ in range(num_blocks)]
    layers += [nn.GELU(), nn.Conv1d(width, c_out, 3, padding=1)]
    return nn.Sequential(*layers)


class MotionVQVAE(nn.Module):
    """Encoder E, residual quantiser and decoder D over entity slots (see module docstring)."""

    def __init__(self, config: VQVAEConfig) -> None:
        super().__init__()
        self.config = c = config
        self.register_buffer("slot_types", slot_types(c.max_humans, c.max_objects), persistent=False)
        self.in_human = nn.Linear(HUMAN_WIDTH, c.width)
        self.in_object = nn.Linear(OBJECT_WIDTH, c.width)
        self.type_embed_in = nn.Embedding(3, c.width)
        self.type_embed_lat = nn.Embedding(3, c.latent_dim)
        self.encoder = _temporal_stack(c.width, c.latent_dim, c.width, c.res_blocks, c.num_down, up=False)
        self.enc_mixer = EntityMixer(c.latent_dim, c.entity_heads)
        # Codebook statistics are all-reduced across DDP ranks. Decided here, per model: the
        # library's own default caches the first answer of its process (functools.cache).
        distributed = dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1
        self.quantizer = ResidualVQ(
            dim=c.latent_dim, codebook_size=tuple(c.codebook_sizes), num_quantizers=c.num_levels,
            decay=c.codebook_decay, commitment_weight=c.commitment_weight, kmeans_init=c.kmeans_init,
            kmeans_iters=c.kmeans_iters, dead_code_threshold_ratio=c.dead_code_ratio,
            rotation_trick=c.rotation_trick, sync_codebook=distributed)
        self.freeze_codebooks = False  # True: no EMA update / dead-code replacement even in train mode
        self.dec_mixer = EntityMixer(c.latent_dim, c.entity_heads)
        self.decoder = _temporal_stack(c.latent_dim, c.width, c.width, c.res_blocks, c.num_down, up=True)
        self.out_human = nn.Linear(c.width, HUMAN_WIDTH)
        self.out_object = nn.Linear(c.width, OBJECT_WIDTH)

    def encode_continuous(self, features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Pre-quantisation latents. features (B, V, N, D) normalised, mask (B, V) -> (B, T_lat, V, d)."""
        c = self.config
        c.num_latent(features.shape[2])
        h = self.in_human(features[:, :c.max_humans, :, :HUMAN_WIDTH])  # (B, H, N, C)
        o = self.in_object(features[:, c.max_humans:, :, :OBJECT_WIDTH])  # (B, O, N, C)
        x = torch.cat([h, o], dim=1) + self.type_embed_in(self.slot_types)[None, :, None]  # (B, V, N, C)
        b, v, n, w = x.shape
        y = self.encoder(x.reshape(b * v, n, w).transpose(1, 2))  # (B*V, d, T_lat)
        y = y.transpose(1, 2).reshape(b, v, -1, c.latent_dim).transpose(1, 2)  # (B, T_lat, V, d)
        return self.enc_mixer(y, mask)

    def quantize(self, latents: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Residual VQ of (B, T_lat, V, d) latents (Eqs. S2, S11).

        Returns:
            z (B, T_lat, V, d) = sum of levels (straight-through gradients), codes
            (L, B, T_lat, V, d) the per-level z^(l) (no gradient), indices (B, T_lat, V, L)
            int64 in [0, K_l), commit_loss scalar (sum over levels). Absent slots give z = 0.
        """
        b, t, v, d = latents.shape
        token_mask = mask[:, None].expand(b, t, v).reshape(b, t * v)
        # Each level's output is captured as it is produced: the library's return_all_codes looks
        # codes up after the call, when a training step's EMA update or dead-code replacement has
        # already moved the codebook, and would then break z = sum of levels.
        levels: list[torch.Tensor] = []
        hooks = [layer.register_forward_hook(lambda _mod, _inp, out: levels.append(out[0].detach()))
                 for layer in self.quantizer.layers]
        # With every slot present the library's masked path gives the same result at more cost.
        lib_mask = None if bool(token_mask.all()) else token_mask
        try:
            z, indices, commit = self.quantizer(latents.reshape(b, t * v, d), mask=lib_mask,
                                                freeze_codebook=self.freeze_codebooks)
        finally:
            for hook in hooks:
                hook.remove()
        codes = torch.stack(levels) * token_mask[None, ..., None].to(latents.dtype)  # (L, B, T*V, d)
        return {"z": z.reshape(b, t, v, d), "codes": codes.reshape(-1, b, t, v, d),
                "indices": indices.reshape(b, t, v, -1), "commit_loss": commit.sum()}

    def decode(self, z: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """D(z): (B, T_lat, V, d) -> normalised features (B, V, N, FEATURE_WIDTH); mask (B, V) or all present."""
        c = self.config
        b, t, v, d = z.shape
        if mask is None:
            mask = torch.ones(b, v, dtype=torch.bool, device=z.device)
        y = self.dec_mixer(z + self.type_embed_lat(self.slot_types)[None, None], mask)
        y = self.decoder(y.transpose(1, 2).reshape(b * v, t, d).transpose(1, 2))  # (B*V, C, N)
        y = y.transpose(1, 2).reshape(b, v, -1, c.width)  # (B, V, N, C)
        h = self.out_human(y[:, :c.max_humans])
        o = F.pad(self.out_object(y[:, c.max_humans:]), (0, FEATURE_WIDTH - OBJECT_WIDTH))
        h = F.pad(h, (0, FEATURE_WIDTH - HUMAN_WIDTH))
        return torch.cat([h, o], dim=1) * mask[..., None, None].to(y.dtype)

    def forward(self, features: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        """Encode, quantise, decode. Returns :meth:`quantize`'s dict plus ``recon`` (B, V, N, D)."""
        out = self.quantize(self.encode_continuous(features, mask), mask)
        out["recon"] = self.decode(out["z"], mask)
        return out


def _masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over present slots. pred/target (B, S, N, ...), mask (B, S)."""
    err = (pred - target).pow(2).flatten(3).mean(dim=(2, 3))  # (B, S)
    weight = mask.to(err.dtype)
    return (err * weight).sum() / weight.sum().clamp_min(1.0)


def _frame_differences(points: torch.Tensor, order: int) -> torch.Tensor:
    """``order``-th finite difference along frames of (B, S, N, P, 3) points: (B, S, N - order, P, 3)."""
    for _ in range(order):
        points = points[:, :, 1:] - points[:, :, :-1]
    return points


def world_losses(recon: tuple[torch.Tensor, torch.Tensor], target: tuple[torch.Tensor, torch.Tensor],
                 mask: torch.Tensor, max_humans: int) -> dict[str, torch.Tensor]:
    """World-space terms on joints and object anchors (the decoded motion later stages use).

    ``world`` = MSE of positions in units of ``WORLD_UNIT_M``; ``velocity_consistency`` and
    ``acceleration_consistency`` = MSE of the per-frame differences Δp and Δ²p in units of
    ``MOTION_UNIT_M``: decoded frames must move like the ground truth, which ties
    neighbouring frames together (a decode that jitters has large Δ²p).

    Args:
        recon, target: (joint positions (B, H, N, 22, 3), object anchors (B, O, N, K_o, 3)),
            metres, as :func:`~.features.unpack_positions` gives them.
        mask: (B, V) present slots.
    """
    hm, om = mask[:, :max_humans], mask[:, max_humans:]
    pairs = [(recon[0], target[0], hm), (recon[1], target[1], om)]
    out = {}
    for name, order, unit in (("world", 0, WORLD_UNIT_M), ("velocity_consistency", 1, MOTION_UNIT_M),
                              ("acceleration_consistency", 2, MOTION_UNIT_M)):
        terms = [(_masked_mse(_frame_differences(a, order) / unit, _frame_differences(b, order) / unit, m),
                  m.sum()) for a, b, m in pairs if a.shape[1] and a.shape[2] > order]
        count = sum((c for _, c in terms), recon[0].new_zeros(()))
        out[name] = sum((t * c for t, c in terms), count * 0.0) / count.clamp_min(1.0)
    return out


_FEATURE_GROUPS = (("root", (HUMAN_ROOT,)), ("positions", (HUMAN_LOCAL,)),
                   ("rotations", (HUMAN_ROT,)), ("velocities", (HUMAN_VEL,)), ("contacts", (HUMAN_CONTACT,)))


def reconstruction_losses(recon: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
                          config: VQVAEConfig, mean: torch.Tensor, std: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-group reconstruction losses: normalised feature space plus world-space terms.

    Args:
        recon, target: (B, V, N, FEATURE_WIDTH) normalised features.
        mask: (B, V) present slots.
        mean, std: (V, FEATURE_WIDTH) normalisation (:meth:`FeatureStats.slot_tensors`), to
            decode world positions for :func:`world_losses`.

    Returns:
        ``root``, ``positions`` (pelvis-relative joints), ``rotations``, ``velocities``,
        ``contacts``, ``objects`` (feature MSE), ``world``, ``velocity_consistency``,
        ``acceleration_consistency`` (:func:`world_losses`) and ``recon`` their weighted sum.
    """
    hm, om = mask[:, :config.max_humans], mask[:, config.max_humans:]
    hr, ht = recon[:, :config.max_humans], target[:, :config.max_humans]
    losses = {name: _masked_mse(torch.cat([hr[..., sl] for sl in slices], -1),
                                torch.cat([ht[..., sl] for sl in slices], -1), hm)
              for name, slices in _FEATURE_GROUPS}
    losses["objects"] = _masked_mse(recon[:, config.max_humans:, :, :OBJECT_WIDTH],
                                    target[:, config.max_humans:, :, :OBJECT_WIDTH], om)
    with torch.no_grad():
        target_world = unpack_positions(target, mean, std, config.max_humans)
    losses.update(world_losses(unpack_positions(recon, mean, std, config.max_humans), target_world, mask,
                               config.max_humans))
    losses["recon"] = sum(getattr(config, f"weight_{name}") * losses[name] for name in (
        "root", "positions", "rotations", "velocities", "contacts", "objects", "world",
        "velocity_consistency", "acceleration_consistency"))
    return losses


def codebook_statistics(indices: torch.Tensor, mask: torch.Tensor,
                        codebook_sizes: tuple[int, ...]) -> dict[str, list[float]]:
    """Usage (fraction of codes hit) and perplexity exp(H(p)) of each level's code histogram.

    Args:
        indices: (M, T_lat, V, L) codes of M clips; mask (M, V) present slots.
        codebook_sizes: K_l per level.
    """
    usage, perplexity = [], []
    tok = mask[:, None].expand(indices.shape[:3])
    for level, size in enumerate(codebook_sizes):
        counts = torch.bincount(indices[..., level][tok], minlength=size).double()
        p = counts / counts.sum().clamp_min(1.0)
        entropy = -(p[p > 0] * p[p > 0].log()).sum()
        usage.append(float((counts > 0).double().mean()))
        perplexity.append(float(entropy.exp()))
    return {"usage": usage, "perplexity": perplexity}

