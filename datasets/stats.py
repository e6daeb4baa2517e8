"""Normalisation statistics of a motion shard folder, ``meta/stats.json``.

Per-channel mean and standard deviation over every frame, person (or object) and clip of the
**train** split, so training stages normalise as ``(x - mean) / std``. Layout::

    {
      "split": "train", "num_clips": 96, "min_std": 1e-4,
      "channels": {
        "<key>": {"shape": [...], "unit": "...", "doc": "...", "count": <samples>,
                  "mean": <nested list of that shape> | null, "std": <same> | null},
        ...
      }
    }

Keys (shapes are per sample; a sample is one person or object at one frame):

    positions       (22, 3)  m        joint positions (world, canonical start)
    rotations_6d    (22, 6)  1        global joint rotations, 6D convention
    velocities      (22, 3)  m/frame  positions[n + 1] - positions[n], at the folder's fps
    object_poses    (7,)     m, 1     translation + quaternion (w, x, y, z)
    object_anchors  (K_o, 3) m        anchors in world space

``std`` is the population standard deviation clamped below at ``min_std`` so constant
channels (e.g. an upright object's quaternion) divide safely; ``count`` is 0 and
``mean``/``std`` are null when the split holds no such samples (no objects, no train clips).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import STATS_PATH

MIN_STD = 1e-4

CHANNELS: dict[str, tuple[str, str]] = {
    "positions": ("m", "joint positions, world frame after canonical start"),
    "rotations_6d": ("1", "global joint rotations, 6D convention of datasets/rotations.py"),
    "velocities": ("m/frame", "per-frame joint displacement positions[n+1] - positions[n]"),
    "object_poses": ("m, 1", "object translation + quaternion (w, x, y, z)"),
    "object_anchors": ("m", "object anchors, world frame"),
}


def _samples(batch: dict) -> dict[str, np.ndarray]:
    """One batch of stacked clips -> (S, *channel shape) samples per key."""
    pos = np.asarray(batch["positions"], np.float64)  # (B, H, N, 22, 3)
    out = {
        "positions": pos.reshape(-1, *pos.shape[-2:]),
        "rotations_6d": np.asarray(batch["rotations_6d"], np.float64).reshape(-1, *pos.shape[-2:-1], 6),
        "velocities": np.diff(pos, axis=2).reshape(-1, *pos.shape[-2:]),
    }
    poses = np.asarray(batch["object_poses"], np.float64)  # (B, O, N, 7)
    anchors = np.asarray(batch["object_anchors"], np.float64)  # (B, O, N, K, 3)
    if poses.size:  # person-only datasets (InterHuman) have O = 0: no object channels
        out["object_poses"] = poses.reshape(-1, 7)
        out["object_anchors"] = anchors.reshape(-1, *anchors.shape[-2:])
    return out


def compute_motion_stats(batches: Iterable[dict]) -> dict:
    """Statistics (module layout) from stacked batches of train clips.

    Args:
        batches: dicts with ``positions`` (B, H, N, 22, 3), ``rotations_6d``
            (B, H, N, 22, 6), ``object_poses`` (B, O, N, 7), ``object_anchors``
            (B, O, N, K, 3), as numpy arrays or tensors (``motion_shards.table_to_batches``).
    """
    sums: dict[str, list] = {}
    num_clips = 0
    for batch in batches:
        num_clips += len(batch["positions"])
        for key, x in _samples(batch).items():
            if len(x) == 0:
                continue
            acc = sums.setdefault(key, [0, np.zeros(x.shape[1:]), np.zeros(x.shape[1:])])
            if acc[1].shape != x.shape[1:]:
                raise InputFormatError(f"stats: {key} samples of shape {x.shape[1:]} and "
                                       f"{acc[1].shape} in one folder")
            acc[0] += len(x)
            acc[1] += x.sum(axis=0)
            acc[2] += np.square(x).sum(axis=0)
    channels = {}
    for key, (unit, doc) in CHANNELS.items():
        entry: dict = {"unit": unit, "doc": doc, "count": 0, "shape": None, "mean": None,
                       "std": None}
        if key in sums:
            count, s1, s2 = sums[key]
            mean = s1 / count
            std = np.maximum(np.sqrt(np.maximum(s2 / count - mean ** 2, 0.0)), MIN_STD)
            entry.update(count=int(count), shape=list(mean.shape),
                         mean=np.round(mean, 7).tolist(), std=np.round(std, 7).tolist())
        channels[key] = entry
    return {"split": "train", "num_clips": num_clips, "min_std": MIN_STD, "channels": channels}


def load_motion_stats(folder: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``meta/stats.json`` of a motion folder -> key -> (mean, std) float32 arrays.

    Keys whose count is 0 are left out.
    """
    path = Path(folder) / STATS_PATH
    try:
        raw = json.loads(path.read_text())
        stats = {k: (np.asarray(v["mean"], np.float32), np.asarray(v["std"], np.float32))
                 for k, v in raw["channels"].items() if v.get("count")}
        bad = [k for k, (mean, std) in stats.items() if mean.shape != std.shape]
        if bad:
            raise ValueError(f"mean and std shapes differ for {bad}")
    except FileNotFoundError:
        raise InputFormatError(f"{path}: missing; re-run `s2c ingest` for this folder") from None
    except (ValueError, KeyError, TypeError, AttributeError) as err:  # JSONDecodeError too
        raise InputFormatError(f"{path}: not a valid stats.json ({type(err).__name__}: {err}); "
                               f"re-run `s2c ingest`") from None
    return stats
