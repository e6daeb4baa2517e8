"""Table 2 on the built-in CORE4D-format data with the tiny config, within a CPU budget (issue 10 §4).

Wraps ``s2c experiment --config tiny --ablations sampling`` (with its default ``--baselines all``:
the RetrievAdapt and Sketch2Anim-INT rows of Supp. S4.6) on the built-in generator's CORE4D
format and prints the Table 2 block of its report, then the issue's two checks, each against
its baseline measured in the same run, as a ratio:

1. the guided student against the teacher (the baseline) on Key-2D and Traj-2D: the target is
   a reduction >= 30 % (the paper: 0.032 vs 0.051 and 0.078 vs 0.140);
2. the "w/o energy" row against the full student (the baseline) on Anchor-Err and
   Penetration: the target is w/o energy worse (higher) on both.

The budget. ``--minutes`` (default 60) is split over the training stages by
:data:`BUDGET_SHARES` (0.8 of it in all, the baselines' 0.10 taken from the VQ-VAE, teacher and
student, which had 0.66 before the baselines were in the experiment) and passed to each as
``<table>.train.max_minutes`` on the CPU clock
(``max_minutes_clock = "cpu"``: this process's CPU time in the training loop, which the other
processes of a shared machine do not eat into; ``--clock wall`` for wall clock). The tiny
config's ``steps`` stay the upper bound, so a short budget stops the cosine schedule early. The rest of the budget (0.2) is left for data, sampling (DDPM-1000 on every test clip twice:
the teacher and Sketch2Anim-INT) and evaluation, which are not capped. The script prints the wall
and CPU seconds it took (``time.process_time``: the machine may be shared).

``--source union`` runs ``s2c experiment --source union`` instead (both built-in formats, ``--clips``
sequences each): the report's Tables S1, S2 and S4 are printed too. Each training-set variant
of a stage trains with that stage's budget (the teacher, CTMC, surrogate and student three times,
each baseline three times, the evaluator twice), so training takes about 1.9 x ``--minutes``.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/paper_table.py [--minutes 60] [--clock cpu|wall] [--seeds 1]
[--clips 48] [--source core4d|union] [--out DIR] [--set KEY=VALUE ...] [--report-only]``. Re-running with the same ``--out`` resumes,
but a stage its budget stopped before its ``steps`` trains for another budget (the harness's
``--resume`` continues to ``steps``); ``--report-only`` reprints an existing run's table and checks.
"""

from __future__ import annotations

import os
import sys

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "2")  # before numpy / torch are imported

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

# Share of --minutes each training stage may use, by config table (the seeded stages, the baselines
# included, share theirs over seeds); the shares sum to 0.8, what is left (0.2) covers data,
# sampling and evaluation. Sketch2Anim-INT trains only its controls on the teacher's frozen U-Net
# and RetrievAdapt is small (encoder, window tuner, velocity MLP), so they get 0.05 each.
BUDGET_SHARES = {"vqvae": 0.18, "align": 0.04, "evaluator": 0.04, "teacher": 0.21, "ctmc": 0.03,
                 "surrogate": 0.03, "student": 0.17, "sketch2anim_int": 0.05, "retrieval_adapt": 0.05}
SEEDED = ("teacher", "ctmc", "surrogate", "student", "sketch2anim_int", "retrieval_adapt")
TEACHER_ROW, RECON_ROW, NO_ENERGY = "COLLAGE teacher (DDPM-1000)", "VQ-VAE reconstruction", "Sketch2Colab w/o energy"
DIVERGED = 100.0  # a baseline this many times the VQ-VAE ceiling has diverged


def budget_overrides(minutes: float, seeds: int, clock: str = "cpu") -> list[str]:
    """``<stage>.train.max_minutes`` (on ``clock``) for every training stage from the budget."""
    out = []
    for stage, share in BUDGET_SHARES.items():
        out += [f"{stage}.train.max_minutes={minutes * share / (seeds if stage in SEEDED else 1):.4f}",
                f"{stage}.train.max_minutes_clock={clock}"]
    return out


def _mean(value) -> float:
    return float(value[0] if isinstance(value, list) else value)


def check_lines(summary: dict) -> list[str]:
    """The issue's two checks as measured (ratios against the baselines of the same run)."""
    student = next(name for name in summary if name.startswith("Sketch2Colab student"))
    lines = []
    for key, label in (("key_2d", "Key-2D"), ("traj_2d", "Traj-2D")):
        s, t = _mean(summary[student][key]), _mean(summary[TEACHER_ROW][key])
        drop = 1.0 - s / t
        verdict = "meets" if drop >= 0.30 else "misses"
        lines.append(f"check 1, {label}: student {s:.4f} vs teacher {t:.4f} (baseline): ratio {s / t:.3f}, "
                     f"{100 * drop:.1f} % lower -> {verdict} the >= 30 % target")
        ceiling = _mean(summary[RECON_ROW][key])
        if t > DIVERGED * ceiling:
            lines.append(f"  but the teacher's {label} is {t / ceiling:.3g} x the VQ-VAE reconstruction's ({ceiling:.4f}): "
                         f"its samples diverged, so this comparison says nothing about guidance")
    if NO_ENERGY not in summary:
        return lines + ["check 2: the w/o energy row was not run"]
    for key, label in (("anchor_err", "Anchor-Err"), ("penetration", "Penetration")):
        a, f = _mean(summary[NO_ENERGY][key]), _mean(summary[student][key])
        verdict = "worse, as the target" if a > f else "not worse: the target does not hold"
        if a == f:
            verdict += " (identical rows: eta_raw = 0 changed nothing in this sampler)"
        ratio = f"ratio {a / f:.3f}" if f else "full row 0"
        lines.append(f"check 2, {label}: w/o energy {a:.5f} vs full {f:.5f} (baseline): {ratio} -> {verdict}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="training budget, minutes (default 60)")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu", help="budget clock (default cpu)")
    parser.add_argument("--seeds", type=int, default=1, help="seeds (default 1; the paper's 3 triple the cost)")
    parser.add_argument("--clips", type=int, default=48, help="built-in sequences (default 48)")
    parser.add_argument("--source", choices=("core4d", "union"), default="core4d",
                        help="core4d (default) or union: also the training-set Tables S1, S2, S4")
    parser.add_argument("--out", default="", help="experiment folder (default: a temporary one)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--report-only", action="store_true",
                        help="only rewrite and print the report of an existing --out (no training, no sampling)")
    args = parser.parse_args(argv)

    from sketch2colab.pipelines.cli import main as s2c

    out = Path(args.out or tempfile.mkdtemp(prefix="paper-table-"))
    command = ["experiment", "--config", "tiny", "--out", str(out), "--seeds", str(args.seeds), "--clips",
               str(args.clips), "--ablations", "sampling", "--source", args.source]
    for item in budget_overrides(args.minutes, args.seeds, args.clock) + args.overrides:
        command += ["--set", item]
    if args.report_only:
        command += ["--stages", "report"]
    print(f"budget {args.minutes:g} {args.clock} min of training; threads {os.environ['OMP_NUM_THREADS']}\n$ s2c {' '.join(command)}",
          flush=True)
    wall, cpu = time.perf_counter(), time.process_time()
    status = s2c(command)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if status:
        return status
    report = (out / "report.md").read_text()
    print("\n" + report.split("## Table S5")[0].split("## Table 2: main results")[1].strip())
    summary = json.loads((out / "metrics.json").read_text())["summary"]
    print("\n" + "\n".join(check_lines(summary)))
    print(f"\nwall {wall:.0f} s, CPU {cpu:.0f} s (time.process_time, this process's threads); report: "
          f"{out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
