"""Benchmark: clips/s decoded to torch tensors from motion shards vs. one .npy per clip per person.

What it does, in one run:

1. ``s2c synth`` data (InterHuman or CORE4D format) -> ``s2c ingest`` into a temporary folder
   (``--stride`` below the default gives more windows per sequence, i.e. more clips).
2. The baseline layout, written from the very same clips: one ``.npy`` file per clip per
   person, ``person1/<clip>.npy`` and ``person2/<clip>.npy`` (InterGen's loader layout, what
   a user does today), each (N, 198) float32 = positions (22 x 3) then global 6D rotations
   (22 x 6); clips with objects add ``objects/<clip>.npy`` (O, N, 7 + 3 K_o) = poses then
   anchors. The files hold exactly the tensors' values, so the baseline does no conversion.
3. Checks that every reader yields the same clip ids with bit-identical tensors.
4. Times full passes over all clips, interleaving the readers, ``--repeats`` times each:
   * ``shards, MotionShardDataset``: ``ds[i]`` for every i (the training ``Dataset``, one
     clip's tensors per item, the reader the target is about);
   * ``shards, iter_motion_batches``: stacked tensors per row group (the fast path);
   * ``npy per clip per person``: ``np.load`` per file -> ``torch.from_numpy`` -> one clip's
     tensors per item (as an InterGen-style ``Dataset.__getitem__`` does).
   Each timed pass starts by listing / opening its folder (the Dataset builds its index from
   the Parquet footers, the baseline globs its files). File cache: ``cold`` evicts every file
   of both layouts from the page cache (``fsync`` + ``posix_fadvise(DONTNEED)``, no root
   needed) before each pass; ``warm`` runs one untimed pass of each reader first. The
   virtual disk may still be cached by the host, hence "cold-ish".

Prints, per reader, clips/s of the best and the median pass (wall clock) and the median CPU
time per clip (``time.process_time``, all threads; steadier than wall time on a shared
machine, blind to waiting for the disk), each with its ratio to the npy baseline.
Usage: ``python benchmarks/shard_read.py [--sequences 16] [--stride 10] [--cache both]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch

from sketch2colab.datasets import load_motion_folder
from sketch2colab.datasets.motion_shards import iter_motion_batches
from sketch2colab.datasets.synth.generate import SynthConfig, run as run_synth
from sketch2colab.datasets.torch_dataset import MotionShardDataset
from sketch2colab.pipelines import ingest

TENSORS = ("positions", "rotations_6d", "object_poses", "object_anchors")
Item = dict[str, object]


def build_shards(work: Path, source: str, sequences: int, clip_frames: int, stride: int) -> Path:
    """synth -> ingest; returns the motion shard folder."""
    run_synth(SynthConfig(clips=sequences, seed=0, format=source), work / "raw")
    if source == "core4d":
        from sketch2colab.datasets.core4d import Core4DSource
        raw = Core4DSource(work / "raw" / "core4d")
    else:
        from sketch2colab.datasets.interhuman import InterHumanSource
        raw = InterHumanSource(work / "raw" / "interhuman")
    config = ingest.IngestConfig(clip_frames=clip_frames, stride=stride, sdf_resolution=8)
    return ingest.run(raw, work / "motion", config).out_dir


def _file_stem(clip_id: str) -> str:
    return clip_id.replace(":", "_").replace("/", "-")


def write_npy_layout(motion: Path, out: Path) -> list[str]:
    """The same clips as one .npy per clip per person (module docstring); returns clip ids."""
    ids = []
    for clip in load_motion_folder(motion):
        stem, n = _file_stem(clip.clip_id), clip.num_frames
        for h in range(clip.num_humans):
            rows = np.concatenate([clip.positions[h].reshape(n, -1),       # (N, 66)
                                   clip.rotations_6d[h].reshape(n, -1)], 1)  # (N, 132)
            (out / f"person{h + 1}").mkdir(parents=True, exist_ok=True)
            np.save(out / f"person{h + 1}" / f"{stem}.npy", rows)
        if clip.num_objects:
            obj = np.concatenate([clip.object_poses,                          # (O, N, 7)
                                  clip.object_anchors.reshape(clip.num_objects, n, -1)], 2)
            (out / "objects").mkdir(parents=True, exist_ok=True)
            np.save(out / "objects" / f"{stem}.npy", obj)
        ids.append(clip.clip_id)
    (out / "clip_ids.txt").write_text("\n".join(ids) + "\n")
    return ids


def npy_items(folder: Path) -> Iterator[Item]:
    """Baseline reader: one clip's tensors per item from the per-person .npy files."""
    ids = (folder / "clip_ids.txt").read_text().split()
    people = sorted(p for p in folder.glob("person*") if p.is_dir())
    has_objects = (folder / "objects").is_dir()
    for clip_id in ids:
        stem = _file_stem(clip_id)
        rows = [torch.from_numpy(np.load(p / f"{stem}.npy")) for p in people]  # (N, 198) each
        n = rows[0].shape[0]
        item: Item = {
            "clip_id": clip_id,
            "positions": torch.stack([r[:, :66].reshape(n, 22, 3) for r in rows]),
            "rotations_6d": torch.stack([r[:, 66:].reshape(n, 22, 6) for r in rows]),
        }
        if has_objects:
            obj = torch.from_numpy(np.load(folder / "objects" / f"{stem}.npy"))  # (O, N, C)
            item["object_poses"] = obj[..., :7].contiguous()
            item["object_anchors"] = obj[..., 7:].reshape(obj.shape[0], n, -1, 3).contiguous()
        else:
            item["object_poses"] = torch.zeros(0, n, 7)
            item["object_anchors"] = torch.zeros(0, n, 0, 3)
        yield item


def dataset_items(motion: Path) -> Iterator[Item]:
    ds = MotionShardDataset(motion)
    for i in range(len(ds)):
        yield ds[i]


def batch_items(motion: Path) -> Iterator[Item]:
    """Rows of the fast path's stacked batches (unstacked only for the equality check)."""
    for batch in iter_motion_batches(motion):
        for i, clip_id in enumerate(batch["clip_id"]):
            yield {"clip_id": clip_id, **{k: batch[k][i] for k in TENSORS}}


def count_dataset(motion: Path) -> int:
    ds = MotionShardDataset(motion)
    for i in range(len(ds)):
        ds[i]
    return len(ds)


def count_batches(motion: Path) -> int:
    return sum(len(b["clip_id"]) for b in iter_motion_batches(motion))


def count_npy(folder: Path) -> int:
    return sum(1 for _ in npy_items(folder))


def check_same_tensors(readers: dict[str, Callable[[], Iterator[Item]]]) -> int:
    """Every reader yields the same clip ids with bit-identical tensors; returns the count."""
    results = {name: {item["clip_id"]: item for item in read()} for name, read in readers.items()}
    (ref_name, ref), *others = results.items()
    for name, got in others:
        assert sorted(got) == sorted(ref), f"{name} and {ref_name} yield different clip ids"
        for clip_id, item in ref.items():
            for key in TENSORS:
                a, b = item[key], got[clip_id][key]
                assert a.dtype == b.dtype == torch.float32 and a.shape == b.shape and \
                    torch.equal(a, b), f"{name} differs from {ref_name}: {clip_id} {key}"
    return len(ref)


def evict(folder: Path) -> None:
    """Drop a folder's files from the page cache (they are clean after os.sync())."""
    for path in folder.rglob("*"):
        if path.is_file():
            fd = os.open(path, os.O_RDONLY)
            try:
                os.fsync(fd)
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            finally:
                os.close(fd)


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def time_readers(readers: dict[str, Callable[[], int]], folders: list[Path], cache: str,
                 repeats: int) -> dict[str, list[tuple[float, float]]]:
    """(wall, CPU) seconds per full pass for each reader, passes interleaved across readers."""
    if cache == "warm":
        for read in readers.values():
            read()
    seconds: dict[str, list[tuple[float, float]]] = {name: [] for name in readers}
    for _ in range(repeats):
        for name, read in readers.items():
            if cache == "cold":
                for folder in folders:
                    evict(folder)
            wall, cpu = time.perf_counter(), time.process_time()
            read()
            seconds[name].append((time.perf_counter() - wall, time.process_time() - cpu))
    return seconds


def report(seconds: dict[str, list[tuple[float, float]]], num_clips: int, baseline: str) -> None:
    """Best and median clips/s (wall clock) and CPU time per clip; ratios to ``baseline``."""
    best = {n: num_clips / min(w for w, _ in s) for n, s in seconds.items()}
    median = {n: num_clips / statistics.median(w for w, _ in s) for n, s in seconds.items()}
    cpu = {n: 1e6 * statistics.median(c for _, c in s) / num_clips for n, s in seconds.items()}
    print(f"  {'reader':<29} {'best clips/s':>12} {'median':>8} {'CPU us/clip':>12}   "
          f"ratio to npy: best / median / CPU")
    for name in seconds:
        ratio = "" if name == baseline else (
            f"{best[name] / best[baseline]:.2f}x / {median[name] / median[baseline]:.2f}x / "
            f"{cpu[baseline] / cpu[name]:.2f}x")
        print(f"  {name:<29} {best[name]:12.0f} {median[name]:8.0f} {cpu[name]:12.0f}   {ratio}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--source", choices=("interhuman", "core4d"), default="interhuman")
    parser.add_argument("--sequences", type=int, default=16, help="synth sequences")
    parser.add_argument("--clip-frames", type=int, default=120)
    parser.add_argument("--stride", type=int, default=10,
                        help="ingest stride (larger -> fewer clips)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cache", choices=("cold", "warm", "both"), default="both")
    parser.add_argument("--workdir", default=None, help="where to build the data (default: a "
                        "temporary folder, deleted afterwards)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        work = Path(tmp)
        start = time.perf_counter()
        motion = build_shards(work, args.source, args.sequences, args.clip_frames, args.stride)
        npy = work / "npy"
        write_npy_layout(motion, npy)
        os.sync()
        num_clips = check_same_tensors({"shards, MotionShardDataset": lambda: dataset_items(motion),
                                        "shards, iter_motion_batches": lambda: batch_items(motion),
                                        "npy per clip per person": lambda: npy_items(npy)})
        print(f"data: {num_clips} clips of {args.clip_frames} frames ({args.source}), built and "
              f"checked bit-identical across readers in {time.perf_counter() - start:.1f} s")
        print(f"on disk: shards {folder_bytes(motion / 'data') / 1e6:.1f} MB in "
              f"{len(list((motion / 'data').rglob('*.parquet')))} files; npy "
              f"{folder_bytes(npy) / 1e6:.1f} MB in {len(list(npy.rglob('*.npy')))} files")
        readers = {"shards, MotionShardDataset": lambda: count_dataset(motion),
                   "shards, iter_motion_batches": lambda: count_batches(motion),
                   "npy per clip per person": lambda: count_npy(npy)}
        caches = ("cold", "warm") if args.cache == "both" else (args.cache,)
        for cache in caches:
            seconds = time_readers(readers, [motion, npy], cache, args.repeats)
            print(f"\n{cache} file cache, {args.repeats} passes per reader:")
            report(seconds, num_clips, "npy per clip per person")

if __name__ == "__main__":
    main()
