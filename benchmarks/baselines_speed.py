"""Table S6 on this machine: sampler steps and seconds per 120-frame clip of the Supp. S4.6
baselines next to ours, measured in the same run (issue 11).

Builds (or reuses, under ``--out``) tiny-config runs on the built-in CORE4D-format data —
VQ-VAE, aligner, teacher, Sketch2Anim-INT, RetrievAdapt and the student — each trained for a
few steps only: the DDPM and DDIM samplers' time does not depend on how well their weights are
trained, only on the model sizes (``configs/tiny.toml``'s) and the number of solver steps. The
guided student's does: its energies cost more when a barely trained decoder collapses the two
people onto each other (``sampler_speed.py --vqvae-steps`` trains the VQ-VAE longer for that
reason), so this script overstates the student's seconds and understates its ratios. Then samples
the same ``--clips`` test storyboards one clip at a time with each method's own sampler:

    Sketch2Anim-INT   DDPM, 1000 steps            (S4.6)
    RetrievAdapt      retrieval + DTW + DDIM tuner, ``retrieval_adapt.model.tuner.steps`` (5)
    COLLAGE Teacher   DDPM, 1000 steps
    Sketch2Colab      guided Heun, K = 30 and K = 60 (Algorithm S1)

and prints wall-clock and CPU seconds per clip (time.process_time: the machine is shared) and
each method's wall and CPU time over the student's K = 30 (Table S6 reports the inverse, "10 to
12 times faster"); on a loaded machine the CPU ratio is the steadier one. CPU figures of tiny models say nothing about an A100 with paper sizes; what
carries over is the ratio of solver steps and per-step cost.

Usage: ``python benchmarks/baselines_speed.py [--out DIR] [--clips 2] [--threads 1]``
"""

from __future__ import annotations

import os
import sys

_THREADS = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
if _THREADS is None and "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS or "1"  # before numpy / torch

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects  # noqa: E402
from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.pipelines.generators import load_generator  # noqa: E402
from sketch2colab.pipelines.sample_stage import SampleConfig, sample_storyboards  # noqa: E402
from sketch2colab.pipelines.training.harness import latest_checkpoint  # noqa: E402
from sketch2colab.storyboard.shards import load_storyboard_folder  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "tiny.toml")
STAGES = ("vqvae", "align", "teacher", "sketch2anim-int", "retrieval-adapt", "student")


def build_data(out: Path, sequences: int) -> tuple[Path, Path]:
    """synth (CORE4D format) -> 120-frame clips -> storyboards; reused when present."""
    raw, motion, sb = out / "raw", out / "motion", out / "storyboard"
    steps = []
    if not (raw / "core4d").is_dir():
        steps.append(["synth", "--out", str(raw), "--clips", str(sequences), "--format", "core4d"])
    if not (motion / "meta" / "info.json").is_file():
        steps.append(["ingest", "--source", "core4d", "--root", str(raw / "core4d"), "--out", str(motion),
                      "--clip-frames", "120", "--stride", "120"])
    if not (sb / "meta" / "info.json").is_file():
        steps.append(["storyboard", "--motion", str(motion), "--out", str(sb)])
    for argv in steps:
        if s2c(argv):
            raise SystemExit(f"s2c {' '.join(argv)} failed")
    return motion, sb


def train_runs(out: Path, motion: Path, sb: Path) -> dict[str, Path]:
    """A few optimiser steps of every stage (tiny sizes); runs already present are reused."""
    runs = {stage: out / "runs" / stage for stage in STAGES}
    table = {stage: stage.replace("-", "_") for stage in STAGES}
    common = [f"data.motion_dir={motion}", f"data.storyboard_dir={sb}"]
    for stage in STAGES:
        common += [f"{table[stage]}.train.out_dir={runs[stage]}", f"{table[stage]}.train.steps=3",
                   f"{table[stage]}.train.warmup_steps=1"]
        if stage not in ("vqvae", "align"):
            common += [f"{table[stage]}.vqvae_checkpoint={runs['vqvae']}",
                       f"{table[stage]}.align_checkpoint={runs['align']}"]
    common += [f"align.vqvae_checkpoint={runs['vqvae']}", f"student.teacher_checkpoint={runs['teacher']}",
               f"sketch2anim_int.backbone_checkpoint={runs['teacher']}"]
    for stage in STAGES:
        if latest_checkpoint(runs[stage]) is None:
            argv = ["train", stage, "--config", CONFIG] + [x for s in common for x in ("--set", s)]
            if s2c(argv):
                raise SystemExit(f"s2c train {stage} failed")
    return runs


def time_method(run: Path, sampler: str, steps: int, boards, refs, objects) -> tuple[float, float]:
    """(wall s, CPU s) per clip, sampling the clips one at a time."""
    generator = load_generator(run)
    config = SampleConfig(split="test", batch_size=1)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    for sb in boards:
        sample_storyboards(generator, [(sb, refs[sb.clip_id], 0)], config, sampler, steps, objects=objects)
    return (time.perf_counter() - wall0) / len(boards), (time.process_time() - cpu0) / len(boards)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/bench-baselines-speed")
    p.add_argument("--clips", type=int, default=2, help="test storyboards to sample (one at a time)")
    p.add_argument("--sequences", type=int, default=20)
    p.add_argument("--threads", default="1")
    args = p.parse_args()
    torch.set_num_threads(int(args.threads))
    out = Path(args.out)
    motion, sb = build_data(out, args.sequences)
    runs = train_runs(out, motion, sb)
    refs = {c.clip_id: c for c in load_motion_folder(motion, "test")}
    boards = [b for b in load_storyboard_folder(sb, "test") if b.clip_id in refs][:args.clips]
    objects = load_motion_objects(motion)
    ra_steps = load_generator(runs["retrieval-adapt"]).default_steps["ddim"]
    methods = [("Sketch2Anim-INT", "sketch2anim-int", "ddpm", 1000),
               ("RetrievAdapt", "retrieval-adapt", "ddim", ra_steps),
               ("COLLAGE Teacher", "teacher", "ddpm", 1000),
               ("Sketch2Colab K=30", "student", "heun", 30),
               ("Sketch2Colab K=60", "student", "heun", 60)]
    rows = []
    for name, stage, sampler, steps in methods:
        wall, cpu = time_method(runs[stage], sampler, steps, boards, refs, objects)
        rows.append((name, f"{sampler}-{steps}", wall, cpu))
        print(f"measured {name}: {wall:.2f} s wall, {cpu:.2f} s CPU per clip", flush=True)
    ours = next(r for r in rows if r[0] == "Sketch2Colab K=30")
    print(f"\nTable S6 on this machine ({len(boards)} test clips of 120 frames, one at a time, tiny config, "
          f"{args.threads} thread(s))")
    print(f"{'method':<20} {'sampler':<10} {'wall s/clip':>12} {'CPU s/clip':>11} {'wall / ours K=30':>17} "
          f"{'CPU / ours K=30':>16}")
    for name, sampler, wall, cpu in rows:
        print(f"{name:<20} {sampler:<10} {wall:>12.2f} {cpu:>11.2f} {wall / ours[2]:>17.2f} {cpu / ours[3]:>16.2f}")


if __name__ == "__main__":
    main()
