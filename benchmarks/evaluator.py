"""Does the text–motion evaluator separate anything? (issue 10 §2; Supp. S4.5)

Builds the built-in data (``s2c synth --format both`` -> ``s2c ingest`` per format, 120-frame
clips), trains ``s2c train evaluator`` with ``configs/tiny.toml`` on each dataset's train split
(CPU, the real harness, EMA weights) and prints, on the **val** split (and the larger **test**
split, also never trained on):

1. the data: clips, distinct texts and descriptions, the largest share of one text;
2. R-Precision top-1/2/3 and MM Dist (groups of 32 as the protocol, mean ± std over 20 draws of
   the groups) for
   - ground truth: each motion with its own text;
   - shuffled pairs: the texts permuted (the same as pairing each text with a random other
     clip's motion);
   - noise motions: every joint, rotation and object pose replaced by noise (``noise_clip``);
   - the untrained evaluator (the same seed's initial weights) on ground truth;
   - the ceiling: "motion embedding := its own text embedding", i.e. a perfect evaluator. When
     several clips of a group share a text, the own motion cannot be told from theirs, so this
     is the best any evaluator can score on these data;
   - chance: k / 32.
3. FID of evaluator embeddings: ground truth against itself (0 by definition), against the
   train split (sampling floor), and against perturbed copies (Gaussian joint jitter σ = 1, 3,
   10 cm; every frame frozen to the first one), each with its ratio to the floor.

Threads: ``--threads`` (default 2). Usage: ``python benchmarks/evaluator.py [--sequences 400]
[--dataset core4d|interhuman|both] [--steps 300] [--out DIR] [--set evaluator.train.lr=...]``
"""

from __future__ import annotations

import os
import sys

_THREADS = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
if _THREADS is None and "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS or "2"  # before numpy / torch are imported

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sketch2colab.datasets.motion_shards import load_motion_folder  # noqa: E402
from sketch2colab.datasets.rotations import R2six, six2R  # noqa: E402
from sketch2colab.models.evaluator_api import FrozenEvaluator  # noqa: E402
from sketch2colab.models.evaluator_text import clip_text, split_descriptions  # noqa: E402
from sketch2colab.models.metrics import fid, text_motion_alignment  # noqa: E402
from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment  # noqa: E402
from sketch2colab.pipelines.training.harness import fit  # noqa: E402
from sketch2colab.pipelines.training.stage_evaluator import EvaluatorStage  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"
GROUP, DRAWS = 32, 20
JITTER_CM = (1.0, 3.0, 10.0)


def build_data(out: Path, sequences: int, seed: int) -> dict[str, Path]:
    """synth (both formats) -> ingest each into 120-frame clips; reuses folders a previous run left."""
    raw = out / f"raw-{sequences}-{seed}"
    if not (raw / "interhuman").is_dir():
        if s2c(["synth", "--out", str(raw), "--clips", str(sequences), "--seed", str(seed), "--format", "both"]):
            raise SystemExit("s2c synth failed")
    folders = {}
    for source in ("core4d", "interhuman"):
        folders[source] = out / f"motion-{source}-{sequences}-{seed}"
        if s2c(["ingest", "--source", source, "--root", str(raw / source), "--out", str(folders[source]),
                "--seed", str(seed)]):
            raise SystemExit(f"s2c ingest --source {source} failed")
    return folders


def describe_texts(clips: list) -> str:
    texts = Counter(clip_text(c) for c in clips)
    descriptions = {d for t in texts for d in split_descriptions(t)}
    top = texts.most_common(1)[0][1] / max(len(clips), 1)
    return (f"{len(clips)} clips, {len(texts)} distinct texts, {len(descriptions)} distinct descriptions, "
            f"largest text share {100 * top:.0f} %")


def r_precision(text: np.ndarray, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """R-Precision top-1..3 and MM Dist, mean and std over DRAWS draws of groups of GROUP."""
    runs = [text_motion_alignment(text, motion, np.random.default_rng(seed), GROUP) for seed in range(DRAWS)]
    rp = np.stack([r.r_precision for r in runs])
    mm = np.array([r.mm_dist for r in runs])
    return rp.mean(0), rp.std(0), float(mm.mean()), float(mm.std())


def noise_clip(clip, rng: np.random.Generator):
    """A clip of noise: each joint (anchor) at its person's (object's) mean position + N(0, 0.3 m) per
    frame, random rotations for every joint and object; nothing of the clip's motion is left."""
    def around_mean(a: np.ndarray) -> np.ndarray:  # (E, N, J, 3)
        return (a.mean(axis=(1, 2), keepdims=True) + rng.normal(0.0, 0.3, a.shape)).astype(np.float32)

    rotations = R2six(six2R(rng.normal(size=clip.rotations_6d.shape))).astype(np.float32)
    poses = clip.object_poses.copy()
    if clip.num_objects:
        poses[..., :3] = around_mean(poses[..., None, :3])[..., 0, :]
        q = rng.normal(size=poses[..., 3:].shape)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        poses[..., 3:] = np.where(q[..., :1] < 0, -q, q)
    anchors = around_mean(clip.object_anchors) if clip.num_objects else clip.object_anchors
    return clip.replace(positions=around_mean(clip.positions), rotations_6d=rotations, object_poses=poses,
                        object_anchors=anchors)


def jitter_clip(clip, sigma_m: float, rng: np.random.Generator):
    return clip.replace(positions=(clip.positions + rng.normal(0.0, sigma_m, clip.positions.shape)).astype(np.float32))


def frozen_clip(clip):
    """Every frame replaced by the first (a motion that does not move)."""
    rep = lambda a: np.repeat(a[:, :1], a.shape[1], axis=1)  # noqa: E731
    return clip.replace(positions=rep(clip.positions), rotations_6d=rep(clip.rotations_6d),
                        object_poses=rep(clip.object_poses), object_anchors=rep(clip.object_anchors))


def alignment_table(evaluator: FrozenEvaluator, untrained: FrozenEvaluator, clips: list) -> None:
    """Section 2 for one split."""
    rng = np.random.default_rng(0)
    texts = [clip_text(c) for c in clips]
    motion, text = evaluator.encode_motion(clips), evaluator.encode_text(texts)
    perm = rng.permutation(len(clips))
    rows = {"ground truth (own text)": (text, motion),
            "shuffled pairs": (text[perm], motion),
            "noise motions": (text, evaluator.encode_motion([noise_clip(c, rng) for c in clips])),
            "untrained evaluator, GT": (untrained.encode_text(texts), untrained.encode_motion(clips)),
            "ceiling (motion := own text)": (text, text)}
    print(f"  {'pairs':<30} {'top-1':>13} {'top-2':>13} {'top-3':>13} {'MM Dist':>13}")
    for name, (t, m) in rows.items():
        mean, std, mm, mm_std = r_precision(t, m)
        cells = " ".join(f"{a:6.3f}±{s:5.3f}" for a, s in zip(mean, std))
        print(f"  {name:<30} {cells} {mm:6.3f}±{mm_std:5.3f}")
    print(f"  {'chance (k / 32)':<30} " + " ".join(f"{k / GROUP:6.3f}      " for k in (1, 2, 3)))


def fid_table(evaluator: FrozenEvaluator, clips: list, train: list) -> None:
    """Section 3 for one split."""
    rng = np.random.default_rng(1)
    gt = evaluator.encode_motion(clips)
    floor = fid(gt, evaluator.encode_motion(train))
    print(f"  ({len(clips)} clips vs {len(train)} train clips; d = {gt.shape[1]}: with fewer clips than d the "
          f"covariances are singular and FID is biased upward, so compare rows, not to other evaluators)")
    rows = [("GT vs GT (same clips)", fid(gt, gt)), ("GT vs train split (floor)", floor)]
    rows += [(f"GT vs jitter σ = {s:g} cm", fid(gt, evaluator.encode_motion([jitter_clip(c, s / 100, rng)
                                                                           for c in clips]))) for s in JITTER_CM]
    rows.append(("GT vs frozen first frame", fid(gt, evaluator.encode_motion([frozen_clip(c) for c in clips]))))
    for name, value in rows:
        print(f"  {name:<30} FID {value:8.4f}   / floor {value / floor:7.2f}")


def untrained_copy(stage: EvaluatorStage, run_dir: Path) -> FrozenEvaluator:
    """A FrozenEvaluator with the seed's initial weights and the trained run's stats and text cache."""
    trained = FrozenEvaluator.load(run_dir)
    torch.manual_seed(stage.train.seed)
    return FrozenEvaluator(stage.build_model(), trained.stats, trained.provenance, trained.cache)


def run_dataset(name: str, motion: Path, out: Path, steps: int, overrides: list[str]) -> None:
    run_dir = out / f"evaluator-{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    config = load_experiment(CONFIG, [f"data.motion_dir={motion}", f"evaluator.train.out_dir={run_dir}",
                                      f"evaluator.train.steps={steps}", f"evaluator.train.eval_every={steps}",
                                      *overrides])
    stage = EvaluatorStage(config.data, config.evaluator)
    splits = {s: list(load_motion_folder(motion, s)) for s in ("train", "val", "test")}
    m, t = config.evaluator.model, config.evaluator.train
    print(f"\n=== {name}: {motion} (fps {splits['train'][0].fps:g}, resampled to {m.feature_fps:g} Hz)")
    for split, clips in splits.items():
        print(f"  {split:<5} {describe_texts(clips)}")
    print(f"  evaluator: width {m.width}, {m.layers} layers, d {m.embed_dim}; batch {t.batch_size}, lr {t.lr}, "
          f"{t.steps} steps")
    cpu0, wall0 = time.process_time(), time.perf_counter()
    fit(stage)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    print(f"  trained in {wall:.0f} s wall, {cpu:.0f} s CPU ({torch.get_num_threads()} threads); run {run_dir}")
    evaluator, untrained = FrozenEvaluator.load(run_dir), untrained_copy(stage, run_dir)
    for split in ("val", "test"):
        clips = splits[split]
        print(f"\n  [{split}] R-Precision / MM Dist, groups of {GROUP}, mean ± std over {DRAWS} draws")
        if len(clips) < GROUP:
            print(f"  only {len(clips)} clips: fewer than one group of {GROUP}; raise --sequences")
            continue
        alignment_table(evaluator, untrained, clips)
        print(f"\n  [{split}] FID of evaluator embeddings")
        fid_table(evaluator, clips, splits["train"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sequences", type=int, default=400, help="generated sequences per format (default 400)")
    p.add_argument("--dataset", choices=("core4d", "interhuman", "both"), default="both")
    p.add_argument("--steps", type=int, default=300, help="evaluator.train.steps (default: the tiny config's 300)")
    p.add_argument("--threads", type=int, default=2, help="torch / BLAS threads (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="evaluator_bench_"))
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    folders = build_data(out, args.sequences, args.seed)
    print(f"data built in {time.perf_counter() - started:.0f} s under {out}")
    for name in (("core4d", "interhuman") if args.dataset == "both" else (args.dataset,)):
        run_dataset(name, folders[name], out, args.steps, args.overrides)


if __name__ == "__main__":
    main()
