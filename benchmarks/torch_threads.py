"""Torch threads on a shared machine: how the demo's training step fares with 1 thread, with all
usable CPUs spinning at OpenMP barriers (libgomp's default), and with all of them sleeping
there (``OMP_WAIT_POLICY=PASSIVE``, which ``s2c`` sets unless the user chose a policy).

Builds the demo's data (``s2c synth`` + ``s2c ingest`` with the tiny config's window length),
then runs the demo's ``s2c train vqvae --config tiny`` for ``--steps`` steps in fresh
processes, cycling through the three conditions ``--repeats`` times, optionally with
``--busy`` extra spinning processes started for the measured runs. The libgomp-default runs
import torch before the CLI, so that ``s2c`` leaves the policy alone; the 1-thread runs set
``OMP_NUM_THREADS=1``.

Printed per condition: the median and range of the training time the harness logs
(``elapsed_s`` at the last step of ``metrics.csv``: the loop, the evaluation, the checkpoint),
the median CPU seconds of the whole process, and the ratio of the median training time to the
1-thread baseline measured in the same run. Before each run it prints the 1-minute load
average, because other processes on a shared machine come and go: compare the ratios within
one run, not absolute seconds across runs.

Usage: ``python benchmarks/torch_threads.py [--steps 20] [--repeats 2] [--busy 0] [--out DIR]``
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from sketch2colab.pipelines.cli import main as s2c
from sketch2colab.pipelines.cpu_share import usable_cpus
from sketch2colab.pipelines.training.experiment import load_experiment

# Each run: this code with the s2c argv after it (the first argument says whether torch loads
# before the CLI, which then cannot set the wait policy).
RUNNER = ("import sys\n"
          "if sys.argv.pop(1) == 'torch-first':\n    import torch\n"
          "from sketch2colab.pipelines.cli import main\nsys.exit(main(sys.argv[1:]))")
CONDITIONS = {  # name -> (OMP_NUM_THREADS or None for torch's default, load torch first?)
    "1 thread": ("1", True),
    "all CPUs, spinning (libgomp default)": (None, True),
    "all CPUs, passive (s2c)": (None, False),
}


def build_data(out: Path, clips: int) -> Path:
    """The demo's CORE4D motion folder: synth + ingest with the tiny window and half stride."""
    frames = load_experiment("tiny").data.clip_frames
    if s2c(["synth", "--out", str(out / "raw"), "--clips", str(clips), "--format", "core4d"]):
        raise SystemExit("synth failed")
    motion = out / "motion"
    if s2c(["ingest", "--source", "core4d", "--root", str(out / "raw" / "core4d"), "--out",
            str(motion), "--clip-frames", str(frames), "--stride", str(frames // 2)]):
        raise SystemExit("ingest failed")
    return motion


def last_elapsed(run_dir: Path) -> float:
    """``elapsed_s`` logged at the run's last evaluation."""
    with (run_dir / "metrics.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["name"] == "elapsed_s"]
    return float(max(rows, key=lambda r: int(r["step"]))["value"])


def one_run(motion: Path, run_dir: Path, condition: str, steps: int) -> tuple[float, float]:
    """(training seconds from metrics.csv, CPU seconds of the process) of one training run."""
    threads, torch_first = CONDITIONS[condition]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY")}
    if threads:
        env["OMP_NUM_THREADS"] = threads
    sets = [f"data.motion_dir={motion}", f"vqvae.train.out_dir={run_dir}", f"vqvae.train.steps={steps}",
            f"vqvae.train.eval_every={steps}", f"vqvae.train.checkpoint_every={steps}",
            f"vqvae.train.log_every={steps}"]
    argv = [sys.executable, "-c", RUNNER, "torch-first" if torch_first else "cli-first",
            "train", "vqvae", "--config", "tiny"]
    for item in sets:
        argv += ["--set", item]
    before = os.times()
    subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return last_elapsed(run_dir), cpu


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=20, help="VQ-VAE steps per run (default 20)")
    p.add_argument("--repeats", type=int, default=2, help="runs per condition (default 2)")
    p.add_argument("--clips", type=int, default=12, help="generated sequences (the demo's 12)")
    p.add_argument("--busy", type=int, default=0, help="extra spinning processes during the runs")
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    args = p.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="torch_threads_"))
    motion = build_data(out, args.clips)
    print(f"{usable_cpus()} usable CPUs; {args.steps} steps per run; {args.busy} extra busy processes")
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    results: dict[str, list[tuple[float, float]]] = {c: [] for c in CONDITIONS}
    try:
        for rep in range(args.repeats):
            for index, condition in enumerate(CONDITIONS):
                load = os.getloadavg()[0]
                train_s, cpu_s = one_run(motion, out / f"run-{rep}-{index}", condition, args.steps)
                results[condition].append((train_s, cpu_s))
                print(f"  {condition:<38} load {load:4.1f} -> train {train_s:6.1f} s, "
                      f"process CPU {cpu_s:6.1f} s", flush=True)
    finally:
        for proc in spinners:
            proc.kill()
    base = statistics.median(t for t, _ in results["1 thread"])
    print(f"\n{'condition':<38} train s: median (min-max)   CPU s   ratio to 1 thread")
    for condition, runs in results.items():
        times = [t for t, _ in runs]
        med = statistics.median(times)
        print(f"{condition:<38} {med:7.1f} ({min(times):.1f}-{max(times):.1f})"
              f"           {statistics.median(c for _, c in runs):6.1f}   {med / base:5.2f}")


if __name__ == "__main__":
    main()
