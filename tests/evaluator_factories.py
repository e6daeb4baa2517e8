"""Fixture factories for the text–motion evaluator tests: a counting fake sentence encoder and a
tiny motion folder whose texts are decided by the motion (so an evaluator can learn them)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from factories import make_clip

# (text, walking speed m/s): the text is a function of the motion's direction and speed.
MOTION_CLASSES = (("two people walk forward side by side", 1.2),
                  ("two people stand still facing each other", 0.0),
                  ("two people walk backwards together", -1.2))


class FakeSentenceEncoder:
    """Deterministic unit vectors from a hash of each text; counts the texts it encodes."""

    name, version, dim = "fake-encoder", "0", 384

    def __init__(self) -> None:
        self.encoded: list[str] = []

    def encode(self, texts):
        self.encoded += list(texts)
        rows = []
        for t in texts:
            seed = int.from_bytes(hashlib.sha256(t.encode()).digest()[:8], "little")
            v = np.random.default_rng(seed).normal(size=self.dim)
            rows.append(v / np.linalg.norm(v))
        return np.asarray(rows, np.float32).reshape(len(rows), self.dim)


def make_text_motion_clips(per_class: int, split: str, num_frames: int = 24, fps: float = 15.0,
                           seed: int = 0, objects: int = 1) -> list:
    """``per_class`` clips of each :data:`MOTION_CLASSES` entry (speed jittered ±20 %), texted."""
    rng = np.random.default_rng(seed)
    clips = []
    for c, (text, speed) in enumerate(MOTION_CLASSES):
        for i in range(per_class):
            clip = make_clip(num_frames=num_frames, objects=objects, fps=fps, seed=seed + 100 * c + i,
                             clip_id=f"{split}-{c}-{i:02d}", speed=speed * rng.uniform(0.8, 1.2))
            clips.append(clip.replace(split=split, text=text, dataset="factory"))
    return clips


def make_text_motion_folder(root, per_class_train: int = 8, per_class_val: int = 4, num_frames: int = 24,
                            fps: float = 15.0) -> Path:
    """A motion shard folder (real writers) of :func:`make_text_motion_clips` train and val clips."""
    from sketch2colab.datasets.motion_shards import write_motion_shard
    from sketch2colab.datasets.shard_folder import FORMAT_VERSIONS, FolderInfo, shard_path, write_info

    folder = Path(root)
    splits = {"train": make_text_motion_clips(per_class_train, "train", num_frames, fps, seed=0),
              "val": make_text_motion_clips(per_class_val, "val", num_frames, fps, seed=1000)}
    write_info(folder, FolderInfo(kind="motion", format_version=FORMAT_VERSIONS["motion"], stage="factory",
                                  code_version="0", fps=fps,
                                  rows_per_split={s: len(c) for s, c in splits.items()}))
    for split, clips in splits.items():
        write_motion_shard(clips, shard_path(folder, split, 0))
    return folder
