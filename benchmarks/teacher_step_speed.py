"""Teacher (and student) training steps per CPU second with ``configs/tiny.toml`` (issues 8, 9: the step's cost).

Trains the tiny teacher with the real harness (``harness.fit`` on ``TeacherStage``: loader,
frozen encoder and aligner, self-conditioning, forward, backward, AdamW, EMA) for ``--seconds``
CPU seconds of the training loop (``train.max_minutes_clock = "cpu"``) and prints the steps done
per CPU second, in ``--rounds`` rounds, with the median; ``--stage student`` does the same for
the student distilled from ``DIR/runs/teacher`` (phase 1 only at this length: L_RF + L_distill,
the teacher's PF velocity every step). It reads the folders ``benchmarks/teacher_fit.py --out
DIR`` leaves (``DIR/motion``, ``DIR/storyboard``, ``DIR/runs/{vqvae,align,teacher}``), so the
teacher_fit data and frozen runs are the ones measured.

Runs on older checkouts too (it uses only ``load_experiment``, ``run_stage``, ``TeacherStage``): run
it from each checkout with the same ``--fit-dir`` to measure the code before and after a change.
``--breakdown STEPS`` also prints where a step's CPU time goes (the DataLoader's batch, the
stage's inputs — z_0 and the lifted storyboard —, the teacher's loss with its self-conditioning
pass, backward, AdamW), mean over STEPS steps after one epoch of warm-up, and the memory the
stage's frozen-input cache then holds per clip.

Usage: ``python benchmarks/teacher_step_speed.py --fit-dir DIR [--stage teacher|student] [--seconds 60] [--rounds 3]
[--threads 1] [--breakdown 20] [--set teacher.train.batch_size=8 ...]``
"""

from __future__ import annotations

import os
import sys

_THREADS = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
if _THREADS is None and "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS or "1"  # before numpy / torch are imported

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from sketch2colab.pipelines.training.experiment import load_experiment, run_stage  # noqa: E402
from sketch2colab.pipelines.training.stage_teacher import TeacherStage  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"


def _sets(fit_dir: Path, overrides: list[str]) -> list[str]:
    runs = fit_dir / "runs"
    frozen = [f"{stage}.{key}_checkpoint={runs / key}"
              for stage in ("teacher", "student") for key in ("vqvae", "align")]
    return [f"data.motion_dir={fit_dir / 'motion'}", f"data.storyboard_dir={fit_dir / 'storyboard'}", *frozen,
            f"student.teacher_checkpoint={runs / 'teacher'}", *overrides]


def steps_per_cpu_s(stage: str, fit_dir: Path, work: Path, seconds: float, overrides: list[str]) -> float:
    """Steps of one fresh tiny ``stage`` run per CPU second of its training loop."""
    run_dir = Path(tempfile.mkdtemp(prefix=f"{stage}-", dir=work))
    train = {"out_dir": run_dir, "steps": 10000000, "eval_every": 10000000, "checkpoint_every": 10000000,
             "max_minutes_clock": "cpu", "max_minutes": seconds / 60}
    config = load_experiment(CONFIG, _sets(fit_dir, [f"{stage}.train.{k}={v}" for k, v in train.items()] + overrides))
    run_stage(stage, config)
    return json.loads((run_dir / "latest.json").read_text())["step"] / seconds


def step_breakdown(fit_dir: Path, steps: int, overrides: list[str]) -> tuple[dict[str, float], list[int]]:
    """CPU ms per training step of each part, mean over ``steps`` steps after one epoch of warm-up;
    the stage's own pieces with a plain AdamW (no harness: gradient clipping and EMA not in it).
    Also the bytes per clip its frozen-input cache holds after the epoch ([] on checkouts without one)."""
    config = load_experiment(CONFIG, _sets(fit_dir, overrides))
    stage = TeacherStage(config.data, config.teacher)
    torch.manual_seed(0)
    model = stage.build_model().train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    loader = stage.build_loader("train")
    warmup = math.ceil(len(loader.dataset) / loader.batch_size)
    totals: dict[str, float] = {}
    batches = iter(loader)
    for i in range(warmup + steps):
        marks = [("start", time.process_time())]
        try:
            batch = next(batches)
        except StopIteration:
            batches = iter(loader)
            batch = next(batches)
        marks.append(("batch", time.process_time()))
        z0, cond = stage._inputs(batch, torch.device("cpu"))
        marks.append(("inputs", time.process_time()))
        loss, _ = model.loss(z0, cond, batch["entity_mask"], stage.frozen.decoder.decode)
        marks.append(("loss", time.process_time()))
        optimizer.zero_grad()
        loss.backward()
        marks.append(("backward", time.process_time()))
        optimizer.step()
        marks.append(("AdamW", time.process_time()))
        if i >= warmup:
            for (_, t0), (name, t1) in zip(marks, marks[1:]):
                totals[name] = totals.get(name, 0.0) + 1000.0 * (t1 - t0) / steps
    cache = getattr(stage, "inputs_cache", None)
    return totals, cache.row_bytes() if cache is not None else []


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fit-dir", required=True, help="a benchmarks/teacher_fit.py --out folder")
    p.add_argument("--stage", choices=("teacher", "student"), default="teacher")
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    p.add_argument("--seconds", type=float, default=60.0, help="CPU seconds of training per measurement")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--breakdown", type=int, default=0, metavar="STEPS",
                   help="also print CPU ms per part of a teacher step, mean over STEPS steps")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    fit_dir = Path(args.fit_dir)
    for sub in ("motion", "storyboard", "runs/vqvae", "runs/align") + (("runs/teacher",) * (args.stage == "student")):
        if not (fit_dir / sub).is_dir():
            raise SystemExit(f"{fit_dir / sub}: missing; run benchmarks/teacher_fit.py --out {fit_dir} first")
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="teacher_speed_"))
    work.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=CONFIG.parent).stdout.strip() or "?"
    print(f"{args.stage} steps; checkout {commit}; data {fit_dir}; {torch.get_num_threads()} threads; "
          f"{args.seconds:g} CPU s per measurement; load average {os.getloadavg()[0]:.1f}")
    rates = []
    for r in range(args.rounds):
        rates.append(steps_per_cpu_s(args.stage, fit_dir, work, args.seconds, args.overrides))
        print(f"round {r + 1}: {rates[-1]:.3f} steps per CPU s", flush=True)
    print(f"median {statistics.median(rates):.3f} steps per CPU s over {args.rounds} rounds: "
          + " ".join(f"{x:.3f}" for x in rates))
    if args.breakdown and args.stage == "teacher":
        parts, row_bytes = step_breakdown(fit_dir, args.breakdown, args.overrides)
        total = sum(parts.values())
        print(f"\nCPU ms per step by part (mean of {args.breakdown} steps after one epoch, no harness), "
              f"total {total:.0f}")
        for part, ms in parts.items():
            print(f"  {part:<9} {ms:7.1f} ms  {100 * ms / total:5.1f} %")
        if row_bytes:
            kb = [b / 1e3 for b in row_bytes]
            print(f"frozen-input cache: {len(kb)} clips, {min(kb):.1f}–{max(kb):.1f} kB per clip "
                  f"(mean {sum(kb) / len(kb):.1f})")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
