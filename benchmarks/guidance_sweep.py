"""How strongly should the energies steer? A student's guided samples over a grid of guidance settings.

Samples every storyboard of ``--split`` with a trained student (guided Heun, its default steps)
once per setting, with the same per-clip seeds (``s2c sample``'s rule), and scores each against
the clip's own storyboard and reference (``clip_metrics``, Average protocol). A setting is a
comma-separated list of ``s2c sample --set`` overrides of the student's sampling table, e.g.
``guidance.eta_raw=2,guidance.max_raw_norm=50``; ``default`` is the checkpoint's own settings.
Baselines measured in the same run: the **unguided** student (``guidance.eta_raw=0,
guidance.eta_lat=0``, always the first row) and, with ``--teacher RUN``, the teacher on the same
clips and seeds (DDPM-1000 unless ``--teacher-sampler``), the comparison of issue 10 §4.

Printed per setting: Key-2D, Traj-2D, Key-3D, Traj-3D, foot-skate, Anchor-Err (object clips),
each setting's Key-2D and Traj-2D as a ratio to the unguided row and to the teacher's, and the
sampling seconds per clip.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/guidance_sweep.py --run STUDENT --storyboard SB
--motion MOTION [--split val] [--teacher RUN] [--teacher-sampler ddpm[:STEPS]]
[--settings default guidance.eta_raw=2 ...]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.pipelines.evaluation.clip_metrics import clip_metrics, mean_metrics
from sketch2colab.pipelines.generators import load_generator
from sketch2colab.pipelines.sample_stage import SampleConfig, sample_storyboards
from sketch2colab.storyboard.shards import load_storyboard_folder

SHOWN = ("key_2d", "traj_2d", "key_3d", "traj_3d", "foot_skate", "anchor_err")
UNGUIDED = "guidance.eta_raw=0,guidance.eta_lat=0"
DEFAULT_SETTINGS = ("default", "guidance.eta_raw=2", "guidance.eta_raw=2,guidance.max_raw_norm=50",
                    "guidance.eta_raw=8,guidance.max_raw_norm=50")


def overrides(setting: str) -> tuple[str, ...]:
    """The ``--set`` list of one setting (``default``: none)."""
    return () if setting == "default" else tuple(s.strip() for s in setting.split(",") if s.strip())


def split_arguments(p: argparse.ArgumentParser, run: str) -> None:
    """The options naming a run and the clips it is scored on (shared with ``retrieval_tuner.py``)."""
    p.add_argument("--run", required=True, help=run)
    p.add_argument("--storyboard", required=True, help="its storyboard folder")
    p.add_argument("--motion", required=True, help="the motion folder the storyboards were made from")
    p.add_argument("--split", default="val")
    p.add_argument("--seed", type=int, default=0)


def load_split(args: argparse.Namespace) -> tuple[dict, list, dict]:
    """(reference clips by id, the split's storyboards that have one, the object table)."""
    refs = {c.clip_id: c for c in load_motion_folder(Path(args.motion), args.split)}
    boards = [sb for sb in load_storyboard_folder(Path(args.storyboard), args.split) if sb.clip_id in refs]
    if not boards:
        raise SystemExit(f"no storyboards of the {args.split} split have a reference clip in {args.motion}")
    return refs, boards, load_motion_objects(Path(args.motion))


def score(generator, boards, refs, objects, split: str, seed: int, sampler: str,
          steps: int) -> tuple[list[dict], float]:
    """Per-clip metrics of one generator on the storyboards (own storyboards, ``s2c sample``'s seeds),
    and its sampling seconds per clip."""
    config = SampleConfig(split=split, seed=seed, batch_size=len(boards))
    began = time.perf_counter()
    clips, _ = sample_storyboards(generator, [(sb, refs[sb.clip_id], 0) for sb in boards], config, sampler, steps,
                                  objects=objects)
    seconds = (time.perf_counter() - began) / len(boards)
    return [clip_metrics(c, refs[sb.clip_id], sb) for c, sb in zip(clips, boards)], seconds


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    split_arguments(p, "a finished student run")
    p.add_argument("--teacher", default=None, help="a teacher run to sample on the same clips (the baseline of §4)")
    p.add_argument("--teacher-sampler", default="ddpm", help="ddpm | ddim, optionally :STEPS (default ddpm)")
    p.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS))
    args = p.parse_args()

    refs, boards, objects = load_split(args)
    rows: dict[str, tuple[dict, float]] = {}
    teacher_row = None
    if args.teacher:
        teacher = load_generator(args.teacher)
        name, _, count = args.teacher_sampler.partition(":")
        steps = int(count) if count else teacher.default_steps[name]
        per_clip, seconds = score(teacher, boards, refs, objects, args.split, args.seed, name, steps)
        teacher_row = mean_metrics(per_clip)
        rows[f"teacher {name}-{steps}"] = teacher_row, seconds
        print(f"teacher {name}-{steps}: {seconds:.1f} s/clip", flush=True)
    for setting in [UNGUIDED] + [s for s in args.settings if s != UNGUIDED]:
        student = load_generator(args.run, overrides=overrides(setting))
        sampler = student.samplers[0]
        label = "unguided" if setting == UNGUIDED else setting
        per_clip, seconds = score(student, boards, refs, objects, args.split, args.seed, sampler,
                                  student.default_steps[sampler])
        rows[label] = mean_metrics(per_clip), seconds
        print(f"{label}: {seconds:.1f} s/clip", flush=True)

    base = rows["unguided"][0]
    print(f"\n{args.run}: {len(boards)} {args.split} clips, own storyboards, seed {args.seed}")
    header = "".join(f"{m:>11}" for m in SHOWN) + "  key/ung  trj/ung" + ("  key/tch  trj/tch" if teacher_row else "")
    print(f"{'setting':52}{header}   s/clip")
    for label, (m, seconds) in rows.items():
        ratios = f"  {m['key_2d'] / base['key_2d']:7.3f}  {m['traj_2d'] / base['traj_2d']:7.3f}"
        if teacher_row:
            ratios += f"  {m['key_2d'] / teacher_row['key_2d']:7.3f}  {m['traj_2d'] / teacher_row['traj_2d']:7.3f}"
        print(f"{label:52}" + "".join(f"{m[k]:>11.4f}" for k in SHOWN) + ratios + f"  {seconds:7.2f}")


if __name__ == "__main__":
    main()
