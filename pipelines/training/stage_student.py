"""``s2c train student``: the rectified-flow student distilled from the teacher (Supp. S2.1, S2.2, S4.2).

Phase 1 (the first ``objective.phase1_steps`` steps): L_RF + λ_dist L_distill (S6, S10; the
teacher frozen, its PF velocity at the student's own z_t and τ = T(t), S7–S9). Whole
120-frame storyboard clips, the frozen VQ-VAE, aligner and teacher named in the config by run
folder and checked by fingerprint.

Evaluation on val with fixed noise and t ∈ {0.1, 0.3, 0.5, 0.7, 0.9} (D = 0): the RF loss with
each clip's own storyboard (``rf``), with the storyboards rolled by one clip (``rf_shuffled``)
and without conditions (``rf_uncond``), and the distillation loss (``distill``).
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
from sketch2colab.models.flow import TimeMap, distill_target, interpolate, rf_loss
from sketch2colab.models.sampler import GuidanceConfig
from sketch2colab.models.student import FlowStudent
from sketch2colab.models.teacher import masked_mse
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputs, storyboard_loader
from sketch2colab.pipelines.training.harness import TrainConfig

EVAL_TIMES = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True)
class StudentObjectiveConfig:
    """Weights and schedule of the student's objective (Supp. S4.2, S4.3).

    Attributes:
        lambda_distill: λ_dist of phase 1 and S54 (0.5).
        distill_scale_by_dtau_dt: multiply the S10 target by dT/dt (the chain rule between the
            two clocks) instead of using it as printed.
        phase1_steps: steps of phase 1 (paper 200k of 500k).
    """

    lambda_distill: float = 0.5
    distill_scale_by_dtau_dt: bool = False
    phase1_steps: int = 1_000_000_000

    def __post_init__(self) -> None:
        if self.lambda_distill < 0 or self.phase1_steps < 0:
            raise ConfigError(f"student.objective: lambda_distill and phase1_steps must be >= 0, got "
                              f"{self.lambda_distill}, {self.phase1_steps}")


@dataclass(frozen=True)
class SamplingDefaults:
    """How ``s2c sample`` integrates this student unless told otherwise (Supp. S4.4).

    Attributes:
        steps: Q for CORE4D-format clips and any dataset other than InterHuman (S4.4: 30).
        steps_interhuman: Q for InterHuman-format clips (S4.4: 60).
        guidance_weight: CFG ω (1.6).
        guidance: Algorithm S1's guidance and scheduling switches.
    """

    steps: int = 30
    steps_interhuman: int = 60
    guidance_weight: float = 1.6
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)

    def __post_init__(self) -> None:
        if self.steps < 1 or self.steps_interhuman < 1:
            raise ConfigError(f"student.sampling.steps and steps_interhuman must be >= 1, got {self.steps}, "
                              f"{self.steps_interhuman}")

    def steps_for(self, dataset: str) -> int:
        """Q for clips of ``dataset`` (``MotionClip.dataset``: "core4d", "interhuman", ...)."""
        return self.steps_interhuman if dataset == "interhuman" else self.steps


@dataclass(frozen=True)
class StudentStageConfig:
    """``[student]``: the backbone, objective, sampling defaults, training, and the frozen runs it reads.

    ``ctmc_checkpoint`` and ``surrogate_checkpoint`` name the ``s2c train ctmc`` and ``s2c train
    surrogate`` runs that phase 2 trains with and the guided sampler uses (Supp. S2.6, S3); empty
    means none: no phase scheduling, and raw-energy gradients through the exact vector-Jacobian
    product. Both are recorded, resolved, in the checkpoint's ``config.json``.
    """

    model: DenoiserConfig = field(default_factory=DenoiserConfig)
    objective: StudentObjectiveConfig = field(default_factory=StudentObjectiveConfig)
    sampling: SamplingDefaults = field(default_factory=SamplingDefaults)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/student", lr=1e-4))
    vqvae_checkpoint: str = "runs/tiny/vqvae"
    align_checkpoint: str = "runs/tiny/align"
    teacher_checkpoint: str = "runs/tiny/teacher"
    ctmc_checkpoint: str = ""
    surrogate_checkpoint: str = ""


def build_student(cfg: StudentStageConfig, frozen: FrozenInputs) -> FlowStudent:
    d = frozen.decoder.config
    return FlowStudent(cfg.model, d.latent_dim, d.max_humans, d.max_objects, frozen.silhouette_dim, frozen.embed_dim)


class StudentStage:
    """The flow-student training stage (see :class:`~.harness.Stage`)."""

    name = "student"

    def __init__(self, data: DataConfig, config: StudentStageConfig) -> None:
        from sketch2colab.pipelines.generators import load_generator

        self.data, self.config, self.train = data, config, config.train
        teacher = load_generator(config.teacher_checkpoint)
        if teacher.kind != "teacher":
            raise ConfigError(f"student.teacher_checkpoint = {config.teacher_checkpoint}: a {teacher.kind} run, "
                              f"expected a teacher run")
        self.frozen = FrozenInputs.load(config.vqvae_checkpoint, config.align_checkpoint, "student")
        if teacher.frozen.describe() != self.frozen.describe():
            raise ConfigError(f"student: the teacher {config.teacher_checkpoint} was trained on other VQ-VAE / "
                              f"align runs ({teacher.frozen.describe()}); use the same ones")
        self.frozen.check_data(data)
        self.teacher, self.teacher_fingerprint = teacher.model, teacher.fingerprint
        self.time_map = TimeMap(self.teacher.schedule)
        self.step = 0

    def begin_step(self, step: int) -> None:
        self.step = step

    def build_model(self) -> nn.Module:
        return build_student(self.config, self.frozen)

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        return storyboard_loader(self.data, self.frozen, self.train, split, rank, world)

    def _inputs(self, batch: dict, device: torch.device):
        self.frozen.to(device)
        self.teacher.to(device)
        z0 = self.frozen.decoder.encode(batch["features"], batch["entity_mask"])
        return z0, build_conditions(batch, self.frozen.aligner, self.data.clip_frames)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        z0, cond = self._inputs(batch, batch["features"].device)
        o = self.config.objective
        loss, parts = _unwrap(model).phase1_loss(z0, cond, batch["entity_mask"], self.frozen.decoder.decode,
                                                 self.teacher, self.time_map, o.lambda_distill,
                                                 o.distill_scale_by_dtau_dt)
        return loss, {k: v for k, v in parts.items() if isinstance(v, float)}

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        student = _unwrap(model)
        device = next(student.parameters()).device
        o = self.config.objective
        sums = {"rf": 0.0, "rf_shuffled": 0.0, "rf_uncond": 0.0, "distill": 0.0}
        count = 0
        gen = torch.Generator().manual_seed(1234)
        for batch in loader:
            batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            z0, cond = self._inputs(batch, device)
            mask, b = batch["entity_mask"], z0.shape[0]
            rolled = cond.select(torch.roll(torch.arange(b, device=device), 1))
            for value in EVAL_TIMES:
                z1 = torch.randn(z0.shape, generator=gen).to(device)
                t = torch.full((b,), value, device=device)
                zt = interpolate(z0, z1, t) * mask[:, None, :, None]
                for key, c in (("rf", cond), ("rf_shuffled", rolled), ("rf_uncond", None)):
                    sums[key] += float(rf_loss(student.velocity(zt, t, c, mask), z0, z1, mask)) * b
                pf = self.teacher.pf_velocity(zt, self.time_map(t), cond, mask)
                target = distill_target(pf, t, self.time_map, o.distill_scale_by_dtau_dt)
                sums["distill"] += float(masked_mse(student.velocity(zt, t, cond, mask), target, mask)) * b
            count += b * len(EVAL_TIMES)
        return {k: v / count for k, v in sums.items()} if count else {}

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        if "rf" not in metrics:
            return "no val figures (the val split has no storyboards)"
        return (f"val RF loss: own storyboards {metrics['rf']:.4f}, shuffled {metrics['rf_shuffled']:.4f}, "
                f"no conditions {metrics['rf_uncond']:.4f}; distillation loss {metrics['distill']:.4f}")

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        c = self.config
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "model": config_to_dict(c.model), "objective": config_to_dict(c.objective),
            "sampling": config_to_dict(c.sampling), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), **self.frozen.describe(),
            "teacher_checkpoint": str(Path(c.teacher_checkpoint).resolve()),
            "teacher_fingerprint": self.teacher_fingerprint,
            **{key: str(Path(value).resolve()) if value else "" for key, value in
               (("ctmc_checkpoint", c.ctmc_checkpoint), ("surrogate_checkpoint", c.surrogate_checkpoint))}})


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
