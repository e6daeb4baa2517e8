"""``s2c train ctmc``: CTMC pretraining on encoded ground-truth latents (Supp. S2.6, S4.2).

Per batch of whole storyboard clips: z_0 = the frozen VQ-VAE's encoding, z_1 ~ N(0, I), the
CTMC grid t'_j = j s / Q (``models/ctmc.py``), states z_t = (1 − t) z_0 + t z_1 on the straight
path (S4), h_t from their no-grad decode and the storyboard's contact windows, π integrated
from Uniform(S) at t = 1 by S43, and L_CTMC (S46) against the pseudo-labels π̃ of the
ground-truth motion (``models/phases.py``). The per-dimension feature statistics are measured
on ``stats_batches`` training batches before the first step (on CPU, noise from the run's seed)
and stored in the checkpoint with the rate network.

Val figures, with fixed noise (``describe`` prints them):
    final_acc            argmax of π at t = 0 vs argmax of π̃, per latent step
    level_acc            engagement level (approach 0, contact 1, hold 2; S = 2: engaged vs not)
                         of π at t = 0 vs that of π̃, per frame
    window_level_acc     baseline on the same frames: the storyboard's contact windows alone
                         (hold inside any hand's window, approach elsewhere) vs π̃'s level
    contact_ece/_brier   calibration of the contact probability (``phases.contact_probability``)
                         per frame against the pseudo-labels' contact (engaged mass > 0.5)
    truth_*              with ``phase_labels_root`` (the built-in generator's raw folder): level
                         accuracy of π, of π̃ and of the window baseline against
                         ``phase_labels.json``, and calibration against its contact
    dwell_<state>        mean expected dwell 1 / r_i in ODE time along the rollout (capped at 1)
    segment_frames_<s>   mean length, in frames, of the runs of the final argmax state along the clip
    loss                 L_CTMC

The rollout runs in float32 (autocast off): the simplex projection and the spectra want it,
and the network is a small MLP. Checkpoints hold only the CTMC (rate network + feature
statistics); ``config.json`` names the VQ-VAE and align runs with their fingerprints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.ctmc import CTMC, CTMCConfig, PathRollout, ctmc_loss, exit_rates, path_features, path_rollout
from sketch2colab.models.ctmc_features import feature_names, moments, statistics_from_moments
from sketch2colab.models.metrics import brier_score, expected_calibration_error
from sketch2colab.models.phases import (STATE_NAMES, PhaseLabelConfig, contact_probability, frames_from_latent,
                                        level_occupancy, pool_to_latent)
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.ctmc_data import PhaseClipDataset, phase_dataset, phase_loader
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputs
from sketch2colab.pipelines.training.harness import TrainConfig

EVAL_SEED = 1234


@dataclass(frozen=True)
class CTMCStageConfig:
    """``[ctmc]``: ``[ctmc.model]`` (the CTMC and S46), ``[ctmc.labels]`` (pseudo-labels),
    ``[ctmc.train]``, the frozen runs it reads, and where the generator's phase files are.

    Attributes:
        phase_labels_root: the raw folder of the built-in generator the motion folder was
            ingested from (``s2c synth --out RAW`` then RAW/core4d or RAW/interhuman); "" for
            real data (no truth figures).
        stats_batches: training batches the feature statistics are measured on.
    """

    model: CTMCConfig = field(default_factory=CTMCConfig)
    labels: PhaseLabelConfig = field(default_factory=PhaseLabelConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/ctmc", lr=5e-4))
    vqvae_checkpoint: str = "runs/tiny/vqvae"
    align_checkpoint: str = "runs/tiny/align"
    phase_labels_root: str = ""
    stats_batches: int = 8

    def __post_init__(self) -> None:
        if self.stats_batches < 1:
            raise ConfigError(f"ctmc.stats_batches must be >= 1, got {self.stats_batches!r}")


def _unwrap(model: nn.Module) -> CTMC:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


class CTMCStage:
    """The CTMC pretraining stage (see :class:`~.harness.Stage`)."""

    name = "ctmc"

    def __init__(self, data: DataConfig, config: CTMCStageConfig) -> None:
        if config.model.num_states == 1:
            raise ConfigError("ctmc.model.num_states = 1 is the no-CTMC setting: there is nothing to train "
                              "(sample without a CTMC run for that ablation)")
        if config.phase_labels_root and not Path(config.phase_labels_root).is_dir():
            raise ConfigError(f"ctmc.phase_labels_root = {config.phase_labels_root}: no such folder "
                              f"(the raw folder `s2c synth` wrote, e.g. RAW/core4d; \"\" for real data)")
        self.data, self.config, self.train = data, config, config.train
        self.frozen = FrozenInputs.load(config.vqvae_checkpoint, config.align_checkpoint, "ctmc")
        self.frozen.check_data(data)
        self._datasets: dict[str, PhaseClipDataset] = {}

    def _dataset(self, split: str) -> PhaseClipDataset:
        if split not in self._datasets:
            c = self.frozen.decoder.config
            self._datasets[split] = phase_dataset(self.data, self.frozen.decoder.stats, c.max_humans, c.max_objects,
                                                  split, self.config.model.num_states, self.config.labels,
                                                  self.config.phase_labels_root)
        return self._datasets[split]

    def build_model(self) -> nn.Module:
        c = self.frozen.decoder.config
        model = CTMC(self.config.model, c.latent_dim, c.max_humans)
        self._fit_feature_statistics(model)
        return model

    @torch.no_grad()
    def _fit_feature_statistics(self, model: CTMC) -> None:
        """Per-dimension mean/std of h over ``stats_batches`` training batches and the whole grid."""
        loader = phase_loader(self._dataset("train"), self.train, shuffle=False)
        gen = torch.Generator().manual_seed(self.train.seed)
        total = None
        for i, batch in enumerate(loader):
            if i == self.config.stats_batches:
                break
            z0, mask = self._encode(batch)
            z1 = torch.randn(z0.shape, generator=gen) * mask[:, None, :, None]
            h = path_features(model, self.frozen.decoder.decode, z0, z1, mask, batch["contact_window"])
            total = moments(h) if total is None else total + moments(h)
        if total is None:
            raise ConfigError(f"stage ctmc: the training split of {self.data.motion_dir} has no storyboard clips")
        model.set_feature_statistics(*statistics_from_moments(total))

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        return phase_loader(self._dataset(split), self.train, shuffle=split == "train", rank=rank, world=world)

    def _encode(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        mask = batch["entity_mask"]
        self.frozen.to(mask.device)
        return self.frozen.decoder.encode(batch["features"], mask).float(), mask

    def _rollout(self, model: nn.Module, batch: dict,
                 generator: torch.Generator | None = None) -> tuple[PathRollout, torch.Tensor]:
        """The rollout for ``batch`` and its latent-step targets π̃ (B, T_lat, S)."""
        z0, mask = self._encode(batch)
        noise = torch.randn(z0.shape, generator=generator).to(z0.device) if generator is not None \
            else torch.randn_like(z0)
        z1 = noise * mask[:, None, :, None]
        rollout = path_rollout(model, self.frozen.decoder.decode, z0, z1, mask, batch["contact_window"])
        return rollout, pool_to_latent(batch["phase_targets"].float(), z0.shape[1])

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        with torch.autocast(batch["features"].device.type, enabled=False):
            rollout, targets = self._rollout(model, batch)
            loss, parts = ctmc_loss(rollout.occupancy, rollout.rates, targets, _unwrap(model).cfg)
        parts["final_acc"] = float((rollout.occupancy[0].argmax(-1) == targets.argmax(-1)).float().mean())
        return loss, parts

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        ctmc = _unwrap(model)
        gen = torch.Generator().manual_seed(EVAL_SEED)
        parts: dict[str, list] = {k: [] for k in ("acc", "prob", "pseudo", "truth", "pred_level", "pseudo_level",
                                                  "window_level", "dwell", "final", "loss")}
        engaged = 1 if ctmc.num_states == 2 else 2
        device = next(iter(ctmc.buffers())).device
        for batch in loader:
            batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            with torch.autocast(device.type, enabled=False):
                rollout, targets = self._rollout(model, batch, generator=gen)
                loss, _ = ctmc_loss(rollout.occupancy, rollout.rates, targets, ctmc.cfg)
            final = rollout.occupancy[0]                                     # (B, T_lat, S)
            per_frame = frames_from_latent(final, batch["phase_targets"].shape[1])
            pseudo = batch["phase_targets"].float()                          # (B, N, S)
            parts["loss"].append(float(loss) * final.shape[0])
            parts["acc"].append((final.argmax(-1) == targets.argmax(-1)).flatten().cpu())
            parts["prob"].append(contact_probability(per_frame).clamp(0, 1).flatten().cpu())
            parts["pseudo"].append((contact_probability(pseudo) > 0.5).flatten().cpu())
            parts["truth"].append(batch["phase_truth"].long().flatten().cpu())
            parts["pred_level"].append(level_occupancy(per_frame).argmax(-1).flatten().cpu())
            parts["pseudo_level"].append(level_occupancy(pseudo).argmax(-1).flatten().cpu())
            parts["window_level"].append((batch["contact_window"].any(1).any(1).long() * engaged).flatten().cpu())
            parts["dwell"].append((1.0 / exit_rates(rollout.rates).clamp_min(1.0)).mean((0, 1, 2)).cpu()
                                  * final.shape[0])
            parts["final"].append(final.argmax(-1).cpu())
        if not parts["acc"]:
            return {}
        return _val_figures(parts, ctmc.num_states, self.data.clip_frames // parts["final"][0].shape[1])

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        if "final_acc" not in metrics:
            return "no val figures (the val split has no storyboards)"
        text = (f"val: final-π accuracy vs pseudo-labels {metrics['final_acc']:.3f} (levels {metrics['level_acc']:.3f}; "
                f"storyboard windows alone {metrics['window_level_acc']:.3f}), contact ECE "
                f"{100 * metrics['contact_ece']:.1f} % / Brier {metrics['contact_brier']:.4f}")
        if "truth_level_acc" in metrics:
            text += (f"; level accuracy vs the generator's phase labels: π {metrics['truth_level_acc']:.3f}, "
                     f"pseudo-labels {metrics['pseudo_truth_level_acc']:.3f}, storyboard windows alone "
                     f"{metrics['window_truth_level_acc']:.3f}, contact ECE {100 * metrics['truth_contact_ece']:.1f} %")
        dwell = ", ".join(f"{k[6:]} {v:.3f}" for k, v in metrics.items() if k.startswith("dwell_"))
        return text + f"; mean dwell (ODE time): {dwell}"

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        ctmc = _unwrap(model)
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "model": config_to_dict(self.config.model),
            "labels": config_to_dict(self.config.labels), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), "latent_dim": ctmc.latent_dim, "max_humans": ctmc.max_humans,
            "states": list(STATE_NAMES[ctmc.num_states]),
            "feature_names": feature_names(ctmc.latent_dim, ctmc.max_humans),
            "phase_labels_root": self.config.phase_labels_root, **self.frozen.describe()})


def _segment_lengths(states: torch.Tensor, num_states: int) -> list[list[int]]:
    """Run lengths (latent steps) of each state in rows of argmax states (B, T_lat)."""
    runs: list[list[int]] = [[] for _ in range(num_states)]
    for row in states.tolist():
        start = 0
        for i in range(1, len(row) + 1):
            if i == len(row) or row[i] != row[start]:
                runs[row[start]].append(i - start)
                start = i
    return runs


def _val_figures(parts: dict[str, list], num_states: int, frames_per_step: int) -> dict[str, float]:
    """The module docstring's val figures from the per-batch pieces ``evaluate`` collected."""
    cat = {k: torch.cat(v) for k, v in parts.items() if k not in ("dwell", "loss")}
    clips = sum(len(f) for f in parts["final"])
    out = {"loss": sum(parts["loss"]) / clips, "final_acc": float(cat["acc"].float().mean()),
           "level_acc": float((cat["pred_level"] == cat["pseudo_level"]).float().mean()),
           "window_level_acc": float((cat["window_level"] == cat["pseudo_level"]).float().mean()),
           "contact_ece": expected_calibration_error(cat["prob"], cat["pseudo"]),
           "contact_brier": brier_score(cat["prob"], cat["pseudo"])}
    known = cat["truth"] >= 0
    if bool(known.any()):
        truth = cat["truth"][known].clamp(max=1 if num_states == 2 else 2)
        out["truth_level_acc"] = float((cat["pred_level"][known] == truth).float().mean())
        out["pseudo_truth_level_acc"] = float((cat["pseudo_level"][known] == truth).float().mean())
        out["window_truth_level_acc"] = float((cat["window_level"][known] == truth).float().mean())
        out["truth_contact_ece"] = expected_calibration_error(cat["prob"][known], truth >= 1)
        out["truth_contact_brier"] = brier_score(cat["prob"][known], truth >= 1)
    names = STATE_NAMES[num_states]
    dwell = torch.stack(parts["dwell"]).sum(0) / clips
    for name, value, runs in zip(names, dwell.tolist(), _segment_lengths(cat["final"], num_states)):
        out[f"dwell_{name}"] = value
        if runs:
            out[f"segment_frames_{name}"] = float(np.mean(runs)) * frames_per_step
    return out
