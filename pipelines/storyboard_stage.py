"""The storyboard stage: motion shards -> storyboard shards (Supp. S4.1; DESIGN.md "Data flow").

The per-clip pure function :func:`storyboard_for_clip` calls
:func:`~sketch2colab.storyboard.synthesize.synthesize_storyboard` with the clip's seed
``clip_seed(global_seed, clip_id)``. :func:`run` maps it over every clip of a motion folder
and writes a storyboard folder that mirrors the motion folder's ``data/<split>/shard-*``
structure (same shard names, same row order, minus skipped clips).

Determinism: results are gathered in clip order and each shard is written in one atomic
write whose bytes depend only on its rows, so the folder is byte-identical for any number
of workers, for ``--executor ray``, and after an interrupted run is resumed (finished shards
are skipped). Skipped clips are recorded in each shard's metadata and collected into
``meta/skipped.json``.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Mapping, Sequence

import pyarrow.parquet as pq
from tqdm import tqdm

from sketch2colab.datasets.errors import InputFormatError, S2CError
from sketch2colab.datasets.motion import MotionClip, ObjectAsset
from sketch2colab.datasets.motion_shards import (
    KIND as MOTION_KIND, MOTION_SCHEMA, load_motion_objects, motion_folder_fingerprint, motion_shard_paths,
    table_to_clips,
)
from sketch2colab.datasets.shard_folder import (
    FORMAT_VERSIONS, INFO_PATH, code_version, OBJECTS_PATH, SKIPPED_PATH, FolderInfo, atomic_write_json,
    clip_seed, list_shards, read_info, read_parquet, write_info,
)
from sketch2colab.datasets.sources import SkipRecord
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.storyboard.shards import (
    KIND, find_storyboard, read_shard_skips, read_storyboard_shard, storyboard_table,
    write_storyboard_shard,
)
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard
from sketch2colab.storyboard.types import Storyboard

EXECUTORS = ("local", "ray")
CAMERA_CONVENTION = "opencv pinhole, pixels, origin top-left (storyboard/camera.py)"
RAY_HINT = "--executor ray needs the optional ray extra: pip install -e .[ray]"


# (full meshes, decimated meshes) by object name.
ObjectMeshes = tuple[Mapping[str, ObjectAsset], Mapping[str, ObjectAsset]]


@dataclass(frozen=True)
class StageResult:
    """What :func:`run` did: rows written per split, shards written and skipped as finished."""

    rows_per_split: dict[str, int]
    shards_written: int
    shards_resumed: int
    skipped: tuple[SkipRecord, ...]


def storyboard_for_clip(clip: MotionClip, objects: ObjectMeshes, config: StoryboardConfig,
                        seed: int) -> Storyboard | SkipRecord:
    """The per-clip pure function: a storyboard, or a skip record saying why not.

    Args:
        clip: one motion clip.
        objects: (full, decimated) object meshes by name, from the motion folder's table.
        config: the synthesis config.
        seed: the clip's own seed (``clip_seed(global_seed, clip_id)`` or a stored one).
    """
    full, decimated = objects
    missing = [name for name in clip.object_names if name not in full]
    if missing:
        return SkipRecord(clip.clip_id, "", f"object {missing[0]!r} has no mesh in {OBJECTS_PATH}")
    try:
        return synthesize_storyboard(clip, full, config, seed, decimated=decimated)
    except S2CError as err:
        return SkipRecord(clip.clip_id, "", str(err))


def read_motion_shard(path: Path, where: str) -> Iterator[MotionClip | SkipRecord]:
    """Clips of one motion shard in row order; a row that fails validation becomes a skip."""
    table = read_parquet(path)
    missing = [n for n in MOTION_SCHEMA.names if n not in table.column_names]
    if missing:
        raise InputFormatError(f"{path}: not a motion shard, missing columns {missing}; "
                               f"re-run `s2c ingest`")
    for r, clip_id in enumerate(table.column("clip_id").to_pylist()):
        try:
            yield next(table_to_clips(table.slice(r, 1), where))
        except InputFormatError as err:
            yield SkipRecord(clip_id, where, str(err))


# Per-process state of pool workers (set once by the initializer, so the object meshes and
# the config cross the process boundary once per worker rather than once per clip).
_WORKER: dict[str, object] = {}


def _init_worker(objects: ObjectMeshes, config: StoryboardConfig, global_seed: int) -> None:
    import torch
    torch.set_num_threads(1)
    _WORKER.update(objects=objects, config=config, global_seed=global_seed)


def _worker_clip(item: MotionClip | SkipRecord) -> Storyboard | SkipRecord:
    if isinstance(item, SkipRecord):
        return item
    seed = clip_seed(_WORKER["global_seed"], item.clip_id)
    return storyboard_for_clip(item, _WORKER["objects"], _WORKER["config"], seed)


def _shard_rows(items: Iterable[MotionClip | SkipRecord], mapper: Callable, where: str
                ) -> tuple[list[Storyboard], list[str], list[SkipRecord]]:
    """Map the per-clip function over one shard's items, keeping clip order."""
    items = list(items)
    splits = {it.clip_id: it.split for it in items if isinstance(it, MotionClip)}
    boards, skips = [], []
    for result in mapper(items):
        if isinstance(result, SkipRecord):
            skips.append(SkipRecord(result.source_id, result.path or where, result.reason))
        else:
            boards.append(result)
    return boards, [splits[b.clip_id] for b in boards], skips


def _process_shard(motion_dir: Path, out_dir: Path, rel: Path, mapper: Callable) -> int:
    """Read, map and write one shard; returns the number of storyboards written."""
    items = read_motion_shard(motion_dir / rel, rel.as_posix())
    boards, splits, skips = _shard_rows(items, mapper, rel.as_posix())
    write_storyboard_shard(out_dir / rel, boards, splits, skips)
    return len(boards)


def build_info(motion_dir: Path, config: StoryboardConfig, global_seed: int,
               rows_per_split: dict[str, int] | None = None) -> FolderInfo:
    """The storyboard folder's ``info.json``: full config, seed, the motion fingerprint."""
    motion_info = read_info(motion_dir, MOTION_KIND)
    return FolderInfo(kind=KIND, format_version=FORMAT_VERSIONS[KIND], stage="storyboard",
                      code_version=code_version(),
                      config={"storyboard": config_to_dict(config), "seed": global_seed},
                      fps=motion_info.fps, camera_convention=CAMERA_CONVENTION,
                      input_fingerprints={"motion": motion_folder_fingerprint(motion_dir)},
                      rows_per_split=rows_per_split or {})


def _check_resumable(out_dir: Path, info: FolderInfo) -> None:
    """A non-empty output folder must come from the same config and motion folder."""
    if not (out_dir / INFO_PATH).is_file():
        if list_shards(out_dir):
            raise InputFormatError(f"{out_dir}: holds shards but no {INFO_PATH}; delete it or "
                                   f"choose another --out")
        return
    old = read_info(out_dir, KIND)
    if old.config != info.config or old.input_fingerprints != info.input_fingerprints:
        raise InputFormatError(f"{out_dir}: was written with another config, seed or motion "
                               f"folder; choose another --out or delete it to start over")


def _objects(motion_dir: Path) -> ObjectMeshes:
    """The motion folder's meshes, full and decimated (none for person-only folders)."""
    if not (motion_dir / OBJECTS_PATH).is_file():
        return {}, {}
    records = load_motion_objects(motion_dir)
    decimated = {name: dataclasses.replace(rec.asset, vertices=rec.decimated_vertices,
                                           faces=rec.decimated_faces) for name, rec in records.items()}
    return {name: rec.asset for name, rec in records.items()}, decimated


def _local_mapper(workers: int, objects, config, global_seed, progress: tqdm):
    """An order-preserving map of the per-clip function (in-process or a process pool)."""
    if workers <= 1:
        _init_worker(objects, config, global_seed)
        pool = None
    else:
        ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
        pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(objects, config, global_seed))

    def mapper(items: list) -> Iterator:
        results = pool.map(_worker_clip, items, chunksize=4) if pool else map(_worker_clip, items)
        for result in results:
            progress.update(1)
            yield result
    return mapper, pool


def run(motion_dir: str | Path, out_dir: str | Path, config: StoryboardConfig, workers: int = 1,
        executor: str = "local", only: str | None = None, seed: int = 0) -> StageResult:
    """Turn a motion shard folder into a storyboard shard folder (resumable).

    Args:
        motion_dir: a motion folder (``s2c ingest`` / ``s2c synth`` output).
        out_dir: the storyboard folder to write (or to resume).
        config: storyboard synthesis config, stored in full in ``meta/info.json``.
        workers: local worker processes (>= 1); output bytes do not depend on it.
        executor: "local" (process pool) or "ray" (Ray Data; optional extra).
        only: regenerate just this clip in an existing ``out_dir`` (see :func:`regenerate_clip`).
        seed: the global seed; clip seeds are ``clip_seed(seed, clip_id)``.
    """
    motion_dir, out_dir = Path(motion_dir), Path(out_dir)
    if executor not in EXECUTORS:
        raise InputFormatError(f"--executor must be one of {EXECUTORS}, got {executor!r}")
    if workers < 1:
        raise InputFormatError(f"--workers must be >= 1, got {workers}")
    if only is not None:
        board, same, shard = regenerate_clip(motion_dir, out_dir, only)
        return StageResult({}, 0 if same else 1, 0, ())
    if executor == "ray":
        _import_ray()
    info = build_info(motion_dir, config, seed)
    _check_resumable(out_dir, info)
    if not (out_dir / INFO_PATH).is_file():  # a resumed folder keeps its info.json (and its mtime) until _finish
        write_info(out_dir, info)
    rels = [p.relative_to(motion_dir) for p in motion_shard_paths(motion_dir)]
    todo = [rel for rel in rels if not (out_dir / rel).is_file()]
    objects = _objects(motion_dir)
    if executor == "ray":
        _run_ray(motion_dir, out_dir, todo, objects, config, seed)
    else:
        total = sum(pq.ParquetFile(motion_dir / rel).metadata.num_rows for rel in todo)
        import torch
        threads = torch.get_num_threads()  # the in-process worker sets 1; give the caller its own back
        with tqdm(total=total, unit="clip", desc="storyboard", disable=None) as progress:
            mapper, pool = _local_mapper(workers, objects, config, seed, progress)
            try:
                for rel in todo:
                    _process_shard(motion_dir, out_dir, rel, mapper)
            finally:
                torch.set_num_threads(threads)
                if pool:
                    pool.shutdown(cancel_futures=True)
    return _finish(motion_dir, out_dir, rels, config, seed, resumed=len(rels) - len(todo))


def _finish(motion_dir: Path, out_dir: Path, rels: Sequence[Path], config: StoryboardConfig,
            seed: int, resumed: int) -> StageResult:
    """Collect row counts and skips from the finished shards; write the final metadata."""
    rows: dict[str, int] = {}
    skipped: list[SkipRecord] = []
    for rel in rels:
        split = rel.parts[1]
        rows[split] = rows.get(split, 0) + pq.ParquetFile(out_dir / rel).metadata.num_rows
        skipped.extend(read_shard_skips(out_dir / rel))
    atomic_write_json(out_dir / SKIPPED_PATH, [vars(s) for s in skipped])
    write_info(out_dir, build_info(motion_dir, config, seed, rows))
    return StageResult(rows, len(rels) - resumed, resumed, tuple(skipped))


def _import_ray():
    """The ``ray`` module with Ray Data, or a one-line error saying how to install it."""
    try:
        import ray
        import ray.data  # noqa: F401  (Ray Data is a separate import)
    except ImportError:
        raise S2CError(RAY_HINT) from None
    return ray


def _run_ray(motion_dir: Path, out_dir: Path, todo: Sequence[Path],
             objects: ObjectMeshes, config: StoryboardConfig, seed: int) -> None:
    """The same per-shard work as the local executor, as one Ray Data task per motion shard."""
    ray = _import_ray()
    if not todo:
        return
    if not ray.is_initialized():
        ray.init(include_dashboard=False, log_to_driver=False)

    def process(row: dict) -> dict:
        _init_worker(objects, config, seed)
        rel = Path(row["shard"])
        n = _process_shard(Path(row["motion_dir"]), Path(row["out_dir"]), rel,
                           lambda items: map(_worker_clip, items))
        return {"shard": row["shard"], "rows": n}

    items = [{"shard": rel.as_posix(), "motion_dir": str(motion_dir), "out_dir": str(out_dir)}
             for rel in todo]
    ray.data.from_items(items).map(process).materialize()


def regenerate_clip(motion_dir: str | Path, out_dir: str | Path, clip_id: str
                    ) -> tuple[Storyboard, bool, Path]:
    """Regenerate one clip of a storyboard folder exactly, from its stored seed and config.

    The clip is looked up in ``out_dir``; its motion comes from the motion shard of the same
    name. If the regenerated row differs from the stored one, the shard is rewritten.

    Returns:
        (the storyboard, whether it equals the stored row byte for byte, its shard path).
    """
    motion_dir, out_dir = Path(motion_dir), Path(out_dir)
    if not (out_dir / INFO_PATH).is_file():
        raise InputFormatError(f"{out_dir}: not a storyboard folder; --only re-renders one clip "
                               f"into an existing storyboard folder (make it first: s2c storyboard "
                               f"--motion {motion_dir} --out {out_dir})")
    info = read_info(out_dir, KIND)
    config = StoryboardConfig.from_dict(info.config.get("storyboard", {}))
    shard, row, stored = find_storyboard(out_dir, clip_id)
    rel = shard.relative_to(out_dir)
    clips = [c for c in read_motion_shard(motion_dir / rel, rel.as_posix())
             if isinstance(c, MotionClip) and c.clip_id == clip_id]
    if not clips:
        raise InputFormatError(f"{motion_dir / rel}: has no clip {clip_id!r}; pass the motion "
                               f"folder this storyboard folder was made from")
    result = storyboard_for_clip(clips[0], _objects(motion_dir), config, stored.seed)
    if isinstance(result, SkipRecord):
        raise InputFormatError(f"clip {clip_id!r}: {result.reason}")
    boards, splits = read_storyboard_shard(shard)
    same = storyboard_table([result], [splits[row]]).equals(read_parquet(shard).slice(row, 1))
    if not same:
        boards[row] = result
        write_storyboard_shard(shard, boards, splits, read_shard_skips(shard))
    return result, same, shard
