"""Motion shards and the object table: write -> read round trips, schema, bad input."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
import torch.nn.functional as F
import trimesh

from factories import make_box_asset, make_clip
from sketch2colab.datasets import load_motion_folder
from sketch2colab.datasets.errors import FormatVersionError, InputFormatError
from sketch2colab.datasets.motion_shards import (MOTION_SCHEMA, iter_motion_batches,
                                                 load_motion_objects, write_motion_shard)
from sketch2colab.datasets.object_table import (build_object_record, decimate_mesh,
                                                mesh_sdf_grid, read_object_table,
                                                write_object_table)
from sketch2colab.datasets.torch_dataset import MotionShardDataset
from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, OBJECTS_PATH, FolderInfo,
                                                shard_path, write_info)

FIELDS = ("clip_id", "source_id", "fps", "split", "action", "text", "dataset", "start_frame",
          "object_names")
ARRAYS = ("positions", "rotations_6d", "object_poses", "object_anchors")


def _folder(tmp_path, clips_by_split, version=FORMAT_VERSIONS["motion"], row_group_size=2):
    for split, clips in clips_by_split.items():
        write_motion_shard(clips, shard_path(tmp_path, split, 0), row_group_size)
    write_info(tmp_path, FolderInfo(kind="motion", format_version=version, stage="test",
                                    code_version="0"))
    return tmp_path


def _clips():
    a = make_clip(16, seed=1, clip_id="a").replace(action="move1", text="carry the box",
                                                    start_frame=30, split="train")
    b = make_clip(16, seed=2, clip_id="b", objects=2)
    c = make_clip(9, seed=3, clip_id="c", objects=0, humans=1).replace(source_id="1234")
    return [a, b, c]


def test_write_read_round_trip_is_exact(tmp_path):
    clips = _clips()
    folder = _folder(tmp_path, {"train": clips})
    back = list(load_motion_folder(folder))
    assert [c.clip_id for c in back] == ["a", "b", "c"]
    for want, got in zip(clips, back):
        for name in FIELDS:
            assert getattr(got, name) == getattr(want, name), name
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
            assert getattr(got, name).dtype == np.float32


def test_split_filter_and_bad_split(tmp_path):
    clips = _clips()
    folder = _folder(tmp_path, {"train": clips[:2], "test": [clips[2].replace(split="test")]})
    assert [c.clip_id for c in load_motion_folder(folder, split="test")] == ["c"]
    assert [c.clip_id for c in load_motion_folder(folder)] == ["c", "a", "b"]  # sorted splits
    with pytest.raises(InputFormatError, match="split must be one of"):
        list(load_motion_folder(folder, split="training"))


def test_schema_metadata_and_plain_readers(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()})
    path = shard_path(folder, "train", 0)
    schema = pq.read_schema(path)
    meta = schema.field("positions").metadata
    assert meta[b"shape"] == b"(num_humans, num_frames, 22, 3)" and meta[b"unit"] == b"m"
    assert schema.field("object_anchors").metadata[b"shape"].startswith(b"(num_objects")
    assert schema.metadata[b"kind"] == b"motion"
    assert schema.names == MOTION_SCHEMA.names
    df = pd.read_parquet(path)  # plain pandas, nothing pickled
    assert list(df["clip_id"]) == ["a", "b", "c"]
    assert len(df["positions"][0]) == 2 * 16 * 22 * 3
    assert pq.ParquetFile(path).num_row_groups == 2


def test_fast_batches_match_clips_and_split_on_shape_change(tmp_path):
    clips = _clips()
    folder = _folder(tmp_path, {"train": clips}, row_group_size=3)
    batches = list(iter_motion_batches(folder))
    assert [b["clip_id"] for b in batches] == [["a"], ["b"], ["c"]]  # shapes differ per row
    same = [make_clip(12, seed=s, clip_id=f"s{s}") for s in range(4)]
    folder2 = _folder(tmp_path / "same", {"val": [c.replace(split="val") for c in same]})
    stacked = list(iter_motion_batches(folder2))
    assert [b["positions"].shape for b in stacked] == [torch.Size([2, 2, 12, 22, 3])] * 2
    got = torch.cat([b["object_anchors"] for b in stacked]).numpy()
    np.testing.assert_array_equal(got, np.stack([c.object_anchors for c in same]))
    positions = stacked[0]["positions"]
    positions[0] = 0.0  # writable: a copy, not a view of Arrow's read-only buffers
    assert positions[0].abs().sum() == 0 and positions[1].abs().sum() > 0


def test_other_format_version_fails_with_version_message(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()}, version="0.9")
    with pytest.raises(FormatVersionError, match=r"format version 0\.9.*reads 1\.0"):
        list(load_motion_folder(folder))


def test_corrupt_and_foreign_parquet_give_one_line_errors(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()})
    path = shard_path(folder, "train", 0)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(InputFormatError) as err:
        list(load_motion_folder(folder))
    assert str(path) in str(err.value) and "\n" not in str(err.value)
    pq.write_table(pa.table({"x": [1]}), path)
    with pytest.raises(InputFormatError, match="missing columns"):
        list(load_motion_folder(folder))


def test_missing_folder_and_wrong_kind(tmp_path):
    with pytest.raises(InputFormatError, match="no such folder"):
        list(load_motion_folder(tmp_path / "nope"))
    write_info(tmp_path, FolderInfo(kind="storyboard", format_version="1.0", stage="x",
                                    code_version="0"))
    with pytest.raises(InputFormatError, match="expected 'motion'"):
        list(load_motion_folder(tmp_path))


def _box_sdf(points, half):
    """Exact signed distance of an axis-aligned box centred at 0 (negative inside)."""
    q = np.abs(points) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0)


def test_sdf_grid_of_a_box_matches_the_exact_sdf_and_axis_order():
    box = make_box_asset(extents=(0.6, 0.4, 0.2))
    sdf, origin, voxel = mesh_sdf_grid(box.vertices, box.faces, resolution=8, padding=0.05)
    # Hand-computed: side = 0.6 + 2 * 0.05 = 0.7, voxel = 0.7 / 7, cube centred at 0.
    assert voxel == pytest.approx(0.1)
    np.testing.assert_allclose(origin, [-0.35] * 3, atol=1e-6)
    iz, iy, ix = 1, 5, 3  # sdf[iz, iy, ix] is at origin + voxel * (ix, iy, iz)
    point = origin + voxel * np.array([ix, iy, iz])
    assert sdf[iz, iy, ix] == pytest.approx(_box_sdf(point, np.array([0.3, 0.2, 0.1])), abs=1e-5)
    steps = origin[0] + voxel * np.arange(8)
    z, y, x = np.meshgrid(steps, steps, steps, indexing="ij")
    want = _box_sdf(np.stack([x, y, z], -1), np.array([0.3, 0.2, 0.1]))
    np.testing.assert_allclose(sdf, want, atol=1e-5)
    assert sdf.min() < 0 < sdf.max()


def test_sdf_grid_samples_with_grid_sample_align_corners():
    box = make_box_asset(extents=(0.6, 0.4, 0.2))
    sdf, origin, voxel = mesh_sdf_grid(box.vertices, box.faces, resolution=8, padding=0.05)
    # Half a voxel along +x from node (ix, iy, iz) = (6, 4, 3): the mean of two x-neighbours.
    point = origin + voxel * np.array([6.5, 4.0, 3.0])
    unit = 2.0 * (point - origin) / (voxel * 7) - 1.0
    grid = torch.tensor(unit, dtype=torch.float32).view(1, 1, 1, 1, 3)
    value = F.grid_sample(torch.from_numpy(sdf)[None, None], grid, align_corners=True)
    assert value.item() == pytest.approx((sdf[3, 4, 6] + sdf[3, 4, 7]) / 2, abs=1e-6)
    # Hand-computed: x = 0.25 is 0.05 inside the box's x face, x = 0.35 is 0.05 outside.
    assert (sdf[3, 4, 6], sdf[3, 4, 7]) == (pytest.approx(-0.05, abs=1e-5),
                                             pytest.approx(0.05, abs=1e-5))


def test_decimation_bounds_faces_and_keeps_shape():
    sphere = trimesh.creation.icosphere(subdivisions=3)
    verts, faces = decimate_mesh(sphere.vertices, sphere.faces, max_faces=200)
    assert 0 < len(faces) <= 200 and faces.dtype == np.int32
    np.testing.assert_allclose(np.linalg.norm(verts, axis=1), 1.0, atol=0.1)
    box = make_box_asset()
    v2, f2 = decimate_mesh(box.vertices, box.faces, max_faces=200)
    np.testing.assert_array_equal(f2, box.faces)


def test_object_table_round_trip(tmp_path):
    records = [build_object_record(make_box_asset("box001"), resolution=6),
               build_object_record(make_box_asset("chair002", (0.5, 0.9, 0.5)), resolution=6)]
    write_object_table(records, tmp_path / OBJECTS_PATH)
    back = read_object_table(tmp_path / OBJECTS_PATH)
    assert list(back) == ["box001", "chair002"]
    for want in records:
        got = back[want.asset.name]
        assert got.asset.category == want.asset.category
        for name in ("vertices", "faces", "anchors"):
            np.testing.assert_array_equal(getattr(got.asset, name), getattr(want.asset, name))
        for name in ("decimated_vertices", "decimated_faces", "sdf", "sdf_origin"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
        assert got.sdf_voxel_size == pytest.approx(want.sdf_voxel_size)
        assert got.sdf_points().shape == (6, 6, 6, 3)
    write_info(tmp_path, FolderInfo(kind="motion", format_version="1.0", stage="t",
                                    code_version="0"))
    assert list(load_motion_objects(tmp_path)) == ["box001", "chair002"]
    (tmp_path / OBJECTS_PATH).unlink()
    with pytest.raises(InputFormatError, match="objects.parquet: missing"):
        load_motion_objects(tmp_path)
    assert json.loads((tmp_path / "meta/info.json").read_text())["kind"] == "motion"


# --- bad shard content, legacy files, writer settings ----------------------------------------

def _rewrite_shard(path, change):
    """Rewrite a shard file with ``change(table) -> table`` applied (plain pyarrow writer)."""
    pq.write_table(change(pq.read_table(path)), path)


def _set_column(table, name, array):
    idx = table.schema.get_field_index(name)
    return table.set_column(idx, table.schema.field(idx).with_type(array.type), array)


def _one_line_error(call, match):
    with pytest.raises(InputFormatError, match=match) as err:
        call()
    assert "\n" not in str(err.value)
    return str(err.value)


def test_nan_in_a_shard_row_names_file_row_and_field(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()})
    path = shard_path(folder, "train", 0)

    def poison(table):
        pos = table.column("positions").combine_chunks()
        values = pos.values.to_numpy().copy()
        values[pos.offsets.to_numpy()[1] + 4] = np.inf  # row 1 ("b")
        return _set_column(table, "positions", pa.ListArray.from_arrays(
            pos.offsets, pa.array(values), type=pos.type))

    _rewrite_shard(path, poison)
    message = _one_line_error(lambda: list(load_motion_folder(folder)),
                              "row group 0: row 1: clip 'b': positions contains NaN or inf")
    assert message.startswith(str(path))


def test_row_sizes_that_disagree_with_the_shape_columns(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()})
    path = shard_path(folder, "train", 0)
    _rewrite_shard(path, lambda t: _set_column(t, "num_frames", pa.array([16, 15, 9], pa.int32())))
    want = (r"row group 0: row 1 column positions has 2112 values, "
            r"shape \(2, 15, 22, 3\) needs 1980")
    for read in (lambda: list(load_motion_folder(folder)),
                 lambda: list(iter_motion_batches(folder)),
                 lambda: MotionShardDataset(folder)[1]):
        assert _one_line_error(read, want).startswith(str(path))


def test_foreign_tensor_column_type(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()})
    path = shard_path(folder, "train", 0)
    _rewrite_shard(path, lambda t: _set_column(
        t, "rotations_6d", t.column("rotations_6d").cast(pa.list_(pa.float64()))))
    _one_line_error(lambda: list(load_motion_folder(folder)),
                    r"column rotations_6d is list<\w+: double>, a motion shard stores list<float>")


def test_other_version_refused_by_every_reader(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()}, version="2.0")
    for read in (lambda: MotionShardDataset(folder), lambda: list(iter_motion_batches(folder)),
                 lambda: load_motion_objects(folder)):
        with pytest.raises(FormatVersionError, match=r"format version 2\.0.*re-run"):
            read()


def test_corrupt_object_table(tmp_path):
    folder = _folder(tmp_path, {"train": _clips()})
    (folder / OBJECTS_PATH).write_bytes(b"PAR1 not really parquet PAR1")
    assert "objects.parquet: unreadable Parquet file" in _one_line_error(
        lambda: load_motion_objects(folder), "unreadable")


def test_legacy_nullable_item_dictionary_files_read_the_same(tmp_path):
    """Shards written before tensor items were declared non-null (and dictionary-encoded)."""
    clips = _clips()
    new = _folder(tmp_path / "new", {"train": clips})
    old = _folder(tmp_path / "old", {"train": clips})
    path = shard_path(old, "train", 0)
    table = pq.read_table(path)
    for name in ARRAYS:
        table = _set_column(table, name, table.column(name).cast(pa.list_(pa.float32())))
    pq.write_table(table, path, row_group_size=2, use_dictionary=True)
    assert pq.read_schema(path).field("positions").type.value_field.nullable
    for want, got in zip(load_motion_folder(new), load_motion_folder(old)):
        for name in ARRAYS:
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
    new_items, old_items = MotionShardDataset(new), MotionShardDataset(old)
    for i in range(3):
        for name in ARRAYS:
            assert torch.equal(new_items[i][name], old_items[i][name])


def test_tensor_columns_are_non_null_and_not_dictionary_encoded(tmp_path):
    """The two writer choices that make decoding fast (shard_folder.py docstring)."""
    folder = _folder(tmp_path, {"train": _clips()})
    meta = pq.ParquetFile(shard_path(folder, "train", 0)).metadata
    schema = meta.schema.to_arrow_schema()
    for name in ARRAYS:
        assert not schema.field(name).type.value_field.nullable
    encodings = {meta.row_group(0).column(i).path_in_schema.split(".")[0]:
                 meta.row_group(0).column(i).encodings for i in range(meta.num_columns)}
    for name in ARRAYS:
        assert not any("DICTIONARY" in e for e in encodings[name]), encodings[name]
    assert any("DICTIONARY" in e for e in encodings["split"])  # strings still are
