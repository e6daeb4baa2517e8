"""The CTMC stage's loader: whole storyboard clips (``generation_data.storyboard_loader``'s items)
plus what L_CTMC and its val figures need per clip.

Extra per-item arrays (N frames, S states, H = max_humans):
    phase_targets   (N, S) float32  pseudo-labels π̃ per frame from the ground-truth motion (``models/phases``)
    contact_window  (H, 2, N) bool   the storyboard's contact windows (``ctmc_features.storyboard_contact_windows``)
    phase_truth     (N,) int8        the built-in generator's clip-level phase level (0, 1, 2) per frame,
                                     −1 where unknown (no ``phase_labels_root``, or real data)

Pseudo-labels need the objects' canonical boxes, read from the motion folder's object table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.shard_folder import OBJECTS_PATH
from sketch2colab.models.ctmc_features import storyboard_contact_windows
from sketch2colab.models.features import FeatureStats
from sketch2colab.models.phases import PhaseLabelConfig, clip_pseudo_labels, ground_truth_clip_phases
from sketch2colab.pipelines.training.data import (DataConfig, MotionWindowDataset, collate_batch,
                                                  read_split)
from sketch2colab.pipelines.training.harness import TrainConfig, make_loader
from sketch2colab.storyboard.types import Storyboard

PHASE_KEYS = ("phase_targets", "contact_window", "phase_truth")


def object_boxes(motion_dir: str | Path) -> dict[str, np.ndarray]:
    """Canonical-frame [min, max] corners (2, 3) of every mesh in the motion folder's object table."""
    if not (Path(motion_dir) / OBJECTS_PATH).is_file():
        return {}
    from sketch2colab.datasets.motion_shards import load_motion_objects

    return {name: np.stack([rec.asset.vertices.min(0), rec.asset.vertices.max(0)]).astype(np.float64)
            for name, rec in load_motion_objects(motion_dir).items()}


def clip_boxes(clip: MotionClip, boxes: Mapping[str, np.ndarray]) -> np.ndarray:
    """(O, 2, 3) boxes of the clip's objects; InputFormatError naming a missing one."""
    missing = [n for n in clip.object_names if n not in boxes]
    if missing:
        raise InputFormatError(f"clip {clip.clip_id!r}: object {missing[0]!r} is not in the motion folder's "
                               f"{OBJECTS_PATH}; re-run `s2c ingest`")
    return np.array([boxes[n] for n in clip.object_names], np.float64).reshape(-1, 2, 3)


class PhaseClipDataset(MotionWindowDataset):
    """:class:`MotionWindowDataset` of whole storyboard clips with the module's extra arrays."""

    def __init__(self, clips: Sequence[MotionClip], stats: FeatureStats, cfg: DataConfig, max_humans: int,
                 max_objects: int, storyboards: Mapping[str, Storyboard], boxes: Mapping[str, np.ndarray],
                 num_states: int, labels: PhaseLabelConfig, truth_root: str = "") -> None:
        super().__init__(clips, stats, cfg, max_humans, max_objects, storyboards=storyboards)
        self.extras = []
        for clip in self.clips:
            truth = ground_truth_clip_phases(truth_root, clip) if truth_root else None
            self.extras.append({
                "phase_targets": clip_pseudo_labels(clip, clip_boxes(clip, boxes), num_states, labels),
                "contact_window": storyboard_contact_windows(storyboards[clip.clip_id], max_humans),
                "phase_truth": np.full(clip.num_frames, -1, np.int8) if truth is None else truth,
            })

    def __getitem__(self, index: int) -> dict:
        item = super().__getitem__(index)
        item.update(self.extras[self.windows[index][0]])
        return item


def collate_phase_batch(items: list[dict], max_humans: int, max_objects: int) -> dict:
    """:func:`collate_batch` plus the stacked extra arrays (B, ...)."""
    batch = collate_batch(items, max_humans, max_objects)
    for key in PHASE_KEYS:
        batch[key] = torch.from_numpy(np.stack([it[key] for it in items]))
    return batch


def phase_dataset(data: DataConfig, stats: FeatureStats, max_humans: int, max_objects: int, split: str,
                  num_states: int, labels: PhaseLabelConfig, truth_root: str = "") -> PhaseClipDataset:
    """The :class:`PhaseClipDataset` of one split (clips of exactly ``data.clip_frames`` frames)."""
    clips, boards = read_split(data, split, True)
    boxes = {name: box for motion_dir, _ in data.folders for name, box in object_boxes(motion_dir).items()}
    return PhaseClipDataset(clips, stats, data, max_humans, max_objects, boards, boxes, num_states, labels, truth_root)


def phase_loader(dataset: PhaseClipDataset, train: TrainConfig, shuffle: bool, rank: int = 0,
                 world: int = 1) -> DataLoader:
    """Batches of ``dataset`` on the harness' resumable sampler."""
    h, o = dataset.max_humans, dataset.max_objects
    return make_loader(dataset, train, lambda items: collate_phase_batch(items, h, o), shuffle=shuffle,
                       rank=rank, world=world)
