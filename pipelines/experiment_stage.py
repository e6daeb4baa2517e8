"""``s2c experiment``: the whole chain, the paper's rows, mean ± std over seeds (issue 10 §3).

The plan (:func:`build_plan`) is a list of :class:`Step` s, each an ``s2c`` command run in this
process (its output goes to ``EXP/logs/<step>.log``) or, for the VQ-VAE reconstruction, a call::

    synth (built-in data, unless --raw) -> ingest -> storyboard                  EXP/raw, motion, storyboard
    train vqvae -> align -> evaluator                  (once)                    EXP/runs/<stage>
    per seed s: train teacher -> ctmc -> surrogate -> student -> the baselines (+ retrained ablations)
                                                                                 EXP/runs/seed-<s>/<stage>
    reconstruct (VQ-VAE, once); per seed: sample the baselines, teacher, student, sampling ablations
                                                                                 EXP/generated/[seed-<s>/]<row>
    evaluate each generated folder with the evaluator                            EXP/eval/[seed-<s>/]<row>
    report                                                                       EXP/report.md, plots/

(``--source union``: data, rows and evaluations per format, under ``<folder>/<format>``; see Datasets.)

What a seed changes: the training seed of the seeded stages (teacher, ctmc, surrogate, student,
the baselines) and the sampling seed. Data, VQ-VAE, aligner and evaluator are shared by every
seed (one latent space and one evaluator, so rows and seeds are comparable), and the
ground-truth and VQ-VAE rows are seed-free. Every step resumes: shard stages keep finished shards, training passes
``--resume``, sampling keeps finished shards, and a finished evaluation is not redone.

The rows that change the sampler only (Tables S5 / S7, no retraining) are :data:`SAMPLING_ABLATIONS`;
those that retrain (``--ablations all``) are :data:`RETRAIN_ABLATIONS`. Each maps a row name to
the ``--set`` overrides that make it: the one place to edit when a switch is renamed.

The Supp. S4.6 baselines of Table 2 / S6 (``--baselines all``, the default) are :data:`BASELINES`:
row name -> the ``s2c train`` stage that makes it. Per seed, Sketch2Anim-INT freezes that seed's
teacher as its latent backbone (``sketch2anim_int.backbone_checkpoint``) and samples as the
teacher does (``--teacher-sampler``: DDPM over every step, 1000 in the paper config);
RetrievAdapt samples with its tuner's DDIM steps (``retrieval_adapt.model.tuner.steps``). Both
read the shared VQ-VAE and aligner and are scored by the same evaluator.

Datasets (``--source``). With ``core4d`` or ``interhuman`` the experiment ingests one dataset, the
baselines' ``training_set = "all"`` is that dataset, and the training-set rows of Tables S1 / S2 /
S4 are listed as not run (:func:`not_run_rows`). With ``union`` it ingests both formats (the
built-in generator writes both; ``--raw ROOT`` reads ``ROOT/core4d`` and ``ROOT/interhuman``) into
``motion/<format>`` and ``storyboard/<format>``, and makes the rows of the supplement's
training-set tables (Supp. S5, "training data"):

    VQ-VAE, aligner                              the union (one latent space for both test sets)
    evaluator                                    one per dataset (``runs/evaluator``: CORE4D,
                                                 ``runs/evaluator-interhuman``), as text-motion
                                                 evaluators are per dataset
    teacher, CTMC, surrogate, student            CORE4D (Table 2, as the paper), plus the variants of
                                                 :data:`OURS_TRAINING_SETS`: InterHuman-only (Table S2),
                                                 Joint = the union (Table S4)
    RetrievAdapt, Sketch2Anim-INT                 the union (Table 2), plus :data:`BASELINE_TRAINING_SETS`:
                                                 CORE4D-only (Table S1), InterHuman-only (Table S2),
                                                 by the stages' ``training_set`` switch

Sketch2Anim-INT freezes the teacher trained on its own training set (union: the Joint teacher).
Rows are sampled on the CORE4D test split (Tables 2, S1, S4, S5 - S7) or the InterHuman one
(Table S2: the CORE4D-trained teacher and student zero-shot, their InterHuman-only variants and the
InterHuman-only baselines), the student with ``--student-steps`` Heun steps on CORE4D-format clips
and ``--student-steps-interhuman`` on InterHuman ones (S4.4: 30 / 60).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from sketch2colab.datasets.errors import ConfigError, S2CError

# Table S5 / S7 rows made by sampling the trained student differently (`s2c sample --set`, keys
# of the run's [student.sampling] table).
# A value of None: no sampling-time switch for it in this toolkit's sampler yet (listed as not run).
SAMPLING_ABLATIONS: dict[str, tuple[str, ...] | None] = {
    "w/o energy": ("guidance.eta_raw=0",),
    "w/o π-gate": ("guidance.contact_gate=false",),
    "w/o COLLAGE grounding": ("guidance.eta_lat=0",),
}
# Table S5 / S7 rows that retrain the student (`s2c train student --set`), and Table S7's
# CTMC granularities (which retrain the CTMC too: ``ctmc.`` keys go to its training).
RETRAIN_ABLATIONS: dict[str, tuple[str, ...]] = {
    "w/o CTMC": ("student.ctmc_checkpoint=", "student.model.num_phases=1"),
    "w/o temporal bias": ("student.model.temporal_bias=false",),
    "parallel ControlNets": ("student.model.routes=parallel_controlnets",),
    "trajectory-only route": ("student.model.routes=trajectory_only",),
    "S = 2": ("ctmc.model.num_states=2",),
    "S = 4": ("ctmc.model.num_states=4",),
    "S = 5": ("ctmc.model.num_states=5",),
}
# Table 2 / S6 baseline rows (Supp. S4.6), in the paper's order: row name -> the `s2c train` stage
# (also the run, generated and evaluation folder name). Table S6 calls RetrievAdapt the
# "kNN + DDIM tuner" and Sketch2Anim-INT "DDPM"; the sampler column says so.
BASELINES: dict[str, str] = {"RetrievAdapt": "retrieval-adapt", "Sketch2Anim-INT": "sketch2anim-int"}
# Tables S1 / S2: the baselines retrained on one dataset: row suffix -> (`training_set` value, table).
BASELINE_TRAINING_SETS: dict[str, tuple[str, str]] = {"CORE4D-only": ("core4d", "S1"),
                                                      "InterHuman-only": ("interhuman", "S2")}
# Tables S2 / S4 (``--source union``): teacher, CTMC, surrogate and student retrained on another
# training set than Table 2's CORE4D: row suffix -> (training set, table).
OURS_TRAINING_SETS: dict[str, tuple[str, str]] = {"InterHuman-only": ("interhuman", "S2"), "Joint": ("all", "S4")}
SOURCES = ("core4d", "interhuman")
UNION = "union"
SHARED_STAGES = ("vqvae", "align", "evaluator")
SEEDED_STAGES = ("teacher", "ctmc", "surrogate", "student")
STAGE_KEYS = ("synth", "ingest", "storyboard", *SHARED_STAGES, *SEEDED_STAGES, *BASELINES.values(), "sample",
              "evaluate", "report")
TEACHER, STUDENT, RECON = "teacher", "student", "vqvae-reconstruction"
TRACE_FILE = "energy_trace.json"  # the student row's per-step energies, next to its evaluation


@dataclass(frozen=True)
class ExperimentOptions:
    """What ``s2c experiment`` was asked for.

    Attributes:
        config: training config (bundled name or TOML file).
        out: the experiment folder.
        seeds: number of seeds (0 .. seeds-1).
        ablations: "none", "sampling" (no retraining) or "all".
        baselines: "all" (the :data:`BASELINES` rows) or "none".
        stages: stage keys to run (empty: all), from :data:`STAGE_KEYS`.
        raw: a raw dataset root to ingest ("" = the built-in generator into ``out/raw``); with
            source "union" the folder holding ``core4d/`` and ``interhuman/``.
        source: its format (core4d | interhuman), or "union": both (module docstring).
        clips: sequences the built-in generator writes.
        overrides: ``--set`` overrides passed to every training command.
        teacher_sampler, teacher_steps: how the teacher and Sketch2Anim-INT sample (DDPM, all their
            steps, as in the paper; teacher_steps are the DDIM steps).
        student_steps: Heun steps of the student on CORE4D-format clips (30 as in the paper).
        student_steps_interhuman: Heun steps on InterHuman clips (60 as in the paper).
        samples_per_clip: generations per test storyboard.
        trace_clips: storyboards whose guided student sampling is traced per solver step, guided
            and unguided, for the energy-vs-step plot (:mod:`..energy_trace`; 0: no plot).
        split: the split sampled and evaluated.
        device: cpu or cuda.
    """

    config: str = "tiny"
    out: Path = Path("experiment")
    seeds: int = 3
    ablations: str = "none"
    baselines: str = "all"
    stages: tuple[str, ...] = ()
    raw: str = ""
    source: str = "core4d"
    clips: int = 24
    overrides: tuple[str, ...] = ()
    teacher_sampler: str = "ddpm"
    teacher_steps: int = 50
    student_steps: int = 30
    student_steps_interhuman: int = 60
    samples_per_clip: int = 1
    trace_clips: int = 4
    split: str = "test"
    device: str = "cpu"

    def __post_init__(self) -> None:
        if min(self.seeds, self.clips, self.samples_per_clip, self.student_steps, self.student_steps_interhuman) < 1:
            raise ConfigError(f"--seeds, --clips, --samples-per-clip, --student-steps and --student-steps-interhuman "
                              f"must be >= 1, got {self.seeds}, {self.clips}, {self.samples_per_clip}, "
                              f"{self.student_steps}, {self.student_steps_interhuman}")
        if self.source not in (*SOURCES, UNION):
            raise ConfigError(f"--source must be one of {', '.join((*SOURCES, UNION))}, got {self.source!r}")
        if self.trace_clips < 0:
            raise ConfigError(f"--trace-clips must be >= 0, got {self.trace_clips}")
        if self.ablations not in ("none", "sampling", "all"):
            raise ConfigError(f"--ablations must be none, sampling or all, got {self.ablations!r}")
        if self.baselines not in ("none", "all"):
            raise ConfigError(f"--baselines must be none or all, got {self.baselines!r}")
        unknown = sorted(set(self.stages) - set(STAGE_KEYS))
        if unknown:
            raise ConfigError(f"--stages: unknown {unknown}; choose from {', '.join(STAGE_KEYS)}")
        if self.teacher_sampler not in ("ddpm", "ddim"):
            raise ConfigError(f"--teacher-sampler must be ddpm or ddim, got {self.teacher_sampler!r}")


@dataclass
class Step:
    """One step of the plan: an ``s2c`` argv or a call, the stage key it belongs to, where it writes."""

    name: str
    stage: str
    what: str
    out: Path
    argv: list[str] | None = None
    call: Callable[[], object] | None = None
    done: Callable[[], bool] = field(default=lambda: False)


@dataclass(frozen=True)
class Row:
    """A generated row: its table name, generated folder, evaluation folder, seed (None: seed-free),
    the run it samples (or the VQ-VAE run), sampler and steps, and the dataset whose split it is
    sampled on and scored against (its format; rows built by hand may leave it "")."""

    name: str
    key: str
    generated: Path
    evaluation: Path
    seed: int | None
    run: Path
    sampler: str
    steps: int
    dataset: str = ""


@dataclass(frozen=True)
class DatasetDirs:
    """One ingested dataset of the experiment: its raw root, motion and storyboard folders."""

    source: str
    raw: Path
    motion: Path
    storyboard: Path


def _layout(opts: ExperimentOptions) -> dict[str, Path]:
    out = Path(opts.out)
    return {"runs": out / "runs", "generated": out / "generated", "eval": out / "eval", "logs": out / "logs"}


def datasets(opts: ExperimentOptions) -> dict[str, DatasetDirs]:
    """The experiment's datasets by format, the main one (whose split Table 2 reports) first.

    One dataset: ``motion/``, ``storyboard/`` (raw: ``--raw`` or ``raw/<format>``); ``union``:
    ``motion/<format>``, ``storyboard/<format>`` (raw: ``<--raw or raw>/<format>``)."""
    out = Path(opts.out)
    if opts.source != UNION:
        raw = Path(opts.raw) if opts.raw else out / "raw" / opts.source
        return {opts.source: DatasetDirs(opts.source, raw, out / "motion", out / "storyboard")}
    root = Path(opts.raw) if opts.raw else out / "raw"
    return {src: DatasetDirs(src, root / src, out / "motion" / src, out / "storyboard" / src) for src in SOURCES}


def main_dataset(opts: ExperimentOptions) -> DatasetDirs:
    """The dataset of Table 2 (CORE4D in a union experiment)."""
    return next(iter(datasets(opts).values()))


def _data_sets(opts: ExperimentOptions, training_set: str) -> list[str]:
    """``--set`` overrides that make a stage read ``training_set`` ("all" or a format)."""
    found = datasets(opts)
    if opts.source != UNION:
        d = found[opts.source]
        return [f"data.motion_dir={d.motion}", f"data.storyboard_dir={d.storyboard}"]
    chosen = [d for src, d in found.items() if training_set in ("all", src)]
    if len(chosen) == 1:  # the one-folder form: `s2c sample` and the evaluator read data.motion_dir
        return [f"data.motion_dir={chosen[0].motion}", f"data.storyboard_dir={chosen[0].storyboard}",
                "data.motion_dirs=[]", "data.storyboard_dirs=[]"]
    return ["data.motion_dir=", "data.storyboard_dir=",
            f"data.motion_dirs={json.dumps([str(d.motion) for d in chosen])}",
            f"data.storyboard_dirs={json.dumps([str(d.storyboard) for d in chosen])}"]


def evaluator_run(opts: ExperimentOptions, source: str) -> Path:
    """The evaluator that scores a dataset's rows: one per dataset, trained on that dataset alone (an
    evaluator refuses other reference folders; text-motion evaluators are per dataset, as in the field)."""
    runs = _layout(opts)["runs"]
    return runs / "evaluator" if source == main_dataset(opts).source else runs / f"evaluator-{source}"


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower().replace("π", "pi").replace("w/o", "no")).strip("-")


def _train_argv(opts: ExperimentOptions, stage: str, out_dir: Path, sets: Sequence[str]) -> list[str]:
    argv = ["train", stage, "--config", opts.config, "--device", opts.device]
    for item in [*opts.overrides, *sets, f"{_table(stage)}.train.out_dir={out_dir}"]:
        argv += ["--set", item]
    return argv + ["--resume"]


def _table(stage: str) -> str:
    """The config table of a ``s2c train`` stage (``sketch2anim-int`` -> ``sketch2anim_int``)."""
    return stage.replace("-", "_")


def _split_overrides(sets: Sequence[str]) -> tuple[list[str], list[str]]:
    """Retrain-ablation overrides -> (ctmc keys, student keys)."""
    return [s for s in sets if s.startswith("ctmc.")], [s for s in sets if not s.startswith("ctmc.")]


def retrain_rows(opts: ExperimentOptions) -> dict[str, tuple[str, ...]]:
    return dict(RETRAIN_ABLATIONS) if opts.ablations == "all" else {}


def sampling_rows(opts: ExperimentOptions) -> dict[str, tuple[str, ...]]:
    if opts.ablations == "none":
        return {}
    return {name: sets for name, sets in SAMPLING_ABLATIONS.items() if sets is not None}


def baseline_rows(opts: ExperimentOptions) -> dict[str, str]:
    """The :data:`BASELINES` rows this run makes (``--baselines``)."""
    return dict(BASELINES) if opts.baselines == "all" else {}


def not_run_rows(opts: ExperimentOptions) -> dict[str, str]:
    """Rows of Tables 2 / S1 / S2 / S4 / S5 / S7 this run leaves out, with the reason (written into report.md)."""
    out = {name: "run with --baselines all" for name in BASELINES if opts.baselines == "none"}
    if opts.source != UNION:  # one dataset: the switch has no second folder to leave out or pick
        variants = {f"{name} ({suffix})": (value, table, f"trains {name}")
                    for suffix, (value, table) in BASELINE_TRAINING_SETS.items() for name in BASELINES}
        variants.update({f"{name} ({suffix})": (value, table, f"trains the {name}")
                         for suffix, (value, table) in OURS_TRAINING_SETS.items()
                         for name in ("COLLAGE teacher", "Sketch2Colab student")})
        for row, (value, table, what) in variants.items():
            why = (f"with one dataset it equals the main row ({value} = that dataset)" if value == opts.source
                   else f"{what} on {'CORE4D + InterHuman' if value == 'all' else value} data")
            out[row] = (f"Table {table}: {why}; this experiment ingests one dataset ({opts.source}): "
                        f"run with --source union")
    out.update({name: "no sampling-time switch in the sampler yet" for name, sets in SAMPLING_ABLATIONS.items()
                if sets is None and opts.ablations != "none"})
    if opts.ablations != "all":
        for name, sets in RETRAIN_ABLATIONS.items():
            what = "the CTMC and the student" if _split_overrides(sets)[0] else "the student"
            out[name] = f"retrains {what}; run with --ablations all"
    if opts.ablations == "none":
        out.update({name: "run with --ablations sampling" for name in SAMPLING_ABLATIONS})
    return out


def data_steps(opts: ExperimentOptions, frames: int) -> list[Step]:
    """Per dataset: synth (unless --raw) -> ingest -> storyboard."""
    steps = []
    union = opts.source == UNION
    for src, d in datasets(opts).items():
        tag = f" {src}" if union else ""
        if not opts.raw:
            steps.append(Step(f"synth{tag}", "synth", f"generate the built-in {src} dataset", d.raw.parent,
                              ["synth", "--out", str(d.raw.parent), "--clips", str(opts.clips), "--format", src],
                              done=lambda d=d: d.raw.is_dir() and any(d.raw.iterdir())))
        steps += [
            Step(f"ingest{tag}", "ingest", f"ingest the {src} folder into motion shards", d.motion,
                 ["ingest", "--source", src, "--root", str(d.raw), "--out", str(d.motion),
                  "--clip-frames", str(frames), "--stride", str(frames // 2)]),
            Step(f"storyboard{tag}", "storyboard", f"synthesize {src} storyboards", d.storyboard,
                 ["storyboard", "--motion", str(d.motion), "--out", str(d.storyboard)]),
        ]
    return steps


def _ctmc_states(opts: ExperimentOptions, ctmc_sets: Sequence[str] = ()) -> int:
    """S of the CTMC these overrides train: the student's ``num_phases`` must equal it (S44)."""
    from sketch2colab.pipelines.training.experiment import load_experiment

    return load_experiment(opts.config, [*opts.overrides, *ctmc_sets]).ctmc.model.num_states


def variant_key(suffix: str, stage: str) -> str:
    """A training-set variant's run folder under ``runs/seed-<s>/`` and its row key: ``<slug>/<stage>``
    (``variant_key("InterHuman-only", "teacher")`` -> ``interhuman-only/teacher``)."""
    return f"{_slug(suffix)}/{stage}"


def ours_variants(opts: ExperimentOptions) -> dict[str, str]:
    """Run sub-folder ("" = Table 2's runs) -> training set of the teacher, CTMC, surrogate and student."""
    if opts.source != UNION:
        return {"": "all"}
    return {"": "core4d", **{_slug(suffix): value for suffix, (value, _) in OURS_TRAINING_SETS.items()}}


def baseline_variants(opts: ExperimentOptions) -> dict[str, str]:
    """Run sub-folder ("" = Table 2's runs) -> the baselines' ``training_set``."""
    if opts.source != UNION:
        return {"": "all"}
    return {"": "all", **{_slug(suffix): value for suffix, (value, _) in BASELINE_TRAINING_SETS.items()}}


def _teacher_of(opts: ExperimentOptions, training_set: str) -> str:
    """The ours-variant sub-folder whose teacher was trained on ``training_set`` (Sketch2Anim-INT's backbone)."""
    return next(sub for sub, value in ours_variants(opts).items() if value == training_set)


def training_steps(opts: ExperimentOptions) -> list[Step]:
    """The shared stages once, then per seed the seeded stages (per training set), the baselines (per
    training set) and the retrained ablations."""
    p = _layout(opts)
    union = opts.source == UNION
    data = _data_sets(opts, "all")
    shared = {s: p["runs"] / s for s in ("vqvae", "align")}
    frozen = [f"vqvae_checkpoint={shared['vqvae']}", f"align_checkpoint={shared['align']}"]
    steps = [Step("train vqvae", "vqvae", "train the hierarchical VQ-VAE", shared["vqvae"],
                  _train_argv(opts, "vqvae", shared["vqvae"], data)),
             Step("train align", "align", "train the 2D/3D alignment encoders", shared["align"],
                  _train_argv(opts, "align", shared["align"], data + [f"align.{frozen[0]}"])),
             *[Step(f"train {evaluator_run(opts, src).name}", "evaluator", f"train the text-motion evaluator{on}",
                    evaluator_run(opts, src), _train_argv(opts, "evaluator", evaluator_run(opts, src),
                                                          _data_sets(opts, src)))
               for src, on in ((src, f" on {src}" if union else "") for src in datasets(opts))]]
    for seed in range(opts.seeds):
        runs = p["runs"] / f"seed-{seed}"
        seeded = [f"{_table(s)}.train.seed={seed}" for s in (*SEEDED_STAGES, *baseline_rows(opts).values())]

        def train(stage: str, out_dir: Path, what: str, training_set: str, extra: Sequence[str] = ()) -> Step:
            sets = _data_sets(opts, training_set) + seeded + [f"{_table(stage)}.{f}" for f in frozen] + list(extra)
            return Step(f"train {out_dir.relative_to(runs).as_posix()} (seed {seed})", stage, what, out_dir,
                        _train_argv(opts, stage, out_dir, sets))

        for sub, training_set in ours_variants(opts).items():
            vdir, on = runs / sub, f" on {training_set}" if sub else ""
            student_sets = [f"student.teacher_checkpoint={vdir / TEACHER}", f"student.ctmc_checkpoint={vdir / 'ctmc'}",
                            f"student.surrogate_checkpoint={vdir / 'surrogate'}",
                            f"student.model.num_phases={_ctmc_states(opts)}"]
            steps += [train("teacher", vdir / TEACHER, f"train the diffusion teacher{on}", training_set),
                      train("ctmc", vdir / "ctmc", f"train the CTMC phase scheduler{on}", training_set),
                      train("surrogate", vdir / "surrogate", f"train the Jacobian surrogate{on}", training_set),
                      train("student", vdir / STUDENT, f"distil the rectified-flow student{on}", training_set,
                            student_sets)]
        for sub, training_set in baseline_variants(opts).items():
            vdir = runs / sub
            backbone = runs / _teacher_of(opts, training_set) / TEACHER  # this seed's teacher, frozen
            for name, stage in baseline_rows(opts).items():
                extra = [f"{_table(stage)}.training_set={training_set}"] if union else []
                if stage == "sketch2anim-int":
                    extra.append(f"sketch2anim_int.backbone_checkpoint={backbone}")
                on = f" on {training_set}" if union else ""
                steps.append(train(stage, vdir / stage, f"train the {name} baseline{on}", "all", extra))
        main_set = ours_variants(opts)[""]
        for name, sets in retrain_rows(opts).items():
            ctmc_sets, own = _split_overrides(sets)
            ctmc_dir = runs / "ctmc"
            if ctmc_sets:
                ctmc_dir = runs / f"ctmc-{_slug(name)}"
                steps.append(train("ctmc", ctmc_dir, f"train the CTMC for {name}", main_set, ctmc_sets))
            extra = [f"student.teacher_checkpoint={runs / TEACHER}",
                     f"student.surrogate_checkpoint={runs / 'surrogate'}", f"student.ctmc_checkpoint={ctmc_dir}",
                     f"student.model.num_phases={_ctmc_states(opts, ctmc_sets)}", *own]
            steps.append(train("student", runs / f"student-{_slug(name)}", f"train the student {name}", main_set,
                               extra))
    return steps


def _student_steps(opts: ExperimentOptions, source: str) -> int:
    """Heun steps on a dataset's clips (S4.4: Q = 30 for CORE4D-format clips, 60 for InterHuman)."""
    return opts.student_steps_interhuman if source == "interhuman" else opts.student_steps


def generated_rows(opts: ExperimentOptions) -> list[Row]:
    """The generated rows in table order: on the main dataset the VQ-VAE reconstruction, then per seed
    the baselines, teacher, student, ablations (and with ``--source union`` the training-set
    variants of Tables S1 / S4); then, in a union experiment, the InterHuman rows of Table S2."""
    from sketch2colab.pipelines.training.experiment import load_experiment

    p = _layout(opts)
    config = load_experiment(opts.config, opts.overrides)
    ddpm = config.teacher.diffusion.num_steps  # DDPM runs every step (Sketch2Anim-INT: its backbone's schedule)
    teacher_steps = opts.teacher_steps if opts.teacher_sampler == "ddim" else ddpm
    teacher = f"{opts.teacher_sampler.upper()}-{teacher_steps}"
    union = opts.source == UNION

    def sampler_of(stage: str) -> tuple[str, int]:
        return ((opts.teacher_sampler, teacher_steps) if stage == "sketch2anim-int"
                else ("ddim", config.retrieval_adapt.model.tuner.steps))

    def row(name: str, key: str, seed: int | None, run: Path, sampler: str, steps: int, source: str) -> Row:
        where = [source] if union else []
        where += [] if seed is None else [f"seed-{seed}"]
        return Row(name, key, p["generated"].joinpath(*where, key), p["eval"].joinpath(*where, key), seed, run,
                   sampler, steps, source)

    main = main_dataset(opts).source
    rows = [row("VQ-VAE reconstruction", RECON, None, p["runs"] / "vqvae", "vqvae", 0, main)]
    for seed in range(opts.seeds):
        runs = p["runs"] / f"seed-{seed}"
        for name, stage in baseline_rows(opts).items():
            rows.append(row(name, stage, seed, runs / stage, *sampler_of(stage), main))
        rows.append(row(f"COLLAGE teacher ({teacher})", TEACHER, seed, runs / TEACHER, opts.teacher_sampler,
                        teacher_steps, main))
        q = _student_steps(opts, main)
        rows.append(row(f"Sketch2Colab student (Heun-{q}, guided)", STUDENT, seed, runs / STUDENT, "heun", q, main))
        for name in [*sampling_rows(opts), *retrain_rows(opts)]:
            slug = f"student-{_slug(name)}"
            run = runs / slug if name in retrain_rows(opts) else runs / STUDENT
            rows.append(row(f"Sketch2Colab {name}", slug, seed, run, "heun", q, main))
        if not union:
            continue
        for name, stage in baseline_rows(opts).items():  # Table S1 (CORE4D test)
            key = variant_key("CORE4D-only", stage)
            rows.append(row(f"{name} (CORE4D-only)", key, seed, runs / key, *sampler_of(stage), main))
        key = variant_key("Joint", TEACHER)  # Table S4 (CORE4D test)
        rows.append(row(f"COLLAGE teacher ({teacher}, Joint)", key, seed, runs / key, opts.teacher_sampler,
                        teacher_steps, main))
        key = variant_key("Joint", STUDENT)
        rows.append(row(f"Sketch2Colab student (Heun-{q}, guided, Joint)", key, seed, runs / key, "heun", q, main))
    if union:  # Table S2 (InterHuman test)
        rows.append(row("VQ-VAE reconstruction", RECON, None, p["runs"] / "vqvae", "vqvae", 0, "interhuman"))
        q = _student_steps(opts, "interhuman")
        for seed in range(opts.seeds):
            runs = p["runs"] / f"seed-{seed}"
            for name, stage in baseline_rows(opts).items():
                key = variant_key("InterHuman-only", stage)
                rows.append(row(f"{name} (InterHuman-only)", key, seed, runs / key, *sampler_of(stage), "interhuman"))
            teacher_only, student_only = (variant_key("InterHuman-only", stage) for stage in (TEACHER, STUDENT))
            rows += [row(f"COLLAGE teacher ({teacher}, CORE4D, zero-shot)", TEACHER, seed, runs / TEACHER,
                         opts.teacher_sampler, teacher_steps, "interhuman"),
                     row(f"COLLAGE teacher ({teacher}, InterHuman-only)", teacher_only, seed, runs / teacher_only,
                         opts.teacher_sampler, teacher_steps, "interhuman"),
                     row(f"Sketch2Colab student (Heun-{q}, guided, CORE4D, zero-shot)", STUDENT, seed,
                         runs / STUDENT, "heun", q, "interhuman"),
                     row(f"Sketch2Colab student (Heun-{q}, guided, InterHuman-only)", student_only, seed,
                         runs / student_only, "heun", q, "interhuman")]
    return rows


def _row_tag(opts: ExperimentOptions, row: Row) -> str:
    """" (seed s)", " (interhuman test, seed s)" ...: what makes a row's step names unique."""
    parts = [f"{row.dataset} test"] if opts.source == UNION else []
    parts += [] if row.seed is None else [f"seed {row.seed}"]
    return f" ({', '.join(parts)})" if parts else ""


def sample_and_evaluate_steps(opts: ExperimentOptions) -> list[Step]:
    """Sampling (or reconstructing) and evaluating every generated row on its dataset's split."""
    from sketch2colab.pipelines import reconstruction
    from sketch2colab.pipelines.energy_trace import write_traces

    steps = []
    ablation_sets = sampling_rows(opts)
    found, main = datasets(opts), main_dataset(opts).source
    for row in generated_rows(opts):
        tag, d = _row_tag(opts, row), found[row.dataset]
        if row.key == RECON:
            steps.append(Step(f"reconstruct{tag}", "sample", "encode -> decode the reference clips (VQ-VAE)",
                              row.generated, call=lambda r=row, d=d: reconstruction.run(r.run, d.motion, r.generated,
                                                                                         opts.split)))
        else:
            argv = ["sample", "--checkpoint", str(row.run), "--storyboard", str(d.storyboard), "--motion",
                    str(d.motion), "--out", str(row.generated), "--split", opts.split, "--sampler", row.sampler,
                    "--seed", str(row.seed), "--samples-per-clip", str(opts.samples_per_clip), "--device", opts.device]
            argv += [] if row.sampler == "ddpm" else ["--steps", str(row.steps)]
            name = row.name[len("Sketch2Colab "):] if row.name.startswith("Sketch2Colab ") else ""
            for item in ablation_sets.get(name, ()):
                argv += ["--set", item]
            steps.append(Step(f"sample {row.key}{tag}", "sample", f"sample {row.name}", row.generated, argv))
        if row.key == STUDENT and row.dataset == main and opts.trace_clips:
            trace = row.evaluation / TRACE_FILE
            steps.append(Step(f"energy trace {row.key}{tag}", "evaluate",
                              "trace the guidance energies per solver step, guided and unguided", trace,
                              call=lambda r=row, d=d, out=trace: write_traces(
                                  r.run, d.storyboard, d.motion, opts.split, opts.trace_clips, out, r.seed,
                                  opts.device, steps=r.steps),
                              done=lambda r=row, out=trace: _newer(out, r.generated / "meta" / "info.json")))
        steps.append(Step(f"evaluate {row.key}{tag}", "evaluate", f"evaluate {row.name}", row.evaluation,
                          ["evaluate", "--generated", str(row.generated), "--reference", str(d.motion),
                           "--storyboard", str(d.storyboard), "--out", str(row.evaluation), "--split", opts.split,
                           "--evaluator", str(evaluator_run(opts, row.dataset)), "--label", row.name,
                           "--seed", str(0 if row.seed is None else row.seed)],
                          done=lambda r=row: _evaluated_after(r)))
    return steps


def _newer(path: Path, than: Path) -> bool:
    """``path`` exists and is not older than ``than`` (which exists)."""
    return path.is_file() and than.is_file() and path.stat().st_mtime >= than.stat().st_mtime


def _evaluated_after(row: Row) -> bool:
    """A finished evaluation newer than its generated folder's info.json."""
    return _newer(row.evaluation / "metrics.json", row.generated / "meta" / "info.json")


def build_plan(opts: ExperimentOptions) -> list[Step]:
    """Every step of the experiment, in order (see the module docstring)."""
    from sketch2colab.pipelines.training.experiment import load_experiment

    frames = load_experiment(opts.config, opts.overrides).data.clip_frames
    return [*data_steps(opts, frames), *training_steps(opts), *sample_and_evaluate_steps(opts)]


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _run_step(step: Step, log: Path) -> int:
    """Run one step with its output in ``log``; the status (2 with the error line re-printed on failure)."""
    from sketch2colab.pipelines.cli import main as s2c

    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as handle, contextlib.redirect_stdout(handle), contextlib.redirect_stderr(handle):
        if step.argv is not None:
            print(f"$ s2c {shlex.join(step.argv)}", flush=True)
            return s2c(step.argv)
        try:
            step.call()
        except S2CError as err:
            print(f"error: {err}")
            return 2
        return 0


def run_plan(plan: Sequence[Step], opts: ExperimentOptions, timings_path: Path) -> int:
    """Run the plan's selected steps, one progress line each; timings accumulate in ``timings_path``."""
    from sketch2colab.datasets.shard_folder import atomic_write_json

    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    logs = _layout(opts)["logs"]
    started = time.perf_counter()
    selected = [s for s in plan if not opts.stages or s.stage in opts.stages]
    for index, step in enumerate(selected, 1):
        print(f"[{index}/{len(selected)}] {step.what} -> {step.out}", end=" ", flush=True)
        if step.done():
            print(f"(done before; elapsed {time.perf_counter() - started:.0f} s)", flush=True)
            continue
        wall, cpu = time.perf_counter(), _cpu_seconds()
        log = logs / f"{_slug(step.name)}.log"
        status = _run_step(step, log)
        wall, cpu = time.perf_counter() - wall, _cpu_seconds() - cpu
        entry = timings.get(step.name, {"wall_s": 0.0, "cpu_s": 0.0})
        timings[step.name] = {"wall_s": entry["wall_s"] + wall, "cpu_s": entry["cpu_s"] + cpu}
        timings_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(timings_path, timings)
        print(f"({wall:.0f} s, {cpu:.0f} s CPU; elapsed {time.perf_counter() - started:.0f} s)", flush=True)
        if status:
            lines = [line for line in log.read_text().splitlines() if line.startswith("error:")]
            print(lines[-1] if lines else f"error: {step.name} failed; see {log}", file=sys.stderr)
            return status
    return 0


def run_experiment(opts: ExperimentOptions) -> int:
    """Run (or resume) the plan, then write ``report.md`` with its plots; prints Table 2 at the end."""
    from sketch2colab.pipelines.experiment_plots import write_plots
    from sketch2colab.pipelines.experiment_report import write_experiment_report

    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    timings_path = out / "timings.json"
    status = run_plan(build_plan(opts), opts, timings_path)
    if status or (opts.stages and "report" not in opts.stages):
        return status
    print(f"[report] tables and plots -> {out / 'report.md'}", flush=True)
    rows = generated_rows(opts)
    main = main_dataset(opts)
    lines = write_plots([r for r in rows if r.dataset == main.source], main.motion, opts.split, out)
    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    text = write_experiment_report(opts, timings, lines)
    print(text.split("## Table S5")[0].strip())
    print(f"wrote {out / 'report.md'} (metrics.csv, metrics.json, plots/, logs/)")
    return 0
