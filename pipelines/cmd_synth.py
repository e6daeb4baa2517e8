"""``s2c synth``: write the built-in procedural dataset in the real on-disk formats."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("synth", help="generate the built-in two-person dataset "
                              "in CORE4D / InterHuman on-disk formats")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--clips", type=int, default=24, help="sequences per format")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--format", choices=("core4d", "interhuman", "both"), default="both")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    raise NotImplementedError("filled in by the generator work")
