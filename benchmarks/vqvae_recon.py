"""VQ-VAE reconstruction with ``configs/tiny.toml`` on CPU (issues 5, 16; Supp. S1, S2.3).

Targets, on whole 120-frame val clips (what later stages encode and decode):
    val MPJPE <= 50 mm, and decoded / ground-truth mean |Δ²p| <= 1.5 (the decode does not
    jitter), within 10 minutes of training on 2 CPU cores.

Builds the built-in data (``s2c synth --format core4d`` -> ``s2c ingest`` into 120-frame clips,
stride 60, as ``s2c demo`` does: 160 sequences give 128 train and 8 val clips of the paper's
80/5/15 split; the tiny config trains on 40-frame windows cut from the train clips), trains the
VQ-VAE with the real harness (``harness.fit``, EMA weights evaluated) and prints the figures
below. The tiny config's cosine learning-rate schedule ends at ``train.steps``, so unless
``--steps`` is given a 30 s calibration run first measures this machine's training speed and
``train.steps`` is set to 90 % of what fits the budget (the only change to the tiny config
besides paths and eval_every).

The budget is wall-clock minutes (``--clock wall``, the default: training stops after
``--minutes``) or CPU minutes of this process (``--clock cpu``: steps are calibrated per CPU
second and the run is not cut by the wall clock), which does not depend on what else runs on
a shared machine.

1. val MPJPE (mm) and the |Δ²p| ratio over training time, one line per evaluation;
2. the final val figures: MPJPE (mm), mean |Δ²p| decoded and true (mm/frame²) and their ratio,
   object position error (mm), codebook usage and perplexity per level;
3. baselines measured on the same val clips in this run, with the model's ratio to them:
   the *mean pose* (every feature channel at its training mean, i.e. decoding nothing) and the
   *untrained* model (the same seed's initial weights, codebooks k-means initialised on one
   training batch).

Threads: torch and BLAS/OpenMP use ``--threads`` (default 1: on a 2-core machine that others
share, two threads that wait for each other run many times slower than one; use 2 on an idle
machine). The machine's load average is printed at the start and the end.

Usage: ``python benchmarks/vqvae_recon.py [--minutes 10] [--clock wall|cpu] [--sequences 160]
[--threads 1] [--steps N] [--out DIR] [--set vqvae.train.lr=1e-3 ...]``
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
import csv  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from sketch2colab.models.features import unpack_motion  # noqa: E402
from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment  # noqa: E402
from sketch2colab.pipelines.training.harness import fit  # noqa: E402
from sketch2colab.pipelines.training.stage_vqvae import (VQVAEStage, evaluate_reconstruction, mean_errors_mm,  # noqa: E402
                                                         motion_errors)

TARGET_MPJPE_MM = 50.0
TARGET_ACCEL_RATIO = 1.5
STEPS_MARGIN = 0.9  # of the calibrated steps/s x budget: room for evaluations and load changes
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"


def build_data(out: Path, sequences: int, seed: int, clip_frames: int) -> Path:
    """synth (CORE4D format) -> ingest into ``clip_frames``-frame clips with stride clip_frames / 2,
    as ``s2c demo`` does: each clip is canonicalised at its start like the clips later stages
    generate. Reuses the folders a previous run left in ``out``."""
    raw, motion = out / f"raw-{sequences}-{seed}", out / f"motion-{sequences}-{seed}-{clip_frames}"
    if not (raw / "core4d").is_dir():
        if s2c(["synth", "--out", str(raw), "--clips", str(sequences), "--seed", str(seed), "--format", "core4d"]):
            raise SystemExit("s2c synth failed")
    if s2c(["ingest", "--source", "core4d", "--root", str(raw / "core4d"), "--out", str(motion),
            "--clip-frames", str(clip_frames), "--stride", str(clip_frames // 2), "--seed", str(seed)]):
        raise SystemExit("s2c ingest failed")
    return motion


@torch.no_grad()
def mean_pose_errors(stage: VQVAEStage) -> dict[str, float]:
    """Val errors of predicting every feature at its training mean (normalised features = 0)."""
    c = stage.config.model
    mean, std = stage.stats.slot_tensors(c.max_humans, c.max_objects)
    errors = [motion_errors(unpack_motion(torch.zeros_like(b["features"]), mean, std, c.max_humans), b, c.max_humans)
              for b in stage.build_loader("val")]
    return mean_errors_mm(errors)


@torch.no_grad()
def untrained_errors(stage: VQVAEStage) -> dict[str, float]:
    """Val errors of the seed's initial weights, codebooks k-means initialised on one train batch."""
    torch.manual_seed(stage.train.seed)
    model = stage.build_model()
    batch = next(iter(stage.build_loader("train")))
    model.train()(batch["features"], batch["entity_mask"])  # k-means init (and one EMA codebook update)
    return evaluate_reconstruction(model.eval(), stage.build_loader("val"), stage.stats)


def calibrate_steps_per_s(motion: Path, out: Path, seconds: float, overrides: list[str]) -> tuple[float, float]:
    """Training steps per wall-clock second and per CPU second of this process, of this config on
    this machine now: a throwaway run of ``seconds``."""
    run_dir = out / f"calibration-{time.strftime('%Y%m%d-%H%M%S')}"
    config = load_experiment(CONFIG, [f"data.motion_dir={motion}", f"vqvae.train.out_dir={run_dir}",
                                      "vqvae.train.steps=10000000", "vqvae.train.eval_every=10000000",
                                      "vqvae.train.checkpoint_every=10000000",
                                      f"vqvae.train.max_minutes={seconds / 60}", *overrides])
    stage = VQVAEStage(config.data, config.vqvae)
    cpu0 = time.process_time()
    fit(stage)
    cpu = time.process_time() - cpu0
    # max_minutes times the training loop only (set-up excluded), as in the real run
    steps = json.loads((run_dir / "latest.json").read_text())["step"]
    return steps / seconds, steps / max(cpu, 1e-9)


def read_curve(run_dir: Path) -> list[tuple[int, float, float, float]]:
    """(step, elapsed_s, val MPJPE mm, val |Δ²p| ratio) at each evaluation, from metrics.csv."""
    vals, ratios, times = {}, {}, {}
    with (run_dir / "metrics.csv").open(newline="") as f:
        for r in csv.DictReader(f):
            if r["split"] == "val" and r["name"] == "mpjpe_mm":
                vals[int(r["step"])] = float(r["value"])
            elif r["split"] == "val" and r["name"] == "accel_ratio":
                ratios[int(r["step"])] = float(r["value"])
            elif r["split"] == "time" and r["name"] == "elapsed_s":
                times[int(r["step"])] = float(r["value"])
    return [(s, times.get(s, float("nan")), vals[s], ratios.get(s, float("nan"))) for s in sorted(vals)]


def _parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="training budget in minutes (default 10)")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="what --minutes counts: wall-clock time (default) or this process's CPU time")
    p.add_argument("--sequences", type=int, default=160, help="generated CORE4D sequences (default 160)")
    p.add_argument("--threads", type=int, default=1, help="torch / BLAS threads (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=250, help="steps between val evaluations (default 250)")
    p.add_argument("--steps", type=int, default=0,
                   help="train.steps (default 0: as many as fit the budget, from a calibration run)")
    p.add_argument("--calibrate-s", type=float, default=30.0, help="length of the calibration run, s")
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra config overrides, e.g. --set vqvae.train.lr=2e-3")
    return p.parse_args()


def _load() -> str:
    return "load average " + " / ".join(f"{x:.1f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)"


def _print_results(args, stage, final, curve, wall, cpu, baselines, val_items) -> None:
    print("\nval figures over training time (EMA weights, whole 120-frame val clips)")
    print(f"{'step':>6} {'elapsed s':>10} {'MPJPE mm':>9} {'|Δ²p| ratio':>12}")
    for step, elapsed, mpjpe, ratio in curve:
        print(f"{step:>6} {elapsed:>10.0f} {mpjpe:>9.1f} {ratio:>12.2f}")
    steps = curve[-1][0] if curve else 0
    print(f"\ntrained {steps} steps in {wall:.0f} s wall ({steps / max(wall, 1e-9):.2f} steps/s), "
          f"{cpu:.0f} s CPU of this process ({cpu / max(wall, 1e-9):.2f} cores busy on average); {_load()}")
    print(stage.describe(final))
    print(f"\nbaselines on the same {val_items} val clips (measured in this run):")
    for name, base in baselines:
        line = f"  {name:<16} MPJPE {base['mpjpe_mm']:7.1f} mm"
        if "object_position_error_mm" in base:
            line += f", object position error {base['object_position_error_mm']:7.1f} mm"
        print(line + f"; trained / baseline MPJPE = {final['mpjpe_mm'] / base['mpjpe_mm']:.3f}")
    budget = f"{args.minutes:g} {args.clock} min"
    verdict = "met" if final["mpjpe_mm"] <= TARGET_MPJPE_MM else "MISSED"
    print(f"\ntarget val MPJPE <= {TARGET_MPJPE_MM:g} mm within {budget}: {verdict} ({final['mpjpe_mm']:.1f} mm)")
    verdict = "met" if final["accel_ratio"] <= TARGET_ACCEL_RATIO else "MISSED"
    print(f"target decoded / true mean |Δ²p| <= {TARGET_ACCEL_RATIO:g}: {verdict} ({final['accel_ratio']:.2f}: "
          f"{final['accel_mm']:.2f} vs {final['accel_gt_mm']:.2f} mm/frame²)")


def main() -> None:
    args = _parse()
    torch.set_num_threads(args.threads)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vqvae_recon_"))
    out.mkdir(parents=True, exist_ok=True)
    print(f"start: {_load()}; {torch.get_num_threads()} threads")

    started = time.perf_counter()
    frames = load_experiment(CONFIG, args.overrides).data.clip_frames
    motion = build_data(out, args.sequences, args.seed, frames)
    print(f"data: {motion} (built in {time.perf_counter() - started:.0f} s)")
    steps = args.steps
    if steps == 0:  # the LR schedule runs to train.steps, so pick the steps that fit the budget
        per_wall, per_cpu = calibrate_steps_per_s(motion, out, args.calibrate_s, args.overrides)
        rate = per_wall if args.clock == "wall" else per_cpu
        steps = max(int(STEPS_MARGIN * rate * 60.0 * args.minutes), 1)
        print(f"calibration: {per_wall:.2f} steps per wall s, {per_cpu:.2f} per CPU s over {args.calibrate_s:g} s "
              f"-> train.steps = {steps} ({STEPS_MARGIN:.0%} of {args.minutes:g} {args.clock} min at that rate)")
    run_dir = out / f"run-{time.strftime('%Y%m%d-%H%M%S')}"
    wall_limit = args.minutes if args.clock == "wall" else 0.0
    config = load_experiment(CONFIG, [f"data.motion_dir={motion}", f"vqvae.train.out_dir={run_dir}",
                                      f"vqvae.train.max_minutes={wall_limit}", f"vqvae.train.steps={steps}",
                                      f"vqvae.train.eval_every={args.eval_every}", *args.overrides])
    stage = VQVAEStage(config.data, config.vqvae)
    m, t = config.vqvae.model, config.vqvae.train
    train_items, val_items = len(stage.build_loader("train").dataset), len(stage.build_loader("val").dataset)
    print(f"config: {CONFIG.name} + {args.overrides or 'no overrides'}; width {m.width}, d {m.latent_dim}, "
          f"codebooks {list(m.codebook_sizes)}, batch {t.batch_size}, lr {t.lr}, steps <= {t.steps}")
    print(f"items: {train_items} train windows of {config.data.window_frames} frames, {val_items} val clips of "
          f"{config.data.clip_frames} frames; budget {args.minutes:g} {args.clock} min")

    baselines = (("mean pose", mean_pose_errors(stage)), ("untrained model", untrained_errors(stage)))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    final = fit(stage)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    _print_results(args, stage, final, read_curve(run_dir), wall, cpu, baselines, val_items)
    print(f"run folder: {run_dir}")


if __name__ == "__main__":
    main()
