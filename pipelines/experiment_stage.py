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
read the shared VQ-VAE and aligner and are scored by the same evaluator. Their training-set
variants (Tables S1 / S2, :data:`BASELINE_TRAINING_SETS`) need a CORE4D and an InterHuman folder;
an experiment ingests one dataset, so they are listed as not run (:func:`not_run_rows`), and
the baselines' ``training_set = "all"`` is that one dataset.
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
        raw: a raw dataset root to ingest ("" = the built-in generator into ``out/raw``).
        source: its format (core4d | interhuman).
        clips: sequences the built-in generator writes.
        overrides: ``--set`` overrides passed to every training command.
        teacher_sampler, teacher_steps: how the teacher and Sketch2Anim-INT sample (DDPM, all their
            steps, as in the paper; teacher_steps are the DDIM steps).
        student_steps: Heun steps of the student (30 as in the paper).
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
    samples_per_clip: int = 1
    trace_clips: int = 4
    split: str = "test"
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.seeds < 1 or self.clips < 1 or self.samples_per_clip < 1 or self.student_steps < 1:
            raise ConfigError(f"--seeds, --clips, --samples-per-clip and --student-steps must be >= 1, got "
                              f"{self.seeds}, {self.clips}, {self.samples_per_clip}, {self.student_steps}")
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
    the run it samples (or the VQ-VAE run), sampler and steps."""

    name: str
    key: str
    generated: Path
    evaluation: Path
    seed: int | None
    run: Path
    sampler: str
    steps: int


def _layout(opts: ExperimentOptions) -> dict[str, Path]:
    out = Path(opts.out)
    raw = Path(opts.raw) if opts.raw else out / "raw" / opts.source
    return {"raw": raw, "motion": out / "motion", "storyboard": out / "storyboard", "runs": out / "runs",
            "generated": out / "generated", "eval": out / "eval", "logs": out / "logs"}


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
    """Rows of Tables 2 / S1 / S2 / S5 / S7 this run leaves out, with the reason (written into report.md)."""
    out = {name: "run with --baselines all" for name in BASELINES if opts.baselines == "none"}
    # an experiment ingests one dataset: the switch has no second folder to leave out or pick
    for suffix, (value, table) in BASELINE_TRAINING_SETS.items():
        for name in BASELINES:
            why = (f"with one dataset it equals the {name} row (all = that dataset)" if value == opts.source
                   else f"needs {value} data next to the {opts.source} folder")
            out[f"{name} ({suffix})"] = (f"Table {table}, training_set = {value}: {why}; this experiment "
                                         f"ingests one dataset ({opts.source})")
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
    """synth (unless --raw) -> ingest -> storyboard."""
    p = _layout(opts)
    steps = []
    if not opts.raw:
        steps.append(Step("synth", "synth", "generate the built-in dataset", p["raw"].parent,
                          ["synth", "--out", str(p["raw"].parent), "--clips", str(opts.clips), "--format", opts.source],
                          done=lambda: p["raw"].is_dir() and any(p["raw"].iterdir())))
    steps += [
        Step("ingest", "ingest", f"ingest the {opts.source} folder into motion shards", p["motion"],
             ["ingest", "--source", opts.source, "--root", str(p["raw"]), "--out", str(p["motion"]),
              "--clip-frames", str(frames), "--stride", str(frames // 2)]),
        Step("storyboard", "storyboard", "synthesize storyboards", p["storyboard"],
             ["storyboard", "--motion", str(p["motion"]), "--out", str(p["storyboard"])]),
    ]
    return steps


def _ctmc_states(opts: ExperimentOptions, ctmc_sets: Sequence[str] = ()) -> int:
    """S of the CTMC these overrides train: the student's ``num_phases`` must equal it (S44)."""
    from sketch2colab.pipelines.training.experiment import load_experiment

    return load_experiment(opts.config, [*opts.overrides, *ctmc_sets]).ctmc.model.num_states


def training_steps(opts: ExperimentOptions) -> list[Step]:
    """The shared stages once, then per seed the seeded stages, the baselines and the retrained ablations."""
    p = _layout(opts)
    data = [f"data.motion_dir={p['motion']}", f"data.storyboard_dir={p['storyboard']}"]
    shared = {s: p["runs"] / s for s in SHARED_STAGES}
    frozen = [f"vqvae_checkpoint={shared['vqvae']}", f"align_checkpoint={shared['align']}"]
    steps = [Step("train vqvae", "vqvae", "train the hierarchical VQ-VAE", shared["vqvae"],
                  _train_argv(opts, "vqvae", shared["vqvae"], data)),
             Step("train align", "align", "train the 2D/3D alignment encoders", shared["align"],
                  _train_argv(opts, "align", shared["align"], data + [f"align.{frozen[0]}"])),
             Step("train evaluator", "evaluator", "train the text-motion evaluator", shared["evaluator"],
                  _train_argv(opts, "evaluator", shared["evaluator"], data))]
    for seed in range(opts.seeds):
        runs = p["runs"] / f"seed-{seed}"
        seeded = data + [f"{_table(s)}.train.seed={seed}" for s in (*SEEDED_STAGES, *baseline_rows(opts).values())]

        def train(stage: str, out_dir: Path, what: str, extra: Sequence[str] = ()) -> Step:
            sets = seeded + [f"{_table(stage)}.{f}" for f in frozen] + list(extra)
            return Step(f"train {out_dir.name} (seed {seed})", stage, what, out_dir,
                        _train_argv(opts, stage, out_dir, sets))

        student_sets = [f"student.teacher_checkpoint={runs / TEACHER}", f"student.ctmc_checkpoint={runs / 'ctmc'}",
                        f"student.surrogate_checkpoint={runs / 'surrogate'}",
                        f"student.model.num_phases={_ctmc_states(opts)}"]
        steps += [train("teacher", runs / TEACHER, "train the diffusion teacher"),
                  train("ctmc", runs / "ctmc", "train the CTMC phase scheduler"),
                  train("surrogate", runs / "surrogate", "train the Jacobian surrogate"),
                  train("student", runs / STUDENT, "distil the rectified-flow student", student_sets)]
        backbone = [f"sketch2anim_int.backbone_checkpoint={runs / TEACHER}"]  # this seed's teacher, frozen
        for name, stage in baseline_rows(opts).items():
            steps.append(train(stage, runs / stage, f"train the {name} baseline",
                               backbone if stage == "sketch2anim-int" else ()))
        for name, sets in retrain_rows(opts).items():
            ctmc_sets, own = _split_overrides(sets)
            ctmc_dir = runs / "ctmc"
            if ctmc_sets:
                ctmc_dir = runs / f"ctmc-{_slug(name)}"
                steps.append(train("ctmc", ctmc_dir, f"train the CTMC for {name}", ctmc_sets))
            extra = [s for s in student_sets if not s.startswith(("student.ctmc_checkpoint=", "student.model.num_"))]
            extra += [f"student.ctmc_checkpoint={ctmc_dir}",
                      f"student.model.num_phases={_ctmc_states(opts, ctmc_sets)}", *own]
            steps.append(train("student", runs / f"student-{_slug(name)}", f"train the student {name}", extra))
    return steps


def generated_rows(opts: ExperimentOptions) -> list[Row]:
    """The generated rows in table order: VQ-VAE reconstruction, then per seed the baselines, teacher,
    student, ablations."""
    from sketch2colab.pipelines.training.experiment import load_experiment

    p = _layout(opts)
    config = load_experiment(opts.config, opts.overrides)
    ddpm = config.teacher.diffusion.num_steps  # DDPM runs every step (Sketch2Anim-INT: its backbone's schedule)
    teacher_steps = opts.teacher_steps if opts.teacher_sampler == "ddim" else ddpm
    teacher = f"{opts.teacher_sampler.upper()}-{teacher_steps}"
    rows = [Row("VQ-VAE reconstruction", RECON, p["generated"] / RECON, p["eval"] / RECON, None,
                p["runs"] / "vqvae", "vqvae", 0)]
    for seed in range(opts.seeds):
        runs, gen, ev = p["runs"] / f"seed-{seed}", p["generated"] / f"seed-{seed}", p["eval"] / f"seed-{seed}"
        for name, stage in baseline_rows(opts).items():
            sampler, steps = ((opts.teacher_sampler, teacher_steps) if stage == "sketch2anim-int"
                              else ("ddim", config.retrieval_adapt.model.tuner.steps))
            rows.append(Row(name, stage, gen / stage, ev / stage, seed, runs / stage, sampler, steps))
        rows.append(Row(f"COLLAGE teacher ({teacher})", TEACHER, gen / TEACHER, ev / TEACHER, seed, runs / TEACHER,
                        opts.teacher_sampler, teacher_steps))
        full = f"Sketch2Colab student (Heun-{opts.student_steps}, guided)"
        rows.append(Row(full, STUDENT, gen / STUDENT, ev / STUDENT, seed, runs / STUDENT, "heun",
                        opts.student_steps))
        for name in [*sampling_rows(opts), *retrain_rows(opts)]:
            slug = f"student-{_slug(name)}"
            run = runs / slug if name in retrain_rows(opts) else runs / STUDENT
            rows.append(Row(f"Sketch2Colab {name}", slug, gen / slug, ev / slug, seed, run, "heun",
                            opts.student_steps))
    return rows


def sample_and_evaluate_steps(opts: ExperimentOptions) -> list[Step]:
    """Sampling (or reconstructing) and evaluating every generated row."""
    from sketch2colab.pipelines import reconstruction
    from sketch2colab.pipelines.energy_trace import write_traces

    p = _layout(opts)
    steps = []
    evaluator = p["runs"] / "evaluator"
    ablation_sets = sampling_rows(opts)
    for row in generated_rows(opts):
        tag = "" if row.seed is None else f" (seed {row.seed})"
        if row.key == RECON:
            steps.append(Step(f"reconstruct{tag}", "sample", "encode -> decode the reference clips (VQ-VAE)",
                              row.generated, call=lambda r=row: reconstruction.run(r.run, p["motion"], r.generated,
                                                                                      opts.split)))
        else:
            argv = ["sample", "--checkpoint", str(row.run), "--storyboard", str(p["storyboard"]), "--out",
                    str(row.generated), "--split", opts.split, "--sampler", row.sampler, "--seed", str(row.seed),
                    "--samples-per-clip", str(opts.samples_per_clip), "--device", opts.device]
            argv += [] if row.sampler == "ddpm" else ["--steps", str(row.steps)]
            name = row.name[len("Sketch2Colab "):] if row.name.startswith("Sketch2Colab ") else ""
            for item in ablation_sets.get(name, ()):
                argv += ["--set", item]
            steps.append(Step(f"sample {row.key}{tag}", "sample", f"sample {row.name}", row.generated, argv))
        if row.key == STUDENT and opts.trace_clips:
            trace = row.evaluation / TRACE_FILE
            steps.append(Step(f"energy trace {row.key}{tag}", "evaluate",
                              "trace the guidance energies per solver step, guided and unguided", trace,
                              call=lambda r=row, out=trace: write_traces(
                                  r.run, p["storyboard"], p["motion"], opts.split, opts.trace_clips, out, r.seed,
                                  opts.device, steps=r.steps),
                              done=lambda r=row, out=trace: _newer(out, r.generated / "meta" / "info.json")))
        steps.append(Step(f"evaluate {row.key}{tag}", "evaluate", f"evaluate {row.name}", row.evaluation,
                          ["evaluate", "--generated", str(row.generated), "--reference", str(p["motion"]),
                           "--storyboard", str(p["storyboard"]), "--out", str(row.evaluation), "--split", opts.split,
                           "--evaluator", str(evaluator), "--label", row.name,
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
    lines = write_plots(rows, _layout(opts)["motion"], opts.split, out)
    timings = json.loads(timings_path.read_text()) if timings_path.is_file() else {}
    text = write_experiment_report(opts, timings, lines)
    print(text.split("## Table S5")[0].strip())
    print(f"wrote {out / 'report.md'} (metrics.csv, metrics.json, plots/, logs/)")
    return 0
