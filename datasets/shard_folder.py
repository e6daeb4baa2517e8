"""Shard folders (DESIGN.md, "Shard folders"; after lerobot's dataset layout).

    <folder>/meta/info.json                     FolderInfo: kind, format version, config, ...
    <folder>/meta/stats.json                    normalisation statistics (motion shards)
    <folder>/meta/objects.parquet               object table (motion shards)
    <folder>/data/<split>/shard-00000.parquet   one row per clip

This module owns the folder-level facts shared by every folder kind (motion, storyboard,
generated): path templates, ``info.json`` reading/writing with format-version checks,
atomic writes, and the tensor-column convention below. Each folder kind declares its Arrow
schema once, in its own module, with :func:`tensor_field`.

Tensor columns: an array of per-row shape (d0, d1, ...) is stored as a flat
``list<float32>`` (row-major) whose items are declared non-null, with the symbolic shape,
unit and frame in the field's metadata (``shape``, ``unit``, ``frame``, ``doc``); the
concrete dimensions come from the row's integer columns named in the shape (e.g.
``num_humans``, ``num_frames``). Plain pyarrow, pandas, polars and DuckDB read it; nothing
is pickled. Two choices keep decoding fast (``benchmarks/shard_read.py``): non-null items
spare Parquet a definition level per value, and tensor columns are written without
dictionary encoding (float data does not repeat; the writer would build a dictionary,
give up and fall back, leaving files larger and slower to decode). Files written before
items were declared non-null read the same (readers use the values and offsets only).
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
from dataclasses import asdict, dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sketch2colab.datasets.errors import FormatVersionError, InputFormatError

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
OBJECTS_PATH = "meta/objects.parquet"
SKIPPED_PATH = "meta/skipped.json"
SHARD_TEMPLATE = "data/{split}/shard-{index:05d}.parquet"

# Format version per folder kind; bump on any schema change and add a migration note here.
# Not a bump: tensor-column items became non-null (list<float not null>) within 1.0; files
# of either form read identically with this code and with the code before the change.
# storyboard 2.0 (issue 13): traj_clean_frames are fractional frames (float32, was int32) of
# arc-length resampled vertices, traj_points_3d is the smoothed 3D path whose projection is
# traj_clean, the new column stroke_sources maps stroke vertices to clean ones, and the
# default trajectory joints include the elbows; 1.0 folders must be regenerated from their
# motion folder.
FORMAT_VERSIONS: dict[str, str] = {"motion": "1.0", "storyboard": "2.0", "generated": "1.0"}
UPGRADE_HINT = "re-run the stage that wrote it with this version of sketch2colab"
# The command that regenerates a folder of each kind (named in format-version errors).
REGENERATE_COMMANDS: dict[str, str] = {
    "motion": "s2c ingest --source core4d|interhuman --root RAW_DIR --out NEW_DIR",
    "storyboard": "s2c storyboard --motion MOTION_DIR --out NEW_DIR",
    "generated": "s2c sample --checkpoint RUN --storyboard SB_DIR --out NEW_DIR",
}



def code_version() -> str:
    """The installed ``sketch2colab`` version, stored in every ``info.json`` (and ``s2c --version``)."""
    try:
        return version("sketch2colab")
    except PackageNotFoundError:  # running from a source tree without an install
        return "0+unknown"

@dataclass(frozen=True)
class FolderInfo:
    """The contents of ``meta/info.json``."""

    kind: str
    format_version: str
    stage: str
    code_version: str
    config: dict[str, Any] = field(default_factory=dict)
    fps: float | None = None
    skeleton: str = "smpl22"
    camera_convention: str = ""
    input_fingerprints: dict[str, str] = field(default_factory=dict)
    rows_per_split: dict[str, int] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in FORMAT_VERSIONS:
            raise InputFormatError(f"unknown shard folder kind {self.kind!r}; "
                                   f"expected one of {sorted(FORMAT_VERSIONS)}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename (never half-written).

    The file gets the usual permissions (0o666 less the umask), not ``mkstemp``'s 0o600, so
    a shard folder written by one user stays readable by the others who share it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(path.parent / f".{path.name}.{secrets.token_hex(8)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def _dictionary_columns(schema: pa.Schema) -> list[str]:
    """Top-level flat columns (strings, numbers): the ones worth dictionary encoding."""
    return [f.name for f in schema if not pa.types.is_nested(f.type)]


def atomic_write_table(table: pa.Table, path: Path, row_group_size: int | None = None) -> None:
    """Write a Parquet file atomically. Output bytes depend only on the table's contents."""
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, row_group_size=row_group_size, compression="zstd",
                   use_dictionary=_dictionary_columns(table.schema), write_statistics=True)
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


def write_info(folder: Path, info: FolderInfo) -> None:
    """Write ``meta/info.json``, leaving an identical file untouched: a stage re-run that changes
    nothing keeps the folder's files (and mtimes, which :func:`fingerprint_files` hashes) as they were."""
    path = Path(folder) / INFO_PATH
    content = json.loads(json.dumps(asdict(info)))
    try:
        if json.loads(path.read_text()) == content:
            return
    except (OSError, ValueError):
        pass
    atomic_write_json(path, content)


def read_info(folder: Path, kind: str | tuple[str, ...]) -> FolderInfo:
    """Read and check ``meta/info.json`` of a folder expected to be of ``kind`` (or one of several).

    Raises:
        InputFormatError: the folder or its info file is missing or unreadable, or it is
            a folder of another kind.
        FormatVersionError: it was written with another format version.
    """
    folder = Path(folder)
    path = folder / INFO_PATH
    if not folder.is_dir():
        raise InputFormatError(f"{folder}: no such folder")
    if not path.is_file():
        raise InputFormatError(f"{path}: missing; is {folder} a {kind} shard folder?")
    try:
        raw = json.loads(path.read_text())
        info = FolderInfo(**raw)
    except (json.JSONDecodeError, TypeError) as err:
        raise InputFormatError(f"{path}: not a valid info.json ({err})") from None
    except InputFormatError as err:  # FolderInfo's own checks (an unknown kind)
        raise InputFormatError(f"{path}: {err}") from None
    kinds = (kind,) if isinstance(kind, str) else tuple(kind)
    if info.kind not in kinds:
        wanted = repr(kinds[0]) if len(kinds) == 1 else " or ".join(map(repr, kinds))
        raise InputFormatError(f"{folder}: is a {info.kind!r} shard folder, expected {wanted}")
    expected = FORMAT_VERSIONS[info.kind]
    if info.format_version != expected:
        raise FormatVersionError(
            f"{folder}: {info.kind} shards of format version {info.format_version}, this "
            f"sketch2colab reads {expected}; {UPGRADE_HINT}: {REGENERATE_COMMANDS[info.kind]}")
    return info


def shard_path(folder: Path, split: str, index: int) -> Path:
    return Path(folder) / SHARD_TEMPLATE.format(split=split, index=index)


def list_shards(folder: Path, split: str | None = None) -> list[Path]:
    """Finished shard files of a folder (temporary files excluded), sorted."""
    data = Path(folder) / "data"
    splits = [split] if split else sorted(p.name for p in data.glob("*") if p.is_dir())
    return [p for s in splits for p in sorted((data / s).glob("shard-*.parquet"))]


def read_parquet(path: Path, columns: list[str] | None = None) -> pa.Table:
    """Read one Parquet file, turning corruption into a one-line error naming the file."""
    try:
        return pq.read_table(path, columns=columns)
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: unreadable Parquet file ({err}); delete it and "
                               f"re-run the stage that wrote it") from None


def iter_folder_tables(folder: Path, kind: str, split: str | None = None,
                       columns: list[str] | None = None) -> Iterator[pa.Table]:
    """Check the folder's info and yield each shard's table."""
    read_info(folder, kind)
    for path in list_shards(folder, split):
        yield read_parquet(path, columns)


def tensor_type(dtype: pa.DataType = pa.float32()) -> pa.DataType:
    """The Arrow type of a tensor column: a list of non-null ``dtype`` items."""
    return pa.list_(pa.field("item", dtype, nullable=False))


def tensor_field(name: str, shape: str, unit: str = "", frame: str = "", doc: str = "",
                 dtype: pa.DataType = pa.float32()) -> pa.Field:
    """A flat tensor column with its symbolic shape, unit and frame in the metadata."""
    meta = {"shape": shape, "unit": unit, "frame": frame, "doc": doc}
    return pa.field(name, tensor_type(dtype), nullable=False,
                    metadata={k: v for k, v in meta.items() if v})


def tensor_column(arrays: list[np.ndarray], dtype: np.dtype = np.float32) -> pa.Array:
    """Per-row arrays -> one flat ``list<dtype>`` column (row-major, non-null items)."""
    flat = [np.ascontiguousarray(a, dtype=dtype).reshape(-1) for a in arrays]
    offsets = np.zeros(len(flat) + 1, np.int32)
    np.cumsum([len(f) for f in flat], out=offsets[1:])
    values = pa.array(np.concatenate(flat) if flat else np.zeros(0, dtype))
    return pa.ListArray.from_arrays(pa.array(offsets), values, type=tensor_type(values.type))


def column_arrays(column: pa.ChunkedArray | pa.Array, shapes: list[tuple[int, ...]],
                  dtype: np.dtype = np.float32) -> list[np.ndarray]:
    """Inverse of :func:`tensor_column`: one reshaped numpy array per row (zero-copy views)."""
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    out: list[np.ndarray] = []
    for chunk in chunks:
        offsets = chunk.offsets.to_numpy()
        values = chunk.values.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
        for i in range(len(chunk)):
            shape = shapes[len(out)]
            row = values[offsets[i]:offsets[i + 1]]
            if row.size != int(np.prod(shape)):
                raise InputFormatError(f"tensor column {column!r:.40}: row {len(out)} has "
                                       f"{row.size} values, shape {shape} needs {np.prod(shape)}")
            out.append(row.reshape(shape))
    return out


def fingerprint_files(paths: list[Path]) -> str:
    """A short content hash of files (names, sizes, mtimes), for ``input_fingerprints``."""
    h = hashlib.sha256()
    for p in sorted(Path(x) for x in paths):
        st = p.stat()
        h.update(f"{p.name}:{st.st_size}:{int(st.st_mtime)}".encode())
    return h.hexdigest()[:16]


def clip_seed(global_seed: int, clip_id: str) -> int:
    """The per-clip seed derived from ``(global_seed, clip_id)`` (DESIGN.md)."""
    digest = hashlib.sha256(f"{global_seed}:{clip_id}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & 0x7FFF_FFFF_FFFF_FFFF
