"""``s2c render``: draw one clip's storyboard strip to a PNG file."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("render", help="draw one clip's storyboard strip as a PNG",
                              description="One panel per keyframe: stick figures (one colour per "
                              "human), trajectory strokes with arrows and breaks, object "
                              "silhouettes, and the keyframe location k under each panel.")
    p.add_argument("--storyboard", required=True, metavar="SB_DIR", help="storyboard folder")
    p.add_argument("--clip", required=True, metavar="CLIP_ID", help="the clip to draw")
    p.add_argument("--out", required=True, metavar="FILE.png", help="PNG file to write")
    p.add_argument("--panel-size", type=int, default=256, help="panel side in pixels (default 256)")
    p.add_argument("--clean", action="store_true",
                   help="draw the clean keyposes and overlay the clean polylines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sketch2colab.datasets.errors import S2CError
    from sketch2colab.storyboard.render import render_strip, write_png
    from sketch2colab.storyboard.shards import find_storyboard

    if args.panel_size < 32:
        raise S2CError(f"--panel-size must be >= 32, got {args.panel_size}")
    if not str(args.out).lower().endswith(".png"):
        raise S2CError(f"--out {args.out}: the strip is written as PNG; give a .png file name")
    _, _, board = find_storyboard(args.storyboard, args.clip)
    write_png(args.out, render_strip(board, args.panel_size, clean=args.clean))
    print(f"wrote {args.out} ({board.num_keyframes} panels)")
    return 0
