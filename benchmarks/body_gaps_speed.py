"""Benchmark: the human–human broadphase of E_pen / E_sp (``models.energies.sdf.body_gaps``),
per-sphere against per-frame measurement, on real-format bodies moved closer and closer.

What it does, in one run:

1. Bodies from the project's own chain (``energies.py``'s ``build_clips``: ``s2c synth``
   CORE4D-format data -> ``s2c ingest``, 120-frame windows): the first ``--clips`` two-human
   windows, positions (B, 2, 120, 22, 3).
2. Cases: the clips as they are, then the second body translated so that its pelvis sits
   ``d`` metres beside the first's every frame (``--offsets``, default 1.0, 0.8, 0.6, 0.45, 0.3 and 0,
   the last one two bodies on top of each other, as in a collapsed or noisy decode).
3. For each case: ``body_gaps`` on E_pen's capsule axis samples (3 per bone, the default
   ``EnergyConfig.capsule_samples``) with a 4 cm margin (E_pen passes none, E_sp its
   m_sp · s_3D), forward + backward of a hinge on the gaps to the joint positions, for the
   three ways of measuring: ``per sphere`` (each near sample gathers its own copy of the
   other body: the only way before the per-frame path existed), ``per frame`` (every sample
   of a frame that holds a near one, against one copy of the body; far samples masked back to
   +inf) and ``auto`` (the library's default: per frame above ``DENSE_FRAME_SHARE`` of near
   samples in those frames).
4. Prints the share of near samples, the median ms of ``--repeats`` passes (after one warm-up;
   the three ways take turns within each repeat) for each way, the ratio per sphere / auto,
   and the largest difference of the gaps and of the gradients between the ways (they must
   agree to rounding).

Usage: ``python benchmarks/body_gaps_speed.py [--clips 2] [--repeats 5] [--threads 1]
[--offsets 1.0 0.8 0.6 0.45 0.3 0] [--workdir DIR]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from sketch2colab.datasets.skeleton import PELVIS
from sketch2colab.models.energies import sdf
from sketch2colab.models.energies.config import DEFAULT_CONFIG

sys.path.insert(0, str(Path(__file__).resolve().parent))
from energies import build_clips  # noqa: E402

WAYS = {"per sphere": False, "per frame": True, "auto": None}
MARGIN = 0.04  # metres, the largest gap measured exactly (E_sp passes its m_sp · s_3D here, E_pen none)


def cases(positions: torch.Tensor, offsets: list[float]) -> list[tuple[str, torch.Tensor]]:
    """The clips as they are, then the second body's pelvis put ``d`` m beside the first's."""
    out = [("as ingested", positions)]
    for d in offsets:
        moved = positions.clone()
        shift = positions[:, 0, :, PELVIS] - positions[:, 1, :, PELVIS]  # (B, N, 3)
        shift[..., 1] = 0.0  # keep each body on its floor
        shift[..., 0] += d
        moved[:, 1] += shift[:, :, None]
        out.append((f"pelvis {d:.2f} m apart", moved))
    return out


def forward_backward(positions: torch.Tensor, dense: bool | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Gaps of E_pen's samples and the gradient of Σ [margin − gap]_+² to the positions."""
    leaf = positions.detach().requires_grad_()
    samples = sdf.capsule_axis_samples(leaf, DEFAULT_CONFIG.capsule_samples)
    radii = sdf.capsule_sample_radii(DEFAULT_CONFIG.capsule_samples, leaf)[:, :, None]
    margin = torch.full((leaf.shape[0],), MARGIN, dtype=leaf.dtype)
    gaps = sdf.body_gaps(samples, radii, leaf, margin, dense=dense)
    loss = (MARGIN - gaps).clamp_min(0.0).square().sum()
    grad = (torch.autograd.grad(loss, leaf)[0] if loss.requires_grad
            else torch.zeros_like(leaf))
    return gaps.detach(), grad


def timed(positions: torch.Tensor, repeats: int) -> dict[str, tuple[float, tuple]]:
    """Median ms and result of each way; the ways take turns within every repeat, so a load
    that comes and goes on a shared machine slows all three alike."""
    results = {way: forward_backward(positions, dense) for way, dense in WAYS.items()}  # warm-up
    times: dict[str, list[float]] = {way: [] for way in WAYS}
    for _ in range(repeats):
        for way, dense in WAYS.items():
            start = time.perf_counter()
            results[way] = forward_backward(positions, dense)
            times[way].append(time.perf_counter() - start)
    return {way: (1e3 * statistics.median(times[way]), results[way]) for way in WAYS}


def max_difference(a: tuple, b: tuple) -> tuple[float, float]:
    finite = a[0].isfinite()
    if not torch.equal(finite, b[0].isfinite()):
        return float("inf"), float("inf")
    gap = (a[0][finite] - b[0][finite]).abs().max().item() if finite.any() else 0.0
    return gap, (a[1] - b[1]).abs().max().item()


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=2, help="batch of two-human windows")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--offsets", type=float, nargs="+", default=[1.0, 0.8, 0.6, 0.45, 0.3, 0.0])
    parser.add_argument("--sequences", type=int, default=4, help="synthetic CORE4D sequences")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="reuse this folder for the synthetic data (default: a temp dir)")
    return parser.parse_args()


def main() -> None:
    args = _arguments()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.workdir or Path(tmp)
        clips, _ = build_clips(work, args.sequences, stride=20)
        clips = [c for c in clips if c.num_humans == 2][: args.clips]
        if len(clips) < args.clips:
            raise SystemExit(f"only {len(clips)} two-human windows; raise --sequences")
        positions = torch.stack([torch.tensor(np.array(c.positions), dtype=torch.float32)
                                 for c in clips])  # (B, 2, N, 22, 3)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); "
          f"{len(clips)} clips x 2 humans x {positions.shape[2]} frames, "
          f"{DEFAULT_CONFIG.capsule_samples} samples per bone, margin {MARGIN} m; "
          f"auto goes per frame above {sdf.DENSE_FRAME_SHARE:.0%} near samples\n")
    header = ("case", "near", *(f"{w} ms" for w in WAYS), "sphere/auto", "max |Δgap|, |Δgrad|")
    print("{:<24} {:>7} {:>14} {:>13} {:>8} {:>12}  {}".format(*header))
    for name, pos in cases(positions, args.offsets):
        results = timed(pos, args.repeats)
        near = results["per sphere"][1][0].isfinite().float().mean().item()
        diffs = [max_difference(results["per sphere"][1], results[w][1]) for w in WAYS]
        worst = max(d[0] for d in diffs), max(d[1] for d in diffs)
        ms = [results[w][0] for w in WAYS]
        print(f"{name:<24} {near:>7.1%} {ms[0]:>14.1f} {ms[1]:>13.1f} {ms[2]:>8.1f} "
              f"{ms[0] / ms[2]:>11.2f}x  {worst[0]:.1e}, {worst[1]:.1e}")


if __name__ == "__main__":
    main()
