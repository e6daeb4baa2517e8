"""datasets/shard_folder.py: info.json versioning, atomic writes, tensor columns."""

import json
import os
import stat
from dataclasses import asdict

import numpy as np
import pyarrow as pa
import pytest

from sketch2colab.datasets import shard_folder as sf
from sketch2colab.datasets.errors import FormatVersionError, InputFormatError


def make_info(**kw):
    base = dict(kind="motion", format_version=sf.FORMAT_VERSIONS["motion"], stage="ingest",
                code_version="0.1.0")
    return sf.FolderInfo(**{**base, **kw})


def test_info_round_trip_and_kind_check(tmp_path):
    sf.write_info(tmp_path, make_info(rows_per_split={"train": 3}))
    info = sf.read_info(tmp_path, "motion")
    assert info.rows_per_split == {"train": 3}
    with pytest.raises(InputFormatError, match="is a 'motion' shard folder, expected 'storyboard'"):
        sf.read_info(tmp_path, "storyboard")


def test_other_format_version_names_version_and_fix(tmp_path):
    sf.write_info(tmp_path, make_info(format_version="0.3"))
    with pytest.raises(FormatVersionError, match=r"format version 0\.3.*reads 1\.0.*re-run"):
        sf.read_info(tmp_path, "motion")


def test_missing_folder_and_info(tmp_path):
    with pytest.raises(InputFormatError, match="no such folder"):
        sf.read_info(tmp_path / "nope", "motion")
    with pytest.raises(InputFormatError, match="info.json: missing"):
        sf.read_info(tmp_path, "motion")
    (tmp_path / "meta").mkdir()
    (tmp_path / sf.INFO_PATH).write_text("{not json")
    with pytest.raises(InputFormatError, match="not a valid info.json"):
        sf.read_info(tmp_path, "motion")


def test_tensor_columns_round_trip_through_parquet(tmp_path):
    arrays = [np.arange(24, dtype=np.float32).reshape(2, 3, 4), np.ones((2, 1, 4), np.float32)]
    schema = pa.schema([sf.tensor_field("x", "(H, N, 4)", unit="m", frame="world"),
                        pa.field("num_frames", pa.int32())])
    table = pa.table({"x": sf.tensor_column(arrays), "num_frames": [3, 1]}, schema=schema)
    path = sf.shard_path(tmp_path, "train", 0)
    sf.atomic_write_table(table, path)
    back = sf.read_parquet(path)
    assert back.schema.field("x").metadata[b"unit"] == b"m"
    out = sf.column_arrays(back.column("x"), [(2, n, 4) for n in back.column("num_frames").to_pylist()])
    for a, b in zip(arrays, out):
        np.testing.assert_array_equal(a, b)
    assert sf.list_shards(tmp_path) == [path]
    assert not list(path.parent.glob("*.tmp"))


def test_writes_are_byte_deterministic(tmp_path):
    table = pa.table({"x": sf.tensor_column([np.arange(5, dtype=np.float32)])})
    sf.atomic_write_table(table, tmp_path / "a.parquet")
    sf.atomic_write_table(table, tmp_path / "b.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_corrupt_parquet_is_one_line_error(tmp_path):
    path = tmp_path / "shard-00000.parquet"
    path.write_bytes(b"PAR1 garbage")
    with pytest.raises(InputFormatError, match="unreadable Parquet file"):
        sf.read_parquet(path)


def test_wrong_row_size_is_reported():
    col = sf.tensor_column([np.zeros(5, np.float32)])
    with pytest.raises(InputFormatError, match="has 5 values"):
        sf.column_arrays(col, [(2, 3)])


def test_clip_seed_is_stable_and_distinct():
    assert sf.clip_seed(0, "a") == sf.clip_seed(0, "a")
    assert len({sf.clip_seed(0, "a"), sf.clip_seed(1, "a"), sf.clip_seed(0, "b")}) == 3
    assert sf.clip_seed(0, "a") == int.from_bytes(
        __import__("hashlib").sha256(b"0:a").digest()[:8], "little") & (2**63 - 1)
    json.dumps(sf.clip_seed(3, "x"))  # fits JSON / int64


def test_atomic_writes_get_umask_permissions_not_mkstemps(tmp_path):
    old = os.umask(0o022)
    try:
        sf.atomic_write_bytes(tmp_path / "a.bin", b"x")
        os.umask(0o002)
        sf.atomic_write_json(tmp_path / "b.json", {"k": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.bin").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o664
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.json"]  # no temp left


def test_info_json_with_missing_or_unknown_keys(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / sf.INFO_PATH).write_text(json.dumps({"kind": "motion", "format_version": "1.0"}))
    with pytest.raises(InputFormatError, match="not a valid info.json.*stage") as err:
        sf.read_info(tmp_path, "motion")
    assert "\n" not in str(err.value)
    (tmp_path / sf.INFO_PATH).write_text(json.dumps({**asdict(make_info()), "colour": 1}))
    with pytest.raises(InputFormatError, match="not a valid info.json.*colour"):
        sf.read_info(tmp_path, "motion")
    (tmp_path / sf.INFO_PATH).write_text(json.dumps({**asdict(make_info()), "kind": "video"}))
    with pytest.raises(InputFormatError, match="info.json: unknown shard folder kind 'video'"):
        sf.read_info(tmp_path, "motion")
