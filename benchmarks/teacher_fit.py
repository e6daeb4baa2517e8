"""Does the diffusion teacher use its storyboards? (issue 8; Supp. S2.2, S4.2, S4.5)

Trains the tiny teacher (``configs/tiny.toml``) on the built-in CORE4D-format data within a
CPU budget (default 15 minutes of this process's CPU time; ``--clock wall`` for wall clock), samples the val split with DDPM-1000
and CFG ω = 1.6 (``--guidance-weight``; S4.4's range is 1.4–1.8), and prints on the same val clips:

    (a) the teacher conditioned on each clip's own storyboard,
    (b) the same teacher given the storyboards rolled by one clip (clip i generated from
        storyboard i + 1, evaluated against storyboard and reference i). Samples are seeded
        per conditioning storyboard (``s2c sample``'s rule), so these are (a)'s samples rolled by
        one (up to the float rounding of another batch): (b) scores them so instead of sampling
        them again, and its foot-skate, which does not look at the storyboard, equals (a)'s,
    (c) the VQ-VAE reconstruction of the ground truth (the ceiling of anything decoded),
    (d) the ground truth itself (its storyboard's own errors: the drawing's perturbation; its
        foot-skate: what planted feet score),
    (e) the same teacher on its own storyboards with deterministic DDIM-50 (the same ε-network
        without the ancestral sampler's injected noise: what of the foot-skate the sampler adds),

Key-2D, Key-3D, Traj-2D, Traj-3D (``pipelines/evaluation/clip_metrics.py``) and foot-skate,
then the ratios b / a (target >= 2 on Key-2D and Traj-2D: the conditions are used) and
a / c on foot-skate (target <= 1.5). Below the table, what the foot-skate ratio is made of for
rows (a), (c), (d), (e) (``foot_profile``): the share of foot-steps whose toe is below the metric's
5 cm contact height, the mean toe height, and the mean horizontal toe speed of those low steps —
feet that drag through a lowered swing count as skating, planted ones do not; then how much the
motion moves (``motion_profile``): how high the toes lift (95th percentile of toe height), the
pelvis's mean horizontal speed and the mean joint acceleration |Δ²p|. Samples that move less
than the ground truth on all three are damped towards the mean motion, the usual failure of an
under-trained generator, and their feet shuffle: they travel low enough to count as contact.

Prerequisites come from ``--vqvae RUN`` / ``--align RUN`` when given (e.g. the runs of
``benchmarks/vqvae_recon.py``), otherwise they are trained here first with their own budgets
(``--vqvae-minutes``, ``--align-minutes``). Each training run's steps are set from two short
calibration runs so its cosine schedule ends inside its budget (``train_within``), and the run
is cut at the budget on the same clock.
Everything is written under ``--out`` and reused when the script is run again.

Usage: ``python benchmarks/teacher_fit.py [--minutes 15] [--clock cpu|wall] [--sequences 200] [--threads 1]
[--vqvae RUN] [--align RUN] [--out DIR] [--val-clips 24] [--guidance-weight 1.6] [--set teacher.train.lr=...]``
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
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sketch2colab.datasets.motion_shards import load_motion_folder  # noqa: E402
from sketch2colab.datasets.skeleton import FEET, PELVIS  # noqa: E402
from sketch2colab.models.metrics.physics import foot_steps  # noqa: E402
from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.pipelines.evaluation.clip_metrics import clip_metrics, mean_metrics  # noqa: E402
from sketch2colab.pipelines.generators import load_generator  # noqa: E402
from sketch2colab.pipelines.sample_stage import SampleConfig, sample_storyboards  # noqa: E402
from sketch2colab.pipelines.training.data import collate_batch  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment, run_stage  # noqa: E402
from sketch2colab.pipelines.training.harness import latest_checkpoint  # noqa: E402
from sketch2colab.pipelines.training.stage_vqvae import mean_acceleration  # noqa: E402
from sketch2colab.storyboard.shards import load_storyboard_folder  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"
STEPS_MARGIN = 0.9
SHOWN = ("key_2d", "key_3d", "traj_2d", "traj_3d", "foot_skate")


def build_data(out: Path, sequences: int, seed: int) -> tuple[Path, Path]:
    """synth (CORE4D format) -> ingest 120-frame clips (stride 60) -> storyboards; reused when present."""
    raw, motion, sb = out / "raw", out / "motion", out / "storyboard"
    steps = []
    if not (raw / "core4d").is_dir():
        steps.append(["synth", "--out", str(raw), "--clips", str(sequences), "--seed", str(seed), "--format", "core4d"])
    if not (motion / "meta" / "info.json").is_file():
        steps.append(["ingest", "--source", "core4d", "--root", str(raw / "core4d"), "--out", str(motion),
                      "--clip-frames", "120", "--stride", "60", "--seed", str(seed)])
    if not (sb / "meta" / "info.json").is_file():  # a finished folder is reused as it is, like the others
        steps.append(["storyboard", "--motion", str(motion), "--out", str(sb), "--seed", str(seed)])
    for argv in steps:
        if s2c(argv):
            raise SystemExit(f"s2c {' '.join(argv)} failed")
    return motion, sb


def _probe_steps(stage: str, sets: list[str], out: Path, seconds: float, clock: str) -> int:
    """Steps a throwaway run of ``stage`` makes in ``seconds`` of its training loop on ``clock``."""
    probe = out / "runs" / f"{stage}-calibration-{time.strftime('%H%M%S')}-{seconds:g}s"
    config = load_experiment(CONFIG, sets + [f"{stage}.train.out_dir={probe}", f"{stage}.train.steps=10000000",
                                             f"{stage}.train.eval_every=10000000",
                                             f"{stage}.train.checkpoint_every=10000000",
                                             f"{stage}.train.max_minutes={seconds / 60}",
                                             f"{stage}.train.max_minutes_clock={clock}"])
    run_stage(stage, config)
    return json.loads((probe / "latest.json").read_text())["step"]


def train_within(stage: str, sets: list[str], minutes: float, out: Path, calibrate_s: float,
                 clock: str = "cpu") -> Path:
    """Train ``stage`` so its schedule ends within ``minutes`` of its training loop on ``clock``
    ("cpu": this process's CPU time, which other processes on a shared machine do not eat into;
    "wall": wall-clock time); the run is also cut at ``minutes``.

    Calibration: two throwaway runs of ``calibrate_s`` / 2 and ``calibrate_s`` seconds. A run's
    first epoch is slower than the rest (the teacher's and student's stages fill their cache of
    frozen inputs then), so one short run underestimates the rate — by ~20 % for the tiny
    teacher in 60 s, which left a quarter of the budget unused. The difference of the two runs
    is the steady rate r; what the longer one lost against it is the one-off cost c; the run gets
    ``STEPS_MARGIN`` · r · (budget − c) steps.
    """
    run_dir = out / "runs" / stage
    if latest_checkpoint(run_dir) is not None:
        print(f"{stage}: reusing {run_dir}")
        return run_dir
    short, long = calibrate_s / 2, calibrate_s
    n_short, n_long = (_probe_steps(stage, sets, out, s, clock) for s in (short, long))
    rate = max(n_long - n_short, 1) / (long - short)
    one_off = max(long - n_long / rate, 0.0)
    steps = max(int(STEPS_MARGIN * rate * (60 * minutes - one_off)), 1)
    print(f"{stage}: {n_short} and {n_long} steps in {short:g} and {long:g} {clock} s of calibration -> "
          f"{rate:.2f} steps per {clock} s after a one-off {one_off:.0f} s -> {steps} steps in {minutes:g} {clock} min")
    config = load_experiment(CONFIG, sets + [f"{stage}.train.out_dir={run_dir}", f"{stage}.train.steps={steps}",
                                             f"{stage}.train.max_minutes={minutes}",
                                             f"{stage}.train.max_minutes_clock={clock}",
                                             f"{stage}.train.eval_every={max(steps // 4, 1)}",
                                             f"{stage}.train.checkpoint_every={max(steps // 4, 1)}"])
    began, cpu0 = time.perf_counter(), time.process_time()
    final = run_stage(stage, config)
    done = json.loads((run_dir / "latest.json").read_text())["step"]
    print(f"{stage}: {done} of {steps} steps in {time.perf_counter() - began:.0f} s wall, "
          f"{time.process_time() - cpu0:.0f} s CPU; val {json.dumps({k: round(v, 4) for k, v in final.items()})}")
    return run_dir


def foot_profile(clips: list) -> tuple[float, float, float]:
    """(share of foot-steps below the contact height, mean toe height m, mean toe speed m/s of those
    low steps) over ``clips``' humans and both toes (the foot-skate metric's ``foot_steps``)."""
    low_share, heights, speeds = [], [], []
    for clip in clips:
        speed, low, height = foot_steps(torch.tensor(np.array(clip.positions, dtype=np.float64))[None], clip.fps)
        low_share.append(float(low.double().mean()))
        heights.append(float(height.mean()))
        speeds.append(float(speed[low].mean()) if bool(low.any()) else 0.0)
    return float(np.mean(low_share)), float(np.mean(heights)), float(np.mean(speeds))


def motion_profile(clips: list) -> tuple[float, float, float]:
    """(95th percentile of toe height m, mean horizontal pelvis speed m/s, mean joint acceleration
    |Δ²p| mm / frame²), each the mean over ``clips``."""
    lifts, speeds, accels = [], [], []
    for clip in clips:
        pos = np.array(clip.positions, dtype=np.float64)  # (H, N, J, 3)
        lifts.append(float(np.percentile(pos[:, :, list(FEET), 1], 95)))
        step = np.diff(pos[:, :, PELVIS][..., [0, 2]], axis=1)  # (H, N - 1, 2)
        speeds.append(float(np.linalg.norm(step, axis=-1).mean() * clip.fps))
        accels.append(1e3 * float(mean_acceleration(torch.from_numpy(pos)[None]).mean()))
    return float(np.mean(lifts)), float(np.mean(speeds)), float(np.mean(accels))


def vqvae_reconstruction(generator, boards, refs) -> list:
    """The frozen VQ-VAE's encode -> decode of each reference clip (row c)."""
    from sketch2colab.pipelines.sample_stage import _items, generated_clip

    c = generator.frozen.decoder.config
    batch = collate_batch(_items([(sb, refs[sb.clip_id]) for sb in boards], generator), c.max_humans, c.max_objects)
    with torch.no_grad():
        z = generator.frozen.decoder.encode(batch["features"], batch["entity_mask"])
        motion = generator.frozen.decoder.decode(z, batch["entity_mask"])
    motion = {k: v.float().cpu() for k, v in motion.items()}
    return [generated_clip(refs[sb.clip_id], motion, b, sb.clip_id) for b, sb in enumerate(boards)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=15.0, help="teacher training budget in minutes (default 15)")
    p.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                   help="what the budgets count: this process's CPU time (default; a shared machine's "
                        "load does not shrink the run) or wall-clock time")
    p.add_argument("--vqvae-minutes", type=float, default=10.0)
    p.add_argument("--align-minutes", type=float, default=5.0)
    p.add_argument("--sequences", type=int, default=200, help="generated CORE4D sequences (default 200)")
    p.add_argument("--threads", type=int, default=1, help="torch / BLAS threads (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-clips", type=int, default=24, help="val clips sampled (default 24)")
    p.add_argument("--vqvae", help="use this VQ-VAE run instead of training one")
    p.add_argument("--align", help="use this align run instead of training one")
    p.add_argument("--calibrate-s", type=float, default=30.0)
    p.add_argument("--guidance-weight", type=float, default=1.6, help="CFG weight ω of the samples (default 1.6)")
    p.add_argument("--out", default="teacher_fit_work", help="work folder, reused across runs")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    motion, sb_dir = build_data(out, args.sequences, args.seed)
    data = [f"data.motion_dir={motion}", f"data.storyboard_dir={sb_dir}"]
    vq = Path(args.vqvae) if args.vqvae else train_within("vqvae", data + args.overrides, args.vqvae_minutes,
                                                          out, args.calibrate_s, args.clock)
    al = Path(args.align) if args.align else train_within("align", data + [f"align.vqvae_checkpoint={vq}"]
                                                          + args.overrides, args.align_minutes, out, args.calibrate_s,
                                                          args.clock)
    teacher_sets = data + [f"teacher.vqvae_checkpoint={vq}", f"teacher.align_checkpoint={al}"] + args.overrides
    cpu0 = time.process_time()
    teacher = train_within("teacher", teacher_sets, args.minutes, out, args.calibrate_s, args.clock)
    print(f"teacher training used {time.process_time() - cpu0:.0f} s of CPU in this process")

    generator = load_generator(teacher)
    refs = {c.clip_id: c for c in load_motion_folder(motion, "val")}
    boards = [sb for sb in load_storyboard_folder(sb_dir, "val") if sb.clip_id in refs][:args.val_clips]
    if len(boards) < 2:
        raise SystemExit(f"only {len(boards)} val storyboards; raise --sequences")
    config = SampleConfig(split="val", seed=args.seed, batch_size=len(boards), guidance_weight=args.guidance_weight)
    began = time.perf_counter()
    clips, _ = sample_storyboards(generator, [(sb, refs[sb.clip_id], 0) for sb in boards], config, "ddpm", 1000)
    print(f"DDPM-1000, ω = {args.guidance_weight:g}, on {len(boards)} clips in "
          f"{time.perf_counter() - began:.0f} s wall")
    ddim, _ = sample_storyboards(generator, [(sb, refs[sb.clip_id], 0) for sb in boards], config, "ddim", 50)
    rolled = clips[1:] + clips[:1]  # clip i from storyboard i + 1 (module docstring)
    rows = {name: [clip_metrics(clip, refs[sb.clip_id], sb) for clip, sb in zip(generated, boards)]
            for name, generated in (("(a) own storyboards", clips), ("(b) shuffled storyboards", rolled))}
    recon = vqvae_reconstruction(generator, boards, refs)
    rows["(c) VQ-VAE reconstruction"] = [clip_metrics(c, refs[sb.clip_id], sb) for c, sb in zip(recon, boards)]
    truth = [refs[sb.clip_id] for sb in boards]
    rows["(d) ground truth"] = [clip_metrics(ref, ref, sb) for ref, sb in zip(truth, boards)]
    rows["(e) own storyboards, DDIM-50"] = [clip_metrics(c, refs[sb.clip_id], sb) for c, sb in zip(ddim, boards)]
    shown = {"(a) own storyboards": clips, "(c) VQ-VAE reconstruction": recon, "(d) ground truth": truth,
             "(e) own storyboards, DDIM-50": ddim}

    means = {name: mean_metrics(r) for name, r in rows.items()}
    print(f"\n{len(boards)} val clips (120 frames, CORE4D format), Average protocol")
    print(f"{'':28}" + "".join(f"{m:>12}" for m in SHOWN))
    for name, m in means.items():
        print(f"{name:28}" + "".join(f"{m[k]:>12.4f}" for k in SHOWN))
    a, b, c = (means[n] for n in list(rows)[:3])
    for metric in ("key_2d", "traj_2d"):
        ratio = b[metric] / a[metric]
        print(f"shuffled / own {metric}: {ratio:.2f} (target >= 2: {'met' if ratio >= 2 else 'MISSED'})")
    ratio = a["foot_skate"] / max(c["foot_skate"], 1e-9)
    print(f"teacher / VQ-VAE foot-skate: {ratio:.2f} (target <= 1.5: {'met' if ratio <= 1.5 else 'MISSED'})")
    print(f"\n{'feet (toes)':28}{'steps below 5 cm':>18}{'mean height m':>15}{'their speed m/s':>17}")
    for name, generated in shown.items():
        low, height, speed = foot_profile(generated)
        print(f"{name:28}{low:18.3f}{height:15.4f}{speed:17.3f}")
    print(f"\n{'how much it moves':28}{'toe lift p95 m':>18}{'pelvis m/s':>15}{'accel mm/fr^2':>17}")
    for name, generated in shown.items():
        lift, pelvis, accel = motion_profile(generated)
        print(f"{name:28}{lift:18.4f}{pelvis:15.3f}{accel:17.2f}")
    per_clip = np.array([[r["key_2d"] for r in rows[n]] for n in list(rows)[:2]])
    print(f"clips where own < shuffled on Key-2D: {int((per_clip[0] < per_clip[1]).sum())} of {len(boards)}")


if __name__ == "__main__":
    main()
