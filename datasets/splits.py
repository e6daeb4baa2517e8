"""Train / val / test assignment for the real loaders (CORE4D-Real, InterHuman).

Two kinds of rule, both deterministic:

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
    ``ignore_list.txt`` (ids to drop; optional) at the dataset root, or in its ``split/``
    folder as the InterGen release ships them. Ids in no list are skipped by the loader
    with a recorded reason; ignored ids are skipped even when listed.

An id listed in two different splits is an error in the list files (``InputFormatError``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np

from sketch2colab.datasets.errors import ConfigError, InputFormatError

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


def _round_half_up_percent(num_ids: int, percent: int) -> int:
    """round_half_up(percent * num_ids / 100) in exact integer arithmetic."""
    return (percent * num_ids * 2 + 100) // 200


def paper_split_counts(num_ids: int) -> tuple[int, int, int]:
    """(n_train, n_val, n_test) of the paper's 80/5/15 split of ``num_ids`` ids.

    See the module docstring for the rounding rule.
    """
    if num_ids < 0:
        raise ConfigError(f"num_ids must be >= 0, got {num_ids}")
    n_val = _round_half_up_percent(num_ids, PAPER_PERCENT[1])
    n_test = _round_half_up_percent(num_ids, PAPER_PERCENT[2])
    return num_ids - n_val - n_test, n_val, n_test


def paper_split(ids: Iterable[str], seed: int) -> dict[str, str]:
    """The paper's 80/5/15 train/val/test assignment, deterministic from ``seed``.

    Args:
        ids: sequence ids (any order, duplicates ignored).
        seed: non-negative integer seed of the permutation.

    Returns:
        ``{id: "train" | "val" | "test"}`` for every distinct id.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"split_seed must be a non-negative integer, got {seed!r}")
    ordered = sorted(set(ids))
    n_train, n_val, _ = paper_split_counts(len(ordered))
    permutation = np.random.default_rng(int(seed)).permutation(len(ordered))
    names = np.array(["train"] * n_train + ["val"] * n_val
                     + ["test"] * (len(ordered) - n_train - n_val), dtype=object)
    return {ordered[index]: str(names[rank]) for rank, index in enumerate(permutation)}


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


def read_interhuman_splits(root: str | Path) -> dict[str, str]:
    """InterHuman's ``train.txt`` / ``val.txt`` / ``test.txt`` -> ``{id: split}``.

    Raises:
        InputFormatError: a list file is missing from both ``root`` and ``root/split``, or
            one id is listed in two splits.
    """
    root = Path(root)
    assigned: dict[str, str] = {}
    for name, split in INTERHUMAN_SPLIT_LISTS:
        path = _find_interhuman_list(root, name)
        if path is None:
            raise InputFormatError(f"{root / name}: InterHuman split list not found (also "
                                   f"looked in {root / 'split'}); restore it from the release")
        _merge_listed(assigned, _read_id_lines(path), split, path)
    return assigned


def read_interhuman_ignore_list(root: str | Path) -> frozenset[str]:
    """Ids in InterHuman's ``ignore_list.txt`` (empty when the file is absent)."""
    path = _find_interhuman_list(Path(root), INTERHUMAN_IGNORE_LIST)
    return frozenset(_read_id_lines(path)) if path is not None else frozenset()
