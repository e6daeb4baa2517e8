"""The interface every raw-dataset loader implements, consumed by the ingest stage.

A :class:`SequenceSource` scans a dataset root once, then loads one sequence at a time
(so ingest can skip bad sequences, resume, and run in parallel). Loaders return full
sequences in the world frame of DESIGN.md (Y up, metres) at the dataset's native fps,
with ``clip_id == source_id``, the split assigned, and object anchors in world space.
Flooring (y = 0), canonical start and windowing are the ingest stage's job, not theirs.

What ingest records about its input, besides the clips:

* :class:`SkipRecord` — an input that was not ingested, with a reason and a ``kind`` from
  :data:`SKIP_KINDS` (``meta/skipped.json``; ``s2c ingest`` prints the count per kind);
* :class:`RepairRecord` — a sequence that was ingested after a documented repair or
  fallback, kinds in :data:`REPAIR_KINDS` (``meta/repairs.json``, counts in
  ``meta/info.json``);
* the source's ``describe()`` — how the loader read the release (folder names, derived
  splits, action-label mapping), stored under ``source`` in ``meta/info.json``. Its key
  ``notes`` (a list of remarks for people, e.g. how ``--root`` was resolved) is the one
  part that does not describe the data, and is left out of ingest's run fingerprint.

``load_sequence_with_repairs`` and ``describe`` are optional for a source that never
repairs anything and has nothing to say: :func:`load_with_repairs` and
:func:`describe_source` supply the defaults.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion import MotionClip, ObjectAsset

# Why an input was not ingested (the one vocabulary for skips; printed by `s2c ingest`).
SKIP_KINDS: dict[str, str] = {
    "ignored": "listed in the dataset's ignore list",
    "unlisted": "in none of the dataset's split lists",
    "missing_file": "a required file is missing",
    "bad_metadata": "object metadata unreadable or incomplete",
    "mesh": "object mesh unknown, ambiguous or unreadable",
    "frame_mismatch": "people and object have different frame counts",
    "invalid": "a file is unreadable or breaks the format (shape, dtype, NaN, rotation)",
    "too_short": "shorter than one clip (--clip-frames); clips are never padded",
    "empty_folder": "a date folder with no sequence folders (not a sequence)",
}

# What was repaired in a sequence that was ingested anyway.
REPAIR_KINDS: dict[str, str] = {
    "object_rotation_reorthonormalised": "object rotation blocks replaced by their nearest "
                                         "rotation (polar decomposition)",
    "raw_pkl_ignored": "raw motions/<id>.pkl unusable; root rotation estimated from the "
                       "processed joints instead",
}


@dataclass(frozen=True)
class SkipRecord:
    """An input that was not ingested, and why (written to ``meta/skipped.json``).

    Attributes:
        source_id: the dataset's id of the input.
        path: the file or folder concerned.
        reason: one line naming the file and the problem.
        kind: the category of the reason, a key of :data:`SKIP_KINDS`.
    """

    source_id: str
    path: str
    reason: str
    kind: str = "invalid"


@dataclass(frozen=True)
class RepairRecord:
    """A sequence ingested after a repair or fallback (written to ``meta/repairs.json``).

    Attributes:
        source_id: the dataset's id of the sequence.
        kind: a key of :data:`REPAIR_KINDS`.
        detail: one line saying what was found and what was done.
        frames: how many frames were repaired (0 when not per frame).
    """

    source_id: str
    kind: str
    detail: str
    frames: int = 0


class SequenceError(InputFormatError):
    """An ``InputFormatError`` that also says which :data:`SKIP_KINDS` category it is."""

    def __init__(self, message: str, kind: str = "invalid") -> None:
        super().__init__(message)
        self.kind = kind


def skip_kind(err: Exception) -> str:
    """The :data:`SKIP_KINDS` category of a loader error ("invalid" unless it says)."""
    return getattr(err, "kind", "invalid")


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


def load_with_repairs(source: SequenceSource, source_id: str
                      ) -> tuple[MotionClip, list[RepairRecord]]:
    """``source.load_sequence_with_repairs(id)`` if the source has it, else no repairs."""
    loader = getattr(source, "load_sequence_with_repairs", None)
    if loader is None:
        return source.load_sequence(source_id), []
    return loader(source_id)


def describe_source(source: SequenceSource) -> dict:
    """``source.describe()`` (JSON-ready notes on how the release was read), or ``{}``."""
    describe = getattr(source, "describe", None)
    return describe() if describe is not None else {}
