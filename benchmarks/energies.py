"""Benchmark: forward + backward of every guidance energy (Supp. S2.5), batched vs per-frame loops.

What it does, in one run:

1. Realistic inputs from the project's own chain: ``s2c synth`` CORE4D-format data ->
   ``s2c ingest`` (120-frame windows, object table with 32³ SDF grids) -> the storyboard
   synthesis of Supp. S4.1 for every batch entry (its own seed, so every entry has its own
   drawn strokes). The batch (``--clips``, default 8: the loop reference takes ~30-40 s per clip
   on one core) cycles through the ingested windows:
   2 humans × 120 frames × 1 object each, 3, 4 or 5 keyframes in turn (``keyframes.num_keyframes`` = (K, K)),
   8 trajectory joints per human drawn as 1–3 strokes (the storyboard
   defaults otherwise).
   * Targets: ``build_guidance_targets`` (the library's builder, as the guided sampler uses
     it: contact windows from the storyboard's events, spacing pairs, 256 surface samples per
     object, support anchors), then ``with_lifted`` with proxies as the aligner would give
     them: K̂_3D = K_3D + N(0, 1 cm), T̂_3D = the 3D targets resampled to 32 points
     (``storyboard_arrays``) + N(0, 5 mm).
   * "Decoded" motion = ground truth + temporally smooth noise (as mid-way through sampling),
     feet lowered 1 cm: positions, global 6D rotations, object poses and anchors, all leaves
     with gradients.
   * Flow time t ~ U(0.05, 0.95) and a random CTMC occupancy π_t per clip (S45 gate with
     softplus parameters for w_cnt = 1, w_hold = 0.5).
2. ``batched``: the library, ``energy_terms`` (gates S14–S19, E_key^2D/3D, E_tr^2D/3D,
   E_cnt/E_sp, E_pen, E_foot, E_gnd, E_sm), the CTMC gate and the weighted total (S50–S52,
   S29, S45), then ``backward`` of Σ_clips total to every decoded tensor.
3. ``loop reference`` (``energies_reference.py``): the same math written plainly, looping
   over clips, frames, keyframes, trajectories, pairs, humans and objects; it vectorises only
   within one item (the 22 joints of a pose, the segments of one polyline, the samples of one
   body), and runs ``backward`` clip by clip (the same gradient; one clip's graph in memory).
4. Agreement: max |difference| of every per-clip energy and of every gradient, on the timed
   inputs, then in float64 on ``--check-clips`` clips pushed into a stress case where every
   term is non-zero (bodies interpenetrating, spacing margin m_sp = 2).
5. Timing: the median of ``--repeats`` batched passes (after 2 warm-up passes) and of
   ``--ref-repeats`` reference passes, each forward + backward; prints ms and the ratio.

Threads: ``torch.set_num_threads(--threads)`` for both (default 1). On a machine whose cores
are busy with other work, more intra-op threads can be much slower, not faster: every
parallel op waits for its slowest, descheduled thread.

Usage: ``python benchmarks/energies.py [--clips 8] [--threads 1] [--repeats 5]
[--check-clips 8] [--workdir DIR]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.datasets.object_table import ObjectRecord
from sketch2colab.datasets.synth.generate import SynthConfig, run as run_synth
from sketch2colab.models import energies as E
from sketch2colab.models.energies.ground_truth import ground_truth_motion
from sketch2colab.pipelines import ingest
from sketch2colab.pipelines.training.data import DataConfig, storyboard_arrays
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard

sys.path.insert(0, str(Path(__file__).resolve().parent))
from energies_reference import prepare_reference, reference_forward_backward  # noqa: E402

MOTION = ("positions", "rotations_6d", "object_poses", "object_anchors")
KEYFRAME_COUNTS = (3, 4, 5)
W_CNT, W_HOLD = E.gate_parameter(1.0), E.gate_parameter(0.5)


def build_clips(work: Path, sequences: int,
                stride: int) -> tuple[list[MotionClip], dict[str, ObjectRecord]]:
    """synth (CORE4D format) -> ingest; returns the 120-frame windows and the object table."""
    if not (work / "motion" / "meta" / "info.json").is_file():
        run_synth(SynthConfig(clips=sequences, seed=0, format="core4d"), work / "raw")
        from sketch2colab.datasets.core4d import Core4DSource
        ingest.run(Core4DSource(work / "raw" / "core4d"), work / "motion",
                   ingest.IngestConfig(clip_frames=120, stride=stride))
    clips = [c for c in load_motion_folder(work / "motion")
             if c.num_humans == 2 and c.num_objects == 1]
    return clips, load_motion_objects(work / "motion")


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, ...], sigma: float,
                  axis: int) -> np.ndarray:
    """Gaussian noise box-filtered over 5 samples along ``axis`` (std ≈ sigma)."""
    raw = rng.normal(0.0, sigma * np.sqrt(5.0), size=shape)
    kernel = np.ones(5) / 5.0
    return np.apply_along_axis(lambda x: np.convolve(x, kernel, mode="same"), axis, raw)


def batch_inputs(clips: list[MotionClip], objects: dict[str, ObjectRecord],
                 dtype: torch.dtype) -> tuple[E.GuidanceTargets, dict]:
    """Storyboards per entry (own seed, K = 3, 4, 5 in turn) -> targets with lifted proxies."""
    boards = []
    for i, clip in enumerate(clips):
        k = KEYFRAME_COUNTS[i % len(KEYFRAME_COUNTS)]
        config = StoryboardConfig.from_dict({"keyframes": {"num_keyframes": [k, k]}})
        boards.append(synthesize_storyboard(clip, {n: objects[n].asset for n in clip.object_names},
                                            config, seed=i))
    targets = E.build_guidance_targets(boards, objects, [c.object_names for c in clips],
                                       dtype=dtype)
    rng = np.random.default_rng(0)
    arrays = [storyboard_arrays(sb, c, DataConfig(trajectory_points=32), 2)
              for sb, c in zip(boards, clips)]
    slots = np.stack([a["tr_3d"] for a in arrays])  # (B, S, P, 3)
    keyposes = targets.keyposes_3d.numpy()
    lifted = targets.with_lifted(
        torch.tensor(keyposes + rng.normal(0.0, 0.01, keyposes.shape), dtype=dtype),
        torch.tensor(slots + rng.normal(0.0, 0.005, slots.shape), dtype=dtype),
        torch.tensor(np.stack([a["tr_mask"] for a in arrays])))
    extras = dict(t=torch.tensor(rng.uniform(0.05, 0.95, len(clips)), dtype=dtype),
                  occupancy=torch.tensor(rng.dirichlet(np.ones(3), len(clips)), dtype=dtype))
    return lifted, extras


def decoded_motion(clips: list[MotionClip], dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """(B, ...) leaf tensors of the "decoded" motion: ground truth + smooth noise."""
    truth = {k: v.numpy() for k, v in ground_truth_motion(clips).items()}
    rng = np.random.default_rng(10_000)
    pos = truth["positions"] + _smooth_noise(rng, truth["positions"].shape, 0.015, 2)
    pos[..., 1] -= 0.01
    poses = truth["object_poses"].copy()
    poses[..., :3] += _smooth_noise(rng, poses[..., :3].shape, 0.01, 2)
    out = dict(positions=pos, object_poses=poses,
               rotations_6d=truth["rotations_6d"] + _smooth_noise(rng, truth["rotations_6d"].shape,
                                                                  0.02, 2),
               object_anchors=truth["object_anchors"]
               + _smooth_noise(rng, truth["object_anchors"].shape, 0.01, 2))
    return {k: torch.tensor(out[k], dtype=dtype).requires_grad_() for k in MOTION}


def batched_energies(m: dict[str, torch.Tensor], targets: E.GuidanceTargets, extras: dict,
                     cfg: E.EnergyConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Every energy of the library on the whole batch; returns the (B,) total and the terms."""
    terms = E.energy_terms(m, targets, cfg)
    gate = E.ctmc_contact_gate(extras["occupancy"], W_CNT, W_HOLD, cfg=cfg)  # (S45)
    return E.total_energy(terms, extras["t"], cfg, gate), terms


def forward_backward(fn: Callable, motion: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict]:
    """One timed unit: energies, then backward of Σ_clips total into every motion tensor."""
    for tensor in motion.values():
        tensor.grad = None
    total, terms = fn()
    total.sum().backward()
    return total.detach(), {k: v.detach() for k, v in terms.items()}


def timed(fn: Callable, repeats: int) -> tuple[list[float], tuple]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    return times, result


def max_abs(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.double() - b.double()).abs().max())


def print_agreement(title: str, batched: tuple, reference: tuple, motion: dict,
                    ref_motion: dict) -> None:
    """Max |batched − reference| of every per-clip energy and of every gradient."""
    (total, terms), (ref_total, ref_terms) = batched, reference
    print(f"\nagreement, {title} (max |batched - reference| over clips; reference range):")
    for name in E.TERM_NAMES + ("total",):
        a, r = (total, ref_total) if name == "total" else (terms[name], ref_terms[name])
        print(f"  E {name:7s} {max_abs(a, r):.3e}   [{float(r.min()):.4g}, {float(r.max()):.4g}]")
    for name in MOTION:
        g, rg = motion[name].grad, ref_motion[name].grad
        print(f"  grad {name:14s} {max_abs(g, rg):.3e}   (max |grad| {float(rg.abs().max()):.4g})")


def stress_check(clips: list[MotionClip], objects: dict, cfg: E.EnergyConfig) -> None:
    """float64 agreement where every term is active: bodies pushed together, wide spacing margin.

    Human 1 is moved 60 % of the way towards human 0 (capsule bodies interpenetrate, so the
    human–human broadphase has work) and m_sp = 2 (s_3D units) makes the spacing pairs bind.
    """
    stress = replace(cfg, m_sp=2.0)
    targets, extras = batch_inputs(clips, objects, torch.float64)
    motion = decoded_motion(clips, torch.float64)
    with torch.no_grad():
        pos = motion["positions"]
        pos[:, 1] -= 0.6 * (pos[:, 1, :, :1] - pos[:, 0, :, :1])  # (B, N, 1, 3) pelvis offsets
    ref_motion = {k: v.detach().clone().requires_grad_() for k, v in motion.items()}
    batched = forward_backward(lambda: batched_energies(motion, targets, extras, stress), motion)
    ref_inputs = prepare_reference(targets, extras["t"], extras["occupancy"], W_CNT, W_HOLD)
    reference = reference_forward_backward(ref_motion, ref_inputs, stress)
    print_agreement(f"float64 stress check on {len(clips)} clips (bodies overlapping, m_sp = 2)",
                    batched, reference, motion, ref_motion)


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=8, help="batch size (default 8)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch.set_num_threads for both implementations")
    parser.add_argument("--repeats", type=int, default=5, help="timed batched passes")
    parser.add_argument("--ref-repeats", type=int, default=1, help="timed reference passes")
    parser.add_argument("--check-clips", type=int, default=8,
                        help="clips of the float64 stress check (0: skip)")
    parser.add_argument("--sequences", type=int, default=8, help="synthetic CORE4D sequences")
    parser.add_argument("--stride", type=int, default=20, help="ingest window stride, frames")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="keep (and reuse) the synth + ingest output here")
    return parser.parse_args()


def main() -> None:
    args = _arguments()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    cfg = E.DEFAULT_CONFIG
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        clips, objects = build_clips(args.workdir or Path(tmp), args.sequences, args.stride)
        chosen = [clips[i % len(clips)] for i in range(args.clips)]
        targets, extras = batch_inputs(chosen, objects, dtype)
        setup = time.perf_counter() - start
    motion = decoded_motion(chosen, dtype)
    ref_motion = {k: v.detach().clone().requires_grad_() for k, v in motion.items()}
    ref_inputs = prepare_reference(targets, extras["t"], extras["occupancy"], W_CNT, W_HOLD)
    b, h, n = motion["positions"].shape[:3]
    counts = targets.keyframe_mask.sum(1)
    print(f"torch {torch.__version__}, torch.get_num_threads() = {torch.get_num_threads()}, "
          f"dtype {args.dtype}")
    print(f"batch: {b} clips x {n} frames x {h} humans x {motion['object_poses'].shape[1]} object "
          f"({len(clips)} distinct ingested windows; inputs built in {setup:.1f} s)")
    print(f"storyboards: {int(counts.min())}-{int(counts.max())} keyframes, "
          f"{targets.trajectory_mask.shape[2]} trajectories per human, "
          f"{int(targets.segments_2d.sum())} drawn segments in all; "
          f"{int(targets.contact_window.sum())} hand-contact and "
          f"{int(targets.spacing_active.sum())} spacing pair-frames")

    def run_batched() -> tuple:
        return forward_backward(lambda: batched_energies(motion, targets, extras, cfg), motion)

    timed(run_batched, 2)  # warm-up
    batched_times, batched = timed(run_batched, args.repeats)
    ref_times, reference = timed(lambda: reference_forward_backward(ref_motion, ref_inputs, cfg),
                                 args.ref_repeats)
    print_agreement(f"{args.dtype}, timed inputs", batched, reference, motion, ref_motion)
    if args.check_clips > 0:
        stress_check(chosen[:args.check_clips], objects, cfg)

    batched_ms = 1e3 * statistics.median(batched_times)
    ref_ms = 1e3 * statistics.median(ref_times)
    print(f"\nforward + backward, all energies, {b} clips, {torch.get_num_threads()} thread(s):")
    print(f"  batched (library)          {batched_ms:10.1f} ms  (median of {args.repeats}; "
          f"min {1e3 * min(batched_times):.1f} ms, max {1e3 * max(batched_times):.1f} ms)")
    print(f"  per-frame loop reference   {ref_ms:10.1f} ms  (median of {args.ref_repeats})")
    print(f"  ratio reference / batched: {ref_ms / batched_ms:.1f}x  (target >= 50x)")


if __name__ == "__main__":
    main()
