"""``s2c evaluate``: the paper's metrics of generated motion against its reference and storyboards."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("evaluate", help="metrics of generated motion (Key/Traj 2D-3D, FID, ...) as a report",
                              description="Joins a generated folder to its reference motion and storyboards by "
                              "clip id and writes metrics.json, metrics.csv and report.md (paper's column order), "
                              "with the ground-truth row for reference.")
    p.add_argument("--generated", required=True, metavar="GEN_DIR", help="folder written by `s2c sample`")
    p.add_argument("--reference", required=True, metavar="MOTION_DIR", help="the reference motion folder")
    p.add_argument("--storyboard", required=True, metavar="SB_DIR", help="the storyboards it was sampled from")
    p.add_argument("--out", required=True, metavar="REPORT_DIR", help="folder for the report")
    p.add_argument("--split", default="test", help="split to evaluate (default test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the R-Precision / Diversity draws")
    p.add_argument("--protocol", choices=("average", "cross"), default=None,
                   help="Average or Cross (Supp. S4.5); default: the one GEN_DIR was sampled under "
                   "(`s2c sample --protocol`), and another is refused")
    p.add_argument("--label", default="generated", help="row name of the generated folder in the report")
    p.add_argument("--evaluator", default=None, metavar="RUN",
                   help="`s2c train evaluator` run trained on --reference: adds FID, R-Precision, MM Dist, "
                   "Diversity and MModality")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sketch2colab.pipelines.evaluation.evaluate_stage import load_evaluator, run as evaluate

    embedder = load_evaluator(args.evaluator, args.reference) if args.evaluator else None
    evaluate(args.generated, args.reference, args.storyboard, args.out, args.split, embedder=embedder,
             seed=args.seed, label=args.label, protocol=args.protocol)
    print((Path(args.out) / "report.md").read_text())
    print(f"wrote {args.out} (metrics.json, metrics.csv, report.md)")
    return 0
