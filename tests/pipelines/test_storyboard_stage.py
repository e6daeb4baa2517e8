"""The storyboard stage: determinism across workers, resume, --only, skips, bad input."""

import dataclasses
import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from factories import make_sb_motion_folder

from sketch2colab.datasets.errors import FormatVersionError, InputFormatError, S2CError
from sketch2colab.datasets.shard_folder import (INFO_PATH, SKIPPED_PATH, clip_seed, read_parquet,
                                                shard_path)
from sketch2colab.pipelines import storyboard_stage
from sketch2colab.storyboard import StoryboardConfig, load_storyboard_folder
from sketch2colab.storyboard.perturb import PerturbConfig
from sketch2colab.storyboard.shards import read_storyboard_shard, storyboard_table, write_storyboard_shard


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def motion(tmp_path_factory):
    return make_sb_motion_folder(tmp_path_factory.mktemp("m") / "motion", num_frames=30)


@pytest.fixture(scope="module")
def reference(motion, tmp_path_factory):
    out = tmp_path_factory.mktemp("sb") / "sb"
    storyboard_stage.run(motion, out, StoryboardConfig(), workers=1, seed=7)
    return out


def test_layout_mirrors_the_motion_folder(motion, reference):
    assert sorted(_files(reference)) == ["data/train/shard-00000.parquet", "data/val/shard-00000.parquet",
                                         "meta/info.json", "meta/skipped.json"]
    info = json.loads((reference / INFO_PATH).read_text())
    assert info["kind"] == "storyboard" and info["rows_per_split"] == {"train": 3, "val": 2}
    assert info["config"]["seed"] == 7 and "perturb" in info["config"]["storyboard"]
    assert set(info["input_fingerprints"]) == {"motion"}
    boards = list(load_storyboard_folder(reference))
    assert [b.clip_id for b in boards] == ["train-0-0", "train-0-1", "train-0-2", "val-0-0", "val-0-1"]
    assert all(b.seed == clip_seed(7, b.clip_id) for b in boards)


def test_output_is_byte_identical_for_any_worker_count(motion, reference, tmp_path):
    storyboard_stage.run(motion, tmp_path / "w2", StoryboardConfig(), workers=2, seed=7)
    assert _files(tmp_path / "w2") == _files(reference)


def test_resume_skips_finished_shards_and_gives_the_same_bytes(motion, reference, tmp_path):
    out = tmp_path / "sb"
    shutil.copytree(reference, out)
    (out / "data/val/shard-00000.parquet").unlink()          # interrupted before this shard
    (out / "data/val/.shard-00000.parquet.x.tmp").write_bytes(b"half")  # a dead temp file
    result = storyboard_stage.run(motion, out, StoryboardConfig(), seed=7)
    assert (result.shards_written, result.shards_resumed) == (1, 1)
    files = _files(out)
    files.pop("data/val/.shard-00000.parquet.x.tmp")
    assert files == _files(reference)


def test_resume_refuses_another_config(motion, reference, tmp_path):
    out = tmp_path / "sb"
    shutil.copytree(reference, out)
    with pytest.raises(InputFormatError, match="another config, seed or motion folder"):
        storyboard_stage.run(motion, out, StoryboardConfig(), seed=8)
    other = StoryboardConfig(perturb=PerturbConfig(break_probability=0.0))
    with pytest.raises(InputFormatError, match="another config"):
        storyboard_stage.run(motion, out, other, seed=7)


def test_only_regenerates_the_stored_row_exactly(motion, reference, tmp_path):
    out = tmp_path / "sb"
    shutil.copytree(reference, out)
    board, same, shard = storyboard_stage.regenerate_clip(motion, out, "val-0-1")
    assert same and shard == out / "data/val/shard-00000.parquet"
    stored = read_parquet(shard).slice(1, 1)
    regenerated = storyboard_table([board], ["val"])
    assert regenerated.equals(stored)
    # A tampered row is detected and rewritten back to the original bytes.
    boards, splits = read_storyboard_shard(shard)
    boards[1] = dataclasses.replace(boards[1], s_2d=boards[1].s_2d + 1.0)
    write_storyboard_shard(shard, boards, splits)
    _, same, _ = storyboard_stage.regenerate_clip(motion, out, "val-0-1")
    assert not same
    assert shard.read_bytes() == (reference / "data/val/shard-00000.parquet").read_bytes()
    with pytest.raises(InputFormatError, match="no storyboard for clip 'nope'"):
        storyboard_stage.regenerate_clip(motion, out, "nope")


def _poison(motion, tmp_path):
    """A copy of the motion folder: train row 1 has a NaN, train row 2 an unknown object."""
    bad = tmp_path / "motion"
    shutil.copytree(motion, bad)
    path = shard_path(bad, "train", 0)
    table = read_parquet(path)
    pos = table.column("positions").combine_chunks()
    values = pos.values.to_numpy().copy()
    values[pos.offsets.to_numpy()[1] + 5] = np.nan
    idx = table.schema.get_field_index("positions")
    poisoned = pa.ListArray.from_arrays(pos.offsets, pa.array(values), type=pos.type)
    table = table.set_column(idx, table.schema.field(idx), poisoned)
    names = table.column("object_names").to_pylist()
    names[2] = ["chair999"]
    idx = table.schema.get_field_index("object_names")
    table = table.set_column(idx, table.schema.field(idx), pa.array(names, pa.list_(pa.string())))
    pq.write_table(table, path)
    return bad


def test_bad_clips_are_recorded_skips(motion, tmp_path):
    bad = _poison(motion, tmp_path)
    result = storyboard_stage.run(bad, tmp_path / "sb", StoryboardConfig())
    assert result.rows_per_split == {"train": 1, "val": 2}
    skipped = json.loads((tmp_path / "sb" / SKIPPED_PATH).read_text())
    assert [s["source_id"] for s in skipped] == ["train-0-1", "train-0-2"]
    assert "NaN" in skipped[0]["reason"] and "chair999" in skipped[1]["reason"]
    assert skipped[0]["path"] == "data/train/shard-00000.parquet"
    # The skips survive a resume (they live in the finished shard's metadata).
    (tmp_path / "sb" / SKIPPED_PATH).unlink()
    storyboard_stage.run(bad, tmp_path / "sb", StoryboardConfig())
    assert json.loads((tmp_path / "sb" / SKIPPED_PATH).read_text()) == skipped


def test_motion_folder_of_another_version_is_a_one_line_error(motion, tmp_path):
    old = tmp_path / "motion"
    shutil.copytree(motion, old)
    info = json.loads((old / INFO_PATH).read_text())
    info["format_version"] = "0.9"
    (old / INFO_PATH).write_text(json.dumps(info))
    with pytest.raises(FormatVersionError, match="format version 0.9"):
        storyboard_stage.run(old, tmp_path / "sb", StoryboardConfig())
    assert not (tmp_path / "sb").exists()


def test_bad_options(motion, tmp_path):
    with pytest.raises(InputFormatError, match="--workers must be >= 1, got 0"):
        storyboard_stage.run(motion, tmp_path / "sb", StoryboardConfig(), workers=0)
    with pytest.raises(InputFormatError, match="--executor must be one of"):
        storyboard_stage.run(motion, tmp_path / "sb", StoryboardConfig(), executor="dask")


def test_ray_without_the_extra_is_a_one_line_error(motion, tmp_path):
    try:
        import ray  # noqa: F401
        pytest.skip("ray is installed")
    except ImportError:
        pass
    with pytest.raises(S2CError, match=r"pip install -e \.\[ray\]"):
        storyboard_stage.run(motion, tmp_path / "sb", StoryboardConfig(), executor="ray")
    assert not (tmp_path / "sb").exists()


@pytest.mark.ray
def test_ray_executor_writes_the_same_bytes(motion, reference, tmp_path):
    pytest.importorskip("ray.data")
    storyboard_stage.run(motion, tmp_path / "ray", StoryboardConfig(), executor="ray", seed=7)
    assert _files(tmp_path / "ray") == _files(reference)


def test_in_process_run_gives_the_caller_its_thread_count_back(motion, tmp_path):
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        storyboard_stage.run(motion, tmp_path / "sb", StoryboardConfig(), workers=1)
        assert torch.get_num_threads() == 2  # the per-clip worker runs single-threaded, the caller not
    finally:
        torch.set_num_threads(before)
