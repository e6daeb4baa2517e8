"""The ingest stage: a raw dataset (a :class:`SequenceSource`) -> a motion shard folder.

Per sequence (:func:`ingest_sequence`): load it, put its floor at y = 0, cut windows of
``clip_frames`` frames every ``stride`` frames, and move each window to its canonical
start (``datasets/canonicalize.py``). Window ids are
``"<dataset>:<source_id>:<start frame>"``.

Short sequences (our rule, compared with InterGen, which drops InterHuman motions shorter
than 15 frames and zero-pads the rest to 300): clips are never padded, so a sequence
shorter than one window is skipped (kind ``too_short``, with its frame count), and a
trailing remainder shorter than a window is dropped. ``--clip-frames`` lowers the bar;
``s2c ingest --dry-run`` shows how many sequences a choice would skip.

What was not ingested, or ingested after a repair, is recorded (``datasets/sources.py``):
``meta/skipped.json`` lists every skip with its reason and kind, ``meta/repairs.json``
every repair, and ``meta/info.json`` carries, under ``extra``: ``skipped_by_kind``,
``repairs_by_kind`` (``{kind: {"sequences", "frames"}}``) and ``source`` (the loader's
notes on how it read the release: derived splits, action-label mapping, folder names).
These are additions inside ``extra``; folders written before them read unchanged.

Shard assignment is deterministic: the sorted sequence ids are cut into chunks of
``sequences_per_shard``; chunk k writes its windows of split s to
``data/<s>/shard-<k>.parquet`` (a split with no windows in that chunk gets no file, so
indices may skip). After each chunk a marker ``meta/progress/chunk-<k>.json`` records its
rows, skips and repairs; a re-run with the same config and input reuses finished chunks,
so an interrupted ingest resumes and yields the same bytes as an uninterrupted one. The
folder is finished when ``meta/info.json`` exists; the progress markers are then removed.

A dry run (``run(..., dry_run=True)``) reads, validates and windows every sequence exactly
as a real run and reports the same counts, but writes nothing.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from sketch2colab.datasets.canonicalize import canonicalize_start, floor_clip
from sketch2colab.datasets.errors import ConfigError, FormatVersionError, InputFormatError, S2CError
from sketch2colab.datasets.motion import SPLITS, MotionClip, ObjectAsset
from sketch2colab.datasets.motion_shards import KIND, iter_shard_batches, write_motion_shard
from sketch2colab.datasets.object_table import build_object_record, write_object_table
from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, INFO_PATH, OBJECTS_PATH,
                                                SKIPPED_PATH, STATS_PATH, FolderInfo,
                                                atomic_write_json, code_version, list_shards,
                                                read_info, shard_path, write_info)
from sketch2colab.datasets.sources import (RepairRecord, SequenceSource, SkipRecord,
                                           describe_source, load_with_repairs, skip_kind)
from sketch2colab.datasets.stats import compute_motion_stats
from sketch2colab.pipelines.ingest_config import ON_ERROR, SPLIT_MODES, IngestConfig  # noqa: F401 (re-exported)

PROGRESS_DIR = "meta/progress"
RUN_MARKER = f"{PROGRESS_DIR}/run.json"
CHUNK_MARKER = PROGRESS_DIR + "/chunk-{index:05d}.json"
REPAIRS_PATH = "meta/repairs.json"
@dataclass(frozen=True)
class IngestResult:
    """What :func:`run` wrote (or, for a dry run, would write)."""

    out_dir: Path
    rows_per_split: dict[str, int]
    num_skipped: int
    reused_chunks: int = 0
    already_complete: bool = False
    skipped: list[SkipRecord] = field(default_factory=list)
    repairs: list[RepairRecord] = field(default_factory=list)
    num_sequences: int = 0
    num_ingested: int | None = None  # None: a folder written before it was recorded
    source_notes: dict = field(default_factory=dict)
    dry_run: bool = False


def count_skips(skipped: list[SkipRecord]) -> dict[str, int]:
    """Skips per kind (``sources.SKIP_KINDS``), most frequent first, then by name."""
    counts: dict[str, int] = {}
    for skip in skipped:
        counts[skip.kind] = counts.get(skip.kind, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def count_repairs(repairs: list[RepairRecord]) -> dict[str, dict[str, int]]:
    """``{kind: {"sequences": n, "frames": m}}`` over repair records, by kind name."""
    counts: dict[str, dict[str, int]] = {}
    for repair in sorted(repairs, key=lambda r: r.kind):
        entry = counts.setdefault(repair.kind, {"sequences": 0, "frames": 0})
        entry["sequences"] += 1
        entry["frames"] += repair.frames
    return counts


def window_starts(num_frames: int, clip_frames: int, stride: int) -> list[int]:
    """Start frames of the full windows of a sequence (empty if shorter than one window)."""
    return list(range(0, num_frames - clip_frames + 1, stride))


def sequence_windows(sequence: MotionClip, config: IngestConfig) -> list[MotionClip]:
    """A full sequence -> its floored, windowed, canonicalised clips."""
    floored = floor_clip(sequence)
    return [canonicalize_start(floored.window(
                s, config.clip_frames, f"{sequence.dataset}:{sequence.source_id}:"
                                       f"{sequence.start_frame + s}"))
            for s in window_starts(sequence.num_frames, config.clip_frames, config.stride)]


def ingest_sequence(source: SequenceSource, source_id: str, config: IngestConfig,
                    object_names: set[str]
                    ) -> tuple[list[MotionClip], SkipRecord | None, list[RepairRecord]]:
    """Load one sequence and window it; a bad or too-short one becomes a skip record.

    Returns:
        (windows, skip or None, repairs made while loading).

    Raises:
        S2CError: the sequence is bad and ``config.on_error == "fail"``.
    """
    where = str(getattr(source, "root", ""))
    try:
        sequence, repairs = load_with_repairs(source, source_id)
        unknown = sorted(set(sequence.object_names) - object_names)
        if unknown:
            raise ConfigError(f"sequence {source_id}: objects {unknown} are not in the "
                              f"source's object table")
    except S2CError as err:
        if config.on_error == "fail":
            raise
        kind = "mesh" if isinstance(err, ConfigError) else skip_kind(err)
        return [], SkipRecord(source_id, where, str(err), kind), []
    windows = sequence_windows(sequence, config)
    if not windows:
        return [], SkipRecord(source_id, where, f"{sequence.num_frames} frames, shorter than "
                                                f"one window of {config.clip_frames}",
                              "too_short"), []
    return windows, None, repairs


def _ingest_chunk(source: SequenceSource, ids: list[str], config: IngestConfig,
                  object_names: set[str], on_sequence: Callable[[], None]
                  ) -> tuple[dict[str, list[MotionClip]], dict]:
    """Ingest one chunk of sequences: its clips per split and its marker record."""
    by_split: dict[str, list[MotionClip]] = {s: [] for s in SPLITS}
    skipped: list[dict] = []
    repairs: list[dict] = []
    for source_id in ids:
        windows, skip, fixed = ingest_sequence(source, source_id, config, object_names)
        for clip in windows:
            by_split[clip.split].append(clip)
        if skip is not None:
            skipped.append(asdict(skip))
        repairs += [asdict(r) for r in fixed]
        on_sequence()
    record = {"rows": {s: len(c) for s, c in by_split.items()}, "skipped": skipped,
              "repairs": repairs}
    return by_split, record


def _chunk(source: SequenceSource, ids: list[str], index: int, out: Path, config: IngestConfig,
           object_names: set[str], on_sequence: Callable[[], None]) -> dict:
    """Ingest one chunk of sequences, write its shards, return its marker record."""
    by_split, record = _ingest_chunk(source, ids, config, object_names, on_sequence)
    for split, clips in by_split.items():
        if clips:
            write_motion_shard(clips, shard_path(out, split, index), config.row_group_size)
    return record


def _run_fingerprint(source: SequenceSource, ids: list[str], config: IngestConfig) -> str:
    notes = {k: v for k, v in describe_source(source).items() if k != "notes"}  # remarks only
    payload = json.dumps({"dataset": source.dataset, "config": asdict(config), "ids": ids,
                          "source": notes}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _check_out_dir(out: Path, fingerprint: str) -> bool:
    """True if ``out`` already holds this very ingest, finished; raise if another one.

    Raises:
        ConfigError: ``out`` holds another ingest (config or input), or another folder kind.
        FormatVersionError: ``out`` holds motion shards of another format version.
        InputFormatError: its ``info.json`` or progress marker is unreadable.
    """
    for marker in (out / INFO_PATH, out / RUN_MARKER):
        if marker.is_file():
            try:
                raw = json.loads(marker.read_text())
                if not isinstance(raw, dict):
                    raise ValueError(f"expected a JSON object, got {type(raw).__name__}")
            except (OSError, UnicodeDecodeError, ValueError) as err:
                raise InputFormatError(f"{marker}: unreadable ({err}); delete {out} and "
                                       f"re-run") from None
            if marker.name == "info.json" and raw.get("kind", KIND) != KIND:
                raise ConfigError(f"{out}: is a {raw.get('kind')!r} shard folder, not motion "
                                  f"shards; choose another --out")
            version = raw.get("format_version", FORMAT_VERSIONS[KIND])
            if marker.name == "info.json" and version != FORMAT_VERSIONS[KIND]:
                raise FormatVersionError(f"{out}: holds motion shards of format version "
                                         f"{version}, this sketch2colab writes "
                                         f"{FORMAT_VERSIONS[KIND]}; delete it or choose "
                                         f"another --out")
            found = (raw.get("extra") or raw).get("run_fingerprint")
            if found != fingerprint:
                raise ConfigError(f"{out}: holds an ingest with another config or input "
                                  f"({marker.name}); choose another --out or delete it")
            return marker.name == "info.json"
    return False


def _write_objects(objects: dict[str, ObjectAsset], out: Path, config: IngestConfig) -> None:
    """Write the object table (sorted by name) unless a resumed run already did."""
    if not (out / OBJECTS_PATH).is_file():
        records = [build_object_record(objects[name], config.sdf_resolution, config.sdf_padding,
                                       config.decimate_faces) for name in sorted(objects)]
        write_object_table(records, out / OBJECTS_PATH)


def _summary(source: SequenceSource, out: Path, ids: list[str], records: list[dict],
             **flags) -> IngestResult:
    """The result of a run (or dry run) from its chunk records and the source's scan."""
    skipped = [SkipRecord(**asdict(s)) for s in source.scan_skips()]
    skipped += [SkipRecord(**s) for r in records for s in r["skipped"]]
    repairs = [RepairRecord(**x) for r in records for x in r.get("repairs", [])]
    rows = {s: sum(r["rows"][s] for r in records) for s in SPLITS}
    ingested = len(ids) - sum(len(r["skipped"]) for r in records)
    return IngestResult(out, rows, len(skipped), skipped=skipped, repairs=repairs,
                        num_sequences=len(ids), num_ingested=ingested,
                        source_notes=describe_source(source), **flags)


def _finish(source: SequenceSource, out: Path, config: IngestConfig, ids: list[str],
            fingerprint: str, records: list[dict], num_objects: int,
            reused: int) -> IngestResult:
    """Write skipped/repairs/stats.json and, last, info.json; drop the progress markers."""
    result = _summary(source, out, ids, records, reused_chunks=reused)
    atomic_write_json(out / SKIPPED_PATH, [asdict(s) for s in result.skipped])
    atomic_write_json(out / REPAIRS_PATH, [asdict(r) for r in result.repairs])
    train = iter_shard_batches(list_shards(out, "train"))
    atomic_write_json(out / STATS_PATH, compute_motion_stats(train))
    ids_hash = hashlib.sha256("\n".join(ids).encode()).hexdigest()[:16]
    write_info(out, FolderInfo(
        kind=KIND, format_version=FORMAT_VERSIONS[KIND], stage="ingest",
        code_version=code_version(), config={"source": source.dataset, **asdict(config)},
        fps=float(source.fps), input_fingerprints={"sequence_ids": ids_hash},
        rows_per_split=result.rows_per_split,
        extra={"run_fingerprint": fingerprint, "num_sequences": len(ids),
               "num_ingested": result.num_ingested, "num_skipped": result.num_skipped,
               "num_objects": num_objects,
               "skipped_by_kind": count_skips(result.skipped),
               "repairs_by_kind": count_repairs(result.repairs),
               "source": result.source_notes}))
    shutil.rmtree(out / PROGRESS_DIR, ignore_errors=True)
    return result


def _finished_result(out: Path) -> IngestResult:
    """The result recorded by a finished ingest folder (a re-run is a no-op).

    Raises:
        InputFormatError: its ``skipped.json`` or ``repairs.json`` is unreadable.
    """
    info = read_info(out, KIND)
    extra = info.extra

    def records(path: str, cls: type) -> list:
        file = out / path
        try:
            return [cls(**r) for r in json.loads(file.read_text())] if file.is_file() else []
        except (OSError, UnicodeDecodeError, ValueError, TypeError) as err:
            raise InputFormatError(f"{file}: unreadable ({err}); delete {out} and re-run") from None

    return IngestResult(out, info.rows_per_split, extra["num_skipped"], already_complete=True,
                        skipped=records(SKIPPED_PATH, SkipRecord),
                        repairs=records(REPAIRS_PATH, RepairRecord),
                        num_sequences=extra.get("num_sequences", 0),
                        num_ingested=extra.get("num_ingested"),
                        source_notes=extra.get("source", {}))


def run(source: SequenceSource, out_dir: str | Path, config: IngestConfig = IngestConfig(),
        on_sequence: Callable[[], None] = lambda: None, dry_run: bool = False) -> IngestResult:
    """Ingest ``source`` into the motion shard folder ``out_dir`` (resuming if interrupted).

    Args:
        source: a scanned raw dataset.
        out_dir: the folder to write (created; an unfinished ingest there is resumed).
        config: the stage's settings.
        on_sequence: called after each sequence is processed (progress bars).
        dry_run: read, validate and window every sequence, check ``out_dir``, and return
            what a real run would write, writing nothing.

    Raises:
        ConfigError: ``out_dir`` holds an ingest of another config or input.
        S2CError: a bad sequence with ``on_error="fail"``.
    """
    out = Path(out_dir)
    ids = sorted(source.sequence_ids())
    fingerprint = _run_fingerprint(source, ids, config)
    if _check_out_dir(out, fingerprint):
        return _finished_result(out)
    step = config.sequences_per_shard
    chunks = [ids[start:start + step] for start in range(0, len(ids), step)]
    objects = source.objects()
    if dry_run:
        records = [_ingest_chunk(source, chunk, config, set(objects), on_sequence)[1]
                   for chunk in chunks]
        return _summary(source, out, ids, records, dry_run=True)
    atomic_write_json(out / RUN_MARKER, {"run_fingerprint": fingerprint})
    _write_objects(objects, out, config)
    records, reused = [], 0
    for index, chunk_ids in enumerate(chunks):
        marker = out / CHUNK_MARKER.format(index=index)
        if marker.is_file():
            records.append(json.loads(marker.read_text()))
            reused += 1
            for _ in chunk_ids:
                on_sequence()
            continue
        record = _chunk(source, chunk_ids, index, out, config, set(objects), on_sequence)
        atomic_write_json(marker, record)
        records.append(record)
    return _finish(source, out, config, ids, fingerprint, records, len(objects), reused)
