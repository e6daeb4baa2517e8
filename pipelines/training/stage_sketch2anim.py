"""``s2c train sketch2anim-int``: the Sketch2Anim-INT baseline of Supp. S4.6.

Reads the same motion + storyboard shards (whole clips of N = 120 frames) and frozen VQ-VAE /
aligner runs as the teacher, plus ``backbone_checkpoint``: a ``s2c train teacher`` run on that
same VQ-VAE and aligner (checked by fingerprint), whose U-Net becomes the frozen latent
diffusion backbone (``models/baselines/sketch2anim.py`` says exactly what is frozen and how
the model differs from the teacher). Only the keypose adapter F_kf and the trajectory
ControlNet F_tr train; checkpoints hold the whole model (backbone included), so a run samples
on its own.

``training_set`` selects the paper's rows from one ``[data]`` table (``baseline_data.py``):
``all`` (the CORE4D + InterHuman union of Table 2 when both are configured), ``core4d``
(Table S1's "CORE4D-only"), ``interhuman`` (Table S2).

Evaluation on val, fixed noise, τ ∈ {0.1, 0.3, 0.5, 0.7, 0.9}: ε-MSE with each clip's own 3D
conditions (``eps_mse``), with the conditions rolled across the batch (``eps_mse_shuffled``)
and with the bare backbone (``eps_mse_backbone``): trained controls bring ``eps_mse`` below both.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import load_file
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.baselines.sketch2anim import Sketch2AnimConfig, Sketch2AnimINT
from sketch2colab.models.decoder_api import checkpoint_folder
from sketch2colab.models.denoiser import DenoiserConfig, build_conditions
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.pipelines.config import config_from_dict, config_to_dict
from sketch2colab.pipelines.training.baseline_data import select_training_set
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputCache, FrozenInputs, storyboard_loader
from sketch2colab.pipelines.training.harness import TrainConfig
from sketch2colab.pipelines.training.stage_teacher import eps_mse_own_shuffled_none

NAME = "sketch2anim-int"


@dataclass(frozen=True)
class Sketch2AnimStageConfig:
    """``[sketch2anim_int]``: the frozen runs, the training set, ``[sketch2anim_int.model]`` and
    ``[sketch2anim_int.train]`` (paper: AdamW lr 5e-5, batch 64, EMA 0.999, 400k steps)."""

    model: Sketch2AnimConfig = field(default_factory=Sketch2AnimConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/sketch2anim_int", lr=5e-5))
    vqvae_checkpoint: str = "runs/tiny/vqvae"
    align_checkpoint: str = "runs/tiny/align"
    backbone_checkpoint: str = "runs/tiny/teacher"
    training_set: str = "all"


def load_backbone(path: str, frozen: FrozenInputs) -> tuple[DenoiserConfig, VPConfig, dict[str, torch.Tensor], Path]:
    """The teacher run's backbone config, VP schedule and U-Net weights (``net.*``, EMA when present).

    Raises:
        InputFormatError: not a teacher run, or trained against another VQ-VAE / aligner.
    """
    folder = checkpoint_folder(path) if path else None
    if folder is None or not (folder / "config.json").is_file():
        raise InputFormatError(f"sketch2anim_int.backbone_checkpoint = {path!r}: not a run folder; pass the "
                               f"folder of `s2c train teacher` (--set sketch2anim_int.backbone_checkpoint=RUN)")
    info = json.loads((folder / "config.json").read_text())
    if info.get("stage") != "teacher":
        raise InputFormatError(f"{path}: a {info.get('stage')!r} run; the backbone must be a teacher run")
    for key, value in frozen.describe().items():
        if key.endswith("fingerprint") and info.get(key) != value:
            raise InputFormatError(f"{path}: the teacher was trained against another {key[:-12]} run than "
                                   f"sketch2anim_int.{key[:-12]}_checkpoint ({info.get(key)} vs {value})")
    weights = folder / ("ema.safetensors" if (folder / "ema.safetensors").is_file() else "model.safetensors")
    state = {k: v for k, v in load_file(str(weights)).items() if k.startswith("net.")}
    return (config_from_dict(DenoiserConfig, info["model"], "model"),
            config_from_dict(VPConfig, info["diffusion"], "diffusion"), state, folder)


def build_sketch2anim(model: Sketch2AnimConfig, backbone: DenoiserConfig, vp: VPConfig,
                      frozen: FrozenInputs) -> Sketch2AnimINT:
    """The model sized for the frozen latent space (backbone weights not loaded)."""
    d = frozen.decoder.config
    return Sketch2AnimINT(model, backbone, vp, d.latent_dim, d.max_humans, d.max_objects,
                          frozen.silhouette_dim, frozen.embed_dim)


class Sketch2AnimStage:
    """The Sketch2Anim-INT training stage (see :class:`~.harness.Stage`)."""

    name = NAME

    def __init__(self, data: DataConfig, config: Sketch2AnimStageConfig) -> None:
        self.data = select_training_set(data, config.training_set, "sketch2anim_int")
        self.config, self.train = config, config.train
        self.frozen = FrozenInputs.load(config.vqvae_checkpoint, config.align_checkpoint, "sketch2anim_int")
        self.frozen.check_data(self.data)
        self.inputs_cache = FrozenInputCache(self._encode_and_lift)
        self.backbone, self.vp, self.backbone_state, self.backbone_folder = load_backbone(
            config.backbone_checkpoint, self.frozen)

    def build_model(self) -> nn.Module:
        model = build_sketch2anim(self.config.model, self.backbone, self.vp, self.frozen)
        missing = model.load_state_dict(self.backbone_state, strict=False).missing_keys
        if any(k.startswith("net.") for k in missing):
            raise ConfigError(f"{self.backbone_folder}: backbone weights do not fit its own config")
        model.freeze_backbone()
        return model

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        return storyboard_loader(self.data, self.frozen, self.train, split, rank, world)

    def _inputs(self, batch: dict, device: torch.device):
        self.frozen.to(device)
        return self.inputs_cache(batch, device)

    def _encode_and_lift(self, batch: dict, device: torch.device):
        z0 = self.frozen.decoder.encode(batch["features"], batch["entity_mask"])
        # 3D keyposes / trajectories measured on the motion: Sketch2Anim's training surrogates
        cond = build_conditions(batch, self.frozen.aligner, self.data.clip_frames, oracle=True)
        return z0, cond

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        z0, cond = self._inputs(batch, batch["features"].device)
        truth = {"positions": batch["positions"].float(), "object_anchors": batch["object_anchors"].float()}
        return _unwrap(model).loss(z0, cond, batch["entity_mask"], self.frozen.decoder.decode, truth, batch)

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        return eps_mse_own_shuffled_none(_unwrap(model), loader, self._inputs, "eps_mse_backbone")

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        if "eps_mse" not in metrics:
            return "no val figures (the val split has no storyboards)"
        return (f"val ε-MSE: own 3D conditions {metrics['eps_mse']:.4f}, shuffled {metrics['eps_mse_shuffled']:.4f}, "
                f"frozen backbone alone {metrics['eps_mse_backbone']:.4f}")

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "model": config_to_dict(self.backbone), "baseline": config_to_dict(self.config.model),
            "diffusion": config_to_dict(self.vp), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), "training_set": self.config.training_set,
            "backbone_checkpoint": str(self.backbone_folder), "oracle_conditions": False,
            **self.frozen.describe()})


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
