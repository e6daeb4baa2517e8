"""Does RetrievAdapt's keyframe tuner help? Its samples at several tuner strengths against retrieval alone.

Samples every storyboard of ``--split`` with a trained RetrievAdapt run (``s2c train
retrieval-adapt``) once per tuner strength τ_s (``retrieval_adapt.model.tuner.strength``, the
diffusion time the keyframe windows are noised to before ``--steps`` DDIM steps back; set on the
loaded model, nothing retrained), with the same per-clip seeds, and scores each against the
clip's own storyboard and reference (``clip_metrics``, Average protocol). Baseline, measured in
the same run: **0 tuner steps** — retrieval, rigid placement, DTW re-timing and the velocity MLP
only (the tuner leaves the motion unchanged).

Printed per row: Key-2D, Traj-2D, Key-3D, Traj-3D, foot-skate, Anchor-Err (means over clips) and
the largest per-clip Key-2D (a generated joint near the sketch camera's plane makes the
projected errors explode; the mean then says little).

Usage: ``OMP_NUM_THREADS=1 python benchmarks/retrieval_tuner.py --run RUN --storyboard SB
--motion MOTION [--split val] [--steps 5] [--strengths 0.05 0.1 0.2 0.3 0.5]``
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from sketch2colab.pipelines.evaluation.clip_metrics import mean_metrics
from sketch2colab.pipelines.generators import load_generator

sys.path.insert(0, str(Path(__file__).resolve().parent))
from guidance_sweep import SHOWN, load_split, score, split_arguments  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    split_arguments(p, "a finished retrieval-adapt run")
    p.add_argument("--steps", type=int, default=5, help="tuner DDIM steps (default 5, the configs')")
    p.add_argument("--strengths", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3, 0.5])
    args = p.parse_args()

    refs, boards, objects = load_split(args)
    generator = load_generator(args.run)
    if generator.kind != "retrieval-adapt":
        raise SystemExit(f"{args.run} is a {generator.kind} run; pass a retrieval-adapt run")
    tuner = generator.model.tuner
    trained = tuner.cfg
    print(f"{args.run}: {len(boards)} {args.split} clips; trained strength {trained.strength}, "
          f"prediction {tuner.schedule.config.prediction}")
    print(f"{'row':34}" + "".join(f"{m:>11}" for m in SHOWN) + "  max key_2d")
    for label, strength, steps in [("0 steps (retrieval alone)", trained.strength, 0)] + [
            (f"strength {s:g}, {args.steps} steps", s, args.steps) for s in args.strengths]:
        tuner.cfg = replace(trained, strength=strength)
        rows, _ = score(generator, boards, refs, objects, args.split, args.seed, generator.samplers[0], steps)
        m = mean_metrics(rows)
        print(f"{label:34}" + "".join(f"{m[k]:>11.4f}" for k in SHOWN) + f"  {max(r['key_2d'] for r in rows):10.4g}",
              flush=True)


if __name__ == "__main__":
    main()
