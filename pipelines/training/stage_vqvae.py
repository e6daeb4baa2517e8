"""``s2c train vqvae``: the hierarchical VQ-VAE latent space (Supp. S1, S2.3).

Loss = weighted reconstruction of positions, rotations, velocities, foot contacts and object
channels (normalised feature space) + the residual quantiser's commitment loss. Evaluation
on the val split reports MPJPE (mm), object position error (mm), and per-level codebook
usage and perplexity. Each checkpoint folder also holds ``config.json`` and ``stats.json``
so :class:`sketch2colab.models.decoder_api.FrozenDecoder` can load it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.features import FeatureStats, unpack_motion
from sketch2colab.models.vqvae import MotionVQVAE, VQVAEConfig, codebook_statistics, reconstruction_losses
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.data import (DataConfig, MotionWindowDataset, collate_batch,
                                                  compute_feature_stats, read_split)
from sketch2colab.pipelines.training.harness import TrainConfig, make_loader

CONFIG_FILE, STATS_FILE = "config.json", "stats.json"


@dataclass(frozen=True)
class VQVAEStageConfig:
    """``[vqvae]`` of a training config: ``[vqvae.model]`` and ``[vqvae.train]``."""

    model: VQVAEConfig = field(default_factory=VQVAEConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/vqvae"))


class VQVAEStage:
    """The VQ-VAE training stage (see :class:`~.harness.Stage`)."""

    name = "vqvae"

    def __init__(self, data: DataConfig, config: VQVAEStageConfig,
                 clips: dict[str, Sequence[MotionClip]] | None = None) -> None:
        if data.window_frames % 2 ** config.model.num_down:
            raise ConfigError(f"data.window_frames = {data.window_frames} must be divisible by "
                              f"2**vqvae.model.num_down = {2 ** config.model.num_down}")
        self.data, self.config, self.train = data, config, config.train
        self.clips = clips if clips is not None else {s: read_split(data, s, False)[0] for s in ("train", "val")}
        self.stats = compute_feature_stats(self.clips["train"])

    def build_model(self) -> nn.Module:
        return MotionVQVAE(self.config.model)

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        m = self.config.model
        ds = MotionWindowDataset(self.clips[split], self.stats, self.data, m.max_humans, m.max_objects)
        return make_loader(ds, self.train, lambda items: collate_batch(items, m.max_humans, m.max_objects),
                           shuffle=split == "train", rank=rank, world=world)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        out = model(batch["features"], batch["entity_mask"])
        losses = reconstruction_losses(out["recon"].float(), batch["features"], batch["entity_mask"],
                                       self.config.model)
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
        if "object_position_error_mm" in metrics:
            lines.append(f"val object position error: {metrics['object_position_error_mm']:.1f} mm")
        level = 0
        while f"codebook_usage_l{level}" in metrics:
            lines.append(f"codebook level {level}: usage {100 * metrics[f'codebook_usage_l{level}']:.1f} %, "
                         f"perplexity {metrics[f'perplexity_l{level}']:.1f}")
            level += 1
        return "\n".join(lines)

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        atomic_write_json(folder / CONFIG_FILE, {"stage": self.name, "model": config_to_dict(self.config.model),
                                                 "data": config_to_dict(self.data),
                                                 "train": config_to_dict(self.train)})
        atomic_write_json(folder / STATS_FILE, self.stats.to_dict())


def motion_errors(motion: dict[str, torch.Tensor], batch: dict, max_humans: int) -> dict[str, torch.Tensor]:
    """Per-slot position errors of decoded motion against the batch's ground truth, metres.

    Args:
        motion: :func:`~sketch2colab.models.features.unpack_motion` output.
        batch: a collated batch (``positions`` (B, H, N, 22, 3), ``object_poses`` (B, O, N, 7),
            ``entity_mask`` (B, V)).

    Returns:
        ``mpjpe`` (B, H): mean joint error over frames and joints; ``object`` (B, O): mean
        translation error over frames; ``human_mask`` (B, H), ``object_mask`` (B, O).
    """
    device = motion["positions"].device
    mask = batch["entity_mask"].to(device)
    gt_pos, gt_obj = batch["positions"].to(device), batch["object_poses"].to(device)
    return {"mpjpe": (motion["positions"] - gt_pos).norm(dim=-1).mean(dim=(2, 3)),
            "object": (motion["object_poses"][..., :3] - gt_obj[..., :3]).norm(dim=-1).mean(-1),
            "human_mask": mask[:, :max_humans], "object_mask": mask[:, max_humans:]}


def mean_errors_mm(errors: list[dict[str, torch.Tensor]]) -> dict[str, float]:
    """MPJPE and object position error (mm) averaged over present slots of all batches."""
    out = {}
    for key, mask, name in (("mpjpe", "human_mask", "mpjpe_mm"), ("object", "object_mask", "object_position_error_mm")):
        total = sum(float((e[key] * e[mask]).sum()) for e in errors)
        count = sum(float(e[mask].sum()) for e in errors)
        if count:
            out[name] = 1000.0 * total / count
    return out


@torch.no_grad()
def evaluate_reconstruction(model: MotionVQVAE, loader: DataLoader, stats: FeatureStats) -> dict[str, float]:
    """Val metrics: MPJPE (mm), object position error (mm), loss, codebook usage/perplexity per level."""
    c = model.config
    device = next(model.parameters()).device
    mean, std = stats.slot_tensors(c.max_humans, c.max_objects, device)
    loss, errors, all_idx, all_mask = 0.0, [], [], []
    for batch in loader:
        feats, mask = batch["features"].to(device), batch["entity_mask"].to(device)
        out = model(feats, mask)
        loss += float(reconstruction_losses(out["recon"].float(), feats, mask, c)["recon"]) * len(feats)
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
