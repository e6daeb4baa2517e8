"""``s2c demo``: the whole chain on the built-in data with the tiny config, in one folder.

Runs, through the same code paths as the individual commands (each step is printed as the
``s2c`` command it runs, so a user can paste it to repeat or vary that step by hand: paths
as given to ``--out``, the config by its bundled name, ``--resume`` on training commands)::

    synth (CORE4D + InterHuman formats) -> ingest both -> storyboard (CORE4D clips)
      -> render one strip -> train vqvae -> align -> teacher -> ctmc -> surrogate -> student
      -> evaluator (a few steps each) -> sample the test split with the student
      -> evaluate -> render one generated clip (gif) next to its reference and its storyboard strip

and ends by printing the evaluation's table (``report/report.md``).

Re-running with the same ``--out`` resumes: finished stages are reused, training continues
from its checkpoints (``--resume``; a finished run says so and trains nothing). The demo ends
by printing its wall-clock and CPU seconds (how README.md's demo time is measured).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import time
from pathlib import Path
from typing import Callable

from sketch2colab.datasets.errors import S2CError


# Training steps of the stages after align (the demo shows the chain; benchmarks/paper_table.py the quality).
DEFAULT_STEPS = {"teacher": 60, "ctmc": 20, "surrogate": 20, "student": 40, "evaluator": 40}
FROZEN_STAGES = ("teacher", "ctmc", "surrogate", "student")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="run the whole chain on the built-in data (tiny config)",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, metavar="DIR", help="folder for every stage's output")
    p.add_argument("--clips", type=int, default=12, help="generated sequences per format (default 12)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", default="tiny", help="training config (default: the bundled tiny)")
    p.add_argument("--vqvae-steps", type=int, default=150, help="VQ-VAE training steps (default 150)")
    p.add_argument("--align-steps", type=int, default=60, help="alignment training steps (default 60)")
    for stage, steps in DEFAULT_STEPS.items():
        p.add_argument(f"--{stage}-steps", type=int, default=steps, help=f"{stage} training steps (default {steps})")
    p.add_argument("--sample-steps", type=int, default=10, help="the student's Heun steps when sampling (default 10)")
    p.add_argument("--workers", type=int, default=1, help="storyboard worker processes")
    p.set_defaults(func=run)


def _plan(args: argparse.Namespace, out: Path) -> list[tuple[str, list[str]]]:
    """The demo's steps as (title, s2c argv) pairs; training steps always pass ``--resume``
    (a fresh run starts at step 0), so every printed command can be pasted again."""
    counts = [args.clips, args.vqvae_steps, args.align_steps, args.workers, args.sample_steps,
              *(getattr(args, f"{stage}_steps") for stage in DEFAULT_STEPS)]
    if min(counts) < 1:
        raise S2CError("--clips, --workers and every --*-steps must be >= 1")
    from sketch2colab.pipelines.training.experiment import load_experiment

    config = load_experiment(args.config)
    frames = config.data.clip_frames  # N: the clips align and later stages train on
    raw, motion, sb, runs = out / "raw", out / "motion", out / "storyboard", out / "runs"
    data = [f"data.motion_dir={motion / 'core4d'}", f"data.storyboard_dir={sb / 'core4d'}"]

    def train(stage: str, steps: int, extra: list[str]) -> list[str]:
        run_dir = runs / stage
        every = max(1, steps // 3)
        sets = data + extra + [f"{stage}.train.out_dir={run_dir}", f"{stage}.train.steps={steps}",
                               f"{stage}.train.eval_every={steps}", f"{stage}.train.log_every={every}",
                               f"{stage}.train.checkpoint_every={steps}"]
        argv = ["train", stage, "--config", args.config]
        for item in sets:
            argv += ["--set", item]
        return argv + ["--resume"]

    plan: list[tuple[str, list[str] | Callable[[], list[str]]]] = [
        ("generate the built-in dataset in CORE4D and InterHuman formats",
         ["synth", "--out", str(raw), "--clips", str(args.clips), "--seed", str(args.seed),
          "--format", "both"])]
    for source in ("core4d", "interhuman"):
        plan.append((f"ingest the {source} folder into motion shards",
                     ["ingest", "--source", source, "--root", str(raw / source),
                      "--out", str(motion / source), "--clip-frames", str(frames),
                      "--stride", str(frames // 2), "--seed", str(args.seed)]))
    plan += [
        ("synthesize storyboards for the CORE4D clips",
         ["storyboard", "--motion", str(motion / "core4d"), "--out", str(sb / "core4d"),
          "--workers", str(args.workers), "--seed", str(args.seed)]),
        ("render one storyboard strip",  # argv needs a clip id, known once storyboards exist
         lambda: ["render", "--storyboard", str(sb / "core4d"), "--clip", _first_clip(sb / "core4d"),
                  "--out", str(out / "strip.png")]),
        ("train the hierarchical VQ-VAE", train("vqvae", args.vqvae_steps, [])),
        ("train the 2D/3D alignment encoders",
         train("align", args.align_steps, [f"align.vqvae_checkpoint={runs / 'vqvae'}"])),
    ]
    frozen = {stage: [f"{stage}.vqvae_checkpoint={runs / 'vqvae'}", f"{stage}.align_checkpoint={runs / 'align'}"]
              for stage in FROZEN_STAGES}
    frozen["student"] += [f"student.{name}_checkpoint={runs / name}" for name in ("teacher", "ctmc", "surrogate")]
    frozen["student"].append(f"student.model.num_phases={config.ctmc.model.num_states}")  # S of its CTMC (S44)
    titles = {"teacher": "train the diffusion teacher", "ctmc": "train the CTMC phase scheduler",
              "surrogate": "train the Jacobian surrogate", "student": "distil the rectified-flow student",
              "evaluator": "train the text-motion evaluator (for FID, R-Precision, MM Dist)"}
    for stage in DEFAULT_STEPS:
        plan.append((titles[stage], train(stage, getattr(args, f"{stage}_steps"), frozen.get(stage, []))))
    return plan + _generation_plan(args, out)


def _generation_plan(args: argparse.Namespace, out: Path) -> list[tuple[str, list[str] | Callable[[], list[str]]]]:
    """Sample the test split with the student, evaluate it, render one generated clip."""
    motion, sb, runs, gen = out / "motion" / "core4d", out / "storyboard" / "core4d", out / "runs", out / "generated"
    label = f"Sketch2Colab student (Heun-{args.sample_steps})"
    return [
        ("sample the test storyboards with the student (guided Heun)",
         ["sample", "--checkpoint", str(runs / "student"), "--storyboard", str(sb), "--out", str(gen), "--split", "test",
          "--steps", str(args.sample_steps), "--seed", str(args.seed)]),
        ("evaluate the generated motion (the paper's columns, ground truth for reference)",
         ["evaluate", "--generated", str(gen), "--reference", str(motion), "--storyboard", str(sb), "--out",
          str(out / "report"), "--split", "test", "--evaluator", str(runs / "evaluator"), "--label", label]),
        ("render one generated clip next to its reference, under its storyboard's strokes",
         lambda: ["render", "--motion", str(gen), "--clip", _first_clip(sb, "test"), "--reference", str(motion),
                  "--storyboard", str(sb), "--out", str(out / "clip.gif"), "--panel-size", "160"]),
        ("render that clip's storyboard strip (what the student was given)",
         lambda: ["render", "--storyboard", str(sb), "--clip", _first_clip(sb, "test"), "--out",
                  str(out / "clip_strip.png"), "--panel-size", "160"]),
    ]


def _first_clip(sb_dir: Path, split: str | None = None) -> str:
    """A clip id of the storyboard folder (the first row of the first shard of ``split``, or train first)."""
    from sketch2colab.storyboard.shards import load_storyboard_folder

    for board in load_storyboard_folder(sb_dir, split):
        return board.clip_id
    raise S2CError(f"{sb_dir}: no storyboards were written; see {sb_dir / 'meta' / 'skipped.json'}")


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished child processes."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def final_val_metrics(run_dir: Path) -> dict[str, float]:
    """The val scalars logged at the last evaluated step of a run (from its metrics.csv)."""
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return {}
    with path.open(newline="") as handle:
        rows = [r for r in csv.DictReader(handle) if r.get("split") == "val"]
    if not rows:
        return {}
    last = max(int(r["step"]) for r in rows)
    return {r["name"]: round(float(r["value"]), 4) for r in rows if int(r["step"]) == last}


def run(args: argparse.Namespace) -> int:
    from sketch2colab.pipelines.cli import main as s2c
    out = Path(args.out)
    plan = _plan(args, out)
    started, cpu_started = time.perf_counter(), _cpu_seconds()
    for index, (title, argv) in enumerate(plan, 1):
        argv = argv() if callable(argv) else argv
        print(f"\n[{index}/{len(plan)}] {title}\n$ s2c {shlex.join(argv)}", flush=True)
        status = s2c(argv)
        if status:
            return status
    print(f"\ndemo finished in {time.perf_counter() - started:.0f} s wall clock, "
          f"{_cpu_seconds() - cpu_started:.0f} s CPU (this process and its workers); outputs in {out}:")
    for name, what in (("raw", "generated raw datasets (CORE4D-Real and InterHuman layouts)"),
                       ("motion", "motion shard folders, one per source (s2c info DIR)"),
                       ("storyboard", "storyboard shard folder of the CORE4D clips"),
                       ("strip.png", "one rendered storyboard strip"),
                       ("runs", "checkpoints, metrics.csv and resolved configs of every training stage"),
                       ("generated", "the student's motion for the test storyboards (generated motion shards)"),
                       ("report", "metrics.json, metrics.csv, report.md of the evaluation"),
                       ("clip.gif", "one generated clip next to its reference"),
                       ("clip_strip.png", "the storyboard strip that clip was generated from")):
        print(f"  {out / name}: {what}")
    for stage in ("vqvae", "align", *DEFAULT_STEPS):
        print(f"  {stage} val figures: {json.dumps(final_val_metrics(out / 'runs' / stage))}")
    print("\n" + (out / "report" / "report.md").read_text().split("Further figures:")[0].strip())
    return 0
