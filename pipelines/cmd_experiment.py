"""``s2c experiment``: run or resume the whole chain and write the paper's tables (issue 10 §3).

The plan and its resume rules are in :mod:`sketch2colab.pipelines.experiment_stage`, the
report in :mod:`.experiment_report`, the plots in :mod:`.experiment_plots`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sketch2colab.pipelines.experiment_stage import STAGE_KEYS  # stdlib-only module: start-up stays fast


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("experiment", help="run (or resume) the whole chain and write the paper's tables",
                              description="ingest -> storyboard -> vqvae -> align -> teacher -> ctmc -> surrogate "
                              "-> student -> evaluator (and the RetrievAdapt / Sketch2Anim-INT baselines), then "
                              "sample the test split and evaluate: rows ground truth, VQ-VAE reconstruction, the "
                              "baselines, teacher, student (and ablations), mean ± std over seeds, in "
                              "EXP_DIR/report.md with plots. Re-running resumes.")
    p.add_argument("--config", default="tiny", help="tiny or paper (bundled), or a TOML file (default tiny)")
    p.add_argument("--out", required=True, metavar="EXP_DIR", help="experiment folder")
    p.add_argument("--seeds", type=int, default=3, help="training + sampling seeds (default 3, as the paper)")
    p.add_argument("--ablations", choices=("none", "sampling", "all"), default="none",
                   help="sampling: Table S5/S7 rows that only change the sampler; all: also those that retrain")
    p.add_argument("--baselines", choices=("none", "all"), default="all",
                   help="all (default): train, sample and evaluate the Supp. S4.6 baselines RetrievAdapt and "
                   "Sketch2Anim-INT per seed (Table 2, S6); none: leave them out")
    p.add_argument("--stages", nargs="+", default=[], metavar="STAGE",
                   help=f"run only these steps (their inputs must exist): {', '.join(STAGE_KEYS)}")
    p.add_argument("--raw", default="", metavar="RAW_DIR",
                   help="raw dataset root (default: the built-in data); with --source union the folder holding "
                   "core4d/ and interhuman/")
    p.add_argument("--source", choices=("core4d", "interhuman", "union"), default="core4d",
                   help="raw format (default core4d); union: both, with the training-set rows of Tables S1, S2 "
                   "and S4 (Table 2 on the CORE4D test split, Table S2 on InterHuman's)")
    p.add_argument("--clips", type=int, default=24, help="built-in sequences to generate (default 24)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a training-config value for every stage (repeatable)")
    p.add_argument("--teacher-sampler", choices=("ddpm", "ddim"), default="ddpm",
                   help="teacher and Sketch2Anim-INT sampler (default ddpm, all 1000 steps)")
    p.add_argument("--teacher-steps", type=int, default=50, help="DDIM steps with --teacher-sampler ddim")
    p.add_argument("--student-steps", type=int, default=30,
                   help="student Heun steps on CORE4D-format clips (default 30)")
    p.add_argument("--student-steps-interhuman", type=int, default=60,
                   help="student Heun steps on InterHuman clips (default 60, as the paper)")
    p.add_argument("--samples-per-clip", type=int, default=1, help="generations per test storyboard (default 1)")
    p.add_argument("--trace-clips", type=int, default=4,
                   help="storyboards traced per solver step for the energy-vs-step plot (default 4; 0: none)")
    p.add_argument("--split", default="test", help="split to sample and evaluate (default test)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sketch2colab.pipelines.experiment_stage import ExperimentOptions, run_experiment

    stages = tuple(s for item in args.stages for s in item.split(",") if s)
    opts = ExperimentOptions(config=args.config, out=Path(args.out), seeds=args.seeds, ablations=args.ablations,
                             baselines=args.baselines, stages=stages, raw=args.raw, source=args.source,
                             clips=args.clips,
                             overrides=tuple(args.overrides), teacher_sampler=args.teacher_sampler,
                             teacher_steps=args.teacher_steps, student_steps=args.student_steps,
                             student_steps_interhuman=args.student_steps_interhuman,
                             samples_per_clip=args.samples_per_clip, trace_clips=args.trace_clips,
                             split=args.split, device=args.device)
    return run_experiment(opts)
