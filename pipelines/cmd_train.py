"""``s2c train vqvae|align|teacher|ctmc|student|evaluator|sketch2anim-int|retrieval-adapt``: train one
stage from a TOML config (the last two are the Supp. S4.6 baselines; their tables are
``[sketch2anim_int]`` and ``[retrieval_adapt]``).

Runs on CPU or CUDA (``--device``), under ``torchrun`` for DDP, and continues an interrupted
run exactly with ``--resume``. Later stages (teacher, ctmc, surrogate, student) join
``pipelines.training.experiment.STAGES``.
"""

from __future__ import annotations

import argparse
import json
import os

# The stage names, listed here so that building the CLI parser does not import the training
# code (torch models, vector-quantize-pytorch: seconds); tests check it equals experiment.STAGES.
STAGE_NAMES = ("align", "ctmc", "evaluator", "retrieval-adapt", "sketch2anim-int", "student", "surrogate", "teacher",
               "vqvae")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help=f"train a model stage ({', '.join(STAGE_NAMES)}) from a TOML config")
    p.add_argument("stage", choices=STAGE_NAMES, help="which stage to train")
    p.add_argument("--config", required=True, help="tiny or paper (bundled), or a TOML file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set vqvae.train.steps=10 (repeatable)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--resume", action="store_true", help="continue from the run's latest checkpoint")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sketch2colab.pipelines.training.experiment import STAGES, load_experiment, run_stage

    config = load_experiment(args.config, args.overrides)
    metrics = run_stage(args.stage, config, args.device, args.resume)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun only rank 0 reports
        return 0
    out_dir = config.stage(args.stage).train.out_dir
    print(STAGES[args.stage].describe(metrics))
    print(json.dumps({k: round(v, 4) for k, v in metrics.items()}))
    print(f"wrote {out_dir} (val figures per evaluation in {out_dir}/metrics.csv)")
    return 0
