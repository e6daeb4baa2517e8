"""VQ-VAE training steps per CPU second with ``configs/tiny.toml`` (issue 16: the step's cost).

Trains the tiny VQ-VAE with the real harness (``harness.fit``: forward, backward, gradient
clipping, AdamW, LR schedule, EMA) for ``--seconds`` CPU seconds of the training loop
(``train.max_minutes_clock = "cpu"``, so other jobs on a shared machine do not change the
figure much) and prints the steps done per CPU second, for each variant, in ``--rounds``
alternating rounds, with the median. A variant is ``NAME:KEY=VALUE[,KEY=VALUE]`` of config
overrides (``NAME:`` alone = the config as it is). The same data folder and seed serve every
variant.

Runs on older checkouts too (it uses only ``vqvae_recon.build_data``, ``load_experiment``,
``VQVAEStage`` and ``fit``), so the same command measures the code before and after a change:
run it from each checkout with the same ``--motion`` folder. ``--breakdown STEPS`` also prints
where a step's CPU time goes (augmentation, encoder, quantiser, decoder, losses, backward, AdamW).

Usage: ``python benchmarks/vqvae_step_speed.py [--motion DIR | --out DIR] [--seconds 60]
[--rounds 3] [--threads 1] [--breakdown 20] [--variant 'default:' --variant
'ste:vqvae.model.rotation_trick=false']``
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
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from vqvae_recon import build_data  # noqa: E402

from sketch2colab.models.vqvae import reconstruction_losses  # noqa: E402
from sketch2colab.pipelines.training.experiment import load_experiment  # noqa: E402
from sketch2colab.pipelines.training.harness import fit  # noqa: E402
from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "tiny.toml"


def step_breakdown(motion: Path, steps: int, overrides: list[str]) -> dict[str, float]:
    """CPU ms per training step of each part (augment, encode, quantise, decode, losses, backward,
    AdamW), mean over ``steps`` steps after 5 warm-up steps; the stage's own train-step pieces with
    a plain AdamW (no harness: its gradient clipping and EMA are not in the figures)."""
    config = load_experiment(CONFIG, [f"data.motion_dir={motion}", *overrides])
    stage = VQVAEStage(config.data, config.vqvae)
    torch.manual_seed(0)
    model = stage.build_model().train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, fused=True)
    batches = iter(stage.build_loader("train"))
    totals: dict[str, float] = {}
    for i in range(5 + steps):
        batch = next(batches)
        marks = [("start", time.process_time())]
        mask = batch["entity_mask"]
        feats = stage.augment(batch["features"], mask)
        marks.append(("augment", time.process_time()))
        latent = model.encode_continuous(feats, mask)
        marks.append(("encode", time.process_time()))
        out = model.quantize(latent, mask)
        marks.append(("quantise", time.process_time()))
        recon = model.decode(out["z"], mask)
        marks.append(("decode", time.process_time()))
        losses = reconstruction_losses(recon.float(), feats, mask, stage.config.model, *stage.normalisation(feats.device))
        marks.append(("losses", time.process_time()))
        optimizer.zero_grad()
        (losses["recon"] + out["commit_loss"]).backward()
        marks.append(("backward", time.process_time()))
        optimizer.step()
        marks.append(("AdamW", time.process_time()))
        if i >= 5:
            for (_, t0), (name, t1) in zip(marks, marks[1:]):
                totals[name] = totals.get(name, 0.0) + 1000.0 * (t1 - t0) / steps
    return totals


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
    p.add_argument("--breakdown", type=int, default=0, metavar="STEPS",
                   help="also print CPU ms per part of a step, mean over STEPS steps, per variant")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    work = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vqvae_speed_"))
    work.mkdir(parents=True, exist_ok=True)
    motion = Path(args.motion) if args.motion else build_data(work, args.sequences, args.seed, 120)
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
    for name, sets in variants if args.breakdown else ():
        parts = step_breakdown(motion, args.breakdown, sets)
        total = sum(parts.values())
        print(f"\n{name}: CPU ms per step by part (mean of {args.breakdown} steps, no harness), total {total:.0f}")
        for part, ms in parts.items():
            print(f"  {part:<9} {ms:7.1f} ms  {100 * ms / total:5.1f} %")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
