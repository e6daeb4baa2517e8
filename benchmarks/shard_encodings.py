"""Why shard reads are not 5x the npy baseline: decode cost of Parquet layouts of the same tensors.

Companion of ``shard_read.py`` (same data: synth -> ingest, then the npy baseline layout).
The motion shards' ``positions`` and ``rotations_6d`` columns are rewritten in several
Parquet layouts, each file read back row group by row group into one float32 tensor per
clip and column (one copy out of Arrow, as the readers do), warm file cache:

* ``list<float>, nullable items, dictionary`` - what the writer produced before;
* ``list<float>, non-null items, plain``      - what it produces now (codecs zstd, lz4, none);
* ``large_binary float32 bytes, plain``         - a format change, **not adopted**: pandas /
  DuckDB would see bytes, not numbers; shown for what it would buy.

against ``np.load`` of the two per-person files of each clip + ``torch.from_numpy``. Prints
the best-of-N wall time and median CPU time per clip and the ratio npy / layout (> 1: the
layout is faster). Usage: ``python benchmarks/shard_encodings.py [--sequences 16]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from shard_read import build_shards, count_npy, write_npy_layout
from sketch2colab.datasets.shard_folder import list_shards

COLUMNS = ("positions", "rotations_6d")


def _as_binary(column: pa.ChunkedArray) -> pa.Array:
    """list<float32> -> large_binary of the same little-endian float32 bytes per row."""
    chunk = column.combine_chunks()
    offsets = chunk.offsets.to_numpy().astype(np.int64) * 4
    values = chunk.values.to_numpy()
    data = pa.py_buffer(values[: offsets[-1] // 4].tobytes())
    return pa.LargeBinaryArray.from_buffers(pa.large_binary(), len(chunk),
                                            [None, pa.py_buffer(offsets), data])


def write_layouts(motion: Path, out: Path) -> dict[str, Path]:
    table = pa.concat_tables(pq.read_table(p, columns=list(COLUMNS)) for p in list_shards(motion))
    nullable = pa.table({n: table[n].cast(pa.list_(pa.float32())) for n in COLUMNS})
    non_null = pa.table({n: table[n] for n in COLUMNS})
    binary = pa.table({n: _as_binary(table[n]) for n in COLUMNS})
    layouts = {"list, nullable items, dictionary, zstd": (nullable, "zstd", True)}
    for codec in ("zstd", "lz4", "none"):
        layouts[f"list, non-null items, plain, {codec}"] = (non_null, codec, False)
    for codec in ("zstd", "lz4", "none"):
        layouts[f"large_binary, plain, {codec}"] = (binary, codec, False)
    paths = {}
    for k, (name, (tbl, codec, dictionary)) in enumerate(layouts.items()):
        paths[name] = out / f"layout-{k}.parquet"
        pq.write_table(tbl, paths[name], row_group_size=16, compression=codec,
                       use_dictionary=dictionary)
    return paths


def read_layout(path: Path) -> int:
    """Every clip's columns as tensors (one copy out of Arrow's buffers); returns the count."""
    pf, rows = pq.ParquetFile(path), 0
    for g in range(pf.num_row_groups):
        group = pf.read_row_group(g)
        for name in COLUMNS:
            chunk = group.column(name).chunk(0)
            if pa.types.is_large_binary(chunk.type):
                offsets = np.frombuffer(chunk.buffers()[1], np.int64)[chunk.offset:]
                data = np.frombuffer(chunk.buffers()[2], np.uint8)
                for r in range(len(chunk)):
                    torch.from_numpy(data[offsets[r]:offsets[r + 1]].view(np.float32).copy())
            else:
                values, offsets = chunk.values.to_numpy(), chunk.offsets.to_numpy()
                for r in range(len(chunk)):
                    torch.from_numpy(values[offsets[r]:offsets[r + 1]].copy())
        rows += group.num_rows
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sequences", type=int, default=16)
    parser.add_argument("--stride", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        motion = build_shards(work, "interhuman", args.sequences, 120, args.stride)
        write_npy_layout(motion, work / "npy")
        readers = {name: (lambda p=p: read_layout(p))
                   for name, p in write_layouts(motion, work).items()}
        readers["npy per clip per person"] = lambda: count_npy(work / "npy")
        num_clips = {name: read() for name, read in readers.items()}  # also warms the cache
        assert len(set(num_clips.values())) == 1, num_clips
        clips = num_clips["npy per clip per person"]
        wall = {name: [] for name in readers}
        cpu = {name: [] for name in readers}
        for _ in range(args.repeats):
            for name, read in readers.items():
                w, c = time.perf_counter(), time.process_time()
                read()
                wall[name].append(time.perf_counter() - w)
                cpu[name].append(time.process_time() - c)
        sizes = {name: (work / f"layout-{k}.parquet").stat().st_size / 1e6
                 for k, name in enumerate(list(readers)[:-1])}
        best = {n: 1e6 * min(v) / clips for n, v in wall.items()}
        med_cpu = {n: 1e6 * statistics.median(v) / clips for n, v in cpu.items()}
        base = "npy per clip per person"
        print(f"{clips} clips, positions + rotations_6d (190 kB/clip raw), warm cache, "
              f"{args.repeats} passes")
        print(f"  {'layout':<40} {'MB':>6} {'best us/clip':>13} {'CPU us/clip':>12}   npy / layout")
        for name in readers:
            size = f"{sizes[name]:6.1f}" if name in sizes else "      "
            ratio = "" if name == base else (f"{best[base] / best[name]:.2f}x / "
                                             f"{med_cpu[base] / med_cpu[name]:.2f}x")
            print(f"  {name:<40} {size} {best[name]:13.0f} {med_cpu[name]:12.0f}   {ratio}")


if __name__ == "__main__":
    main()
