"""Benchmark: the guided student's Heun sampler against the teacher's DDPM-1000 (issue 9 §6; Supp. S5.5,
Table S6; Algorithm S1).

Goal: the guided student with Heun-30 (CTMC every 3 steps, raw energies through B_ρ, E_lat, CFG
ω = 1.6) at least 15× faster per clip than the teacher's ancestral DDPM-1000 (the paper: 1.2 s vs
14.9 s on an A100, 12.4×).

What it does, in one run, on one batch of 120-frame val storyboards (``--clips``) of the runs'
storyboard folder, on one device:

1. Runs: ``--student RUN --teacher RUN`` (the student must name a CTMC and a surrogate run), or
   ``--out WORK``: ``s2c synth`` (CORE4D format) -> ``ingest`` 120-frame clips -> ``storyboard``
   -> ``train`` vqvae, align, teacher, ctmc, surrogate and student (S = 3 sub-fields, naming
   both) with the architectures of ``--config`` (``tiny``, the default, or ``paper``) and
   ``--train-steps`` steps each (the networks' time depends on the architectures, not on the
   weights); the VQ-VAE gets ``--vqvae-steps``, because the energies' time does depend on what
   the decoder makes: an untrained one puts both people in one place, where the contact and
   penetration terms measure every capsule sample (their broadphase prunes nothing); reused
   when run again. ``--config paper`` keeps every architecture of ``configs/paper.toml`` and
   changes only how these short runs train: batch ``--train-batch`` (default 4) without loader
   workers. Its VQ-VAE learns slowly at the paper's 2e-4 (and diverged within 20 steps at the
   tiny config's 3e-3), so after the few dozen steps a CPU allows its decoder makes no people:
   the part table prints the energies at its decode and at the ground truth, so the reader
   sees what that costs the guided rows (and, at the decode, once more with the human–human
   broadphase measuring each near body sample on its own, as before ``body_gaps`` could
   measure whole frames: the baseline of that change). Why this mode: the energies cost the
   same at any U-Net width, so at the tiny widths (a velocity call a few ms) they are most of a
   guided step, while at the paper's widths the network calls and decodes are; the ratio the
   paper reports (12.4x, A100) is one of its sizes.
2. Times, each through ``s2c sample``'s own batch function (``sample_storyboards``: collate,
   lift, sample, decode), after one untimed warm-up call of the same sampler:
   the student Heun-30 and Heun-60 (CTMC + B_ρ), Heun-30 with the raw energies on the clean
   estimate (``guidance.raw_energy_at=estimate``, not the paper's line 11: that decode is the
   one the S12 distance cache makes, so a stage decodes once instead of twice), Heun-30 with the
   exact VJP (``guidance.jacobian=exact``), Heun-30 unguided (η = 0, no CTMC: the solver alone),
   and the teacher DDPM-1000 (the baseline).
3. Prints wall seconds and CPU seconds (``time.process_time``, all threads) per clip for each,
   and the ratios against DDPM-1000 (wall and CPU), with the 15× goal for Heun-30.

Threads: ``--threads`` (default 1) for torch and BLAS; the machine may be shared, so compare
the CPU column when the wall clock is disturbed.

Usage::

    python benchmarks/sampler_speed.py --out WORK [--clips 8] [--train-steps 10] [--threads 1]
    python benchmarks/sampler_speed.py --out WORK --config paper [--clips 2] [--vqvae-steps 40] [--train-steps 2]
    python benchmarks/sampler_speed.py --student RUN --teacher RUN [--clips 8] [--device cuda]
"""

from __future__ import annotations

import os
import sys

_THREADS = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
if _THREADS is None and "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS or "1"  # before numpy / torch: oversubscribed threads stall on busy cores

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from unittest import mock  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from teacher_fit import build_data  # noqa: E402

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects  # noqa: E402
from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.models.energies import sdf  # noqa: E402
from sketch2colab.models.sampler import MOTION_KEYS, exact_jacobian_transpose  # noqa: E402
from sketch2colab.pipelines.generators import load_generator  # noqa: E402
from sketch2colab.pipelines.sample_stage import SampleConfig, sample_request, sample_storyboards  # noqa: E402
from sketch2colab.pipelines.training.harness import latest_checkpoint  # noqa: E402
from sketch2colab.storyboard.shards import load_storyboard_folder  # noqa: E402

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TARGET = 15.0
STAGES = ("vqvae", "align", "teacher", "ctmc", "surrogate", "student")
ESTIMATE_ROW = "student Heun-30, CTMC + B_rho, E at estimate"


def short_run_settings(config: str, stage: str, batch: int) -> list[str]:
    """How ``config``'s ``stage`` trains in a short benchmark run (module docstring, step 1)."""
    sets = [f"{stage}.train.warmup_steps=1"]
    if config == "paper":
        sets += [f"{stage}.train.batch_size={batch}", f"{stage}.train.num_workers=0"]
    return sets


def train_runs(out: Path, sequences: int, steps: int, vqvae_steps: int, seed: int, config: str = "tiny",
               batch: int = 4) -> tuple[Path, Path]:
    """--out mode: data and every run (``config``'s architectures, ``steps`` steps each, the VQ-VAE
    ``vqvae_steps``); reused when present."""
    motion, sb = build_data(out, sequences, seed)
    runs = {stage: out / "runs" / stage for stage in STAGES}
    frozen = [f"vqvae_checkpoint={runs['vqvae']}", f"align_checkpoint={runs['align']}"]
    for stage in STAGES:
        if latest_checkpoint(runs[stage]) is not None:
            continue
        n = vqvae_steps if stage == "vqvae" else steps
        sets = [f"data.motion_dir={motion}", f"data.storyboard_dir={sb}", f"{stage}.train.out_dir={runs[stage]}",
                f"{stage}.train.steps={n}", f"{stage}.train.eval_every={n}",
                f"{stage}.train.checkpoint_every={n}", *short_run_settings(config, stage, batch)]
        if stage == "align":
            sets.append(f"align.vqvae_checkpoint={runs['vqvae']}")
        if stage not in ("vqvae", "align"):
            sets += [f"{stage}.{f}" for f in frozen]
        if stage == "student":
            sets += [f"student.teacher_checkpoint={runs['teacher']}", f"student.ctmc_checkpoint={runs['ctmc']}",
                     f"student.surrogate_checkpoint={runs['surrogate']}", "student.model.num_phases=3",
                     "student.sampling.guidance.jacobian=surrogate"]
        argv = ["train", stage, "--config", str(CONFIGS / f"{config}.toml")]
        for item in sets:
            argv += ["--set", item]
        if s2c(argv):
            raise SystemExit(f"s2c {' '.join(argv)} failed")
    return runs["student"], runs["teacher"]


def val_jobs(generator, count: int) -> tuple[list, dict]:
    """(storyboard, reference clip, 0) for the first ``count`` 120-frame val clips, and the object table."""
    motion_dir = Path(generator.data.motion_dir)
    refs = {c.clip_id: c for c in load_motion_folder(motion_dir, "val") if c.num_frames == 120}
    boards = [sb for sb in load_storyboard_folder(generator.data.storyboard_dir, "val") if sb.clip_id in refs]
    if not boards:
        raise SystemExit(f"{generator.data.storyboard_dir}: no 120-frame val storyboards")
    return [(sb, refs[sb.clip_id], 0) for sb in boards[:count]], load_motion_objects(motion_dir)


def timed(generator, jobs: list, objects: dict, sampler: str, steps: int, device: str) -> tuple[float, float]:
    """(wall s, CPU s) per clip of one batch through ``sample_storyboards``, after a 2-step warm-up."""
    config = SampleConfig(split="val", batch_size=len(jobs))

    def once(name: str, count: int) -> None:
        sample_storyboards(generator, jobs, config, name, count, None, objects)
        if device == "cuda":
            torch.cuda.synchronize()

    once("ddim" if sampler == "ddpm" else sampler, 2)
    wall, cpu = time.perf_counter(), time.process_time()
    once(sampler, steps)
    return (time.perf_counter() - wall) / len(jobs), (time.process_time() - cpu) / len(jobs)


def part_times(student, jobs: list, objects: dict, device: str, repeats: int = 3) -> dict[str, float]:
    """Wall ms of one call of each of Algorithm S1's parts on the batch at t = 0.5 (median of ``repeats``)."""
    request = sample_request(student, jobs, range(len(jobs)), "heun", 30, 1.6, objects)
    parts = student.build_sampler(request).parts
    mask = parts.entity_mask
    z = torch.randn(len(jobs), *student.latent_shape, generator=torch.Generator().manual_seed(0)).to(mask.device)
    z = z * mask[:, None, :, None]
    t = torch.full((len(jobs),), 0.5, device=mask.device)
    pi = torch.full((*z.shape[:2], student.runs.num_states), 1.0 / student.runs.num_states, device=mask.device)
    with torch.no_grad():
        motion = parts.decode(z, mask)

    truth = {k: request.batch[k].float().to(mask.device) for k in MOTION_KEYS if k in request.batch}

    def energy_and_gradient(of: dict) -> None:
        leaves = {k: v.detach().requires_grad_(k in MOTION_KEYS) for k, v in of.items()}
        energy = parts.raw_energy(leaves, t, pi)
        torch.autograd.grad(energy.sum(), [leaves[k] for k in MOTION_KEYS if k in leaves])

    def energy_and_gradient_per_sphere(of: dict) -> None:
        """The broadphase before 0093741: every near body sample measured on its own."""
        with mock.patch.object(sdf, "DENSE_FRAME_SHARE", float("inf")):
            energy_and_gradient(of)

    def exact_vjp() -> None:
        zg = z.clone().requires_grad_(True)
        m = parts.decode(zg, mask)
        exact_jacobian_transpose(zg, m, {k: torch.ones_like(m[k]) for k in MOTION_KEYS})

    grads = {k: torch.ones_like(motion[k]) for k in MOTION_KEYS}
    calls = {"velocity, CFG (2 passes)": lambda: parts.velocity(z, t, pi, None),
             "decode D(z)": lambda: parts.decode(z, mask),
             "raw energies + ∇_M (S22–S33) at D(z)": lambda: energy_and_gradient(motion),
             "raw energies + ∇_M at D(z), old broadphase": lambda: energy_and_gradient_per_sphere(motion),
             "raw energies + ∇_M on the clips' ground truth": lambda: energy_and_gradient(truth),
             "B_rho ∇_M E": lambda: parts.jacobian_transpose(z, motion, grads),
             "exact VJP (decode with graph + backward)": exact_vjp,
             "CTMC step (features + rates, S43)": lambda: parts.ctmc_step(pi, z, motion, t, 1 / 30)}
    out = {}
    for name, call in calls.items():
        times = []
        for _ in range(repeats):
            began = time.perf_counter()
            with torch.enable_grad() if name.startswith(("raw", "exact")) else torch.no_grad():
                call()
            if device == "cuda":
                torch.cuda.synchronize()
            times.append(time.perf_counter() - began)
        out[name] = 1e3 * statistics.median(times)
    return out


def describe(generator) -> str:
    m = generator.model_config
    return f"widths {list(m.widths)}, heads {m.heads}, latent {generator.latent_shape}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--student", help="a `s2c train student` run naming a CTMC and a surrogate run")
    p.add_argument("--teacher", help="a `s2c train teacher` run (default: the student's teacher)")
    p.add_argument("--out", help="build data and train every run here instead (reused when run again)")
    p.add_argument("--clips", type=int, default=8, help="val storyboards in the batch")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--config", default="tiny", choices=("tiny", "paper"),
                   help="--out: the architectures to train and time (module docstring, step 1)")
    p.add_argument("--train-batch", type=int, default=4, help="--out --config paper: training batch of the short runs")
    p.add_argument("--sequences", type=int, default=30, help="--out: generated CORE4D sequences")
    p.add_argument("--train-steps", type=int, default=10, help="--out: training steps of every run but the VQ-VAE")
    p.add_argument("--vqvae-steps", type=int, default=400,
                   help="--out: VQ-VAE steps (an untrained decoder collapses both people into one place, where "
                        "the contact and penetration energies cost ~10x more than on motion that looks like people)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.out:
        student_run, teacher_run = train_runs(Path(args.out), args.sequences, args.train_steps, args.vqvae_steps,
                                              args.seed, args.config, args.train_batch)
    elif args.student:
        student_run, teacher_run = Path(args.student), None
    else:
        p.error("give --student (and --teacher) or --out")
    student = load_generator(student_run, args.device, ["guidance.jacobian=surrogate", "guidance.ctmc=true"])
    teacher = load_generator(teacher_run or student.info["teacher_checkpoint"], args.device)
    if student.runs.ctmc is None or student.runs.surrogate is None:
        raise SystemExit(f"{student_run}: the timed student must name a CTMC and a surrogate run")
    jobs, objects = val_jobs(student, args.clips)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), device {args.device}; {len(jobs)} val "
          f"clips x 120 frames in one batch\n  student {student.folder} ({describe(student)}, S = "
          f"{student.runs.num_states}, CTMC every {student.sampling.guidance.ctmc_stride} steps, ω = 1.6)\n"
          f"  teacher {teacher.folder} ({describe(teacher)})")
    rows = [("student Heun-30, CTMC + B_rho", student, "heun", 30),
            ("student Heun-60, CTMC + B_rho", student, "heun", 60),
            (ESTIMATE_ROW, load_generator(student_run, args.device, ["guidance.jacobian=surrogate", "guidance.ctmc=true",
                                                                     "guidance.raw_energy_at=estimate"]), "heun", 30),
            ("student Heun-30, CTMC + exact VJP",
             load_generator(student_run, args.device, ["guidance.jacobian=exact"]), "heun", 30),
            ("student Heun-30, unguided, no CTMC",
             load_generator(student_run, args.device, ["guidance.jacobian=exact", "guidance.eta_raw=0",
                                                       "guidance.eta_lat=0", "guidance.ctmc=false"]), "heun", 30),
            ("teacher DDPM-1000 (baseline)", teacher, "ddpm", 1000)]
    print(f"\none call of each part of a solver step on the batch (ms, median of 3; a guided Heun step makes 2 "
          f"velocity, 4 decode (2 with the energies at the estimate), 2 energy + ∇ and 2 B_rho calls, and a CTMC "
          f"step every {student.sampling.guidance.ctmc_stride} steps):")
    for name, ms in part_times(student, jobs, objects, args.device).items():
        print(f"  {name:44}{ms:10.1f}")
    results = {}
    for name, generator, sampler, steps in rows:
        results[name] = timed(generator, jobs, objects, sampler, steps, args.device)
        print(f"  timed {name}: {results[name][0]:.3f} s wall, {results[name][1]:.3f} s CPU per clip", flush=True)
    base_wall, base_cpu = results[rows[-1][0]]
    print(f"\n{'sampler':44}{'wall s/clip':>12}{'CPU s/clip':>12}{'DDPM/this wall':>16}{'DDPM/this CPU':>15}")
    for name, (wall, cpu) in results.items():
        print(f"{name:44}{wall:12.3f}{cpu:12.3f}{base_wall / wall:15.1f}x{base_cpu / cpu:14.1f}x")
    speed = base_wall / results[rows[0][0]][0]
    print(f"\nHeun-30 guided vs DDPM-1000: {speed:.1f}x (wall), {base_cpu / results[rows[0][0]][1]:.1f}x (CPU); "
          f"goal >= {TARGET:g}x: {'met' if speed >= TARGET else 'MISSED'} (paper, A100: 12.4x)")
    speed = base_wall / results[ESTIMATE_ROW][0]
    print(f"the same with the raw energies at the clean estimate (not the paper's Algorithm S1 line 11): "
          f"{speed:.1f}x (wall), {base_cpu / results[ESTIMATE_ROW][1]:.1f}x (CPU); "
          f"goal >= {TARGET:g}x: {'met' if speed >= TARGET else 'MISSED'}")


if __name__ == "__main__":
    main()
