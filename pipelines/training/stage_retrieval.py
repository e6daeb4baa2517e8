"""``s2c train retrieval-adapt``: the RetrievAdapt baseline of Supp. S4.6 (``models/baselines/``).

Reads motion + storyboard shards (whole clips of N = 120 frames) and the frozen VQ-VAE (only for
its feature statistics and entity slots: RetrievAdapt works in motion space, not in the latent)
and aligner (the lifts K̂_3D, T̂_3D its proxy motion is built from at sampling). Trains the
motion encoder (triplet loss), the keyframe-window tuner and the velocity MLP jointly;
``training_set`` picks the folders as for Sketch2Anim-INT (``baseline_data.py``).

Every checkpoint also holds the retrieval index over the training split of the selected
folders, encoded with the checkpoint's (EMA) encoder: ``index.safetensors`` (descriptors
(M, 1280), normalised slot features (M, V, N, D) float32, entity masks) and ``index.json``
(clip ids). A run therefore samples on its own; the features cost V · N · D · 4 bytes per clip
(≈ 0.39 MB for V = 3, N = 120).

Evaluation on val: ``proxy_recall_at_1`` (share of val storyboards whose proxy retrieves its
own clip among all val clips with the same entities) next to ``chance_recall_at_1`` (the mean of
1 / number of such candidates),
``tuner_eps_mse`` and ``velocity_log_rmse`` (RMS of log s + log u on perturbed val clips).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.baselines.retrieval import retrieve
from sketch2colab.models.baselines.retrieval_adapt import MotionIndex, RetrievalAdapt, RetrievalAdaptConfig
from sketch2colab.models.denoiser import build_conditions
from sketch2colab.models.features import FEATURE_WIDTH
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.baseline_data import select_training_set
from sketch2colab.pipelines.training.data import DataConfig, MotionWindowDataset, collate_batch, read_split
from sketch2colab.pipelines.training.generation_data import FrozenInputs, storyboard_loader
from sketch2colab.pipelines.training.harness import TrainConfig, make_loader

NAME = "retrieval-adapt"
INDEX_WEIGHTS, INDEX_IDS = "index.safetensors", "index.json"


@dataclass(frozen=True)
class RetrievalAdaptStageConfig:
    """``[retrieval_adapt]``: frozen runs, training set, ``[retrieval_adapt.model]``, ``[retrieval_adapt.train]``
    (paper: AdamW lr 1e-4, batch 256 / 64, 300k steps)."""

    model: RetrievalAdaptConfig = field(default_factory=RetrievalAdaptConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/retrieval_adapt", lr=1e-4))
    vqvae_checkpoint: str = "runs/tiny/vqvae"
    align_checkpoint: str = "runs/tiny/align"
    training_set: str = "all"


def build_retrieval_adapt(cfg: RetrievalAdaptConfig, frozen: FrozenInputs) -> RetrievalAdapt:
    """The model sized for the frozen VQ-VAE's slots and feature width."""
    d = frozen.decoder.config
    return RetrievalAdapt(cfg, d.max_humans, d.max_objects, FEATURE_WIDTH)


def save_index(folder: Path, index: MotionIndex) -> None:
    """Write ``index`` into a checkpoint folder (module docstring)."""
    save_file({"descriptors": index.descriptors.contiguous().cpu(), "features": index.features.contiguous().cpu(),
               "entity_mask": index.entity_mask.contiguous().cpu()}, str(folder / INDEX_WEIGHTS))
    atomic_write_json(folder / INDEX_IDS, {"clip_ids": index.clip_ids})


def load_index(folder: Path) -> MotionIndex:
    """The index a checkpoint folder holds (see the module docstring)."""
    if not (folder / INDEX_WEIGHTS).is_file() or not (folder / INDEX_IDS).is_file():
        raise InputFormatError(f"{folder}: no retrieval index ({INDEX_WEIGHTS}, {INDEX_IDS}); "
                               f"pass a checkpoint written by `s2c train retrieval-adapt`")
    t = load_file(str(folder / INDEX_WEIGHTS))
    return MotionIndex(t["descriptors"], t["features"], t["entity_mask"],
                       json.loads((folder / INDEX_IDS).read_text())["clip_ids"])


class RetrievalAdaptStage:
    """The RetrievAdapt training stage (see :class:`~.harness.Stage`)."""

    name = NAME

    def __init__(self, data: DataConfig, config: RetrievalAdaptStageConfig) -> None:
        self.data = select_training_set(data, config.training_set, "retrieval_adapt")
        self.config, self.train = config, config.train
        self.frozen = FrozenInputs.load(config.vqvae_checkpoint, config.align_checkpoint, "retrieval_adapt")
        self.frozen.check_data(self.data)
        self._index_data: MotionWindowDataset | None = None

    @property
    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.frozen.decoder.mean, self.frozen.decoder.std

    def build_model(self) -> nn.Module:
        return build_retrieval_adapt(self.config.model, self.frozen)

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        return storyboard_loader(self.data, self.frozen, self.train, split, rank, world)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        self.frozen.to(batch["features"].device)
        cond = build_conditions(batch, self.frozen.aligner, self.data.clip_frames, oracle=True)
        return _unwrap(model).loss(batch["features"], batch["entity_mask"], cond, *self.stats)

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        net = _unwrap(model)
        device = next(net.parameters()).device
        self.frozen.to(device)
        real, proxy, masks, sums, count = [], [], [], {"tuner_eps_mse": 0.0, "velocity_log_rmse": 0.0}, 0
        gen = torch.Generator().manual_seed(1234)
        for batch in loader:
            batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            cond = build_conditions(batch, self.frozen.aligner, self.data.clip_frames, oracle=True)
            feats, mask = batch["features"], batch["entity_mask"]
            real.append(net.describe_motion(feats, mask, *self.stats))
            proxy.append(net.describe_storyboard(cond, feats.shape[2]))
            masks.append(mask)
            _, parts = net.loss(feats, mask, cond, *self.stats, generator=gen)
            sums["tuner_eps_mse"] += parts["tuner_eps_mse"] * feats.shape[0]
            sums["velocity_log_rmse"] += parts["velocity"] ** 0.5 * feats.shape[0]
            count += feats.shape[0]
        if not count:
            return {}
        masks = torch.cat(masks)
        rows, _ = retrieve(torch.cat(proxy), torch.cat(real), masks, masks)
        hits = (rows.cpu() == torch.arange(count)).float().mean()
        same = (masks[:, None] == masks[None]).all(-1).sum(1).float()  # candidates with the query's entities
        return {"proxy_recall_at_1": float(hits), "chance_recall_at_1": float((1.0 / same).mean()),
                **{k: v / count for k, v in sums.items()}}

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        if "proxy_recall_at_1" not in metrics:
            return "no val figures (the val split has no storyboards)"
        return (f"val: storyboard proxies retrieve their own clip {metrics['proxy_recall_at_1']:.2f} of the time "
                f"(chance {metrics['chance_recall_at_1']:.2f}); tuner ε-MSE {metrics['tuner_eps_mse']:.4f}; "
                f"velocity log-scale RMSE {metrics['velocity_log_rmse']:.3f}")

    @torch.no_grad()
    def build_index(self, model: RetrievalAdapt) -> MotionIndex:
        """Descriptors of every training clip (whole N-frame windows), with their features."""
        if self._index_data is None:
            clips, _ = read_split(self.data, "train", False)
            c = self.frozen.decoder.config
            self._index_data = MotionWindowDataset(clips, self.frozen.decoder.stats, self.data, c.max_humans,
                                                   c.max_objects, window_frames=self.data.clip_frames)
        c = self.frozen.decoder.config
        loader = make_loader(self._index_data, self.train, lambda items: collate_batch(items, c.max_humans,
                                                                                        c.max_objects), shuffle=False)
        device = next(model.parameters()).device
        self.frozen.to(device)
        parts: dict[str, list] = {"descriptors": [], "features": [], "entity_mask": [], "ids": []}
        for batch in loader:
            feats, mask = batch["features"].to(device), batch["entity_mask"].to(device)
            parts["descriptors"].append(model.describe_motion(feats, mask, *self.stats).float().cpu())
            parts["features"].append(feats.cpu())
            parts["entity_mask"].append(mask.cpu())
            parts["ids"] += [f"{i}@{int(s)}" if int(s) else i for i, s in zip(batch["clip_id"], batch["start"])]
        return MotionIndex(torch.cat(parts["descriptors"]), torch.cat(parts["features"]),
                           torch.cat(parts["entity_mask"]), parts["ids"])

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        save_index(folder, self.build_index(_unwrap(model)))
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "baseline": config_to_dict(self.config.model), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), "training_set": self.config.training_set,
            "oracle_conditions": False, **self.frozen.describe()})


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
