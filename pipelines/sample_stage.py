"""The sampling stage: storyboards -> generated motion shards (``s2c sample``; DESIGN.md "Data flow").

For every storyboard of the chosen split (or clips) a trained generator (:mod:`.generators`)
samples ``samples_per_clip`` motions; they are written as generated-motion shards
(``datasets/generated_shards.py``) mirroring the storyboard folder's ``data/<split>/shard-*``
layout, with the reference motion folder's object table copied alongside.

Determinism and resume: sample r of clip c is seeded by ``clip_seed(seed, "<c>#<r>")`` (its
initial noise and every stochastic step come from that seed, whatever the batch), each output
shard is written once, atomically, and a re-run with the same settings skips finished shards;
other settings in an existing folder are refused.

The generator sees only the storyboard: the batch is built with the loaders' code and then
stripped of every tensor measured on the ground-truth motion (``generators.storyboard_only``);
the reference motion folder supplies the clip's metadata (fps, object names, split, texts) and
the object table.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from tqdm import tqdm

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.generated_shards import (KIND, GenerationRecord, generated_clip_id,
                                                    write_generated_shard)
from sketch2colab.datasets.motion import SPLITS, MotionClip
from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects, motion_folder_fingerprint
from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, INFO_PATH, OBJECTS_PATH, FolderInfo, clip_seed,
                                                code_version, fingerprint_files, list_shards, read_info,
                                                write_info)
from sketch2colab.models.metrics import cross_storyboard
from sketch2colab.pipelines.generators import SampleRequest, load_generator
from sketch2colab.pipelines.training.data import MotionWindowDataset, collate_batch
from sketch2colab.storyboard.shards import KIND as STORYBOARD_KIND, read_storyboard_shard
from sketch2colab.storyboard.types import Storyboard

PROTOCOLS = ("average", "cross")  # Supp. S4.5; models/metrics/protocols.py
# Settings recorded in info.json after folders were first sampled, with the value that reproduces
# what the code before them did: such a folder resumes as if it had recorded them.
ADDED_SETTINGS = {"sample": {"protocol": "average", "protocol_seed": 0},  # Average, seed 0
                  "guidance": {"raw_energy_at": "state"}}  # Algorithm S1's reading


@dataclass(frozen=True)
class SampleConfig:
    """What ``s2c sample`` was asked for (stored in the output's ``info.json``).

    ``sampler`` / ``steps`` None mean the generator's defaults (teacher: DDPM, 1000 steps;
    student: Heun with ``sampling.steps`` on CORE4D-format clips, ``sampling.steps_interhuman``
    on InterHuman ones). ``overrides`` are ``--set key=value`` changes to a student's sampling
    settings (e.g. ``guidance.eta_raw=0``, the "w/o energy" row).
    """

    split: str = "test"
    clips: tuple[str, ...] = ()
    sampler: str | None = None
    steps: int | None = None
    guidance_weight: float = 1.6
    samples_per_clip: int = 1
    seed: int = 0
    batch_size: int = 16
    overrides: tuple[str, ...] = ()
    protocol: str = "average"
    protocol_seed: int = 0

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise InputFormatError(f"--protocol must be one of {PROTOCOLS}, got {self.protocol!r}")
        if self.split not in SPLITS:
            raise InputFormatError(f"--split must be one of {SPLITS}, got {self.split!r}")
        if self.samples_per_clip < 1 or self.batch_size < 1:
            raise InputFormatError(f"--samples-per-clip and --batch-size must be >= 1, got "
                                   f"{self.samples_per_clip} and {self.batch_size}")
        if self.steps is not None and self.steps < 1:
            raise InputFormatError(f"--steps must be >= 1, got {self.steps}")
        if self.guidance_weight < 0:
            raise InputFormatError(f"--guidance-weight must be >= 0, got {self.guidance_weight}")


@dataclass(frozen=True)
class SampleResult:
    """Rows written per split, shards written, shards already done, and mean seconds per clip."""

    rows_per_split: dict[str, int]
    shards_written: int
    shards_resumed: int
    seconds_per_clip: float


def _reference_clips(motion_dir: Path, split: str) -> dict[str, MotionClip]:
    return {c.clip_id: c for c in load_motion_folder(motion_dir, split)}


def _check_inputs(storyboard_dir: Path, motion_dir: Path) -> dict[str, str]:
    """The storyboard folder must have been made from this motion folder."""
    sb_info = read_info(storyboard_dir, STORYBOARD_KIND)
    found = motion_folder_fingerprint(motion_dir)
    made_from = sb_info.input_fingerprints.get("motion")
    if made_from is not None and made_from != found:
        raise InputFormatError(f"{storyboard_dir}: was made from another motion folder than {motion_dir} "
                               f"(fingerprint {made_from} vs {found}); pass --motion with the folder it came from")
    return {"motion": found,
            "storyboard": fingerprint_files([storyboard_dir / INFO_PATH, *list_shards(storyboard_dir)])}


def _folder_info(config: SampleConfig, generator, fps: float | None, inputs: dict[str, str], steps: int,
                 rows: dict[str, int] | None = None) -> FolderInfo:
    sampler = config.sampler or generator.samplers[0]
    settings = {"sample": {**asdict(config), "sampler": sampler, "steps": steps},
                "checkpoint": str(generator.folder), "generator": generator.kind, **generator.describe_sampling()}
    return FolderInfo(kind=KIND, format_version=FORMAT_VERSIONS[KIND], stage="sample", code_version=code_version(),
                      config=json.loads(json.dumps(settings)),  # as info.json stores it (tuples -> lists)
                      fps=fps, input_fingerprints={**inputs, "checkpoint": generator.fingerprint},
                      rows_per_split=rows or {})


def _check_resumable(out_dir: Path, info: FolderInfo) -> None:
    if not (out_dir / INFO_PATH).is_file():
        if list_shards(out_dir):
            raise InputFormatError(f"{out_dir}: holds shards but no {INFO_PATH}; choose another --out")
        return
    old = read_info(out_dir, KIND)
    for table, added in ADDED_SETTINGS.items():  # folders sampled before these settings existed
        if isinstance(old.config.get(table), dict):
            old.config[table] = {**added, **old.config[table]}
    if old.config != info.config or old.input_fingerprints != info.input_fingerprints:
        raise InputFormatError(f"{out_dir}: was sampled with other settings, checkpoint or storyboards; "
                               f"choose another --out or delete it to start over")


def _items(pairs: Sequence[tuple[Storyboard, MotionClip]], generator) -> list[dict]:
    """Collate-ready items of (storyboard, reference clip) pairs, built by the training loader's code.

    Each item carries its pair's storyboard, also when it is another clip's (a shuffled-storyboard
    control): the loader joins clips to storyboards by clip id, so each pair gets its own one-clip
    dataset whose only storyboard is the pair's."""
    c = generator.frozen.decoder.config
    bad = [clip.clip_id for _, clip in pairs if clip.num_frames != generator.data.clip_frames]
    if bad:
        raise InputFormatError(f"clips {bad[:3]} have another length than the {generator.data.clip_frames} "
                               f"frames the generator was trained on")
    return [MotionWindowDataset([clip], generator.frozen.decoder.stats, generator.data, c.max_humans, c.max_objects,
                                storyboards={clip.clip_id: sb})[0] for sb, clip in pairs]


def generated_clip(ref: MotionClip, motion: dict[str, torch.Tensor], b: int, clip_id: str) -> MotionClip:
    """Row b of decoded motion as a clip shaped like ``ref`` (present humans, objects, anchors)."""
    h, o, k = ref.num_humans, ref.num_objects, ref.object_anchors.shape[2]
    return ref.replace(clip_id=clip_id,
                       positions=motion["positions"][b, :h].numpy(), rotations_6d=motion["rotations_6d"][b, :h].numpy(),
                       object_poses=motion["object_poses"][b, :o].numpy(),
                       object_anchors=motion["object_anchors"][b, :o, :, :k].numpy())


def sample_request(generator, jobs: Sequence[tuple[Storyboard, MotionClip, int]], seeds: Sequence[int], sampler: str,
                   steps: int, guidance_weight: float = 1.6, objects: Mapping | None = None) -> SampleRequest:
    """One batch of jobs (storyboard, reference clip, sample index) as the generator's request,
    collated by the training loader's code; clip b's randomness from ``seeds[b]``."""
    c = generator.frozen.decoder.config
    batch = collate_batch(_items([(sb, ref) for sb, ref, _ in jobs], generator), c.max_humans, c.max_objects)
    return SampleRequest(batch, [sb for sb, _, _ in jobs], objects or {}, [torch.Generator().manual_seed(s) for s in seeds],
                         sampler, steps, guidance_weight, [ref.object_names for _, ref, _ in jobs])


def sample_storyboards(generator, jobs: Sequence[tuple[Storyboard, MotionClip, int]], config: SampleConfig,
                       sampler: str, steps: int, progress: tqdm | None = None, objects: Mapping | None = None
                       ) -> tuple[list[MotionClip], list[GenerationRecord]]:
    """Sample each job (storyboard, the clip whose metadata the sample takes, sample index) in batches.

    The generated clip takes its reference's shape and metadata and the id
    ``<storyboard clip id>#<index>``; it is seeded by that id (module docstring).
    """
    clips, records = [], []
    for start in range(0, len(jobs), config.batch_size):
        chunk = jobs[start:start + config.batch_size]
        seeds = [clip_seed(config.seed, generated_clip_id(sb.clip_id, r)) for sb, _, r in chunk]
        began = time.perf_counter()
        request = sample_request(generator, chunk, seeds, sampler, steps, config.guidance_weight, objects)
        motion, occupancy = generator.sample(request)
        per_clip = (time.perf_counter() - began) / len(chunk)
        for b, ((sb, ref, r), seed) in enumerate(zip(chunk, seeds)):
            clips.append(generated_clip(ref, motion, b, generated_clip_id(sb.clip_id, r)))
            records.append(GenerationRecord(clips[-1].clip_id, sb.clip_id, r, seed, sampler, steps,
                                            config.guidance_weight, per_clip, occupancy[b]))
        if progress is not None:
            progress.update(len(chunk))
    return clips, records


def run(checkpoint: str | Path, storyboard_dir: str | Path, out_dir: str | Path, config: SampleConfig,
        device: str = "cpu", motion_dir: str | Path | None = None) -> SampleResult:
    """Sample motion for the storyboards of one split (see the module docstring)."""
    storyboard_dir, out_dir = Path(storyboard_dir), Path(out_dir)
    generator = load_generator(checkpoint, device, config.overrides)
    motion_dir = Path(motion_dir or generator.data.motion_dir)
    sampler = config.sampler or generator.samplers[0]
    if sampler not in generator.samplers:
        raise InputFormatError(f"--sampler {sampler}: a {generator.kind} samples with {generator.samplers}")
    inputs = _check_inputs(storyboard_dir, motion_dir)
    refs = _reference_clips(motion_dir, config.split)
    # a motion folder holds one source (`s2c ingest --source`): its first clip's dataset sets Q
    dataset = next(iter(refs.values())).dataset if refs else ""
    steps = config.steps or generator.default_step_count(sampler, dataset)
    if sampler == "ddpm" and steps != generator.default_steps["ddpm"]:
        raise InputFormatError(f"--sampler ddpm runs all {generator.default_steps['ddpm']} diffusion steps, "
                               f"got --steps {steps}; use --sampler ddim for fewer")
    shards = list_shards(storyboard_dir, config.split)
    plan = []
    for shard in shards:
        boards = [sb for sb in read_storyboard_shard(shard)[0] if not config.clips or sb.clip_id in config.clips]
        if config.protocol == "cross":
            boards = [cross_storyboard(sb, config.protocol_seed) for sb in boards]
        if boards:
            plan.append((shard.relative_to(storyboard_dir), boards))
    wanted = {sb.clip_id for _, boards in plan for sb in boards}
    missing = sorted(set(config.clips) - wanted) or sorted(wanted - set(refs))
    if missing:
        raise InputFormatError(f"clip {missing[0]!r} is not in the {config.split} split of both {storyboard_dir} "
                               f"and {motion_dir} (`s2c info {storyboard_dir} --clips` lists them)")
    if not plan:
        raise InputFormatError(f"{storyboard_dir}: no storyboards in the {config.split} split")
    fps = next(iter(refs.values())).fps
    info = _folder_info(config, generator, fps, inputs, steps)
    _check_resumable(out_dir, info)
    if not (out_dir / INFO_PATH).is_file():  # a resumed folder keeps its info.json (same settings, checked)
        write_info(out_dir, info)
    if (motion_dir / OBJECTS_PATH).is_file():
        (out_dir / OBJECTS_PATH).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(motion_dir / OBJECTS_PATH, out_dir / OBJECTS_PATH)
    todo = [(rel, boards) for rel, boards in plan if not (out_dir / rel).is_file()]
    objects = load_motion_objects(motion_dir) if (motion_dir / OBJECTS_PATH).is_file() else {}
    seconds: list[float] = []
    with tqdm(total=sum(len(b) for _, b in todo) * config.samples_per_clip, unit="clip",
              desc=f"sample {generator.kind} {sampler}-{steps}", disable=None) as progress:
        for rel, boards in todo:
            jobs = [(sb, refs[sb.clip_id], r) for sb in boards for r in range(config.samples_per_clip)]
            clips, records = sample_storyboards(generator, jobs, config, sampler, steps, progress, objects)
            write_generated_shard(out_dir / rel, clips, records)
            seconds += [r.seconds for r in records]
    rows = {}
    for rel, boards in plan:
        split = rel.parts[1]
        rows[split] = rows.get(split, 0) + len(boards) * config.samples_per_clip
    write_info(out_dir, _folder_info(config, generator, fps, inputs, steps, rows))
    return SampleResult(rows, len(todo), len(plan) - len(todo), float(np.mean(seconds)) if seconds else 0.0)
