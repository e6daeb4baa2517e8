"""``s2c ingest``: a raw CORE4D-Real or InterHuman root -> a motion shard folder.

At the end it prints what was written (or, with ``--dry-run``, what would be), how many
sequences were skipped per kind of reason (each one is listed in ``meta/skipped.json``),
how many were repaired (``meta/repairs.json``), and the loader's notes on how it read the
release (derived splits, action classes, folder names).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.pipelines.ingest_config import ON_ERROR, SPLIT_MODES, IngestConfig
from sketch2colab.pipelines.plural import plural

if TYPE_CHECKING:
    from sketch2colab.datasets.sources import SequenceSource
    from sketch2colab.pipelines import ingest

SOURCES = ("core4d", "interhuman")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("ingest", help="window, floor and canonicalise a raw dataset "
                              "into motion shards")
    p.add_argument("--source", required=True, choices=SOURCES, help="raw dataset format")
    p.add_argument("--root", required=True, help="raw dataset root folder")
    p.add_argument("--out", required=True, help="motion shard folder to write (or resume)")
    p.add_argument("--clip-frames", type=int, default=IngestConfig.clip_frames,
                   help="frames per clip (default %(default)s)")
    p.add_argument("--stride", type=int, default=IngestConfig.stride,
                   help="frames between clip starts (default %(default)s)")
    p.add_argument("--on-error", choices=ON_ERROR, default="skip",
                   help="skip (record in meta/skipped.json) or fail on a bad sequence")
    p.add_argument("--split-mode", choices=SPLIT_MODES, default=None,
                   help="core4d: paper 80/5/15 split (default) or official lists; "
                        "interhuman: official only (missing lists are derived)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the core4d paper split and of derived interhuman splits")
    p.add_argument("--dry-run", action="store_true",
                   help="read and validate every sequence, report what would be ingested, "
                        "write nothing")
    p.set_defaults(func=run)


def open_source(name: str, root: Path, config: IngestConfig) -> SequenceSource:
    """The loader for ``--source`` (imported lazily: each pulls in its own readers)."""
    if name == "core4d":
        from sketch2colab.datasets.core4d import Core4DSource
        return Core4DSource(root, split_mode=config.split_mode, split_seed=config.seed)
    from sketch2colab.datasets.interhuman import InterHumanSource
    return InterHumanSource(root, split_seed=config.seed)


def config_from_args(args: argparse.Namespace) -> IngestConfig:
    split_mode = args.split_mode or ("paper" if args.source == "core4d" else "official")
    if args.source == "interhuman" and split_mode != "official":
        raise ConfigError("--split-mode paper is for core4d; InterHuman has only its "
                          "official train/val/test lists")
    return IngestConfig(clip_frames=args.clip_frames, stride=args.stride,
                        on_error=args.on_error, split_mode=split_mode, seed=args.seed)


def source_note_lines(notes: dict) -> list[str]:
    """The loader's notes (``IngestResult.source_notes``) as indented lines for people."""
    lines = [f"  note: {note}" for note in notes.get("notes", [])]
    derived: dict[str, list[str]] = {}  # how -> the splits derived that way
    for split in notes.get("derived_splits", []):
        derived.setdefault(notes["splits"][split], []).append(split)
    lines += [f"  splits {', '.join(splits)}: {how}" for how, splits in derived.items()]
    actions = notes.get("actions")
    if actions:
        per_class = ", ".join(f"{a} {n}" for a, n in actions["sequences_per_class"].items())
        others = ", ".join(actions["other_first_tokens"]) or "none"
        lines.append(f"  action classes (sequences): {per_class}; first tokens mapped to "
                     f"other: {others}; {actions['unlabelled']} sequences without a label")
    return lines


def summary_lines(result: ingest.IngestResult) -> list[str]:
    """What ``s2c ingest`` prints at the end (the skip counts per kind included)."""
    from sketch2colab.datasets.motion import SPLITS
    from sketch2colab.datasets.shard_folder import SKIPPED_PATH
    from sketch2colab.datasets.sources import REPAIR_KINDS, SKIP_KINDS
    from sketch2colab.pipelines import ingest

    rows = ", ".join(f"{s} {result.rows_per_split.get(s, 0)}" for s in SPLITS)
    total = sum(result.rows_per_split.values())
    origin = "" if result.num_ingested is None else f" from {result.num_ingested} sequences"
    if result.dry_run:
        lines = [f"dry run: would write {plural(total, 'clip')} ({rows}){origin} into {result.out_dir}; "
                 "nothing was written"]
    else:
        state = "already complete" if result.already_complete else "wrote"
        lines = [f"{state}: {plural(total, 'clip')} ({rows}){origin} in {result.out_dir}"]
    if result.num_skipped:
        where = "" if result.dry_run else f"; each listed in {result.out_dir / SKIPPED_PATH}"
        lines.append(f"skipped {plural(result.num_skipped, 'input')}{where}:")
        lines += [f"  {n:6d}  {kind}: {SKIP_KINDS.get(kind, kind)}"
                  for kind, n in ingest.count_skips(result.skipped).items()]
    else:
        lines.append("skipped 0 inputs")
    for kind, n in ingest.count_repairs(result.repairs).items():
        where = "" if result.dry_run else f" (see {result.out_dir / ingest.REPAIRS_PATH})"
        lines.append(f"repaired {plural(n['sequences'], 'sequence')} ({plural(n['frames'], 'frame')}): {kind}: "
                     f"{REPAIR_KINDS.get(kind, kind)}{where}")
    return lines + source_note_lines(result.source_notes)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sketch2colab.pipelines import ingest

    config = config_from_args(args)
    source = open_source(args.source, Path(args.root), config)
    with tqdm(total=len(source.sequence_ids()), desc="ingest", unit="seq", file=sys.stderr,
              disable=not sys.stderr.isatty()) as bar:
        result = ingest.run(source, Path(args.out), config, on_sequence=lambda: bar.update(1),
                            dry_run=args.dry_run)
    print("\n".join(summary_lines(result)))
    return 0
