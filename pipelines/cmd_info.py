"""``s2c info DIR``: summarise a shard folder of any kind (motion, storyboard, generated)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pyarrow.parquet as pq

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, INFO_PATH, OBJECTS_PATH,
                                                SKIPPED_PATH, UPGRADE_HINT, FolderInfo,
                                                list_shards)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("info", help="summarise a shard folder")
    p.add_argument("dir", help="a shard folder (motion, storyboard or generated)")
    p.set_defaults(func=run)


def read_raw_info(folder: Path) -> FolderInfo:
    """``meta/info.json`` without the version check (info reports a mismatch, not fails)."""
    path = folder / INFO_PATH
    if not folder.is_dir():
        raise InputFormatError(f"{folder}: no such folder")
    if not path.is_file():
        raise InputFormatError(f"{path}: missing; {folder} is not a shard folder")
    try:
        return FolderInfo(**json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError) as err:
        raise InputFormatError(f"{path}: not a valid info.json ({err})") from None
    except InputFormatError as err:  # FolderInfo's own checks (an unknown kind)
        raise InputFormatError(f"{path}: {err}") from None


def shard_rows(folder: Path) -> dict[str, tuple[int, int]]:
    """split -> (shard files, rows) counted from the Parquet footers."""
    out: dict[str, tuple[int, int]] = {}
    for path in list_shards(folder):
        try:
            rows = pq.ParquetFile(path).metadata.num_rows
        except (OSError, ValueError) as err:
            raise InputFormatError(f"{path}: unreadable Parquet file ({err}); delete it and "
                                   f"re-run the stage that wrote it") from None
        files, total = out.get(path.parent.name, (0, 0))
        out[path.parent.name] = (files + 1, total + rows)
    return out


def summary_lines(folder: Path) -> list[str]:
    info = read_raw_info(folder)
    expected = FORMAT_VERSIONS[info.kind]
    version = info.format_version if info.format_version == expected else (
        f"{info.format_version} (this sketch2colab reads {expected}; {UPGRADE_HINT})")
    lines = [f"folder:   {folder}", f"kind:     {info.kind}", f"version:  {version}",
             f"stage:    {info.stage} (sketch2colab {info.code_version})"]
    if info.fps is not None:
        lines.append(f"fps:      {info.fps:g}")
    source = info.config.get("source")
    if source:
        lines.append(f"source:   {source}")
    counted = shard_rows(folder)
    for split in sorted(set(info.rows_per_split) | set(counted)):
        files, rows = counted.get(split, (0, 0))
        lines.append(f"{split + ':':<9} {rows} rows in {files} shards"
                     + ("" if rows == info.rows_per_split.get(split, 0)
                        else f" (info.json says {info.rows_per_split.get(split, 0)})"))
    if (folder / OBJECTS_PATH).is_file():
        lines.append(f"objects:  {pq.ParquetFile(folder / OBJECTS_PATH).metadata.num_rows}")
    if (folder / SKIPPED_PATH).is_file():
        lines.append(f"skipped:  {len(json.loads((folder / SKIPPED_PATH).read_text()))} "
                     f"(see {folder / SKIPPED_PATH})")
    return lines


def run(args: argparse.Namespace) -> int:
    print("\n".join(summary_lines(Path(args.dir))))
    return 0
