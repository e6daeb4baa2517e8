"""The 2D -> 3D storyboard lift (issue 8 §2 "the lift must be good enough to steer by"; Supp. S2.4).

Targets, on val of the built-in data, in world coordinates (not root-aligned): lifted keypose
MPJPE <= 100 mm, lifted trajectory points <= 150 mm.

Builds the built-in data (``s2c synth --format core4d`` -> ``s2c ingest`` into 120-frame clips,
stride 60 -> ``s2c storyboard``), then trains the align stage of ``configs/tiny.toml`` twice on
the same clips, with the same seed and the same number of steps: once with the camera-ray lift
(``align.model.lift = "camera_ray"``, ``models/lift.py``) and once with the first heads
(``"origin_depth"``: linear heads on the 2D encoders predicting a log-depth relative to the
camera's distance to the world origin). Both runs train without f_γ
(``align.vqvae_checkpoint = ""``): the lift does not read the latent. Training budget: ``--steps``
(default 600) per run, about 0.12 CPU seconds each with the tiny config, i.e. 1-2 CPU minutes per
run and a few minutes of wall clock for both on an idle 2-core CPU (the wall and CPU time each
run took are printed); ``--minutes`` cuts each run at that many wall-clock minutes (default 0:
no cut).

Printed, on the same val clips: keypose and trajectory MPJPE (mm) of both heads and their ratio,
per trajectory joint, and two references measured in this run: the *geometric reference* (the
untrained camera-ray lift: every joint at the person's floor depth, trajectories at the ground
depth of the toes' strokes) and *true depth* (the drawn 2D points unprojected at their true
depth: what the drawing's own perturbations leave).

Threads: ``--threads`` (default 1, see ``benchmarks/vqvae_recon.py``).

Usage: ``python benchmarks/lift.py [--steps 600] [--minutes 0] [--sequences 160] [--threads 1]
[--out DIR] [--set align.train.lr=1e-3 ...]``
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
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS  # noqa: E402
from sketch2colab.models.align import StoryboardAligner, camera_rays, unproject_rays  # noqa: E402
from sketch2colab.models.decoder_api import FrozenAligner  # noqa: E402
from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment  # noqa: E402
from sketch2colab.pipelines.training.harness import fit  # noqa: E402
from sketch2colab.pipelines.training.stage_align import AlignStage, lift_errors  # noqa: E402

TARGET_KF_MM, TARGET_TR_MM = 100.0, 150.0
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"
VARIANTS = (("camera-ray lift", "camera_ray"), ("first heads (origin depth)", "origin_depth"))


def build_data(out: Path, sequences: int, seed: int, clip_frames: int) -> tuple[Path, Path]:
    """synth -> ingest (``clip_frames``-frame clips, stride clip_frames / 2) -> storyboard; reuses ``out``."""
    raw = out / f"raw-{sequences}-{seed}"
    tag = f"{sequences}-{seed}-{clip_frames}"
    motion, boards = out / f"motion-{tag}", out / f"storyboard-{tag}"
    steps = [["ingest", "--source", "core4d", "--root", str(raw / "core4d"), "--out", str(motion), "--clip-frames",
              str(clip_frames), "--stride", str(clip_frames // 2), "--seed", str(seed)],
             ["storyboard", "--motion", str(motion), "--out", str(boards), "--seed", str(seed)]]
    if not (raw / "core4d").is_dir():
        steps.insert(0, ["synth", "--out", str(raw), "--clips", str(sequences), "--seed", str(seed),
                         "--format", "core4d"])
    for argv in steps:
        if s2c(argv):
            raise SystemExit(f"s2c {argv[0]} failed")
    return motion, boards


def _errors(lifted: dict, batch: dict) -> dict[str, torch.Tensor]:
    """Masked per-point errors (m) of lifted keyposes / trajectories: flat kf, and tr per joint."""
    e = lift_errors(lifted, batch)
    nt = len(TRAJECTORY_JOINTS)
    joint = torch.arange(e["tr"].shape[1]) % nt  # slot -> trajectory joint
    out = {"kf": e["kf"][e["kf_mask"]], "tr": e["tr"][e["tr_mask"]]}
    for i, j in enumerate(TRAJECTORY_JOINTS):
        sel = joint == i
        out[f"tr_{j}"] = e["tr"][:, sel][e["tr_mask"][:, sel]]
    return out


@torch.no_grad()
def measure(stage: AlignStage, aligner: StoryboardAligner | None) -> dict[str, float]:
    """Val lift errors (mm) of ``aligner`` (None: true depth along the drawn rays)."""
    parts: dict[str, list[torch.Tensor]] = {}
    for batch in stage.build_loader("val"):
        if aligner is None:
            lifted = {}
            for key, uv in (("kf_3d", "kf_2d"), ("tr_3d", "tr_2d")):
                e = batch["world_to_camera"]
                cam = batch[key] @ e[:, :3, :3].transpose(1, 2).reshape(-1, *([1] * (batch[key].ndim - 3)), 3, 3)
                depth = (cam + e[:, :3, 3].reshape(-1, *([1] * (batch[key].ndim - 2)), 3))[..., 2]
                rays = camera_rays(batch[uv], batch["intrinsics"])
                lifted[key] = unproject_rays(rays, depth, e, batch["orthographic"])
        else:
            lifted = aligner.eval().encode_2d(batch)
        for k, v in _errors(lifted, batch).items():
            parts.setdefault(k, []).append(v)
    return {k: 1000.0 * float(torch.cat(v).mean()) for k, v in parts.items()}


def train_variant(args: argparse.Namespace, lift: str, motion: Path, boards: Path,
                  shared: AlignStage | None) -> tuple[AlignStage, dict[str, float]]:
    """Train the align stage with ``lift`` (clips read once: ``shared``'s); (stage, val errors in mm)."""
    run_dir = Path(args.out) / f"align-{lift}-{time.strftime('%Y%m%d-%H%M%S')}"
    config = load_experiment(CONFIG, [f"data.motion_dir={motion}", f"data.storyboard_dir={boards}",
                                      "align.vqvae_checkpoint=", f"align.model.lift={lift}",
                                      f"align.train.out_dir={run_dir}", f"align.train.steps={args.steps}",
                                      f"align.train.eval_every={args.steps}", f"align.train.max_minutes={args.minutes}",
                                      *args.overrides])
    clips, sbs = (shared.clips, shared.storyboards) if shared is not None else (None, None)
    stage = AlignStage(config.data, config.align, clips, sbs)
    wall, cpu = time.perf_counter(), time.process_time()
    fit(stage)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    steps = json.loads((run_dir / "latest.json").read_text())["step"]
    print(f"{lift}: trained {steps} steps in {wall:.0f} s wall, {cpu:.0f} s CPU; "
          f"load average {os.getloadavg()[0]:.1f}")
    return stage, measure(stage, FrozenAligner.load(run_dir).aligner)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=600, help="align training steps per run (default 600)")
    p.add_argument("--minutes", type=float, default=0.0, help="wall-clock cap per run (default 0: none)")
    p.add_argument("--sequences", type=int, default=160, help="generated CORE4D sequences (default 160)")
    p.add_argument("--threads", type=int, default=1, help="torch / BLAS threads (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    args.out = args.out or tempfile.mkdtemp(prefix="lift_")
    Path(args.out).mkdir(parents=True, exist_ok=True)
    print(f"start: load average {os.getloadavg()[0]:.1f}; {torch.get_num_threads()} threads")
    motion, boards = build_data(Path(args.out), args.sequences, args.seed,
                                load_experiment(CONFIG, args.overrides).data.clip_frames)
    results, stages = {}, {}
    for name, lift in VARIANTS:
        shared = next(iter(stages.values()), None)
        stages[lift], results[name] = train_variant(args, lift, motion, boards, shared)
    shared = stages["camera_ray"]
    torch.manual_seed(0)
    results["geometric reference (untrained)"] = measure(shared, StoryboardAligner(shared.config.model))
    results["true depth, drawn 2D"] = measure(shared, None)
    n_val = len(shared.build_loader("val").dataset)
    print(f"\nval lift errors, world coordinates, mm ({n_val} val clips of {shared.data.clip_frames} frames):")
    joints = [f"tr_{j}" for j in TRAJECTORY_JOINTS]
    print(f"{'':34} {'keyposes':>9} {'traject.':>9}  " + " ".join(f"{'j' + k[3:]:>6}" for k in joints))
    for name, r in results.items():
        print(f"{name:34} {r['kf']:9.1f} {r['tr']:9.1f}  " + " ".join(f"{r[k]:6.0f}" for k in joints))
    new, old = results[VARIANTS[0][0]], results[VARIANTS[1][0]]
    print(f"\ncamera-ray / first heads: keyposes {new['kf'] / old['kf']:.3f}, trajectories {new['tr'] / old['tr']:.3f}")
    for what, key, target in (("keypose", "kf", TARGET_KF_MM), ("trajectory", "tr", TARGET_TR_MM)):
        verdict = "met" if new[key] <= target else "MISSED"
        print(f"target lifted {what} MPJPE <= {target:g} mm: {verdict} ({new[key]:.1f} mm)")


if __name__ == "__main__":
    main()
