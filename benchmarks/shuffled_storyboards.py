"""Does a trained generator use its storyboards? Own vs shuffled storyboards on the same clips.

Samples every storyboard of ``--split`` with a trained run (teacher, student or baseline, with
its default sampler and steps, or ``--sampler`` / ``--steps``) twice, with the same seeds:
(a) each clip with its own storyboard, (b) each clip with the storyboard of the next clip (the
list rolled by one), and scores both against the clip's **own** storyboard and reference motion
(``clip_metrics``, Average protocol). A generator that follows its conditions scores (a) far
below (b); the ratio (b) / (a) of Key-2D and Traj-2D is printed, with the clips where (a) < (b).
The same check ``teacher_fit.py`` makes for the teacher it trains, here for any finished run
(e.g. the runs of ``s2c experiment`` / ``paper_table.py``).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/shuffled_storyboards.py --run RUN --storyboard SB
--motion MOTION [--split test] [--sampler heun] [--steps K] [--seed 0]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.pipelines.evaluation.clip_metrics import clip_metrics, mean_metrics
from sketch2colab.pipelines.generators import load_generator
from sketch2colab.pipelines.sample_stage import SampleConfig, sample_storyboards
from sketch2colab.storyboard.shards import load_storyboard_folder

SHOWN = ("key_2d", "traj_2d", "key_3d", "traj_3d", "foot_skate")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="a finished training run (teacher, student, baseline)")
    p.add_argument("--storyboard", required=True, help="its storyboard folder")
    p.add_argument("--motion", required=True, help="the motion folder the storyboards were made from")
    p.add_argument("--split", default="test")
    p.add_argument("--sampler", default=None, help="default: the run's first sampler")
    p.add_argument("--steps", type=int, default=None, help="default: the run's default for the sampler")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()

    generator = load_generator(args.run)
    sampler = args.sampler or generator.samplers[0]
    steps = args.steps or generator.default_steps[sampler]
    refs = {c.clip_id: c for c in load_motion_folder(Path(args.motion), args.split)}
    boards = [sb for sb in load_storyboard_folder(Path(args.storyboard), args.split) if sb.clip_id in refs]
    if len(boards) < 2:
        raise SystemExit(f"only {len(boards)} storyboards in the {args.split} split; need 2 or more")
    objects = load_motion_objects(Path(args.motion))
    rolled = boards[1:] + boards[:1]
    config = SampleConfig(split=args.split, seed=args.seed, batch_size=len(boards))
    rows = {}
    for name, conditioning in (("(a) own storyboards", boards), ("(b) shuffled storyboards", rolled)):
        began, cpu = time.perf_counter(), time.process_time()
        # the clip (reference, seed) stays; only the storyboard it is conditioned on changes
        jobs = [(cond, refs[own.clip_id], 0) for cond, own in zip(conditioning, boards)]
        clips, _ = sample_storyboards(generator, jobs, config, sampler, steps, objects=objects)
        rows[name] = [clip_metrics(clip, refs[sb.clip_id], sb) for clip, sb in zip(clips, boards)]
        print(f"{name}: {sampler}-{steps} on {len(boards)} clips in {time.perf_counter() - began:.0f} s wall, "
              f"{time.process_time() - cpu:.0f} s CPU", flush=True)
    means = {name: mean_metrics(r) for name, r in rows.items()}
    print(f"\n{args.run}: {len(boards)} {args.split} clips, scored against their own storyboards")
    print(f"{'':28}" + "".join(f"{m:>12}" for m in SHOWN))
    for name, m in means.items():
        print(f"{name:28}" + "".join(f"{m[k]:>12.4f}" for k in SHOWN))
    own, shuffled = means.values()
    for metric in ("key_2d", "traj_2d"):
        print(f"shuffled / own {metric}: {shuffled[metric] / own[metric]:.2f}")
    per_clip = np.array([[r["key_2d"] for r in rows[n]] for n in rows])
    print(f"clips where own < shuffled on Key-2D: {int((per_clip[0] < per_clip[1]).sum())} of {len(boards)}")


if __name__ == "__main__":
    main()
