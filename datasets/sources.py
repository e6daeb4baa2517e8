"""The interface every raw-dataset loader implements, consumed by the ingest stage.

A :class:`SequenceSource` scans a dataset root once, then loads one sequence at a time
(so ingest can skip bad sequences, resume, and run in parallel). Loaders return full
sequences in the world frame of DESIGN.md (Y up, metres) at the dataset's native fps,
with ``clip_id == source_id``, the split assigned, and object anchors in world space.
Flooring (y = 0), canonical start and windowing are the ingest stage's job, not theirs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from sketch2colab.datasets.motion import MotionClip, ObjectAsset


@dataclass(frozen=True)
class SkipRecord:
    """An input that was not ingested, and why (written to ``meta/skipped.json``)."""

    source_id: str
    path: str
    reason: str


class SequenceSource(Protocol):
    """A scanned raw dataset root."""

    dataset: str   # "core4d" or "interhuman"
    fps: float

    def sequence_ids(self) -> list[str]:
        """Loadable-looking sequence ids, sorted (e.g. ``20231002/004`` or ``1234``)."""
        ...

    def load_sequence(self, source_id: str) -> MotionClip:
        """Load one full sequence. Raises ``InputFormatError`` naming the file and problem."""
        ...

    def objects(self) -> dict[str, ObjectAsset]:
        """Object meshes by lower-case name (empty for person-only datasets)."""
        ...

    def scan_skips(self) -> list[SkipRecord]:
        """Inputs rejected while scanning (ignore list, missing files, unknown meshes, ...)."""
        ...
