"""Energy vs solver step: the guidance energies along a student's guided Heun trajectory.

``s2c experiment`` draws this plot (issue 10, Fig. 4-style diagnostics) from
:func:`trace_student`: a student run integrates Algorithm S1 on the first ``clips`` storyboards
of a split (sorted by clip id, seeded by clip id as ``s2c sample`` seeds its first sample) with
``SamplerTrace`` on, and records at the state z^(q) of every solver step q = Q … 1 (t_q = q / Q)
the raw energy Σ_r λ_r(t_q) E_r(D(z^(q))) with the S45 gate (Eqs. S50–S52) and the latent
energy E_lat(z^(q)) (S35). The same student is traced unguided too (η_raw = η_lat = 0: the same
velocity field and CTMC, the guidance off), so the plot shows what the guidance does to the
energies it descends. Generated shards do not store these per-step values (their format is
fixed); the trace is its own small JSON file next to the row's evaluation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.generated_shards import generated_clip_id
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
from sketch2colab.datasets.shard_folder import OBJECTS_PATH, atomic_write_json, clip_seed, list_shards
from sketch2colab.models.teacher import per_clip_normal
from sketch2colab.pipelines.generators import load_generator
from sketch2colab.pipelines.sample_stage import sample_request
from sketch2colab.storyboard.shards import read_storyboard_shard

UNGUIDED = ("guidance.eta_raw=0", "guidance.eta_lat=0")


def trace_student(checkpoint: str | Path, storyboard_dir: str | Path, motion_dir: str | Path, split: str,
                  clips: int, seed: int = 0, device: str = "cpu", overrides: Sequence[str] = (),
                  steps: int | None = None) -> dict:
    """Per-step energies of a student's guided Heun sampling (module docstring); ``steps`` Q
    (default: the student's own, 30 on CORE4D-format clips and 60 on InterHuman).

    Returns:
        ``{"checkpoint", "overrides", "clip_ids", "steps" Q, "t" (Q,), "raw" (Q, B), "latent" (Q, B)}``
        as JSON-ready lists; step order from t = 1 down.
    """
    generator = load_generator(checkpoint, device, overrides)
    if generator.kind != "student":
        raise InputFormatError(f"{checkpoint}: a {generator.kind} run has no guided solver steps to trace")
    storyboard_dir, motion_dir = Path(storyboard_dir), Path(motion_dir)
    boards = sorted((sb for shard in list_shards(storyboard_dir, split) for sb in read_storyboard_shard(shard)[0]),
                    key=lambda sb: sb.clip_id)[:clips]
    refs = {c.clip_id: c for c in load_motion_folder(motion_dir, split)}
    jobs = [(sb, refs[sb.clip_id], 0) for sb in boards if sb.clip_id in refs]
    if not jobs:
        raise InputFormatError(f"{storyboard_dir}, {motion_dir}: no {split} clip with both a storyboard and motion")
    steps = steps or generator.default_step_count("heun", jobs[0][1].dataset)
    objects = load_motion_objects(motion_dir) if (motion_dir / OBJECTS_PATH).is_file() else {}
    seeds = [clip_seed(seed, generated_clip_id(sb.clip_id, r)) for sb, _, r in jobs]
    request = sample_request(generator, jobs, seeds, "heun", steps, generator.sampling.guidance_weight, objects)
    sampler = generator.build_sampler(request)
    keep = sampler.parts.entity_mask[:, None, :, None].float()
    z = per_clip_normal(generator.latent_shape, request.generators, generator.device) * keep
    _, _, trace = sampler.sample(z, steps, trace_energies=True)
    stack = lambda values: torch.stack(values).float().cpu().numpy().tolist() if values else []  # noqa: E731
    return {"checkpoint": str(Path(checkpoint).resolve()), "overrides": list(overrides),
            "clip_ids": [sb.clip_id for sb, _, _ in jobs], "steps": steps,
            "t": [q / steps for q in range(steps, 0, -1)],
            "raw": stack(trace.raw_energy), "latent": stack(trace.latent_energy)}


def write_traces(checkpoint: str | Path, storyboard_dir: str | Path, motion_dir: str | Path, split: str, clips: int,
                 out: str | Path, seed: int = 0, device: str = "cpu", overrides: Sequence[str] = (),
                 steps: int | None = None) -> Path:
    """``out`` (JSON): ``{"guided": trace, "unguided": trace}`` of :func:`trace_student`, the unguided
    one with :data:`UNGUIDED` added to ``overrides``."""
    traces = {name: trace_student(checkpoint, storyboard_dir, motion_dir, split, clips, seed, device,
                                  [*overrides, *extra], steps)
              for name, extra in (("guided", ()), ("unguided", UNGUIDED))}
    atomic_write_json(Path(out), traces)
    return Path(out)


def median_and_band(values: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, B) per-step values -> median, 25th and 75th percentile over clips (Q,) each."""
    a = np.asarray(values, dtype=np.float64)
    return np.median(a, axis=1), np.percentile(a, 25, axis=1), np.percentile(a, 75, axis=1)
