"""``s2c storyboard``: motion shards -> storyboard shards, and hand-drawn frame import.

Two forms share the command (argparse: options of the synthesis form, plus one optional
sub-command):

    s2c storyboard --motion MOTION_DIR --out SB_DIR [--workers W] [--executor local|ray]
                   [--only CLIP_ID] [--seed S] [--config CFG.toml] [--set key=value ...]
    s2c storyboard import-sketches --storyboard SB_DIR --sketches DIR --out SB_DIR2
                   [--ratio 0.78] [--seed S]
"""

from __future__ import annotations

import argparse

from sketch2colab.datasets.errors import S2CError
from sketch2colab.pipelines.config import load_config
from sketch2colab.pipelines.plural import plural

EPILOG = """\
forms:
  s2c storyboard --motion MOTION_DIR --out SB_DIR [options]
      synthesize one storyboard per motion clip (Supp. S4.1); resumes an interrupted run
  s2c storyboard --motion MOTION_DIR --out SB_DIR --only CLIP_ID
      regenerate one clip of SB_DIR exactly, from its stored seed and config
  s2c storyboard import-sketches --storyboard SB_DIR --sketches DIR --out SB_DIR2
      replace keyframes with hand-drawn frames (docs/hand_drawn_format.md)
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "storyboard", help="synthesize storyboard shards from motion shards (or import sketches)",
        description="Turn a motion shard folder into storyboard shards: keyposes, hand-drawn-"
                    "looking trajectories, object silhouettes.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--motion", metavar="MOTION_DIR", help="motion shard folder (s2c ingest/synth)")
    p.add_argument("--out", metavar="SB_DIR", help="storyboard folder to write or resume")
    p.add_argument("--workers", type=int, default=1, metavar="W",
                   help="local worker processes (output is identical for any W; default 1)")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="local process pool, or Ray Data (pip install -e .[ray])")
    p.add_argument("--only", metavar="CLIP_ID", help="regenerate this clip of SB_DIR from its stored seed")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="global seed; clip seeds derive from it (default 0)")
    p.add_argument("--config", metavar="CFG.toml", help="storyboard config (sections camera, "
                   "events, keyframes, trajectories, perturb, silhouettes)")
    p.add_argument("--set", action="append", default=[], metavar="key=value",
                   help="override a config value, e.g. --set perturb.jitter_px=[1,3] (repeatable)")
    p.set_defaults(func=run, storyboard_action=None)
    actions = p.add_subparsers(title="sub-commands", metavar="{import-sketches}")
    imp = actions.add_parser(
        "import-sketches", help="replace synthesized keyframes with hand-drawn frames",
        description="Copy a storyboard folder, replacing all or a seeded subset of the keyframes "
                    "of clips that have hand-drawn frames (format: docs/hand_drawn_format.md).")
    imp.add_argument("--storyboard", required=True, metavar="SB_DIR", help="input storyboard folder")
    imp.add_argument("--sketches", required=True, metavar="DIR", help="folder of PNG + JSON frames")
    imp.add_argument("--out", required=True, dest="import_out", metavar="SB_DIR2",
                     help="new storyboard folder to write")
    imp.add_argument("--ratio", type=float, default=0.78,
                     help="expected fraction of drawn frames used (paper: 0.78; 1 = all)")
    imp.add_argument("--seed", type=int, default=0, dest="import_seed", metavar="S",
                     help="seed of the per-clip choice of replaced keyframes (default 0)")
    imp.set_defaults(func=run_import, storyboard_action="import-sketches")


def run(args: argparse.Namespace) -> int:
    from sketch2colab.pipelines import storyboard_stage
    from sketch2colab.storyboard.synthesize import StoryboardConfig

    if not args.motion or not args.out:
        raise S2CError("s2c storyboard needs --motion MOTION_DIR and --out SB_DIR "
                       "(or the import-sketches sub-command); see s2c storyboard --help")
    if args.only is not None:
        if args.config or args.set:
            raise S2CError("--only regenerates from the config stored in SB_DIR; drop --config/--set")
        board, same, shard = storyboard_stage.regenerate_clip(args.motion, args.out, args.only)
        verdict = "identical to the stored row" if same else f"differs from the stored row; rewrote {shard}"
        print(f"regenerated clip {board.clip_id!r} from seed {board.seed}: {verdict}")
        return 0
    config = load_config(StoryboardConfig, args.config, args.set)
    result = storyboard_stage.run(args.motion, args.out, config, workers=args.workers,
                                  executor=args.executor, seed=args.seed)
    rows = ", ".join(f"{split} {n}" for split, n in sorted(result.rows_per_split.items())) or "none"
    print(f"wrote storyboards to {args.out} ({rows}; {plural(result.shards_written, 'shard')} written, "
          f"{result.shards_resumed} already done, {plural(len(result.skipped), 'clip')} skipped"
          f"{' - see meta/skipped.json' if result.skipped else ''})")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from sketch2colab.storyboard.hand_drawn import import_sketches

    counts = import_sketches(args.storyboard, args.sketches, args.import_out, ratio=args.ratio,
                             seed=args.import_seed)
    print(f"wrote {args.import_out}: {plural(counts['keyframes'], 'keyframe')} of "
          f"{plural(counts['clips'], 'clip')} replaced by hand-drawn frames")
    return 0
