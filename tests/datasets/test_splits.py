"""Split rules: the paper's seeded 80/5/15 split and the datasets' own lists."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.splits import (
    CORE4D_OFFICIAL_LISTS, core4d_id_from_list_entry, derive_splits, find_interhuman_split_lists,
    interhuman_splits, paper_split, paper_split_counts, read_core4d_official_splits,
    read_interhuman_ignore_list, read_interhuman_splits, split_counts,
)

REFERENCE_LISTS = Path(__file__).resolve().parents[1] / "data" / "core4d_official_lists"  # real lists, CC BY 4.0


@pytest.mark.parametrize("n, expected", [
    (0, (0, 0, 0)), (1, (1, 0, 0)), (3, (3, 0, 0)),
    (10, (7, 1, 2)),        # 0.5 -> 1 and 1.5 -> 2: halves round up
    (20, (16, 1, 3)),
    (30, (23, 2, 5)),       # 1.5 -> 2 and 4.5 -> 5
    (962, (770, 48, 144)),  # 48.1 -> 48 and 144.3 -> 144
])
def test_paper_split_counts_hand_cases(n, expected):
    assert paper_split_counts(n) == expected


def test_paper_split_counts_properties():
    for n in range(0, 400):
        n_train, n_val, n_test = paper_split_counts(n)
        assert n_train + n_val + n_test == n
        assert abs(n_val - 0.05 * n) <= 0.5 and abs(n_test - 0.15 * n) <= 0.5
        assert n_train >= 0


def test_paper_split_counts_rejects_negative():
    with pytest.raises(ConfigError, match="-1"):
        paper_split_counts(-1)


def test_paper_split_follows_the_documented_permutation():
    ids = [f"seq{i:03d}" for i in range(40)]
    split = paper_split(ids[::-1], seed=7)
    n_train, n_val, n_test = paper_split_counts(40)
    permuted = [ids[i] for i in np.random.default_rng(7).permutation(40)]
    assert {k for k, v in split.items() if v == "train"} == set(permuted[:n_train])
    assert {k for k, v in split.items() if v == "val"} == set(permuted[n_train:n_train + n_val])
    assert {k for k, v in split.items() if v == "test"} == set(permuted[n_train + n_val:])
    assert (n_train, n_val, n_test) == (32, 2, 6)


def test_paper_split_deterministic_order_free_and_seed_dependent():
    ids = [f"2023/{i:03d}" for i in range(100)]
    rng = np.random.default_rng(0)
    shuffled = list(rng.permutation(ids)) + ids[:10]  # other order, with duplicates
    first = paper_split(ids, seed=3)
    assert paper_split(shuffled, seed=3) == first
    assert paper_split(ids, seed=4) != first
    assert sorted(first) == ids
    counts = {s: sum(v == s for v in first.values()) for s in ("train", "val", "test")}
    assert counts == {"train": 80, "val": 5, "test": 15}


@pytest.mark.parametrize("seed", [-1, 1.5, True, "0"])
def test_paper_split_rejects_bad_seeds(seed):
    with pytest.raises(ConfigError, match="split_seed"):
        paper_split(["a", "b"], seed=seed)


@pytest.mark.parametrize("entry, expected", [
    ("20231002.004", "20231002/004"), ("20231003_1.tst", "20231003_1/tst"),
    ("20231108.0-1", "20231108/0-1"),
])
def test_core4d_entry_parsing(entry, expected):
    assert core4d_id_from_list_entry(entry) == expected


@pytest.mark.parametrize("entry", ["20231002004", ".004", "20231002.", 20231002.004, None,
                                   "2023/10.004", "2023 10.004"])
def test_core4d_entry_parsing_rejects_malformed(entry):
    with pytest.raises(InputFormatError, match="<date>.<seq>"):
        core4d_id_from_list_entry(entry, where="lists.json")


def _write_lists(folder: Path, train, seen, unseen) -> Path:
    for (name, _), entries in zip(CORE4D_OFFICIAL_LISTS, (train, seen, unseen)):
        (folder / name).write_text(json.dumps(entries))
    return folder


def test_official_lists_map_both_test_lists_to_test(tmp_path):
    _write_lists(tmp_path, ["20231002.004"], ["20231002.005", "20231003_1.tst"], ["20231002.005"])
    assert read_core4d_official_splits(tmp_path) == {
        "20231002/004": "train", "20231002/005": "test", "20231003_1/tst": "test"}


def test_official_lists_reject_an_id_in_train_and_test(tmp_path):
    _write_lists(tmp_path, ["20231002.004"], [], ["20231002.004"])
    with pytest.raises(InputFormatError, match="20231002/004"):
        read_core4d_official_splits(tmp_path)


def test_official_lists_bad_files(tmp_path):
    with pytest.raises(InputFormatError, match="train_sequence_names.json: official"):
        read_core4d_official_splits(tmp_path)
    _write_lists(tmp_path, ["20231002.004"], [], [])
    (tmp_path / "test_sequence_names_seen_obj.json").write_text("[not json")
    with pytest.raises(InputFormatError, match="seen_obj.json: not valid JSON"):
        read_core4d_official_splits(tmp_path)
    (tmp_path / "test_sequence_names_seen_obj.json").write_text('{"20231002.004": 1}')
    with pytest.raises(InputFormatError, match="expected a JSON list"):
        read_core4d_official_splits(tmp_path)
    (tmp_path / "test_sequence_names_seen_obj.json").write_text('["20231002"]')
    with pytest.raises(InputFormatError, match="seen_obj.json: entry '20231002'"):
        read_core4d_official_splits(tmp_path)


def test_real_official_lists_parse():
    splits = read_core4d_official_splits(REFERENCE_LISTS)
    raw = [json.loads((REFERENCE_LISTS / name).read_text()) for name, _ in CORE4D_OFFICIAL_LISTS]
    assert sum(v == "train" for v in splits.values()) == len(set(raw[0]))
    assert sum(v == "test" for v in splits.values()) == len(set(raw[1]) | set(raw[2]))
    assert len(splits) == len(set(raw[0]) | set(raw[1]) | set(raw[2]))
    assert all(re.fullmatch(r"\d{8}(_\d)?/[^/.\s]+", sid) for sid in splits), \
        [s for s in splits if not re.fullmatch(r"\d{8}(_\d)?/[^/.\s]+", s)]
    assert splits[core4d_id_from_list_entry(raw[0][0])] == "train"
    assert splits[core4d_id_from_list_entry(raw[2][0])] == "test"


def test_interhuman_lists_at_root_and_in_split_folder(tmp_path):
    for name, ids in (("train.txt", "1\n2\n\n"), ("val.txt", " 3 \n"), ("test.txt", "4\n")):
        (tmp_path / name).write_text(ids)
    assert read_interhuman_splits(tmp_path) == {"1": "train", "2": "train", "3": "val",
                                                "4": "test"}
    assert read_interhuman_ignore_list(tmp_path) == frozenset()
    other = tmp_path / "release"
    (other / "split").mkdir(parents=True)
    for name in ("train.txt", "val.txt", "test.txt"):
        (other / "split" / name).write_text((tmp_path / name).read_text())
    (other / "split" / "ignore_list.txt").write_text("2\n7\n")
    assert read_interhuman_splits(other) == read_interhuman_splits(tmp_path)
    assert read_interhuman_ignore_list(other) == frozenset({"2", "7"})


def test_interhuman_lists_are_each_optional_and_still_checked(tmp_path):
    (tmp_path / "train.txt").write_text("1\n")
    (tmp_path / "val.txt").write_text("")
    assert read_interhuman_splits(tmp_path) == {"1": "train"}
    assert set(find_interhuman_split_lists(tmp_path)) == {"train", "val"}
    assert read_interhuman_splits(tmp_path / "nowhere") == {}
    (tmp_path / "test.txt").write_text("1\n")
    with pytest.raises(InputFormatError, match="'1' is listed as 'test'"):
        read_interhuman_splits(tmp_path)
    (tmp_path / "test.txt").write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(InputFormatError, match="test.txt: cannot read id list"):
        read_interhuman_splits(tmp_path)


@pytest.mark.parametrize("n, splits, expected", [
    (10, ("train", "val", "test"), (7, 1, 2)),
    (10, ("val", "test"), (2, 8)),       # 5 : 15 -> test = round(7.5) = 8, val the rest
    (4, ("val", "test"), (1, 3)),
    (3, ("val", "test"), (1, 2)),        # round(2.25) = 2
    (2, ("val", "test"), (0, 2)),        # round(1.5) = 2: halves round up
    (9, ("train", "test"), (8, 1)),      # 80 : 15 -> round(9 * 15 / 95) = round(1.42) = 1
    (7, ("val",), (7,)), (0, ("train", "val"), (0, 0)),
])
def test_split_counts_hand_cases(n, splits, expected):
    assert split_counts(n, splits) == expected


def test_split_counts_properties_and_errors():
    for n in range(0, 200):
        for splits in (("train", "val", "test"), ("val", "test"), ("train", "test"),
                       ("train", "val")):
            counts = split_counts(n, splits)
            assert sum(counts) == n and min(counts) >= 0
    for bad in ((), ("val", "val"), ("dev",)):
        with pytest.raises(ConfigError, match="splits must be distinct names"):
            split_counts(3, bad)


def test_derive_splits_is_the_paper_split_restricted():
    ids = [f"{i}" for i in range(40)]
    assert derive_splits(ids, 7) == paper_split(ids, 7)
    derived = derive_splits(ids[::-1], 7, ("val", "test"))
    assert derived == derive_splits(ids, 7, ("val", "test"))       # order free
    permuted = [sorted(ids)[i] for i in np.random.default_rng(7).permutation(40)]
    assert {k for k, v in derived.items() if v == "val"} == set(permuted[:10])
    assert sum(v == "test" for v in derived.values()) == 30
    assert derive_splits(ids, 8, ("val", "test")) != derived
    assert derive_splits([], 0, ("test",)) == {}


def _lists(root, **lists):
    for split, ids in lists.items():
        (root / f"{split}.txt").write_text("".join(f"{i}\n" for i in ids))


def test_interhuman_splits_listed_and_derived(tmp_path):
    ids = [str(i) for i in range(10)]
    _lists(tmp_path, train=ids[:6], val=ids[6:7], test=ids[7:8])
    full = interhuman_splits(tmp_path, ids, seed=0)
    assert full.derived == () and "8" not in full.assigned and "9" not in full.assigned
    assert full.sources == {"train": "listed in train.txt", "val": "listed in val.txt",
                            "test": "listed in test.txt"}
    (tmp_path / "test.txt").unlink()
    partial = interhuman_splits(tmp_path, ids, seed=0)
    assert partial.derived == ("test",)
    assert {i: partial.assigned[i] for i in ("7", "8", "9")} == dict.fromkeys("789", "test")
    assert partial.sources["test"].startswith("derived: the 3 ids found in no present list, "
                                              "shared by test in the paper's proportions 15")
    assert list(partial.sources) == ["train", "val", "test"]
