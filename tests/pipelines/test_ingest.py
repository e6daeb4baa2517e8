"""The ingest stage on an in-memory source: windows, floor, canonical start, skips, stats,
object table, resume with identical bytes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from factories import FakeSequenceSource, make_clip, make_source
from sketch2colab.datasets import load_motion_folder
from sketch2colab.datasets.canonicalize import pair_facing
from sketch2colab.datasets.errors import ConfigError, FormatVersionError, InputFormatError
from sketch2colab.datasets.motion_shards import load_motion_objects
from sketch2colab.datasets.shard_folder import SKIPPED_PATH, STATS_PATH, read_info
from sketch2colab.datasets.skeleton import PELVIS
from sketch2colab.datasets.sources import SKIP_KINDS, RepairRecord, SkipRecord
from sketch2colab.datasets.stats import MIN_STD, load_motion_stats
from sketch2colab.pipelines import ingest

CONFIG = ingest.IngestConfig(clip_frames=16, stride=8, sequences_per_shard=2, row_group_size=4,
                             sdf_resolution=6)


class _RepairingSource(FakeSequenceSource):
    """A fake source whose seq001 and seq003 come back repaired, with notes to describe."""

    def load_sequence_with_repairs(self, source_id):
        clip = self.load_sequence(source_id)
        if source_id in ("seq001", "seq003"):
            return clip, [RepairRecord(source_id, "object_rotation_reorthonormalised",
                                       f"{source_id}: 2 frames", frames=2)]
        return clip, []

    def describe(self):
        return {"splits": {"train": "listed in train.txt"}, "derived_splits": []}


def _source(**kw) -> FakeSequenceSource:
    """5 good sequences (40..68 frames), a broken one, a short one, one with an unknown mesh."""
    base = make_source(num_sequences=5, num_frames=40, bad_ids=("seq_bad",), **kw)
    short = make_clip(10, clip_id="seq_short").replace(dataset="fake")
    alien = make_clip(20, clip_id="seq_alien").replace(dataset="fake", object_names=("vase007",))
    sequences = {**base._sequences, "seq_short": short, "seq_alien": alien}
    return _RepairingSource(sequences, base._objects, dataset="fake", bad_ids=("seq_bad",),
                            scan_skips=[SkipRecord("9999", "/raw/9999", "in ignore list",
                                                   "ignored")])


@pytest.fixture(scope="module")
def ingested(tmp_path_factory):
    out = tmp_path_factory.mktemp("ingest") / "motion"
    source = _source()
    return source, out, ingest.run(source, out, CONFIG)


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_window_starts_hand_computed():
    assert ingest.window_starts(40, 16, 8) == [0, 8, 16, 24]
    assert ingest.window_starts(16, 16, 8) == [0]
    assert ingest.window_starts(15, 16, 8) == []


def test_windows_ids_splits_and_counts(ingested):
    source, out, result = ingested
    clips = list(load_motion_folder(out))
    # sequence i has 40 + 7 i frames -> len(range(0, 40 + 7 i - 15, 8)) windows
    per_seq = {f"seq{i:03d}": len(range(0, 40 + 7 * i - 15, 8)) for i in range(5)}
    assert len(clips) == sum(per_seq.values())
    for sid, n in per_seq.items():
        mine = sorted((c for c in clips if c.source_id == sid), key=lambda c: c.start_frame)
        assert [c.start_frame for c in mine] == [8 * k for k in range(n)]
        assert [c.clip_id for c in mine] == [f"fake:{sid}:{8 * k}" for k in range(n)]
        assert {c.split for c in mine} == {source._sequences[sid].split}
        assert all(c.num_frames == 16 and c.text == source._sequences[sid].text for c in mine)
    rows = {s: sum(c.split == s for c in clips) for s in ("train", "val", "test")}
    assert result.rows_per_split == rows == read_info(out, "motion").rows_per_split


def test_floor_per_sequence_and_canonical_start(ingested):
    source, out, _ = ingested
    for clip in load_motion_folder(out):
        raw = source._sequences[clip.source_id]
        floor = raw.positions[..., 1].min()
        want_y = raw.positions[:, clip.start_frame:clip.start_frame + 16, :, 1] - floor
        np.testing.assert_allclose(clip.positions[..., 1], want_y, atol=1e-5)
        first = clip.positions[:, 0]
        np.testing.assert_allclose(first[:, PELVIS].mean(0)[[0, 2]], 0.0, atol=1e-5)
        np.testing.assert_allclose(pair_facing(first), [0, 0, 1], atol=1e-5)


def test_skipped_json_lists_every_skip_with_reason(ingested):
    _, out, result = ingested
    skipped = json.loads((out / SKIPPED_PATH).read_text())
    by_id = {s["source_id"]: s["reason"] for s in skipped}
    assert set(by_id) == {"9999", "seq_bad", "seq_short", "seq_alien"}
    assert by_id["9999"] == "in ignore list"
    assert "NaN" in by_id["seq_bad"] and "seq_bad.npz" in by_id["seq_bad"]
    assert by_id["seq_short"] == "10 frames, shorter than one window of 16"
    assert "vase007" in by_id["seq_alien"]
    assert result.num_skipped == 4
    kinds = {s["source_id"]: s["kind"] for s in skipped}
    assert kinds == {"9999": "ignored", "seq_bad": "invalid", "seq_short": "too_short",
                     "seq_alien": "mesh"}
    extra = read_info(out, "motion").extra
    assert extra["skipped_by_kind"] == {"ignored": 1, "invalid": 1, "mesh": 1, "too_short": 1}
    assert set(extra["skipped_by_kind"]) <= set(SKIP_KINDS)
    assert (extra["num_sequences"], extra["num_ingested"]) == (8, 5)


def test_repairs_and_source_notes_are_recorded(ingested):
    _, out, result = ingested
    repairs = json.loads((out / ingest.REPAIRS_PATH).read_text())
    assert repairs == [{"source_id": "seq001", "kind": "object_rotation_reorthonormalised",
                        "detail": "seq001: 2 frames", "frames": 2},
                       {"source_id": "seq003", "kind": "object_rotation_reorthonormalised",
                        "detail": "seq003: 2 frames", "frames": 2}]
    extra = read_info(out, "motion").extra
    assert extra["repairs_by_kind"] == {"object_rotation_reorthonormalised":
                                        {"sequences": 2, "frames": 4}}
    assert extra["source"] == {"splits": {"train": "listed in train.txt"}, "derived_splits": []}
    assert [r.source_id for r in result.repairs] == ["seq001", "seq003"]


def test_dry_run_reports_the_same_and_writes_nothing(tmp_path, ingested):
    _, _, real = ingested
    out = tmp_path / "never"
    dry = ingest.run(_source(), out, CONFIG, dry_run=True)
    assert not out.exists() and dry.dry_run
    assert dry.rows_per_split == real.rows_per_split
    assert (dry.num_skipped, dry.num_sequences, dry.num_ingested) == (
        real.num_skipped, real.num_sequences, real.num_ingested)
    assert dry.skipped == real.skipped and dry.repairs == real.repairs
    assert dry.source_notes == real.source_notes


def test_dry_run_checks_the_out_folder_without_writing(tmp_path, ingested):
    source, out, _ = ingested
    before = _files(out)
    assert ingest.run(source, out, CONFIG, dry_run=True).already_complete
    other = ingest.IngestConfig(clip_frames=12, stride=8, sdf_resolution=6)
    with pytest.raises(ConfigError, match="another config or input"):
        ingest.run(source, out, other, dry_run=True)
    assert _files(out) == before


def test_folder_written_before_the_skip_and_repair_fields_still_reads(tmp_path, ingested):
    source, reference, _ = ingested
    out = tmp_path / "old"
    shutil.copytree(reference, out)
    info = json.loads((out / "meta/info.json").read_text())
    for key in ("skipped_by_kind", "repairs_by_kind", "source", "num_ingested"):
        del info["extra"][key]
    (out / "meta/info.json").write_text(json.dumps(info))
    (out / ingest.REPAIRS_PATH).unlink()
    skipped = json.loads((out / SKIPPED_PATH).read_text())
    (out / SKIPPED_PATH).write_text(json.dumps([{k: v for k, v in s.items() if k != "kind"}
                                                for s in skipped]))
    assert len(list(load_motion_folder(out))) == len(list(load_motion_folder(reference)))
    again = ingest.run(source, out, CONFIG)
    assert again.already_complete and again.repairs == [] and again.num_skipped == 4
    assert again.num_ingested is None
    assert {s.kind for s in again.skipped} == {"invalid"}  # the default of old records


def test_stats_match_numpy_over_train_clips(ingested):
    _, out, _ = ingested
    train = list(load_motion_folder(out, split="train"))
    pos = np.stack([c.positions for c in train]).astype(np.float64)  # (B, H, N, 22, 3)
    stats = load_motion_stats(out)
    np.testing.assert_allclose(stats["positions"][0], pos.mean(axis=(0, 1, 2)), atol=1e-5)
    np.testing.assert_allclose(stats["positions"][1], np.maximum(pos.std(axis=(0, 1, 2)), MIN_STD),
                               atol=1e-5)
    vel = np.diff(pos, axis=2)
    np.testing.assert_allclose(stats["velocities"][1], np.maximum(vel.std(axis=(0, 1, 2)), MIN_STD),
                               atol=1e-5)
    poses = np.stack([c.object_poses for c in train])
    # The boxes only ever turn about +Y: quaternion x and z are constant 0, std is clamped.
    np.testing.assert_allclose(stats["object_poses"][1][[4, 6]], MIN_STD)
    assert stats["object_poses"][1][5] > MIN_STD
    assert stats["object_anchors"][0].shape == (10, 3)
    raw = json.loads((out / STATS_PATH).read_text())
    assert raw["num_clips"] == len(train)
    assert raw["channels"]["positions"]["count"] == pos.shape[0] * pos.shape[1] * pos.shape[2]
    assert raw["channels"]["object_poses"]["count"] == poses.shape[0] * poses.shape[2]


def test_object_table_written(ingested):
    source, out, _ = ingested
    objects = load_motion_objects(out)
    assert list(objects) == ["box001"]
    np.testing.assert_array_equal(objects["box001"].asset.anchors,
                                  source.objects()["box001"].anchors)
    assert objects["box001"].sdf.shape == (6, 6, 6)


def test_on_error_fail_raises(tmp_path):
    config = ingest.IngestConfig(clip_frames=16, stride=8, on_error="fail", sdf_resolution=4)
    with pytest.raises(InputFormatError, match="seq_bad.npz: transl contains NaN"):
        ingest.run(make_source(2, bad_ids=("seq_bad",)), tmp_path / "out", config)


class _Interrupt(Exception):
    pass


def test_interrupted_run_resumes_to_identical_bytes(tmp_path, ingested):
    _, reference, _ = ingested
    source = _source()
    done = []

    def crash_after_three():
        done.append(1)
        if len(done) == 3:  # inside the second chunk of two sequences
            raise _Interrupt

    with pytest.raises(_Interrupt):
        ingest.run(source, tmp_path / "m", CONFIG, on_sequence=crash_after_three)
    assert not (tmp_path / "m/meta/info.json").exists()
    first_loads = dict(source.load_counts)
    result = ingest.run(source, tmp_path / "m", CONFIG)
    assert result.reused_chunks == 1
    chunk0 = source.sequence_ids()[:2]
    assert all(source.load_counts[s] == first_loads[s] for s in chunk0)  # not reloaded
    assert _files(tmp_path / "m") == _files(reference)
    assert not (tmp_path / "m/meta/progress").exists()


def test_rerun_finished_is_a_no_op_and_other_config_is_refused(ingested):
    source, out, _ = ingested
    before = _files(out)
    again = ingest.run(source, out, CONFIG)
    assert again.already_complete and _files(out) == before
    other = ingest.IngestConfig(clip_frames=12, stride=8, sdf_resolution=6)
    with pytest.raises(ConfigError, match="another config or input"):
        ingest.run(source, out, other)


@pytest.mark.parametrize("kw,msg", [({"clip_frames": 0}, "clip_frames must be > 0, got 0"),
                                    ({"on_error": "ignore"}, "on_error must be one of"),
                                    ({"split_mode": "random"}, "'random'"),
                                    ({"sdf_resolution": 1}, "sdf_resolution must be >= 2, got 1")])
def test_config_validation(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        ingest.IngestConfig(**kw)


def test_out_dir_of_another_version_kind_or_unreadable_marker_is_refused(tmp_path, ingested):
    source, reference, _ = ingested
    info = json.loads((reference / "meta/info.json").read_text())
    out = tmp_path / "m"
    (out / "meta").mkdir(parents=True)
    (out / "meta/info.json").write_text(json.dumps({**info, "format_version": "0.9"}))
    with pytest.raises(FormatVersionError, match=r"format version 0\.9.*delete it or choose"):
        ingest.run(source, out, CONFIG)
    (out / "meta/info.json").write_text(json.dumps({**info, "kind": "storyboard"}))
    with pytest.raises(ConfigError, match="is a 'storyboard' shard folder"):
        ingest.run(source, out, CONFIG)
    (out / "meta/info.json").write_text("{half written")
    with pytest.raises(InputFormatError, match="info.json: unreadable") as err:
        ingest.run(source, out, CONFIG)
    assert "\n" not in str(err.value)
    (out / "meta/info.json").unlink()
    (out / "meta/progress").mkdir()
    (out / "meta/progress/run.json").write_text("[]")
    with pytest.raises(InputFormatError, match="run.json: unreadable .*expected a JSON object"):
        ingest.run(source, out, CONFIG)
