"""Energy vs solver step: the guidance energies along a student's guided Heun trajectory.

``s2c experiment`` draws this plot (issue 10, Fig. 4-style diagnostics) from
:func:`trace_student`: a student run integrates Algorithm S1 on the first ``clips`` storyboards
of a split (sorted by clip id, seeded by clip id as ``s2c sample`` seeds its first sample) with
``SamplerTrace`` on, and records at the state z^(q) of every solver step q = Q … 1 (t_q = q / Q)
the raw energy Σ_r λ_r(t_q) E_r(D(z^(q))) with the S45 gate (Eqs. S50–S52) and the latent
energy E_lat(z^(q)) (S35). The same student is traced unguided too (η_raw = η_lat = 0: the same
velocity field, CTMC and initial noise, the guidance off), so the plot shows what the guidance
does to the energies it descends. Generated shards do not store these per-step values (their format is
fixed); the trace is its own small JSON file next to the row's evaluation.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.generated_shards import generated_clip_id
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.datasets.shard_folder import OBJECTS_PATH, atomic_write_json, clip_seed
from sketch2colab.models.sampler import GuidedHeunSampler
from sketch2colab.models.teacher import per_clip_normal
from sketch2colab.pipelines.generators import load_generator
from sketch2colab.pipelines.sample_stage import sample_request
from sketch2colab.storyboard.shards import load_storyboard_folder

# the unguided trace's settings, as ``s2c sample --set`` would take them (recorded in the JSON)
UNGUIDED = ("guidance.eta_raw=0", "guidance.eta_lat=0")


def trace_student(checkpoint: str | Path, storyboard_dir: str | Path, motion_dir: str | Path, split: str,
                  clips: int, seed: int = 0, device: str = "cpu", overrides: Sequence[str] = (),
                  steps: int | None = None) -> dict[str, dict]:
    """Per-step energies of a student's Heun sampling, guided and unguided (module docstring);
    ``steps`` Q (default: the student's own, 30 on CORE4D-format clips and 60 on InterHuman).

    Both integrate the same initial noise with the same velocity, CTMC and energies; the
    unguided one with η_raw = η_lat = 0.

    Returns:
        ``{"guided" | "unguided": {"checkpoint", "overrides", "clip_ids", "steps" Q, "t" (Q,),
        "raw" (Q, B), "latent" (Q, B)}}`` as JSON-ready lists; step order from t = 1 down.
    """
    generator = load_generator(checkpoint, device, overrides)
    if generator.kind != "student":
        raise InputFormatError(f"{checkpoint}: a {generator.kind} run has no guided solver steps to trace")
    storyboard_dir, motion_dir = Path(storyboard_dir), Path(motion_dir)
    boards = sorted(load_storyboard_folder(storyboard_dir, split), key=lambda sb: sb.clip_id)[:clips]
    refs = {c.clip_id: c for c in load_motion_folder(motion_dir, split)}
    jobs = [(sb, refs[sb.clip_id], 0) for sb in boards if sb.clip_id in refs]
    if not jobs:
        raise InputFormatError(f"{storyboard_dir}, {motion_dir}: no {split} clip with both a storyboard and motion")
    steps = steps or generator.default_step_count("heun", jobs[0][1].dataset)
    objects = load_motion_objects(motion_dir) if (motion_dir / OBJECTS_PATH).is_file() else {}
    seeds = [clip_seed(seed, generated_clip_id(sb.clip_id, r)) for sb, _, r in jobs]
    request = sample_request(generator, jobs, seeds, "heun", steps, generator.sampling.guidance_weight, objects)
    guided = generator.build_sampler(request)
    unguided = GuidedHeunSampler(guided.parts, replace(guided.config, eta_raw=0.0, eta_lat=0.0))
    keep = guided.parts.entity_mask[:, None, :, None].float()
    z = per_clip_normal(generator.latent_shape, request.generators, generator.device) * keep
    out = {}
    for name, sampler, extra in (("guided", guided, ()), ("unguided", unguided, UNGUIDED)):
        _, _, trace = sampler.sample(z.clone(), steps, trace_energies=True)
        out[name] = {"checkpoint": str(Path(checkpoint).resolve()), "overrides": [*overrides, *extra],
                     "clip_ids": [sb.clip_id for sb, _, _ in jobs], "steps": steps,
                     "t": [q / steps for q in range(steps, 0, -1)],
                     "raw": _stack(trace.raw_energy), "latent": _stack(trace.latent_energy)}
    return out


def _stack(values: Sequence[torch.Tensor]) -> list:
    """Per-step (B,) tensors -> a (Q, B) nested list ([] when none were recorded)."""
    return torch.stack(list(values)).float().cpu().numpy().tolist() if values else []


def write_traces(checkpoint: str | Path, storyboard_dir: str | Path, motion_dir: str | Path, split: str, clips: int,
                 out: str | Path, seed: int = 0, device: str = "cpu", overrides: Sequence[str] = (),
                 steps: int | None = None) -> Path:
    """:func:`trace_student` written to ``out`` (JSON)."""
    atomic_write_json(Path(out), trace_student(checkpoint, storyboard_dir, motion_dir, split, clips, seed, device,
                                               overrides, steps))
    return Path(out)


def median_and_band(values: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, B) per-step values -> median, 25th and 75th percentile over clips (Q,) each."""
    a = np.asarray(values, dtype=np.float64)
    return np.median(a, axis=1), np.percentile(a, 25, axis=1), np.percentile(a, 75, axis=1)
