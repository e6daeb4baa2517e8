"""Which L_distill target samples better: S10 as printed, or scaled by dT/dt? (issue 9 §1; Supp. S2.2)

Eq. (S10) matches the student's v_φ = dz/dt to the teacher's PF velocity dz/dτ at τ = T(t); the
chain rule between the two clocks gives dz/dt = (dz/dτ) · dT/dt instead
(``student.objective.distill_scale_by_dtau_dt``). On the built-in CORE4D-format data this script
trains, from one tiny teacher (``configs/tiny.toml``), two tiny students with the same steps
(phase 1 only: L_RF + 0.5 L_distill, the objective the option changes) and so the same
compute: their CPU seconds are printed. Then it samples the same val storyboards with each
student (guided Heun, the run's sampling defaults) and the teacher (DDPM-1000, CFG ω = 1.6),
with the same per-clip seeds, and prints Key-2D / Traj-2D (``pipelines/evaluation/clip_metrics.py``,
÷ s_2D; lower is better) for the three, and the ratios scaled / printed.

Every training run is budgeted in CPU seconds of this process (a few-step probe measures CPU
seconds per step; the machine is shared, so wall-clock budgets would give fewer steps the busier
it is). Defaults: VQ-VAE 150, align 45, teacher 240, each student 120 CPU seconds; with data and
sampling about 15 CPU minutes. Data comes from ``teacher_fit.py``'s ``build_data``; everything
is written under ``--out`` and reused on a rerun.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/student_distill.py [--student-cpu-s 120 | --student-steps N]
[--teacher-cpu-s 240] [--vqvae-cpu-s 150] [--align-cpu-s 45] [--sequences 60] [--val-clips 16]
[--samples 4] [--out DIR] [--set KEY=VALUE]``
"""

from __future__ import annotations

import os
import sys

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from teacher_fit import build_data  # noqa: E402

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects  # noqa: E402
from sketch2colab.pipelines.evaluation.clip_metrics import clip_metrics, mean_metrics  # noqa: E402
from sketch2colab.pipelines.generators import load_generator  # noqa: E402
from sketch2colab.pipelines.sample_stage import SampleConfig, sample_storyboards  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment, run_stage  # noqa: E402
from sketch2colab.pipelines.training.harness import latest_checkpoint  # noqa: E402
from sketch2colab.storyboard.shards import load_storyboard_folder  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"
SHOWN = ("key_2d", "traj_2d", "key_3d", "traj_3d")
VARIANTS = (("printed", False), ("scaled by dT/dt", True))


def train_for_cpu(out: Path, stage: str, name: str, sets: list[str], cpu_seconds: float,
                  probe_steps: int, steps: int | None = None) -> tuple[Path, int, float]:
    """Train ``stage`` for about ``cpu_seconds`` of this process's CPU time (or exactly ``steps``).

    A probe run of ``probe_steps`` steps measures CPU seconds per step; the run then gets
    ``cpu_seconds`` worth of steps (its cosine schedule ends there).

    Returns:
        the run folder, its steps and the CPU seconds it took (NaN when reused).
    """
    run_dir = out / "runs" / name
    if latest_checkpoint(run_dir) is not None:
        step = json.loads((run_dir / "latest.json").read_text())["step"]
        print(f"{name}: reusing {run_dir} ({step} steps)")
        return run_dir, step, float("nan")
    if steps is None:
        probe = out / "runs" / f"{name}-probe-{time.strftime('%H%M%S')}"
        cpu = time.process_time()
        run_stage(stage, load_experiment(CONFIG, sets + [f"{stage}.train.out_dir={probe}",
                                                         f"{stage}.train.steps={probe_steps}"]))
        per_step = (time.process_time() - cpu) / probe_steps
        steps = max(int(cpu_seconds / per_step), 1)
        print(f"{name}: {per_step:.2f} CPU s per step in a {probe_steps}-step probe -> {steps} steps")
    every = max(steps // 4, 1)
    config = load_experiment(CONFIG, sets + [f"{stage}.train.out_dir={run_dir}", f"{stage}.train.steps={steps}",
                                             f"{stage}.train.eval_every={every}",
                                             f"{stage}.train.checkpoint_every={every}"])
    cpu, wall = time.process_time(), time.perf_counter()
    final = run_stage(stage, config)
    cpu = time.process_time() - cpu
    print(f"{name}: {steps} steps in {cpu:.0f} CPU s / {time.perf_counter() - wall:.0f} wall s; val "
          f"{json.dumps({k: round(v, 4) for k, v in final.items()})}")
    return run_dir, steps, cpu


def sample_and_score(run_dir: Path, boards: list, refs: dict, samples: int, seed: int,
                     sampler: str, steps: int | None, objects: dict) -> tuple[dict[str, float], float, float]:
    """Mean clip metrics over ``samples`` seeded samples per storyboard, and the CPU / wall seconds."""
    generator = load_generator(run_dir)
    steps = steps or generator.default_steps[sampler]
    config = SampleConfig(split="val", seed=seed, batch_size=len(boards))
    jobs = [(sb, refs[sb.clip_id], k) for k in range(samples) for sb in boards]
    cpu, wall = time.process_time(), time.perf_counter()
    clips, _ = sample_storyboards(generator, jobs, config, sampler, steps, objects=objects)  # the guidance needs the object table
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    rows = [clip_metrics(clip, refs[sb.clip_id], sb) for clip, (sb, _, _) in zip(clips, jobs)]
    return mean_metrics(rows), cpu, wall


def _arguments() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--student-cpu-s", type=float, default=120.0, help="CPU seconds per student (default 120)")
    p.add_argument("--student-steps", type=int, help="steps per student instead of --student-cpu-s")
    p.add_argument("--teacher-cpu-s", type=float, default=240.0, help="teacher CPU seconds (default 240)")
    p.add_argument("--vqvae-cpu-s", type=float, default=150.0)
    p.add_argument("--align-cpu-s", type=float, default=45.0)
    p.add_argument("--probe-steps", type=int, default=5, help="steps of each CPU-per-step probe (default 5)")
    p.add_argument("--sequences", type=int, default=60, help="generated CORE4D sequences (default 60)")
    p.add_argument("--val-clips", type=int, default=16)
    p.add_argument("--samples", type=int, default=4, help="samples per val storyboard (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="student_distill_work", help="work folder, reused across runs")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    return p.parse_args()


def main() -> None:
    args = _arguments()
    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    cpu0, wall0 = time.process_time(), time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    motion, sb_dir = build_data(out, args.sequences, args.seed)
    data = [f"data.motion_dir={motion}", f"data.storyboard_dir={sb_dir}"] + args.overrides
    vq = train_for_cpu(out, "vqvae", "vqvae", data, args.vqvae_cpu_s, args.probe_steps)[0]
    al = train_for_cpu(out, "align", "align", data + [f"align.vqvae_checkpoint={vq}"], args.align_cpu_s,
                       args.probe_steps)[0]
    runs = [f"vqvae_checkpoint={vq}", f"align_checkpoint={al}"]
    teacher = train_for_cpu(out, "teacher", "teacher", data + [f"teacher.{r}" for r in runs], args.teacher_cpu_s,
                            args.probe_steps)[0]
    student_sets = data + [f"student.{r}" for r in runs] + [f"student.teacher_checkpoint={teacher}"]
    students, steps = {}, args.student_steps
    for name, scaled in VARIANTS:  # phase 1 only (the objective the option changes), the same steps for both
        sets = student_sets + [f"student.objective.distill_scale_by_dtau_dt={str(scaled).lower()}",
                               "student.objective.phase1_steps=100000000"]
        folder = f"student-{'scaled' if scaled else 'printed'}"
        run_dir, steps, cpu = train_for_cpu(out, "student", folder, sets, args.student_cpu_s, args.probe_steps, steps)
        students[name] = (run_dir, cpu)

    refs = {c.clip_id: c for c in load_motion_folder(motion, "val")}
    boards = [sb for sb in load_storyboard_folder(sb_dir, "val") if sb.clip_id in refs][:args.val_clips]
    objects, results = load_motion_objects(motion), {}
    for name, (run_dir, _) in students.items():
        results[f"student, L_distill {name}"] = sample_and_score(run_dir, boards, refs, args.samples, args.seed,
                                                                 "heun", None, objects)
    results["teacher (DDPM-1000)"] = sample_and_score(teacher, boards, refs, args.samples, args.seed, "ddpm", None,
                                                      objects)

    print(f"\n{len(boards)} val storyboards x {args.samples} samples (120 frames, CORE4D format), Average "
          f"protocol; students: {steps} steps each ("
          + ", ".join(f"{n}: {c:.0f} CPU s" for n, (_, c) in students.items()) + ")")
    print(f"{'':34}" + "".join(f"{m:>10}" for m in SHOWN) + f"{'sample CPU s':>14}{'wall s':>9}")
    for name, (m, cpu, wall) in results.items():
        print(f"{name:34}" + "".join(f"{m[k]:>10.4f}" for k in SHOWN) + f"{cpu:>14.1f}{wall:>9.1f}")
    printed, scaled = (results[f"student, L_distill {n}"][0] for n, _ in VARIANTS)
    teacher_m = results["teacher (DDPM-1000)"][0]
    for metric in ("key_2d", "traj_2d"):
        print(f"{metric}: scaled / printed {scaled[metric] / printed[metric]:.3f} (< 1: the dT/dt variant is "
              f"better); printed / teacher {printed[metric] / teacher_m[metric]:.3f}, scaled / teacher "
              f"{scaled[metric] / teacher_m[metric]:.3f}")
    print(f"benchmark total: {time.process_time() - cpu0:.0f} CPU s, {time.perf_counter() - wall0:.0f} wall s "
          f"(this process)")


if __name__ == "__main__":
    main()
