"""Write a tiny example set of hand-drawn frames (PNG + JSON) from a storyboard folder.

    python scripts/make_example_sketches.py --storyboard SB_DIR --out SKETCH_DIR [--clips 2]

The format is docs/hand_drawn_format.md; import the result with
``s2c storyboard import-sketches --storyboard SB_DIR --sketches SKETCH_DIR --out SB_DIR2``.
"""

from __future__ import annotations

import argparse
import sys

from sketch2colab.datasets.errors import S2CError
from sketch2colab.storyboard.examples import make_example_sketches


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--storyboard", required=True, help="storyboard folder (s2c storyboard output)")
    parser.add_argument("--out", required=True, help="folder to write the sketch frames to")
    parser.add_argument("--clips", type=int, default=2, help="how many clips to draw (default 2)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--wobble", type=float, default=2.0, help="hand jitter, pixels (default 2)")
    args = parser.parse_args(argv)
    try:
        paths = make_example_sketches(args.storyboard, args.out, args.clips, args.seed, args.wobble)
    except S2CError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} hand-drawn frames to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
