"""Storyboard shards: schema, write -> read round trips, bad input."""

import dataclasses
import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from factories import assert_storyboards_equal, make_clip, make_storyboard

from sketch2colab.datasets.errors import FormatVersionError, InputFormatError
from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, INFO_PATH, FolderInfo, shard_path,
                                                write_info)
from sketch2colab.datasets.sources import SkipRecord
from sketch2colab.storyboard import load_storyboard_folder
from sketch2colab.storyboard.shards import (
    STORYBOARD_SCHEMA, decode_png, encode_png, find_storyboard, read_shard_skips,
    storyboard_table, storyboards_from_table, write_storyboard_shard,
)


def _boards():
    return [make_storyboard(clip_id="a"),
            make_storyboard(make_clip(num_frames=9, humans=1, objects=0, clip_id="b"), num_keyframes=2,
                            seed=1),
            make_storyboard(make_clip(num_frames=12, humans=2, objects=2, clip_id="c"), num_keyframes=5,
                            seed=2)]


def _folder(root, boards, splits, version=FORMAT_VERSIONS["storyboard"]):
    write_info(root, FolderInfo(kind="storyboard", format_version=version, stage="test", code_version="0"))
    write_storyboard_shard(shard_path(root, "train", 0), boards[:2], splits[:2])
    write_storyboard_shard(shard_path(root, "val", 0), boards[2:], splits[2:])
    return root


def test_table_round_trip_is_exact():
    boards = _boards()
    back = storyboards_from_table(storyboard_table(boards, ["train", "train", "val"]))
    assert len(back) == 3
    for a, b in zip(boards, back):
        assert_storyboards_equal(a, b)
    assert back[1].silhouettes.shape == (0, 2, 16, 16)
    assert back[0].trajectories[0].strokes[1].shape == (7, 2)  # the break survives


def test_storyboard_without_trajectories_or_events_round_trips():
    sb = make_storyboard(make_clip(num_frames=6, humans=1, objects=0))
    import dataclasses
    sb = dataclasses.replace(sb, trajectories=(), events=())
    assert_storyboards_equal(sb, storyboards_from_table(storyboard_table([sb], ["test"]))[0])


def test_folder_round_trip_and_split_filter(tmp_path):
    boards = _boards()
    _folder(tmp_path, boards, ["train", "train", "val"])
    got = list(load_storyboard_folder(tmp_path))
    assert [g.clip_id for g in got] == ["a", "b", "c"]
    for a, b in zip(boards, got):
        assert_storyboards_equal(a, b)
    assert [g.clip_id for g in load_storyboard_folder(tmp_path, split="val")] == ["c"]
    shard, row, sb = find_storyboard(tmp_path, "b")
    assert shard.name == "shard-00000.parquet" and shard.parent.name == "train" and row == 1
    assert_storyboards_equal(sb, boards[1])


def test_schema_declares_shapes_and_units_and_plain_readers_work(tmp_path):
    tensor = [f for f in STORYBOARD_SCHEMA if pa.types.is_list(f.type) and f.name not in
              ("silhouettes_png", "events")]
    assert len(tensor) >= 20
    for f in tensor:
        assert b"shape" in f.metadata, f.name
    assert STORYBOARD_SCHEMA.field("keyposes_2d").metadata[b"unit"] == b"pixels"
    assert STORYBOARD_SCHEMA.field("keyposes_3d").metadata[b"shape"] == b"(K, H, 22, 3)"
    _folder(tmp_path, _boards(), ["train", "train", "val"])
    df = pd.read_parquet(shard_path(tmp_path, "train", 0))
    assert list(df.clip_id) == ["a", "b"]
    assert len(df.keyposes_2d[0]) == 3 * 2 * 22 * 2
    assert df.events[0][1]["kind"] == "contact_onset"


def test_silhouette_png_is_lossless():
    rng = np.random.default_rng(0)
    mask = rng.integers(0, 256, (64, 64), dtype=np.uint8)
    data = encode_png(mask)
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    np.testing.assert_array_equal(decode_png(data, "x"), mask)


def test_skips_travel_in_shard_metadata(tmp_path):
    path = tmp_path / "s.parquet"
    skip = SkipRecord("clip-9", "data/train/shard-00000.parquet", "positions contains NaN or inf")
    write_storyboard_shard(path, _boards()[:1], ["train"], [skip])
    assert read_shard_skips(path) == [skip]
    assert pq.read_table(path).num_rows == 1


def test_writes_are_deterministic(tmp_path):
    boards = _boards()
    write_storyboard_shard(tmp_path / "1.parquet", boards, ["train"] * 3)
    write_storyboard_shard(tmp_path / "2.parquet", boards, ["train"] * 3)
    assert (tmp_path / "1.parquet").read_bytes() == (tmp_path / "2.parquet").read_bytes()


def test_other_format_version_is_a_one_line_error(tmp_path):
    _folder(tmp_path, _boards(), ["train", "train", "val"], version="0.1")
    with pytest.raises(FormatVersionError, match="format version 0.1") as err:
        list(load_storyboard_folder(tmp_path))
    assert "\n" not in str(err.value)


def test_a_1_0_folder_names_its_version_and_the_command_that_regenerates_it(tmp_path):
    assert FORMAT_VERSIONS["storyboard"] == "2.0"
    _folder(tmp_path, _boards(), ["train", "train", "val"], version="1.0")
    with pytest.raises(FormatVersionError, match=r"format version 1\.0, this sketch2colab reads 2\.0; "
                       r"re-run .*: s2c storyboard --motion MOTION_DIR --out NEW_DIR"):
        list(load_storyboard_folder(tmp_path))


def test_cli_on_a_1_0_folder_exits_2_with_the_regenerate_command(tmp_path, capsys):
    from sketch2colab.pipelines.cli import main
    _folder(tmp_path / "old", _boards(), ["train", "train", "val"], version="1.0")
    assert main(["render", "--storyboard", str(tmp_path / "old"), "--clip", "a",
                 "--out", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert "format version 1.0" in err and "s2c storyboard --motion MOTION_DIR" in err and "\n" not in err


def test_stroke_sources_round_trip_and_unknown_sources_read_as_empty(tmp_path):
    board = _boards()[0]
    assert all(len(t.stroke_sources) == len(t.strokes) for t in board.trajectories)
    drawn = dataclasses.replace(board.trajectories[0], stroke_sources=())   # e.g. hand-drawn
    board = dataclasses.replace(board, trajectories=(drawn,) + board.trajectories[1:])
    table = storyboard_table([board], ["train"])
    flat = table.column("stroke_sources").to_pylist()[0]
    assert flat[:sum(len(s) for s in drawn.strokes)] == [-1] * sum(len(s) for s in drawn.strokes)
    got = storyboards_from_table(table)[0]
    assert got.trajectories[0].stroke_sources == ()
    assert [s.tolist() for s in got.trajectories[1].stroke_sources] == [
        s.tolist() for s in board.trajectories[1].stroke_sources]


def test_motion_folder_is_not_a_storyboard_folder(tmp_path):
    write_info(tmp_path, FolderInfo(kind="motion", format_version="1.0", stage="x", code_version="0"))
    with pytest.raises(InputFormatError, match="expected 'storyboard'"):
        list(load_storyboard_folder(tmp_path))


def test_missing_columns_and_corrupt_png_are_named(tmp_path):
    table = storyboard_table(_boards()[:1], ["train"])
    with pytest.raises(InputFormatError, match=r"missing storyboard columns \['s_2d'\]"):
        storyboards_from_table(table.drop(["s_2d"]), "f.parquet")
    bad = table.set_column(table.schema.get_field_index("silhouettes_png"), "silhouettes_png",
                           pa.array([[b"not a png"]], pa.list_(pa.binary())))
    with pytest.raises(InputFormatError, match="f.parquet clip 'a'"):
        storyboards_from_table(bad, "f.parquet")


def test_unknown_clip_is_a_one_line_error(tmp_path):
    _folder(tmp_path, _boards(), ["train", "train", "val"])
    with pytest.raises(InputFormatError, match="no storyboard for clip 'zzz'"):
        find_storyboard(tmp_path, "zzz")
    assert json.loads((tmp_path / INFO_PATH).read_text())["kind"] == "storyboard"
