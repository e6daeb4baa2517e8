"""A map-style torch ``Dataset`` over a motion shard folder, safe with ``DataLoader`` workers.

The index (shard file, row group, row) is built at construction from the Parquet footers
only. Files are opened lazily, per process: the open-file cache is dropped when the dataset
is pickled into a worker and re-created there (keyed by process id, so a forked worker never
reuses its parent's handles). The last decoded row group of each file is cached as read-only
views of Arrow's buffers (``motion_shards.DecodedTable``), so reading in stored order (or
with a sampler that keeps row groups together) decodes each group once; each item's tensors
are fresh copies made from those views (one copy per item, nothing a caller does to an item
can reach the cache).

An item is a dict of tensors and metadata of one clip::

    positions       (H, N, 22, 3)  float32  m, world, canonical start
    rotations_6d    (H, N, 22, 6)  float32  global 6D rotations
    object_poses    (O, N, 7)      float32
    object_anchors  (O, N, K_o, 3) float32
    fps, start_frame               0-d tensors
    clip_id, source_id, dataset, split, action, text   str
    object_names                   list[str]

``torch.utils.data.default_collate`` stacks items whose shapes agree (one folder is
windowed to one ``clip_frames``; person-only and object datasets live in different folders).
"""

from __future__ import annotations

import os
from pathlib import Path

import pyarrow.parquet as pq
from torch.utils.data import Dataset

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion_shards import (DecodedTable, motion_shard_paths,
                                                 open_motion_shard, read_row_group)


class MotionShardDataset(Dataset):
    """Clips of a motion shard folder as tensors (module docstring).

    Args:
        folder: a folder written by ``s2c ingest``.
        split: "train", "val", "test" or None (all).

    Raises:
        InputFormatError: missing folder or info, no clips, corrupt shard footers.
        FormatVersionError: a folder of another format version.
    """

    def __init__(self, folder: str | Path, split: str | None = None) -> None:
        self.folder = Path(folder)
        self.split = split
        self.shards = motion_shard_paths(self.folder, split)
        self._index: list[tuple[int, int, int]] = []  # (shard, row group, row in group)
        for s, path in enumerate(self.shards):
            meta = open_motion_shard(path).metadata
            for g in range(meta.num_row_groups):
                self._index += [(s, g, r) for r in range(meta.row_group(g).num_rows)]
        if not self._index:
            raise InputFormatError(f"{self.folder}: no clips in split {split or 'any'}; "
                                   f"check the folder or run `s2c ingest`")
        self._pid: int | None = None
        self._files: dict[int, pq.ParquetFile] = {}
        self._groups: dict[int, tuple[int, DecodedTable]] = {}

    def __len__(self) -> int:
        return len(self._index)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.update(_pid=None, _files={}, _groups={})  # never pickle open handles
        return state

    def _file(self, shard: int) -> pq.ParquetFile:
        if self._pid != os.getpid():  # first use in this process (or a forked worker)
            self._pid, self._files, self._groups = os.getpid(), {}, {}
        if shard not in self._files:
            self._files[shard] = open_motion_shard(self.shards[shard])
        return self._files[shard]

    def _row_group(self, shard: int, group: int) -> DecodedTable:
        pf = self._file(shard)
        cached = self._groups.get(shard)
        if cached is None or cached[0] != group:
            path = self.shards[shard]
            table = read_row_group(pf, group, path)
            self._groups[shard] = cached = (group, DecodedTable(table, f"{path} row group {group}"))
        return cached[1]

    def __getitem__(self, index: int) -> dict:
        shard, group, row = self._index[index]
        return self._row_group(shard, group).item(row)
