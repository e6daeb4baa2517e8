"""Trained generators as ``s2c sample`` uses them: load a run folder, sample motion for storyboards.

:func:`load_generator` reads a run written by ``s2c train teacher`` or ``s2c train student``,
loads its EMA weights and the frozen runs its ``config.json`` names — refusing them if their
fingerprints changed since training — and returns a generator with one method, ``sample``,
from a :class:`SampleRequest` (a collated storyboard batch and its storyboards) to decoded
motion in world units.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from safetensors.torch import load_file

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.align import condition_masks, latent_energy
from sketch2colab.models.denoiser import DenoiserConfig, build_conditions
from sketch2colab.models.evaluator_text import TextEmbeddingCache
from sketch2colab.models.denoiser.distances import distances_from_decode, distances_from_estimate
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.models.flow import clean_estimate
from sketch2colab.models.sampler import GuidedHeunSampler, SamplerParts, micro_langevin
from sketch2colab.models.teacher import per_clip_normal
from sketch2colab.pipelines.config import config_from_dict, config_to_dict
from sketch2colab.pipelines.student_guidance import GuidanceRuns, guided_parts, storyboard_targets
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputs, fingerprint
from sketch2colab.pipelines.training.harness import latest_checkpoint
from sketch2colab.storyboard.types import Storyboard

GROUND_TRUTH_KEYS = ("features", "positions", "object_poses", "object_anchors", "kf_3d", "tr_3d", "obj_3d")


@dataclass
class SampleRequest:
    """One batch to sample: the collated storyboard batch (ground truth stripped by the generator),
    the storyboards themselves, the object table, one seeded generator per clip, the solver, and
    each clip's object names in slot order (``MotionClip.object_names``; the guidance energies')."""

    batch: dict
    storyboards: Sequence[Storyboard]
    objects: Mapping
    generators: Sequence[torch.Generator]
    sampler: str
    steps: int
    guidance_weight: float
    object_names: Sequence[Sequence[str]] = ()


def _checkpoint_folder(path: Path) -> Path:
    found = latest_checkpoint(path)
    folder = found if found is not None else path
    if not (folder / "config.json").is_file():
        raise InputFormatError(f"{path}: not a training run or checkpoint folder (no config.json); "
                               f"pass the --checkpoint folder `s2c train` wrote")
    return folder


def storyboard_only(batch: dict, oracle: bool = False) -> dict:
    """The batch without anything measured on the ground-truth motion (what sampling may see).

    ``oracle=True`` keeps the stored 3D targets (kf_3d, tr_3d) for the diagnostic oracle lift.
    """
    keep_3d = ("kf_3d", "tr_3d") if oracle else ()
    return {k: v for k, v in batch.items() if k not in GROUND_TRUTH_KEYS or k in keep_3d}


class RunGenerator:
    """What the teacher and student generators share: the run's frozen inputs, data config and weights."""

    kind = ""
    samplers: tuple[str, ...] = ()

    def __init__(self, folder: Path, info: dict, device: torch.device, overrides: Sequence[str] = ()) -> None:
        if overrides and self.kind != "student":
            raise InputFormatError(f"--set {overrides[0]}: only a student's sampling settings take --set "
                                   f"(this is a {self.kind} run)")
        self.folder, self.info, self.device = folder, info, device
        self.frozen = FrozenInputs.load(info["vqvae_checkpoint"], info["align_checkpoint"], self.kind).to(device)
        for key, value in self.frozen.describe().items():
            if key.endswith("fingerprint") and info.get(key) not in (None, value):
                run = key[:-len("_fingerprint")]
                raise InputFormatError(f"{folder}: was trained against {run} {info[run + '_checkpoint']} with "
                                       f"fingerprint {info[key]}, which now has {value}; retrain the {self.kind}")
        self.data = config_from_dict(DataConfig, info["data"], "data")
        self.oracle = bool(info.get("oracle_conditions", False))
        self.model_config = config_from_dict(DenoiserConfig, info["model"], "model")
        # the optional text route embeds each clip's text with the frozen sentence encoder
        self.text_cache = TextEmbeddingCache() if self.model_config.text_route else None

    def _load_weights(self, model: torch.nn.Module) -> torch.nn.Module:
        weights = self.folder / ("ema.safetensors" if (self.folder / "ema.safetensors").is_file()
                                 else "model.safetensors")
        state = load_file(str(weights))
        model.load_state_dict(state)
        self.fingerprint = fingerprint(state)
        return model.to(self.device).eval()

    def default_step_count(self, sampler: str, dataset: str) -> int:
        """Solver steps when ``--steps`` is not given, for clips of ``dataset``."""
        return self.default_steps[sampler]

    def describe_sampling(self) -> dict:
        """Sampling settings beyond ``s2c sample``'s own, for the generated folder's info.json."""
        return {}

    @property
    def latent_shape(self) -> tuple[int, int, int]:
        return self.frozen.decoder.latent_shape(self.data.clip_frames)

    def _prepare(self, request: SampleRequest):
        batch = {k: v.to(self.device) if isinstance(v, torch.Tensor) else v
                 for k, v in storyboard_only(request.batch, self.oracle).items()}
        cond = build_conditions(batch, self.frozen.aligner, self.data.clip_frames, self.oracle, self.text_cache)
        return batch, cond, batch["entity_mask"]

    def _decoded(self, z: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            motion = self.frozen.decoder.decode(z, mask)
        return {k: v.float().cpu() for k, v in motion.items()}


class TeacherGenerator(RunGenerator):
    """A trained diffusion teacher (DDPM-1000 or DDIM-K)."""

    kind = "teacher"
    samplers = ("ddpm", "ddim")

    def __init__(self, folder: Path, info: dict, device: torch.device, overrides: Sequence[str] = ()) -> None:
        from sketch2colab.pipelines.training.stage_teacher import TeacherStageConfig, build_teacher

        super().__init__(folder, info, device, overrides)
        cfg = TeacherStageConfig(model=self.model_config,
                                 diffusion=config_from_dict(VPConfig, info["diffusion"], "diffusion"))
        self.model = self._load_weights(build_teacher(cfg, self.frozen))
        self.default_steps = {"ddpm": self.model.schedule.num_steps, "ddim": 50}

    @torch.no_grad()
    def sample_latent(self, request: SampleRequest) -> tuple[torch.Tensor, torch.Tensor]:
        """The sampled standardised latent z_0 (B, T_lat, V, d), before decoding, and the entity mask (B, V)."""
        batch, cond, mask = self._prepare(request)
        z = self.model.sample(cond, mask, self.latent_shape, self.frozen.decoder.decode_positions,
                              request.generators, request.sampler, request.steps, request.guidance_weight)
        return z, mask

    @torch.no_grad()
    def sample(self, request: SampleRequest) -> tuple[dict[str, torch.Tensor], np.ndarray]:
        """Decoded motion (B, ...) and (B, 0, 0) phase occupancies (the teacher has none)."""
        z, mask = self.sample_latent(request)
        return self._decoded(z, mask), np.zeros((len(request.generators), 0, 0), np.float32)


class StudentGenerator(RunGenerator):
    """A trained rectified-flow student, integrated by the guided Heun sampler (Algorithm S1).

    Its sampling settings are the checkpoint's ``sampling`` table with ``s2c sample --set``
    overrides (keys relative to it: ``guidance.eta_raw=0`` …); the CTMC and surrogate runs are
    the ones the student names (:mod:`.student_guidance`).
    """

    kind = "student"
    samplers = ("heun",)

    def __init__(self, folder: Path, info: dict, device: torch.device, overrides: Sequence[str] = ()) -> None:
        from sketch2colab.pipelines.training.stage_student import SamplingDefaults, StudentStageConfig, build_student

        super().__init__(folder, info, device, overrides)
        self.sampling = config_from_dict(SamplingDefaults, info["sampling"], "sampling", overrides)
        self.model = self._load_weights(build_student(StudentStageConfig(model=self.model_config), self.frozen))
        self.runs = GuidanceRuns.load(folder, info, self.frozen.decoder, self.sampling.guidance,
                                      self.model.num_phases, device)
        self.default_steps = {"heun": self.sampling.steps}
        self._teacher: TeacherGenerator | None = None  # micro-Langevin's score, loaded on first use

    def default_step_count(self, sampler: str, dataset: str) -> int:
        """Q = 30 on CORE4D-format clips, 60 on InterHuman (S4.4; ``sampling.steps`` / ``steps_interhuman``)."""
        return self.sampling.steps_for(dataset)

    def describe_sampling(self) -> dict:
        return {"guidance": {**config_to_dict(self.sampling.guidance), **self.runs.describe(self.sampling.guidance)}}

    def _parts(self, request: SampleRequest, batch: dict, cond, mask: torch.Tensor) -> SamplerParts:
        student, weight = self.model, request.guidance_weight
        decode = self.frozen.decoder.decode
        aligner = self.frozen.aligner
        with torch.no_grad():
            s2d = aligner.encode_2d(batch)
        present = condition_masks(batch)
        mixes = student.num_phases > 1  # a one-field student has nothing for π to mix (S44)

        def velocity(z, t, pi, distances):
            return student.guided_velocity(z, t, cond, mask, pi if mixes else None, distances, weight)

        def lat_energy(z):  # Eq. (S35) on the 2D storyboard embeddings
            return latent_energy(aligner.project_latent(z, mask), s2d, present)

        def distances(z, v, t):  # D_q of S12 from the clean estimate ẑ_0 = z − t v
            return distances_from_estimate(self.frozen.decoder.decode_positions, clean_estimate(z, t, v), mask)

        c = self.frozen.decoder.config
        names = request.object_names or [() for _ in request.storyboards]
        targets = storyboard_targets(request.storyboards, request.objects, names, None if self.oracle else s2d,
                                     batch["tr_mask"], c.max_humans, c.max_objects, self.device)

        def estimate_distances(motion):  # the same D_q from the raw energies' decode of that estimate
            return distances_from_decode(motion, self.latent_shape[0])

        parts = SamplerParts(velocity=velocity, decode=decode, entity_mask=mask, latent_energy=lat_energy,
                             distances=distances, estimate_distances=estimate_distances)
        return guided_parts(parts, self.runs, targets, self.sampling.guidance)

    def build_sampler(self, request: SampleRequest) -> GuidedHeunSampler:
        """Algorithm S1 for one batch: its parts bound to the batch's storyboards and runs."""
        batch, cond, mask = self._prepare(request)
        return GuidedHeunSampler(self._parts(request, batch, cond, mask), self.sampling.guidance)

    @torch.no_grad()
    def sample(self, request: SampleRequest) -> tuple[dict[str, torch.Tensor], np.ndarray]:
        sampler = self.build_sampler(request)
        mask = sampler.parts.entity_mask
        keep = mask[:, None, :, None].float()
        z, pi, _ = sampler.sample(per_clip_normal(self.latent_shape, request.generators, self.device) * keep,
                                  request.steps)
        if self.sampling.guidance.langevin_steps > 0:
            z = self._refine(z, request)
        occupancy = (pi.cpu().numpy() if pi is not None
                     else np.zeros((len(request.generators), 0, 0), np.float32))
        return self._decoded(z, mask), occupancy

    def _refine(self, z: torch.Tensor, request: SampleRequest) -> torch.Tensor:
        """The optional micro-Langevin refinement with the teacher's score at τ₁ (``models.sampler``),
        the teacher this student was distilled from (``teacher_checkpoint``), loaded on first use."""
        if self._teacher is None:
            if not self.info.get("teacher_checkpoint"):
                raise InputFormatError(f"{self.folder}: micro-Langevin needs the student's teacher, and its "
                                       f"config.json names none")
            self._teacher = load_generator(self.info["teacher_checkpoint"], self.device)
        teacher = self._teacher
        _, cond, mask = teacher._prepare(request)
        decode, model = teacher.frozen.decoder.decode_positions, teacher.model
        tau = torch.full((z.shape[0],), 1.0 / model.schedule.num_steps, device=z.device, dtype=z.dtype)

        def score(x: torch.Tensor) -> torch.Tensor:
            distances = distances_from_estimate(decode, x, mask)  # S12's D_q from x itself (≈ data at τ₁)
            return model.score(x, tau, cond, mask, distances, request.guidance_weight)

        g = self.sampling.guidance
        return micro_langevin(z, score, g.langevin_steps, g.langevin_step_size,
                              lambda: per_clip_normal(self.latent_shape, request.generators, self.device), mask)


# The S4.6 baselines subclass the generators above, so their module is imported after them.
from sketch2colab.pipelines.baseline_generators import RetrievalAdaptGenerator, Sketch2AnimGenerator  # noqa: E402

GENERATORS = {"teacher": TeacherGenerator, "student": StudentGenerator, "sketch2anim-int": Sketch2AnimGenerator,
              "retrieval-adapt": RetrievalAdaptGenerator}


def load_generator(run_dir: str | Path, device: torch.device | str = "cpu", overrides: Sequence[str] = ()) -> RunGenerator:
    """The generator trained in ``run_dir`` (a run folder or one checkpoint folder).

    ``overrides``: ``key=value`` changes to a student's sampling settings (``s2c sample --set``).
    """
    folder = _checkpoint_folder(Path(run_dir))
    info = json.loads((folder / "config.json").read_text())
    stage = info.get("stage")
    if stage not in GENERATORS:
        raise InputFormatError(f"{run_dir}: a {stage!r} run cannot sample motion; pass a teacher or student run")
    return GENERATORS[stage](folder, info, torch.device(device), tuple(overrides))
