"""``s2c sample``: generate motion for storyboards with a trained teacher (or student) run."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sample", help="generate motion shards for storyboards with a trained model",
                              description="Samples motion for every storyboard of a split with the model "
                              "trained in --checkpoint and writes generated-motion shards (the motion "
                              "shard format plus how each row was made). Re-running resumes.")
    p.add_argument("--checkpoint", required=True, metavar="RUN",
                   help="run folder of `s2c train teacher`, `student`, `sketch2anim-int` or `retrieval-adapt`")
    p.add_argument("--storyboard", required=True, metavar="SB_DIR", help="storyboard folder")
    p.add_argument("--out", required=True, metavar="GEN_DIR", help="generated-motion folder to write")
    p.add_argument("--split", default="test", help="split to sample (default test)")
    p.add_argument("--clip", dest="clips", action="append", default=[], metavar="ID",
                   help="sample only this clip (repeatable; `s2c info SB_DIR --clips` lists ids)")
    p.add_argument("--sampler", default=None,
                   help="teacher, sketch2anim-int: ddpm (default) | ddim; student: heun (guided, Algorithm S1); "
                   "retrieval-adapt: ddim (its tuner)")
    p.add_argument("--steps", type=int, default=None,
                   help="solver steps (default: ddpm 1000, ddim 50, heun the student's sampling.steps on "
                        "CORE4D-format clips and sampling.steps_interhuman on InterHuman ones, retrieval-adapt "
                        "its tuner.steps)")
    p.add_argument("--guidance-weight", type=float, default=1.6, help="classifier-free guidance ω (default 1.6)")
    p.add_argument("--samples-per-clip", type=int, default=1, help="samples per storyboard (default 1)")
    p.add_argument("--seed", type=int, default=0, help="global seed; sample seeds derive from it and the clip id")
    p.add_argument("--protocol", choices=("average", "cross"), default="average",
                   help="average (default): condition on the whole storyboard; cross: on the trajectories of "
                   "one Cross joint subset per clip (pelvis, feet, head, wrists; Supp. S4.5), keyposes whole")
    p.add_argument("--protocol-seed", type=int, default=0,
                   help="seed of the Cross subsets (default 0; the same seed gives every model the same subsets)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--motion", default=None, metavar="MOTION_DIR",
                   help="the motion folder the storyboards were made from (default: the run's data.motion_dir)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="change a student's sampling setting (keys of its [student.sampling] table), e.g. "
                        "--set guidance.eta_raw=0 (no energy), guidance.eta_lat=0 (no latent grounding), "
                        "guidance.ctmc=false (no CTMC), guidance.contact_gate=false (no π-gate), "
                        "guidance.jacobian=exact (exact VJP instead of B_ρ); repeatable")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sketch2colab.pipelines.plural import plural
    from sketch2colab.pipelines.sample_stage import SampleConfig, run as sample
    from sketch2colab.pipelines.training.harness import resolve_device

    config = SampleConfig(split=args.split, clips=tuple(args.clips), sampler=args.sampler, steps=args.steps,
                          guidance_weight=args.guidance_weight, samples_per_clip=args.samples_per_clip,
                          seed=args.seed, batch_size=args.batch_size, overrides=tuple(args.overrides),
                          protocol=args.protocol, protocol_seed=args.protocol_seed)
    device = resolve_device(args.device)
    result = sample(args.checkpoint, args.storyboard, args.out, config, str(device), args.motion)
    rows = ", ".join(f"{k} {v}" for k, v in sorted(result.rows_per_split.items()))
    print(f"wrote {args.out} ({rows}; {plural(result.shards_written, 'shard')} written, {result.shards_resumed} already done; "
          f"{result.seconds_per_clip:.2f} s per clip)")
    return 0
