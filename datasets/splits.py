"""Train / val / test assignment for the real loaders (CORE4D-Real, InterHuman).

Three rules, all deterministic:

(a) **Paper split** (Supp. S4.1, "Datasets": CORE4D "80/5/15 train, val, and test", after
    COLLAGE). The sorted, de-duplicated ids are permuted by
    ``numpy.random.default_rng(seed).permutation``; the first ``n_train`` of the permuted
    order are ``train``, the next ``n_val`` are ``val``, the rest ``test``. Rounding, in
    exact integer arithmetic: ``n_val = round_half_up(5 n / 100)``,
    ``n_test = round_half_up(15 n / 100)``, ``n_train = n - n_val - n_test`` (train takes
    what rounding leaves: n = 10 -> 7/1/2, n = 20 -> 16/1/3, n = 1000 -> 800/50/150).

(b) **Listed splits**: the dataset's own lists.

    CORE4D official: ``train_sequence_names.json`` -> ``train``;
    ``test_sequence_names_seen_obj.json`` and ``test_sequence_names_unseen_obj.json`` ->
    ``test``. Each is a JSON list of entries ``"<date>.<seq>"`` naming the folder
    ``<date>/<seq>`` (split at the first ``.``; date folders such as ``20231003_1`` contain
    no dot, while sequence names can be non-numeric, e.g. ``tst`` or ``0-1``). The official
    release has no validation list: in this mode ``val`` is empty, and a sequence in no
    list is *skipped with a recorded reason* by the loader rather than put in ``val`` —
    inventing a validation set would silently change the benchmark.

    InterHuman: ``train.txt``, ``val.txt``, ``test.txt`` (one id per line) and
    ``ignore_list.txt`` (ids to drop) at the dataset root, or in its ``split/`` folder as
    the InterHuman release ships them. Each list is optional, as in InterGen's own
    ``datasets/interhuman.py``, which opens each one tolerantly (one version of the InterGen
    repository ships ``data/inter_human_processed/`` with only ``train.txt`` and
    ``ignore_list.txt``). When all three split lists exist, an id in none of them is
    skipped by the loader with a recorded reason. When some are missing, the missing
    splits are **derived** (:func:`derive_splits`): the ids found on disk that no present
    list names share the missing splits in the paper's proportions, deterministically from
    the seed; the loader reports which splits were derived and how. Ignored ids are skipped
    even when listed.

(c) **Derived splits** (:func:`derive_splits`): rule (a) restricted to some of the
    splits. For splits S (in train, val, test order) with paper percents p_s and
    P = sum p_s, each split but the first gets ``round_half_up(p_s n / P)`` ids and the
    first takes what rounding leaves; ids are taken in the order of
    ``default_rng(seed).permutation`` over the sorted ids, splits in the order of S. With
    S = (train, val, test) this is exactly the paper split; with S = (val, test) the ids
    go 1 : 3 (5 : 15) to val and test.

An id listed in two different splits is an error in the list files (``InputFormatError``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import SPLITS

PAPER_PERCENT: tuple[int, int, int] = (80, 5, 15)  # train, val, test

CORE4D_OFFICIAL_LISTS: tuple[tuple[str, str], ...] = (
    ("train_sequence_names.json", "train"),
    ("test_sequence_names_seen_obj.json", "test"),
    ("test_sequence_names_unseen_obj.json", "test"),
)

INTERHUMAN_SPLIT_LISTS: tuple[tuple[str, str], ...] = (
    ("train.txt", "train"), ("val.txt", "val"), ("test.txt", "test"),
)
INTERHUMAN_IGNORE_LIST = "ignore_list.txt"
INTERHUMAN_SPLIT_FOLDERS: tuple[str, ...] = (".", "split")  # searched in this order


def _round_half_up_fraction(num_ids: int, part: int, whole: int) -> int:
    """round_half_up(part * num_ids / whole) in exact integer arithmetic."""
    return (part * num_ids * 2 + whole) // (2 * whole)


def split_counts(num_ids: int, splits: tuple[str, ...] = SPLITS) -> tuple[int, ...]:
    """Ids per split when ``num_ids`` ids share ``splits`` in the paper's proportions.

    See the module docstring, rule (c): every split but the first is rounded half up, the
    first takes what rounding leaves.

    Raises:
        ConfigError: negative ``num_ids``, or ``splits`` empty, repeated or not in SPLITS.
    """
    if num_ids < 0:
        raise ConfigError(f"num_ids must be >= 0, got {num_ids}")
    if not splits or len(set(splits)) != len(splits) or not set(splits) <= set(SPLITS):
        raise ConfigError(f"splits must be distinct names from {SPLITS}, got {splits!r}")
    percent = dict(zip(SPLITS, PAPER_PERCENT))
    whole = sum(percent[s] for s in splits)
    rest = [_round_half_up_fraction(num_ids, percent[s], whole) for s in splits[1:]]
    return (num_ids - sum(rest), *rest)


def paper_split_counts(num_ids: int) -> tuple[int, int, int]:
    """(n_train, n_val, n_test) of the paper's 80/5/15 split of ``num_ids`` ids.

    See the module docstring for the rounding rule.
    """
    return split_counts(num_ids, SPLITS)


def derive_splits(ids: Iterable[str], seed: int, splits: tuple[str, ...] = SPLITS
                  ) -> dict[str, str]:
    """Assign ids to ``splits`` in the paper's proportions, deterministic from ``seed``.

    Module docstring, rule (c); ``derive_splits(ids, seed)`` is the paper split (a).

    Args:
        ids: sequence ids (any order, duplicates ignored).
        seed: non-negative integer seed of the permutation.
        splits: the splits to fill, in train, val, test order.

    Returns:
        ``{id: split}`` for every distinct id.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"split_seed must be a non-negative integer, got {seed!r}")
    ordered = sorted(set(ids))
    counts = split_counts(len(ordered), tuple(s for s in SPLITS if s in splits))
    names = np.repeat(np.array([s for s in SPLITS if s in splits], dtype=object), counts)
    permutation = np.random.default_rng(int(seed)).permutation(len(ordered))
    return {ordered[index]: str(names[rank]) for rank, index in enumerate(permutation)}


def paper_split(ids: Iterable[str], seed: int) -> dict[str, str]:
    """The paper's 80/5/15 train/val/test assignment, deterministic from ``seed``.

    Args:
        ids: sequence ids (any order, duplicates ignored).
        seed: non-negative integer seed of the permutation.

    Returns:
        ``{id: "train" | "val" | "test"}`` for every distinct id.
    """
    return derive_splits(ids, seed, SPLITS)


def core4d_id_from_list_entry(entry: object, where: str = "CORE4D split list") -> str:
    """``"20231002.004"`` -> ``"20231002/004"`` (the sequence folder, relative to the date).

    Raises:
        InputFormatError: the entry is not a string ``<date>.<seq>`` with both parts non-empty.
    """
    if not isinstance(entry, str) or "." not in entry:
        raise InputFormatError(f"{where}: entry {entry!r} is not of the form '<date>.<seq>' "
                               "(e.g. '20231002.004'); fix or re-download the list")
    date, seq = entry.strip().split(".", 1)
    if not date or not seq or "/" in entry or any(c.isspace() for c in date + seq):
        raise InputFormatError(f"{where}: entry {entry!r} is not of the form '<date>.<seq>' "
                               "(e.g. '20231002.004'); fix or re-download the list")
    return f"{date}/{seq}"


def _merge_listed(assigned: dict[str, str], ids: Iterable[str], split: str, where: Path) -> None:
    for sid in ids:
        previous = assigned.setdefault(sid, split)
        if previous != split:
            raise InputFormatError(f"{where}: {sid!r} is listed as {split!r} but an earlier "
                                   f"list puts it in {previous!r}; remove one of the entries")


def read_core4d_official_splits(lists_dir: str | Path) -> dict[str, str]:
    """CORE4D's official lists -> ``{"<date>/<seq>": "train" | "test"}``.

    Args:
        lists_dir: folder holding the three JSON lists of ``CORE4D_OFFICIAL_LISTS``.

    Raises:
        InputFormatError: a list is missing, is not a JSON list of entries, has a malformed
            entry, or puts one sequence in both train and test.
    """
    lists_dir = Path(lists_dir)
    assigned: dict[str, str] = {}
    for name, split in CORE4D_OFFICIAL_LISTS:
        path = lists_dir / name
        if not path.is_file():
            raise InputFormatError(f"{path}: official CORE4D split list not found; copy the "
                                   "three *_sequence_names*.json files there or use "
                                   "split_mode='paper'")
        try:
            entries = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputFormatError(f"{path}: not valid JSON ({err}); re-download it") from err
        if not isinstance(entries, list):
            raise InputFormatError(f"{path}: expected a JSON list of '<date>.<seq>' entries, "
                                   f"got {type(entries).__name__}")
        _merge_listed(assigned, (core4d_id_from_list_entry(e, str(path)) for e in entries),
                      split, path)
    return assigned


def _find_interhuman_list(root: Path, name: str) -> Path | None:
    for folder in INTERHUMAN_SPLIT_FOLDERS:
        path = root / folder / name
        if path.is_file():
            return path
    return None


def _read_id_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputFormatError(f"{path}: cannot read id list ({err}); re-download it") from err
    return [line.strip() for line in text.splitlines() if line.strip()]


def find_interhuman_split_lists(root: str | Path) -> dict[str, Path]:
    """The InterHuman split lists present: ``{split: path}`` (root first, then ``split/``)."""
    root = Path(root)
    found = {split: _find_interhuman_list(root, name) for name, split in INTERHUMAN_SPLIT_LISTS}
    return {split: path for split, path in found.items() if path is not None}


def read_interhuman_splits(root: str | Path) -> dict[str, str]:
    """The InterHuman split lists present -> ``{id: split}`` (missing lists are allowed).

    Raises:
        InputFormatError: a list is unreadable, or one id is listed in two splits.
    """
    assigned: dict[str, str] = {}
    for split, path in find_interhuman_split_lists(root).items():
        _merge_listed(assigned, _read_id_lines(path), split, path)
    return assigned


@dataclass(frozen=True)
class InterHumanSplits:
    """The split of every InterHuman id found, and where each split came from.

    Attributes:
        assigned: ``{id: split}``; ids absent are in no split (skipped by the loader).
        sources: ``{split: how}``, e.g. ``"listed in split/train.txt"`` or
            ``"derived: ..."`` (stored in ``meta/info.json``).
        derived: the splits that had no list.
    """

    assigned: dict[str, str]
    sources: dict[str, str]
    derived: tuple[str, ...]


def interhuman_splits(root: str | Path, ids: Iterable[str], seed: int) -> InterHumanSplits:
    """Listed splits plus, for the lists that are missing, derived ones (module docstring).

    Args:
        root: the InterHuman root.
        ids: every id found on disk (ignored and broken ones included, so that fixing or
            un-ignoring one sequence does not move the others).
        seed: seed of the derived splits.

    Raises:
        InputFormatError: a list is unreadable or one id is listed in two splits.
    """
    root = Path(root)
    lists = find_interhuman_split_lists(root)
    assigned = read_interhuman_splits(root)
    derived = tuple(s for s in SPLITS if s not in lists)
    sources = {s: f"listed in {lists[s].relative_to(root).as_posix()}" for s in lists}
    if derived:
        unlisted = sorted(set(ids) - set(assigned))
        assigned.update(derive_splits(unlisted, seed, derived))
        percents = " : ".join(str(PAPER_PERCENT[SPLITS.index(s)]) for s in derived)
        how = (f"derived: the {len(unlisted)} ids found in no present list, shared by "
               f"{'/'.join(derived)} in the paper's proportions {percents} (seed {seed}; "
               "datasets/splits.py rule (c))")
        sources.update({s: how for s in derived})
    return InterHumanSplits(assigned, {s: sources[s] for s in SPLITS}, derived)


def read_interhuman_ignore_list(root: str | Path) -> frozenset[str]:
    """Ids in InterHuman's ``ignore_list.txt`` (empty when the file is absent)."""
    path = _find_interhuman_list(Path(root), INTERHUMAN_IGNORE_LIST)
    return frozenset(_read_id_lines(path)) if path is not None else frozenset()
