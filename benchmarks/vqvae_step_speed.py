"""VQ-VAE training steps per CPU second with ``configs/tiny.toml`` (issue 16: the step's cost).

Trains the tiny VQ-VAE with the real harness (``harness.fit``: forward, backward, gradient
clipping, AdamW, LR schedule, EMA) for ``--seconds`` CPU seconds of the training loop
(``train.max_minutes_clock = "cpu"``, so other jobs on a shared machine do not change the
figure much) and prints the steps done per CPU second, for each variant, in ``--rounds``
alternating rounds, with the median. A variant is ``NAME:KEY=VALUE[,KEY=VALUE]`` of config
overrides (``NAME:`` alone = the config as it is). The same data folder and seed serve every
variant.

Runs on older checkouts too (it uses only ``s2c synth`` / ``s2c ingest``, ``load_experiment``,
``VQVAEStage`` and ``fit``), so the same command measures the code before and after a change:
run it from each checkout with the same ``--motion`` folder.

Usage: ``python benchmarks/vqvae_step_speed.py [--motion DIR | --out DIR] [--seconds 60]
[--rounds 3] [--threads 1] [--variant 'default:' --variant 'rot:vqvae.model.rotation_trick=true']``
"""

from __future__ import annotations

import os
import sys

_THREADS = next((a.split("=", 1)[1] for a in sys.argv if a.startswith("--threads=")), None)
if _THREADS is None and "--threads" in sys.argv:
    _THREADS = sys.argv[sys.argv.index("--threads") + 1]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = _THREADS or "1"  # before numpy / torch are imported

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from sketch2colab.pipelines.cli import main as s2c  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment  # noqa: E402
from sketch2colab.pipelines.training.harness import fit  # noqa: E402
from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"


def build_motion(out: Path, sequences: int, seed: int) -> Path:
    """The built-in CORE4D-format data as ``benchmarks/vqvae_recon.py`` builds it (120-frame clips)."""
    raw, motion = out / f"raw-{sequences}-{seed}", out / f"motion-{sequences}-{seed}-120"
    if not (motion / "meta" / "info.json").exists():
        if not (raw / "core4d").is_dir() and s2c(["synth", "--out", str(raw), "--clips", str(sequences),
                                                 "--seed", str(seed), "--format", "core4d"]):
            raise SystemExit("s2c synth failed")
        if s2c(["ingest", "--source", "core4d", "--root", str(raw / "core4d"), "--out", str(motion),
                "--clip-frames", "120", "--stride", "60", "--seed", str(seed)]):
            raise SystemExit("s2c ingest failed")
    return motion


def steps_per_cpu_s(motion: Path, work: Path, seconds: float, overrides: list[str]) -> float:
    """Steps of one fresh tiny VQ-VAE run per CPU second of its training loop."""
    run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    config = load_experiment(CONFIG, [f"data.motion_dir={motion}", f"vqvae.train.out_dir={run_dir}",
                                      "vqvae.train.steps=10000000", "vqvae.train.eval_every=10000000",
                                      "vqvae.train.checkpoint_every=10000000", "vqvae.train.max_minutes_clock=cpu",
                                      f"vqvae.train.max_minutes={seconds / 60}", *overrides])
    fit(VQVAEStage(config.data, config.vqvae))
    return json.loads((run_dir / "latest.json").read_text())["step"] / seconds


def _variant(text: str) -> tuple[str, list[str]]:
    name, _, sets = text.partition(":")
    return name, [s for s in sets.split(",") if s]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--motion", help="an ingested motion folder (default: build the built-in data in --out)")
    p.add_argument("--out", help="work folder (default: a new temporary folder)")
    p.add_argument("--sequences", type=int, default=160)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seconds", type=float, default=60.0, help="CPU seconds of training per measurement")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--variant", action="append", default=[], help="NAME:KEY=VALUE[,KEY=VALUE] (repeatable)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vqvae_speed_"))
    work.mkdir(parents=True, exist_ok=True)
    motion = Path(args.motion) if args.motion else build_motion(work, args.sequences, args.seed)
    variants = [_variant(v) for v in args.variant] or [("default", [])]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=CONFIG.parent).stdout.strip() or "?"
    print(f"checkout {commit}; data {motion}; {torch.get_num_threads()} threads; "
          f"{args.seconds:g} CPU s per measurement; load average {os.getloadavg()[0]:.1f}")
    rates: dict[str, list[float]] = {name: [] for name, _ in variants}
    for r in range(args.rounds):
        for name, sets in variants:
            rates[name].append(steps_per_cpu_s(motion, work, args.seconds, sets))
            print(f"round {r + 1} {name}: {rates[name][-1]:.2f} steps per CPU s", flush=True)
    print(f"\n{'variant':<20} {'median steps / CPU s':>22}  rounds")
    for name, sets in variants:
        print(f"{name:<20} {statistics.median(rates[name]):>22.2f}  "
              + " ".join(f"{x:.2f}" for x in rates[name]) + (f"   ({', '.join(sets)})" if sets else ""))
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
