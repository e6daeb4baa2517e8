"""``s2c train student``: the rectified-flow student distilled from the teacher (Supp. S2.1, S2.2, S4.2, S4.3).

Phase 1 (the first ``objective.phase1_steps`` steps): L_RF + λ_dist L_distill (S6, S10; the
teacher frozen, its PF velocity at the student's own z_t and τ = T(t), S7–S9). Phase 2 (the
rest): the full objective of S49 / S55 (``student_phase2.py``: L_Lyap, L_CTMC joint, L_lat,
L_consist, the supervised energy surrogates L_Er, and V_ψ's energy matching). Whole 120-frame
storyboard clips, the frozen VQ-VAE, aligner and teacher named in the config by run folder and
checked by fingerprint; ``ctmc_checkpoint`` (pretrained CTMC: π mixes the S44 sub-fields in
both phases, η is trained jointly in phase 2) and ``surrogate_checkpoint`` (B_ρ for the raw
energies' ∇_z in L_Lyap; empty: the exact vector–Jacobian product) are optional.

Checkpoints: ``model.safetensors`` / ``ema.safetensors`` hold the student alone (what
``s2c sample`` loads); V_ψ, the jointly trained CTMC and the gate weights are the model's
``training_only`` part (``harness.TRAINING_ONLY``). With a CTMC, the checkpoint also holds
``ctmc/`` (the jointly trained CTMC's EMA weights with the pretraining run's ``config.json``,
loadable by ``FrozenCTMC.load``), named by ``config.json``'s ``ctmc_trained``; ``config.json``
also records the gate weights w_cnt, w_hold (``contact_gate``).

Evaluation on val with fixed noise and t ∈ {0.1, 0.3, 0.5, 0.7, 0.9} (D = 0): the RF loss with
each clip's own storyboard (``rf``), with the storyboards rolled by one clip (``rf_shuffled``)
and without conditions (``rf_uncond``), and the distillation loss (``distill``).
"""

from __future__ import annotations

import dataclasses

from dataclasses import dataclass, field
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.ctmc_api import FrozenCTMC, load_ctmc
from sketch2colab.models.denoiser import DenoiserConfig, build_conditions
from sketch2colab.models.evaluator_text import TextEmbeddingCache
from sketch2colab.models.flow import TimeMap, clean_estimate, distill_target, interpolate, rf_loss
from sketch2colab.models.phases import PhaseLabelConfig
from sketch2colab.models.potential import PotentialConfig
from sketch2colab.models.sampler import GuidanceConfig
from sketch2colab.models.student import FlowStudent, draw_path
from sketch2colab.models.student_objective import EnergySurrogateWeights
from sketch2colab.models.teacher import masked_mse
from sketch2colab.pipelines.config import config_from_dict, config_to_dict
from sketch2colab.pipelines.training.ctmc_data import phase_dataset, phase_loader
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputCache, FrozenInputs, storyboard_loader
from sketch2colab.pipelines.training.harness import TRAINING_ONLY, TrainConfig
from sketch2colab.pipelines.training.student_phase2 import (PathDraw, Phase2Parts, TargetBuilder, consistency_term,
                                                            ctmc_term, draw_ctmc, lyapunov_term, supervised_terms)

EVAL_TIMES = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True)
class StudentObjectiveConfig:
    """Weights and schedule of the student's objective (Supp. S4.2, S4.3; S54 defaults).

    Attributes:
        lambda_distill: λ_dist of phase 1 and S54 (0.5).
        distill_scale_by_dtau_dt: multiply the S10 target by dT/dt (the chain rule between the
            two clocks) instead of using it as printed.
        phase1_steps: steps of phase 1 (paper 200k of 500k); phase 2 runs from there to train.steps.
        lambda_lyap: λ_Lyap (S54: 0.5).
        lyapunov_margin: κ of S40 ("small"; ours 0.01).
        lambda_ctmc: λ_CTMC (S54: 0.1), used only with a CTMC run.
        ctmc_stop_grad_steps: phase-2 steps with π stop-gradiented in the student's losses (S45: 10k).
        lambda_lat: λ_lat (S54: 0.1), the weight of L_lat in S55 and of E_lat in 𝒱 (S39, same symbol).
        lambda_consist: λ_cons (S53, S54: 0.1).
        consist_window, consist_overlap: L, L_ov of S53 in frames (paper 64 / 32).
        lambda_potential: λ_V of V_ψ's energy matching (ours: the paper gives none).
        contact_gate_init: w_cnt = w_hold at initialisation (S45; ours).
        energy_surrogates: λ_r of L_Er (ours, see :class:`EnergySurrogateWeights`).
        potential: V_ψ's size and its energy-matching settings.
    """

    lambda_distill: float = 0.5
    distill_scale_by_dtau_dt: bool = False
    phase1_steps: int = 1_000_000_000
    lambda_lyap: float = 0.5
    lyapunov_margin: float = 0.01
    lambda_ctmc: float = 0.1
    ctmc_stop_grad_steps: int = 10_000
    lambda_lat: float = 0.1
    lambda_consist: float = 0.1
    consist_window: int = 64
    consist_overlap: int = 32
    lambda_potential: float = 0.1
    contact_gate_init: float = 1.0
    energy_surrogates: EnergySurrogateWeights = field(default_factory=EnergySurrogateWeights)
    potential: PotentialConfig = field(default_factory=PotentialConfig)

    def __post_init__(self) -> None:
        names = ("lambda_distill", "phase1_steps", "lambda_lyap", "lambda_ctmc", "ctmc_stop_grad_steps",
                 "lambda_lat", "lambda_consist", "lambda_potential")
        bad = {n: getattr(self, n) for n in names if not getattr(self, n) >= 0}
        if bad:
            raise ConfigError(f"student.objective: these must be >= 0, got {bad}")
        if not self.lyapunov_margin > 0 or not self.contact_gate_init > 0:
            raise ConfigError(f"student.objective.lyapunov_margin and contact_gate_init must be > 0, got "
                              f"{self.lyapunov_margin}, {self.contact_gate_init}")
        if not 0 <= self.consist_overlap < self.consist_window:
            raise ConfigError(f"student.objective: need 0 <= consist_overlap < consist_window, got "
                              f"{self.consist_overlap}, {self.consist_window}")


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
        # one set of conditions feeds both: texts are embedded when either has the text route
        uses_text = config.model.text_route or teacher.model_config.text_route
        self.text_cache = TextEmbeddingCache() if uses_text else None
        self.inputs_cache = FrozenInputCache(self._encode_and_lift)
        self.time_map = TimeMap(self.teacher.schedule)
        self.ctmc_info = self._check_ctmc()
        self.surrogate = self._load_surrogate()
        self.targets = TargetBuilder(self.frozen, _object_tables(data))
        self.step = 0

    def _check_ctmc(self) -> dict | None:
        """The CTMC run's config.json (None without one), checked against the VQ-VAE and num_phases.

        ``student.model.num_phases = 1`` (the configs' value, one velocity field) with a CTMC run
        becomes the run's S: the phase-mixed velocity of S44 has one sub-field per CTMC state, so
        naming a CTMC run is enough (the "S = 2" rows of Table S7 retrain only the CTMC's S). The
        resolved value is what the checkpoint's config.json records. Any other mismatch is an error.
        """
        c = self.config
        if not c.ctmc_checkpoint:
            return None
        ctmc, info = load_ctmc(c.ctmc_checkpoint)
        FrozenCTMC(ctmc, info).check_decoder(self.frozen.decoder.fingerprint)
        if c.model.num_phases == 1 and ctmc.num_states > 1:
            print(f"student.model.num_phases: {ctmc.num_states} sub-fields, the S of the CTMC run {c.ctmc_checkpoint}",
                  flush=True)
            self.config = c = dataclasses.replace(c, model=dataclasses.replace(c.model, num_phases=ctmc.num_states))
        if ctmc.num_states != c.model.num_phases:
            raise ConfigError(f"student.model.num_phases = {c.model.num_phases}, but the CTMC run "
                              f"{c.ctmc_checkpoint} has S = {ctmc.num_states} states; set "
                              f"--set student.model.num_phases={ctmc.num_states}")
        return info

    def _load_surrogate(self):
        if not self.config.surrogate_checkpoint:
            return None
        from sketch2colab.pipelines.training.stage_surrogate import FrozenSurrogate

        return FrozenSurrogate.load(self.config.surrogate_checkpoint, decoder=self.frozen.decoder)

    def begin_step(self, step: int) -> None:
        self.step = step

    def build_model(self) -> nn.Module:
        student = build_student(self.config, self.frozen)
        ctmc = load_ctmc(self.config.ctmc_checkpoint)[0] if self.ctmc_info is not None else None
        o = self.config.objective
        setattr(student, TRAINING_ONLY, Phase2Parts(self.frozen.decoder.config.latent_dim, o.potential, ctmc,
                                                    o.contact_gate_init))
        return student

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        if self.ctmc_info is None:
            loader = storyboard_loader(self.data, self.frozen, self.train, split, rank, world)
        else:
            c = self.frozen.decoder.config
            labels = config_from_dict(PhaseLabelConfig, self.ctmc_info["labels"], "ctmc labels")
            dataset = phase_dataset(self.data, self.frozen.decoder.stats, c.max_humans, c.max_objects, split,
                                    int(self.ctmc_info["model"]["num_states"]), labels)
            loader = phase_loader(dataset, self.train, shuffle=split == "train", rank=rank, world=world)
        self.targets.add(loader.dataset.clips, loader.dataset.storyboards)
        return loader

    def _inputs(self, batch: dict, device: torch.device):
        self.frozen.to(device)
        self.teacher.to(device)
        if self.surrogate is not None:
            self.surrogate.to(device)
        return self.inputs_cache(batch, device)

    def _encode_and_lift(self, batch: dict, device: torch.device):
        z0 = self.frozen.decoder.encode(batch["features"], batch["entity_mask"])
        return z0, build_conditions(batch, self.frozen.aligner, self.data.clip_frames, text_cache=self.text_cache)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        student = _unwrap(model)
        parts_module: Phase2Parts = getattr(student, TRAINING_ONLY)
        z0, cond = self._inputs(batch, batch["features"].device)
        o, mask = self.config.objective, batch["entity_mask"]
        phase2_step = self.step - o.phase1_steps  # < 0 in phase 1
        window = batch.get("contact_window")
        draw = draw_ctmc(parts_module.ctmc, self.frozen.decoder.decode, z0, draw_path(z0), mask, window,
                         train_eta=phase2_step >= 0, pi_gradient=phase2_step >= o.ctmc_stop_grad_steps)
        loss, parts = student.phase1_loss(z0, cond, mask, self.frozen.decoder.decode_positions, self.teacher,
                                          self.time_map, o.lambda_distill, o.distill_scale_by_dtau_dt, draw.pi,
                                          path=(draw.t, draw.z1))
        logged = {k: v for k, v in parts.items() if isinstance(v, float)}
        if phase2_step < 0:
            return loss, logged
        extra, more = self._phase2(student, parts_module, batch, z0, parts, draw, phase2_step)
        return loss + extra, {**logged, **more, "phase": 2.0}

    def _phase2(self, student: FlowStudent, parts_module: Phase2Parts, batch: dict, z0: torch.Tensor,
                p1: dict, draw: PathDraw, phase2_step: int) -> tuple[torch.Tensor, dict[str, float]]:
        """S55 minus its phase-1 terms (``student_phase2.py``), each weighted and logged."""
        o, mask = self.config.objective, batch["entity_mask"]
        ctx = self.targets.context(batch)
        zt, t, v = p1["z_t"], p1["t"], p1["v"]
        keep = mask[:, None, :, None].to(v.dtype)
        l_lat, l_er, logged = supervised_terms(self.frozen, ctx, clean_estimate(zt, t, v) * keep, mask,
                                               o.energy_surrogates)
        l_lyap, gate = lyapunov_term(parts_module, self.frozen, ctx, zt, t, v, mask, draw.pi, self.surrogate,
                                     o.lambda_lat, o.lyapunov_margin, phase2_step, o.ctmc_stop_grad_steps)
        l_cons = (consistency_term(student, self.frozen, batch, draw, o.consist_window, o.consist_overlap)
                  if o.lambda_consist > 0 else zt.new_zeros(()))
        l_pot, pot_parts = parts_module.potential.loss(z0.detach(), draw.z1, t, mask)
        total = (o.lambda_lyap * l_lyap + o.lambda_lat * l_lat + o.lambda_consist * l_cons + l_er
                 + o.lambda_potential * l_pot)
        logged.update(pot_parts)
        if parts_module.ctmc is not None:
            l_ctmc, ctmc_parts = ctmc_term(parts_module.ctmc, draw, batch)
            total = total + o.lambda_ctmc * l_ctmc
            logged.update(ctmc_parts, ctmc=float(l_ctmc.detach()), contact_gate=float(gate.detach().mean()),
                          **parts_module.gate_weights())
        logged.update(lyap=float(l_lyap.detach()), lat=float(l_lat.detach()), consist=float(l_cons.detach()),
                      er=float(l_er.detach()), potential=float(l_pot.detach()))
        return total, logged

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
        parts_module: Phase2Parts = getattr(_unwrap(model), TRAINING_ONLY)
        trained = {}
        if parts_module.ctmc is not None:  # the jointly trained CTMC, as FrozenCTMC.load reads it
            (folder / "ctmc").mkdir(exist_ok=True)
            save_file({k: v.detach().contiguous().cpu() for k, v in parts_module.ctmc.state_dict().items()},
                      str(folder / "ctmc" / "ema.safetensors"))
            atomic_write_json(folder / "ctmc" / "config.json", self.ctmc_info)
            trained = {"ctmc_trained": "ctmc", "contact_gate": parts_module.gate_weights()}
        atomic_write_json(folder / "config.json", {**trained,
            "stage": self.name, "model": config_to_dict(c.model), "objective": config_to_dict(c.objective),
            "sampling": config_to_dict(c.sampling), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), **self.frozen.describe(),
            "teacher_checkpoint": str(Path(c.teacher_checkpoint).resolve()),
            "teacher_fingerprint": self.teacher_fingerprint,
            **{key: str(Path(value).resolve()) if value else "" for key, value in
               (("ctmc_checkpoint", c.ctmc_checkpoint), ("surrogate_checkpoint", c.surrogate_checkpoint))}})


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def _object_tables(data: DataConfig) -> dict:
    """The object tables of every motion folder, by object name ({} where a folder has none)."""
    from sketch2colab.datasets.motion_shards import load_motion_objects
    from sketch2colab.datasets.shard_folder import OBJECTS_PATH

    tables: dict = {}
    for motion_dir, _ in data.folders:
        if (Path(motion_dir) / OBJECTS_PATH).is_file():
            tables.update(load_motion_objects(motion_dir))
    return tables
