"""``s2c train teacher``: the storyboard-conditioned VP diffusion teacher (Supp. S2.2, S4.2).

Reads motion + storyboard shards (whole clips of ``data.clip_frames`` = N = 120 frames), the
frozen VQ-VAE (z_0 = standardised encoding of each clip) and the frozen alignment encoders
(the lift-then-fuse conditions of S2.4), both named in the config by run folder; trains
ε-prediction with CFG dropout (:class:`~sketch2colab.models.teacher.DiffusionTeacher`).

Evaluation on val, with fixed noise and τ ∈ {0.1, 0.3, 0.5, 0.7, 0.9} (D = 0): the ε-MSE with
each clip's own storyboard (``eps_mse``), with the storyboards rolled by one clip across the
batch (``eps_mse_shuffled``) and without conditions (``eps_mse_uncond``): a teacher that uses
its conditions has ``eps_mse`` below both.

Checkpoints hold only the teacher's weights; ``config.json`` names the VQ-VAE and align runs
with their fingerprints, which ``s2c sample`` checks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.denoiser import DenoiserConfig, build_conditions
from sketch2colab.models.evaluator_text import TextEmbeddingCache
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.models.features import HUMAN_CONTACT
from sketch2colab.models.teacher import DiffusionTeacher, masked_mse
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputCache, FrozenInputs, storyboard_loader
from sketch2colab.pipelines.training.harness import TrainConfig

EVAL_TAUS = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True)
class TeacherStageConfig:
    """``[teacher]``: ``[teacher.model]`` (the backbone), ``[teacher.diffusion]``, ``[teacher.train]``,
    and the frozen VQ-VAE and alignment runs it reads."""

    model: DenoiserConfig = field(default_factory=DenoiserConfig)
    diffusion: VPConfig = field(default_factory=VPConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/teacher", lr=2e-4))
    vqvae_checkpoint: str = "runs/tiny/vqvae"
    align_checkpoint: str = "runs/tiny/align"
    oracle_conditions: bool = False
    foot_contact_weight: float = 0.0
    foot_min_alpha_bar: float = 0.5

    def __post_init__(self) -> None:
        if self.foot_contact_weight < 0 or not 0.0 <= self.foot_min_alpha_bar <= 1.0:
            raise ConfigError(f"teacher.foot_contact_weight must be >= 0 and foot_min_alpha_bar in [0, 1], got "
                              f"{self.foot_contact_weight}, {self.foot_min_alpha_bar}")


def build_teacher(cfg: TeacherStageConfig, frozen: FrozenInputs) -> DiffusionTeacher:
    """The teacher sized for the frozen latent space and aligner."""
    d = frozen.decoder.config
    return DiffusionTeacher(cfg.model, cfg.diffusion, d.latent_dim, d.max_humans, d.max_objects,
                            frozen.silhouette_dim, frozen.embed_dim)


class TeacherStage:
    """The diffusion-teacher training stage (see :class:`~.harness.Stage`)."""

    name = "teacher"

    def __init__(self, data: DataConfig, config: TeacherStageConfig) -> None:
        self.data, self.config, self.train = data, config, config.train
        self.frozen = FrozenInputs.load(config.vqvae_checkpoint, config.align_checkpoint, "teacher")
        self.frozen.check_data(data)
        self.text_cache = TextEmbeddingCache() if config.model.text_route else None
        self.inputs_cache = FrozenInputCache(self._encode_and_lift)

    def build_model(self) -> nn.Module:
        return build_teacher(self.config, self.frozen)

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        return storyboard_loader(self.data, self.frozen, self.train, split, rank, world)

    def _inputs(self, batch: dict, device: torch.device):
        self.frozen.to(device)
        return self.inputs_cache(batch, device)

    def _encode_and_lift(self, batch: dict, device: torch.device):
        z0 = self.frozen.decoder.encode(batch["features"], batch["entity_mask"])
        cond = build_conditions(batch, self.frozen.aligner, self.data.clip_frames, self.config.oracle_conditions,
                                self.text_cache)
        return z0, cond

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        z0, cond = self._inputs(batch, batch["features"].device)
        weight = self.config.foot_contact_weight
        contacts = None
        if weight > 0:  # the contact channels stay 0 / 1 under the feature normalisation
            h = self.frozen.decoder.config.max_humans
            contacts = batch["features"][:, :h, :, HUMAN_CONTACT].float()
        return _unwrap(model).loss(z0, cond, batch["entity_mask"], self.frozen.decoder.decode_positions,
                                   foot_contacts=contacts, foot_weight=weight,
                                   foot_min_alpha_bar=self.config.foot_min_alpha_bar)

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        return eps_mse_own_shuffled_none(_unwrap(model), loader, self._inputs)

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        if "eps_mse" not in metrics:
            return "no val figures (the val split has no storyboards)"
        return (f"val ε-MSE: own storyboards {metrics['eps_mse']:.4f}, shuffled storyboards "
                f"{metrics['eps_mse_shuffled']:.4f}, no conditions {metrics['eps_mse_uncond']:.4f}")

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "model": config_to_dict(self.config.model),
            "diffusion": config_to_dict(self.config.diffusion), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), "oracle_conditions": self.config.oracle_conditions,
            "foot_contact_weight": self.config.foot_contact_weight,
            "foot_min_alpha_bar": self.config.foot_min_alpha_bar, **self.frozen.describe()})


def eps_mse_own_shuffled_none(net: nn.Module, loader: DataLoader, inputs, none_key: str = "eps_mse_uncond"
                              ) -> dict[str, float]:
    """Val ε-MSE of an ε-predicting ``net`` (``net.schedule``, ``net.eps``) at :data:`EVAL_TAUS`
    with fixed noise: with each clip's own conditions (``eps_mse``), the batch's conditions
    rolled by one clip (``eps_mse_shuffled``) and none (``none_key``). ``inputs(batch, device)``
    gives (z0, conditions). Shared by the teacher and the Sketch2Anim-INT baseline."""
    device = next(net.parameters()).device
    sums = {"eps_mse": 0.0, "eps_mse_shuffled": 0.0, none_key: 0.0}
    count, gen = 0, torch.Generator().manual_seed(1234)
    for batch in loader:
        batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        z0, cond = inputs(batch, device)
        mask, b = batch["entity_mask"], z0.shape[0]
        rolled = cond.select(torch.roll(torch.arange(b, device=device), 1))
        for tau_value in EVAL_TAUS:
            noise = torch.randn(z0.shape, generator=gen).to(device)
            tau = torch.full((b,), tau_value, device=device)
            z = net.schedule.add_noise(z0, noise, tau).float() * mask[:, None, :, None]
            for key, c in (("eps_mse", cond), ("eps_mse_shuffled", rolled), (none_key, None)):
                sums[key] += float(masked_mse(net.eps(z, tau, c, mask), noise, mask)) * b
        count += b * len(EVAL_TAUS)
    return {k: v / count for k, v in sums.items()} if count else {}


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
