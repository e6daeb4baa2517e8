"""Benchmark: is every guidance energy lowest on the ground truth? (issue 15, at benchmark size)

What it does, in one run:

1. ``s2c synth --format both`` (``--sequences``) -> ``s2c ingest --clip-frames 120`` of both
   formats (``--stride``) -> the storyboard synthesis of Supp. S4.1 for every clip.
2. ``models.energies.ground_truth.ground_truth_report`` on each format, in batches of
   ``--batch`` clips: every energy on the truth and on ``--draws`` copies with i.i.d. Gaussian
   noise (``--sigma`` m on joints, object translations and anchors, 2 sigma on 6D rotations),
   with targets from ``build_guidance_targets`` (the storyboard's own 3D targets as proxies),
   for clean storyboards (exact keyposes, clean strokes) and for the storyboards as drawn.
3. Prints, per format, storyboard kind and term: the median E(truth), the median E(noisy),
   the median ratio E(noisy) / E(truth) (inf where E(truth) = 0), and on how many clips the
   truth is lower (clean: than the first noisy copy; drawn: than the mean of the copies) or
   both are 0 (a term with nothing active near the truth).
4. Baselines measured in the same run, on the same clips: the printed Eq. (S21) soft minimum
   (how often the truth scores below a noisy copy under E_tr, how many active truth frames
   have dist < 0), contact measured from the wrist centre, the heel stance test at the
   ankle's height, the untapered foot capsule, and spacing between joint centres.

Usage: ``python benchmarks/energies_ground_truth.py [--sequences 16] [--stride 30]
[--draws 16] [--threads 1] [--workdir DIR]``. With drawn storyboards the truth's margin under
E_tr^2D can be a few % of E (a hand-drawn dot or scribble far from the truth), so the mean
needs enough draws: with 4, one of 29 CORE4D clips fell 2 standard errors the wrong way.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.models import energies as E
from sketch2colab.models.energies.ground_truth import ground_truth_report
from sketch2colab.pipelines.cli import main as s2c
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard

sys.path.insert(0, str(Path(__file__).resolve().parent))
from energies_baselines import baseline_report  # noqa: E402


def build_data(work: Path, sequences: int, stride: int) -> dict:
    """synth -> ingest (both formats) -> storyboards; {format: (clips, storyboards, objects)}."""
    if not (work / "raw").is_dir():
        s2c(["synth", "--out", str(work / "raw"), "--clips", str(sequences), "--format", "both"])
    data = {}
    for source in ("core4d", "interhuman"):
        motion = work / "motion" / source
        if not (motion / "meta" / "info.json").is_file():
            s2c(["ingest", "--source", source, "--root", str(work / "raw" / source), "--out",
                 str(motion), "--clip-frames", "120", "--stride", str(stride)])
        clips = [c for c in load_motion_folder(motion) if c.num_frames == 120]
        objects = load_motion_objects(motion) if source == "core4d" else {}
        boards = [synthesize_storyboard(c, {n: objects[n].asset for n in c.object_names},
                                        StoryboardConfig(), seed=i) for i, c in enumerate(clips)]
        data[source] = (clips, boards, objects)
    return data


def batched_report(clips, boards, objects, args) -> dict:
    """ground_truth_report over batches of ``args.batch`` clips, concatenated along clips."""
    parts = [ground_truth_report(clips[i:i + args.batch], boards[i:i + args.batch],
                                 objects or None, draws=args.draws, sigma=args.sigma, seed=i)
             for i in range(0, len(clips), args.batch)]
    return {label: {"gt": torch.cat([p[label]["gt"] for p in parts]),
                    "noisy": torch.cat([p[label]["noisy"] for p in parts], 1)}
            for label in parts[0]}


def print_report(source: str, report: dict) -> None:
    for label, rule in (("clean", "first noisy copy"), ("perturbed", "mean of noisy copies")):
        gt, noisy = report[label]["gt"], report[label]["noisy"]
        other = noisy[0] if label == "clean" else noisy.mean(0)
        print(f"\n{source}, {label} storyboards ({gt.shape[0]} clips; truth vs the {rule}):")
        print(f"  {'term':7s} {'median E(gt)':>13s} {'median E(noisy)':>16s} "
              f"{'median ratio':>13s} {'gt lower':>9s} {'both 0':>7s}")
        for t, name in enumerate(E.TERM_NAMES):
            a, b = gt[:, t], other[:, t]
            flat = (a == 0) & (b == 0)
            ratio = torch.where(a > 0, b / a.clamp_min(1e-300), torch.inf)[~flat]
            median_ratio = float(ratio.median()) if len(ratio) else float("nan")
            print(f"  {name:7s} {float(a.median()):13.3e} {float(b.median()):16.3e} "
                  f"{median_ratio:13.3g} {int((a < b).sum()):5d}/{len(a):<3d} {int(flat.sum()):5d}")


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=16, help="synthetic sequences per format")
    parser.add_argument("--stride", type=int, default=30, help="ingest window stride, frames")
    parser.add_argument("--draws", type=int, default=16, help="noisy copies per clip")
    parser.add_argument("--sigma", type=float, default=0.01, help="noise std, metres")
    parser.add_argument("--batch", type=int, default=16, help="clips per energy batch")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--workdir", type=Path, default=None,
                        help="keep (and reuse) the synth + ingest output here")
    return parser.parse_args()


def main() -> None:
    args = _arguments()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        start, cpu = time.perf_counter(), time.process_time()
        data = build_data(args.workdir or Path(tmp), args.sequences, args.stride)
        print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); data built in "
              f"{time.perf_counter() - start:.1f} s wall, {time.process_time() - cpu:.1f} s CPU "
              "(this process): "
              + ", ".join(f"{len(c)} {s} clips" for s, (c, _, _) in data.items()))
        for source, (clips, boards, objects) in data.items():
            start, cpu = time.perf_counter(), time.process_time()
            print_report(source, batched_report(clips, boards, objects, args))
            print(f"  ({time.perf_counter() - start:.1f} s wall, "
                  f"{time.process_time() - cpu:.1f} s CPU)")
        for source, (clips, boards, objects) in data.items():
            baseline_report(source, clips, boards, objects, args.sigma)


if __name__ == "__main__":
    main()
