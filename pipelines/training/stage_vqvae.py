"""``s2c train vqvae``: the hierarchical VQ-VAE latent space (Supp. S1, S2.3).

Loss = weighted reconstruction of the root trajectory, pelvis-relative joints, rotations,
velocities, foot contacts and object channels (normalised feature space), world-space
positions and the velocity / acceleration consistency of the decoded motion
(:func:`~sketch2colab.models.vqvae.world_losses`), + the residual quantiser's commitment
loss. Training windows are ``data.window_frames`` long; evaluation runs on whole
``data.clip_frames``-frame val clips (what later stages decode) and reports MPJPE (mm), the
object position error (mm), the decoded / ground-truth ratio of mean |Δ²p| (jitter), and
per-level codebook usage and perplexity.

Each checkpoint folder also holds ``config.json``, ``stats.json`` (feature normalisation) and
``latent_stats.json`` (per-dimension mean/std of z over the training clips,
:mod:`sketch2colab.models.latents`), so :class:`~sketch2colab.models.decoder_api.FrozenDecoder`
can load it and hand later stages standardised latents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.features import (FEATURE_VERSION, FeatureStats, normalize, rotate_translate,
                                          unpack_motion)
from sketch2colab.models.latents import LatentStats
from sketch2colab.models.vqvae import MotionVQVAE, VQVAEConfig, codebook_statistics, reconstruction_losses
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.data import (DataConfig, MotionWindowDataset, collate_batch,
                                                  compute_feature_stats, read_split)
from sketch2colab.pipelines.training.harness import TrainConfig, make_loader

CONFIG_FILE, STATS_FILE, LATENT_STATS_FILE = "config.json", "stats.json", "latent_stats.json"


@dataclass(frozen=True)
class VQVAEStageConfig:
    """``[vqvae]`` of a training config: ``[vqvae.model]``, ``[vqvae.train]`` and the augmentation.

    Attributes:
        augment_yaw_deg: training windows are turned about the vertical axis by a uniform
            angle in [-augment_yaw_deg, augment_yaw_deg] ...
        augment_shift_m: ... and shifted horizontally by up to this many metres in x and z
            (0 / 0: no augmentation), so the decoder learns world placements beyond those of
            the few training clips.
    """

    model: VQVAEConfig = field(default_factory=VQVAEConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/vqvae"))
    augment_yaw_deg: float = 0.0
    augment_shift_m: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.augment_yaw_deg <= 180.0 or self.augment_shift_m < 0:
            raise ConfigError(f"vqvae.augment_yaw_deg must be in [0, 180] and augment_shift_m >= 0, got "
                              f"{self.augment_yaw_deg}, {self.augment_shift_m}")


class VQVAEStage:
    """The VQ-VAE training stage (see :class:`~.harness.Stage`)."""

    name = "vqvae"

    def __init__(self, data: DataConfig, config: VQVAEStageConfig,
                 clips: dict[str, Sequence[MotionClip]] | None = None) -> None:
        for key in ("window_frames", "clip_frames"):
            if getattr(data, key) % 2 ** config.model.num_down:
                raise ConfigError(f"data.{key} = {getattr(data, key)} must be divisible by "
                                  f"2**vqvae.model.num_down = {2 ** config.model.num_down}")
        self.data, self.config, self.train = data, config, config.train
        self.clips = clips if clips is not None else {s: read_split(data, s, False)[0] for s in ("train", "val")}
        self.stats = compute_feature_stats(self.clips["train"])
        self._norm: dict[torch.device, tuple[torch.Tensor, torch.Tensor]] = {}

    def build_model(self) -> nn.Module:
        return MotionVQVAE(self.config.model)

    def dataset(self, split: str, whole_clips: bool) -> MotionWindowDataset:
        """Training windows (``data.window_frames``) or whole clips (``data.clip_frames``) of a split."""
        m = self.config.model
        frames = self.data.clip_frames if whole_clips else self.data.window_frames
        return MotionWindowDataset(self.clips[split], self.stats, self.data, m.max_humans, m.max_objects,
                                   window_frames=frames)

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        """``train``: training windows, shuffled; any other split: its whole clips."""
        m = self.config.model
        ds = self.dataset(split, whole_clips=split != "train")
        return make_loader(ds, self.train, lambda items: collate_batch(items, m.max_humans, m.max_objects),
                           shuffle=split == "train", rank=rank, world=world)

    def normalisation(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """Feature mean and std per slot, (V, FEATURE_WIDTH) each, on ``device`` (cached)."""
        if device not in self._norm:
            m = self.config.model
            self._norm[device] = self.stats.slot_tensors(m.max_humans, m.max_objects, device)
        return self._norm[device]

    def augment(self, features: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """A random rigid move of each normalised window (B, V, N, D) (``augment_*``); draws from
        torch's global generator, which the harness seeds and restores on resume."""
        cfg = self.config
        if cfg.augment_yaw_deg == 0 and cfg.augment_shift_m == 0:
            return features
        mean, std = self.normalisation(features.device)
        b = features.shape[0]
        yaw = (torch.rand(b) * 2 - 1).to(features) * math.radians(cfg.augment_yaw_deg)
        shift = (torch.rand(b, 3) * 2 - 1).to(features) * cfg.augment_shift_m
        raw = rotate_translate(features * std[:, None] + mean[:, None], yaw, shift, cfg.model.max_humans)
        return normalize(raw, mean, std, mask)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        feats = self.augment(batch["features"], batch["entity_mask"])
        out = model(feats, batch["entity_mask"])
        losses = reconstruction_losses(out["recon"].float(), feats, batch["entity_mask"],
                                       self.config.model, *self.normalisation(feats.device))
        loss = losses["recon"] + out["commit_loss"]
        parts = {k: float(v.detach()) for k, v in losses.items()}
        parts["commit"] = float(out["commit_loss"].detach())
        return loss, parts

    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        return evaluate_reconstruction(model, loader, self.stats)

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        """The val figures as one readable block (what ``s2c train vqvae`` prints at the end)."""
        if "mpjpe_mm" not in metrics:
            return "no val figures (the val split is empty)"
        lines = [f"val MPJPE: {metrics['mpjpe_mm']:.1f} mm"]
        if "accel_ratio" in metrics:
            lines.append(f"val mean |Δ²p|: decoded {metrics['accel_mm']:.2f} mm/frame², ground truth "
                         f"{metrics['accel_gt_mm']:.2f} (ratio {metrics['accel_ratio']:.2f})")
        if "object_position_error_mm" in metrics:
            lines.append(f"val object position error: {metrics['object_position_error_mm']:.1f} mm")
        level = 0
        while f"codebook_usage_l{level}" in metrics:
            lines.append(f"codebook level {level}: usage {100 * metrics[f'codebook_usage_l{level}']:.1f} %, "
                         f"perplexity {metrics[f'perplexity_l{level}']:.1f}")
            level += 1
        return "\n".join(lines)

    def latent_stats(self, model: MotionVQVAE) -> LatentStats:
        """Per-dimension mean/std of z over the training split's whole clips (its training windows
        when no clip has ``data.clip_frames`` frames). Runs ``model`` in eval mode: no codebook update."""
        ds = self.dataset("train", whole_clips=True)
        if len(ds) == 0:
            ds = self.dataset("train", whole_clips=False)
        m = self.config.model
        # its own generator: a loader iterator draws a seed, and torch's global RNG must stay as the
        # checkpoint recorded it (exact resume)
        loader = DataLoader(ds, batch_size=self.train.batch_size, generator=torch.Generator().manual_seed(0),
                            collate_fn=lambda items: collate_batch(items, m.max_humans, m.max_objects))
        return latent_statistics(model, loader)

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        atomic_write_json(folder / CONFIG_FILE, {"stage": self.name, "feature_version": FEATURE_VERSION,
                                                 "model": config_to_dict(self.config.model),
                                                 "data": config_to_dict(self.data),
                                                 "train": config_to_dict(self.train)})
        atomic_write_json(folder / STATS_FILE, self.stats.to_dict())
        atomic_write_json(folder / LATENT_STATS_FILE, self.latent_stats(model).to_dict())


@torch.no_grad()
def latent_statistics(model: MotionVQVAE, loader: DataLoader) -> LatentStats:
    """:class:`LatentStats` of z = Σ_l z^(l) (Eq. S2) over a loader's items, in eval mode."""
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    zs, masks = [], []
    try:
        for batch in loader:
            mask = batch["entity_mask"].to(device)
            zs.append(model.quantize(model.encode_continuous(batch["features"].to(device), mask), mask)["z"].float())
            masks.append(mask)
    finally:
        model.train(was_training)
    return LatentStats.from_latents(torch.cat(zs), torch.cat(masks), model.config.max_humans)


def mean_acceleration(positions: torch.Tensor) -> torch.Tensor:
    """Mean |Δ²p| per clip and human, metres per frame²: positions (B, H, N, J, 3) -> (B, H)."""
    acc = positions[:, :, 2:] - 2 * positions[:, :, 1:-1] + positions[:, :, :-2]  # (B, H, N-2, J, 3)
    return acc.norm(dim=-1).mean(dim=(2, 3))


def motion_errors(motion: dict[str, torch.Tensor], batch: dict, max_humans: int) -> dict[str, torch.Tensor]:
    """Per-slot position errors and jitter of decoded motion against the batch's ground truth, metres.

    Args:
        motion: :func:`~sketch2colab.models.features.unpack_motion` output.
        batch: a collated batch (``positions`` (B, H, N, 22, 3), ``object_poses`` (B, O, N, 7),
            ``entity_mask`` (B, V)).

    Returns:
        ``mpjpe`` (B, H): mean joint error over frames and joints; ``object`` (B, O): mean
        translation error over frames; ``accel`` / ``accel_gt`` (B, H): mean |Δ²p| of the
        decoded and the true joints (:func:`mean_acceleration`); ``human_mask`` (B, H),
        ``object_mask`` (B, O).
    """
    device = motion["positions"].device
    mask = batch["entity_mask"].to(device)
    gt_pos, gt_obj = batch["positions"].to(device), batch["object_poses"].to(device)
    return {"mpjpe": (motion["positions"] - gt_pos).norm(dim=-1).mean(dim=(2, 3)),
            "object": (motion["object_poses"][..., :3] - gt_obj[..., :3]).norm(dim=-1).mean(-1),
            "accel": mean_acceleration(motion["positions"]), "accel_gt": mean_acceleration(gt_pos),
            "human_mask": mask[:, :max_humans], "object_mask": mask[:, max_humans:]}


def mean_errors_mm(errors: list[dict[str, torch.Tensor]]) -> dict[str, float]:
    """MPJPE, object position error, mean |Δ²p| decoded / true (mm, mm/frame²) over present
    slots of all batches, and ``accel_ratio`` = decoded / true mean |Δ²p|."""
    out = {}
    for key, mask, name in (("mpjpe", "human_mask", "mpjpe_mm"), ("object", "object_mask", "object_position_error_mm"),
                            ("accel", "human_mask", "accel_mm"), ("accel_gt", "human_mask", "accel_gt_mm")):
        if not all(key in e for e in errors):
            continue
        total = sum(float((e[key] * e[mask]).sum()) for e in errors)
        count = sum(float(e[mask].sum()) for e in errors)
        if count:
            out[name] = 1000.0 * total / count
    if out.get("accel_gt_mm", 0.0) > 0:
        out["accel_ratio"] = out["accel_mm"] / out["accel_gt_mm"]
    return out


@torch.no_grad()
def evaluate_reconstruction(model: MotionVQVAE, loader: DataLoader, stats: FeatureStats) -> dict[str, float]:
    """Val metrics: MPJPE (mm), object position error (mm), mean |Δ²p| and its decoded / true
    ratio, loss, codebook usage/perplexity per level."""
    c = model.config
    device = next(model.parameters()).device
    mean, std = stats.slot_tensors(c.max_humans, c.max_objects, device)
    loss, errors, all_idx, all_mask = 0.0, [], [], []
    for batch in loader:
        feats, mask = batch["features"].to(device), batch["entity_mask"].to(device)
        out = model(feats, mask)
        loss += float(reconstruction_losses(out["recon"].float(), feats, mask, c, mean, std)["recon"]) * len(feats)
        errors.append(motion_errors(unpack_motion(out["recon"].float(), mean, std, c.max_humans), batch,
                                    c.max_humans))
        all_idx.append(out["indices"].cpu())
        all_mask.append(mask.cpu())
    if not all_idx:
        return {}
    codes = codebook_statistics(torch.cat(all_idx), torch.cat(all_mask), c.codebook_sizes)
    metrics = {**mean_errors_mm(errors), "loss": loss / sum(len(m) for m in all_mask)}
    for level, (u, p) in enumerate(zip(codes["usage"], codes["perplexity"])):
        metrics[f"codebook_usage_l{level}"] = u
        metrics[f"perplexity_l{level}"] = p
    return metrics
