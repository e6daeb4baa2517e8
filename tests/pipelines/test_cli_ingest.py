"""`s2c synth` -> `s2c ingest` (both sources) -> `s2c info`, through ``cli.main``, and the
CLI's answers to bad input: exit 2 with one line naming the file, --on-error, resume."""

from __future__ import annotations

import json
import re
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from factories import write_core4d_root, write_interhuman_root
from sketch2colab.datasets import MotionClip, load_motion_folder
from sketch2colab.datasets.core4d import ACTION_CLASSES, action_class
from sketch2colab.datasets.motion import SPLITS
from sketch2colab.datasets.shard_folder import FORMAT_VERSIONS, list_shards
from sketch2colab.pipelines import ingest
from sketch2colab.pipelines.cli import main


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """synth 4 sequences per format, ingest each source, keep exit codes and printed output."""
    root = tmp_path_factory.mktemp("cli")
    status = {"synth": main(["synth", "--out", str(root / "raw"), "--clips", "4"])}
    for source in ("core4d", "interhuman"):
        status[source] = main(["ingest", "--source", source, "--root",
                               str(root / "raw" / source), "--out", str(root / source)])
    return root, status


def _one_line_error(capsys, argv, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    for needle in needles:
        assert needle in err, err
    return err


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_synth_ingest_info_end_to_end(pipeline, capsys):
    root, status = pipeline
    assert status == {"synth": 0, "core4d": 0, "interhuman": 0}
    for source, fps, humans, objects in (("core4d", 15.0, 2, 1), ("interhuman", 30.0, 2, 0)):
        folder = root / source
        shards = list_shards(folder)
        assert shards and all(pq.ParquetFile(p).metadata.num_rows > 0 for p in shards)
        clips = list(load_motion_folder(folder))
        assert len(clips) == sum(pq.ParquetFile(p).metadata.num_rows for p in shards)
        assert len({c.clip_id for c in clips}) == len(clips)
        for clip in clips:
            assert isinstance(clip, MotionClip)
            assert clip.positions.shape == (humans, 120, 22, 3)
            assert clip.rotations_6d.shape == (humans, 120, 22, 6)
            assert clip.object_poses.shape == (objects, 120, 7)
            assert clip.object_anchors.shape[:2] == (objects, 120)
            assert clip.object_anchors.shape[3] == 3
            for name in ("positions", "rotations_6d", "object_poses", "object_anchors"):
                assert getattr(clip, name).dtype == np.float32
            assert clip.fps == fps and clip.split in SPLITS
            assert clip.positions[..., 1].min() > -1e-4  # floor at y = 0
        if source == "core4d":
            assert all(re.fullmatch(r"2023100\d(_\d)?/\d{3}", c.source_id) for c in clips)
            assert all(c.action in ACTION_CLASSES and c.action == action_class(c.text)
                       for c in clips)
            assert all(c.object_anchors.shape[2] > 0 for c in clips)
        else:
            assert all(c.source_id.isdigit() and c.action == "" for c in clips)
            assert all(len(c.text.split("\n")) == 3 for c in clips)
        for split in SPLITS:
            assert [c.clip_id for c in load_motion_folder(folder, split=split)] == [
                c.clip_id for c in clips if c.split == split]
        capsys.readouterr()
        assert main(["info", str(folder)]) == 0
        out = capsys.readouterr().out
        assert "kind:     motion" in out and f"source:   {source}" in out
        assert f"version:  {FORMAT_VERSIONS['motion']}\n" in out
        rows = {s: int(n) for s, n in re.findall(r"^(\w+):\s+(\d+) rows? in", out, re.M)}
        assert rows == {s: sum(c.split == s for c in clips) for s in SPLITS}
        assert "info.json says" not in out


def test_rerun_is_a_no_op(pipeline, capsys):
    root, _ = pipeline
    before = _files(root / "interhuman")
    argv = ["ingest", "--source", "interhuman", "--root", str(root / "raw" / "interhuman"),
            "--out", str(root / "interhuman")]
    assert main(argv) == 0
    assert capsys.readouterr().out.startswith("already complete:")
    assert _files(root / "interhuman") == before


def test_interrupted_ingest_resumes_to_the_same_bytes(pipeline, tmp_path, capsys, monkeypatch):
    root, _ = pipeline
    argv = ["ingest", "--source", "interhuman", "--root", str(root / "raw" / "interhuman"),
            "--out", str(tmp_path / "m")]
    real, calls = ingest.ingest_sequence, []

    def interrupt_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ingest, "ingest_sequence", interrupt_second)
    assert main(argv) == 130
    assert "re-run the same command to resume" in capsys.readouterr().err
    assert not (tmp_path / "m/meta/info.json").exists()
    monkeypatch.setattr(ingest, "ingest_sequence", real)
    assert main(argv) == 0
    assert _files(tmp_path / "m") == _files(root / "interhuman")


def test_bad_roots_and_folders_exit_2_with_one_line(pipeline, tmp_path, capsys):
    root, _ = pipeline
    _one_line_error(capsys, ["ingest", "--source", "core4d", "--root", str(tmp_path / "nowhere"),
                             "--out", str(tmp_path / "m")], "nowhere/human_object_motions")
    (tmp_path / "empty" / "human_object_motions").mkdir(parents=True)
    _one_line_error(capsys, ["ingest", "--source", "core4d", "--root", str(tmp_path / "empty"),
                             "--out", str(tmp_path / "m")], "no <date>/<seq> sequence folders")
    _one_line_error(capsys, ["ingest", "--source", "interhuman", "--root", str(tmp_path),
                             "--out", str(tmp_path / "m")], "motions_processed/person1")
    _one_line_error(capsys, ["ingest", "--source", "interhuman", "--root",
                             str(root / "raw" / "interhuman"), "--out", str(root / "interhuman"),
                             "--clip-frames", "60"], "another config or input")
    _one_line_error(capsys, ["ingest", "--source", "interhuman", "--root",
                             str(root / "raw" / "interhuman"), "--out", str(tmp_path / "m"),
                             "--split-mode", "paper"], "--split-mode paper is for core4d")
    _one_line_error(capsys, ["info", str(tmp_path / "nowhere")], "nowhere: no such folder")
    _one_line_error(capsys, ["info", str(tmp_path)], "meta/info.json: missing")


def test_info_on_other_version_and_corrupt_shard(pipeline, tmp_path, capsys):
    root, _ = pipeline
    folder = tmp_path / "motion"
    shutil.copytree(root / "interhuman", folder)
    info = json.loads((folder / "meta/info.json").read_text())
    (folder / "meta/info.json").write_text(json.dumps({**info, "format_version": "0.5"}))
    assert main(["info", str(folder)]) == 0  # info reports a mismatch instead of failing
    assert "version:  0.5 (this sketch2colab reads 1.0; re-run" in capsys.readouterr().out
    _one_line_error(capsys, ["ingest", "--source", "interhuman", "--root",
                             str(root / "raw" / "interhuman"), "--out", str(folder)],
                    "format version 0.5")
    (folder / "meta/info.json").write_text(json.dumps(info))
    shard = list_shards(folder)[0]
    shard.write_bytes(shard.read_bytes()[:100])
    _one_line_error(capsys, ["info", str(folder)], str(shard), "unreadable Parquet file")


def test_on_error_skip_records_and_fail_exits_2(tmp_path, capsys):
    raw = tmp_path / "core4d"
    write_core4d_root(raw, num_frames=8)
    bad = raw / "human_object_motions" / "20231002" / "005" / "person2_poses.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    common = ["ingest", "--source", "core4d", "--root", str(raw), "--clip-frames", "4"]
    _one_line_error(capsys, [*common, "--on-error", "fail", "--out", str(tmp_path / "fail")],
                    str(bad), "cannot read the pose file")
    assert main([*common, "--on-error", "skip", "--out", str(tmp_path / "skip")]) == 0
    out = capsys.readouterr().out
    assert f"skipped 1 input; each listed in {tmp_path / 'skip' / 'meta/skipped.json'}:" in out
    assert "       1  invalid: a file is unreadable or breaks the format" in out
    skipped = json.loads((tmp_path / "skip" / "meta/skipped.json").read_text())
    assert [s["source_id"] for s in skipped] == ["20231002/005"]
    assert skipped[0]["kind"] == "invalid"
    assert str(bad) in skipped[0]["reason"] and "cannot read" in skipped[0]["reason"]
    ids = {c.source_id for c in load_motion_folder(tmp_path / "skip")}
    assert ids == {"20231002/004", "20231003_1/tst"}


def test_info_clips_lists_every_clip_id_of_a_split(pipeline, capsys):
    root, _ = pipeline
    folder = root / "core4d"
    for split in SPLITS:
        capsys.readouterr()
        assert main(["info", str(folder), "--clips", "--split", split]) == 0
        listed = capsys.readouterr().out.splitlines()
        expected = [c for c in load_motion_folder(folder, split=split)]
        if expected:
            assert [line.split()[0] for line in listed] == [c.clip_id for c in expected]
            assert all(line.split()[1:] == [split, "120", "frames"] for line in listed)
        else:  # a split of the folder's info.json without clips (4 sequences leave val empty)
            assert listed == [f"{folder}: no clips in its {split} split"]
    assert main(["info", str(folder), "--clips"]) == 0
    everything = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in everything] == [c.clip_id for c in load_motion_folder(folder)]
    assert main(["info", str(folder), "--clips", "--split", "training"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: --split training: {folder} has no such split (its splits: test, train, val)\n"


def _skip_lines(out: str) -> dict[str, int]:
    """The per-kind skip counts printed at the end of `s2c ingest`."""
    return {kind: int(n) for n, kind in re.findall(r"^ +(\d+)  (\w+): ", out, re.M)}


def test_every_skip_reason_is_counted_at_the_end(tmp_path, capsys):
    raw = tmp_path / "CORE4D_Real"
    ids = ("20231002/004", "20231002/005", "20231003_1/tst", "20231003_1/000", "20231004/001")
    write_core4d_root(raw, sequence_ids=ids, num_frames=8)
    motions = raw / "human_object_motions"
    (motions / ids[1] / "person1_poses.npz").unlink()                          # missing_file
    (motions / ids[2] / "object_metadata.json").write_text('{"obj_name": "vase007"}')  # mesh
    np.save(motions / ids[3] / "smooth_objposes.npy", np.zeros((8, 4, 4)))    # invalid
    (motions / "20231009").mkdir()                                             # empty_folder
    assert main(["ingest", "--source", "core4d", "--root", str(raw), "--out",
                 str(tmp_path / "m"), "--clip-frames", "4"]) == 0
    out = capsys.readouterr().out
    assert _skip_lines(out) == {"empty_folder": 1, "invalid": 1, "mesh": 1, "missing_file": 1}
    assert "from 2 sequences" in out and "skipped 4 inputs" in out
    skipped = json.loads((tmp_path / "m/meta/skipped.json").read_text())
    assert sorted(s["source_id"] for s in skipped) == sorted([*ids[1:4], "20231009"])
    info = json.loads((tmp_path / "m/meta/info.json").read_text())
    assert info["extra"]["skipped_by_kind"] == _skip_lines(out)


def test_core4d_labels_release_folder_and_dry_run_end_to_end(tmp_path, capsys):
    """A CORE4D release folder with labels outside the nine classes: a dry run reports every
    sequence, writes nothing, and the real run ingests them all as raise / other."""
    real = tmp_path / "CORE4D" / "CORE4D_Real"
    ids = ("20231002/004", "20231002/005", "20231003_1/tst")
    write_core4d_root(real, sequence_ids=ids, num_frames=8)
    labels = {ids[0]: "raise2_rot_obs1", ids[1]: "strike_obs0", ids[2]: "move1_obs3"}
    (real / "action_labels.json").write_text(json.dumps(labels))
    argv = ["ingest", "--source", "core4d", "--root", str(tmp_path / "CORE4D"), "--out",
            str(tmp_path / "m"), "--clip-frames", "8"]
    assert main([*argv, "--dry-run"]) == 0
    dry = capsys.readouterr().out
    assert not (tmp_path / "m").exists()
    assert dry.startswith("dry run: would write 3 clips (") and "from 3 sequences" in dry
    assert "nothing was written" in dry and "skipped 0 inputs" in dry
    assert "note: --root is the release folder; read CORE4D_Real/" in dry
    assert ("action classes (sequences): move1 1, raise 1, other 1; first tokens mapped to "
            "other: strike") in dry
    assert main(argv) == 0
    wrote = capsys.readouterr().out
    assert wrote.startswith("wrote: 3 clips (") and wrote.split("\n")[1:] == dry.split("\n")[1:]
    clips = {c.source_id: (c.action, c.text) for c in load_motion_folder(tmp_path / "m")}
    assert clips == {ids[0]: ("raise", "raise2_rot_obs1"), ids[1]: ("other", "strike_obs0"),
                     ids[2]: ("move1", "move1_obs3")}
    actions = json.loads((tmp_path / "m/meta/info.json").read_text())["extra"]["source"]["actions"]
    assert actions["labels"] == {"move1_obs3": "move1", "raise2_rot_obs1": "raise",
                                 "strike_obs0": "other"}
    argv[argv.index("--root") + 1] = str(real)  # the same release named another way
    assert main(argv) == 0
    assert capsys.readouterr().out.startswith("already complete: 3 clips")


def test_interhuman_with_only_train_and_ignore_list_end_to_end(tmp_path, capsys):
    """InterGen's own data/inter_human_processed/ holds only train.txt and ignore_list.txt."""
    raw = tmp_path / "interhuman"
    ids = tuple(str(i) for i in range(1, 11))
    write_interhuman_root(raw, ids=ids, num_frames=8, splits={"train": list(ids[:6])},
                          ignore=("10",))
    for name in ("val.txt", "test.txt"):
        (raw / name).unlink()
    assert main(["ingest", "--source", "interhuman", "--root", str(raw), "--out",
                 str(tmp_path / "m"), "--clip-frames", "8", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert "from 9 sequences" in out and _skip_lines(out) == {"ignored": 1}
    assert "  splits val, test: derived: the 4 ids found in no present list" in out
    assert out.count("derived:") == 1 and "train" not in out.split("derived:")[1]
    clips = list(load_motion_folder(tmp_path / "m"))
    assert sorted(c.source_id for c in clips) == sorted(ids[:9])
    assert {c.source_id for c in clips if c.split == "train"} == set(ids[:6])
    assert sorted(c.split for c in clips if c.source_id in ids[6:]) == ["test", "test", "val"]
    notes = json.loads((tmp_path / "m/meta/info.json").read_text())["extra"]["source"]
    assert notes["derived_splits"] == ["val", "test"]
    assert notes["splits"]["train"] == "listed in train.txt"


def test_repairs_are_printed_and_counted(tmp_path, capsys):
    raw = tmp_path / "interhuman"
    write_interhuman_root(raw, ids=("1", "2"), num_frames=8, splits={"train": ["1", "2"]})
    (raw / "motions" / "2.pkl").write_bytes(b"truncated")
    assert main(["ingest", "--source", "interhuman", "--root", str(raw), "--out",
                 str(tmp_path / "m"), "--clip-frames", "8"]) == 0
    out = capsys.readouterr().out
    assert (f"repaired 1 sequence (0 frames): raw_pkl_ignored: raw motions/<id>.pkl unusable; "
            f"root rotation estimated from the processed joints instead "
            f"(see {tmp_path / 'm' / 'meta/repairs.json'})") in out
    repairs = json.loads((tmp_path / "m/meta/repairs.json").read_text())
    assert [(r["source_id"], r["kind"]) for r in repairs] == [("2", "raw_pkl_ignored")]
    info = json.loads((tmp_path / "m/meta/info.json").read_text())
    assert info["extra"]["repairs_by_kind"] == {"raw_pkl_ignored": {"sequences": 1, "frames": 0}}
    assert sorted(c.source_id for c in load_motion_folder(tmp_path / "m")) == ["1", "2"]


def test_short_sequences_are_skipped_never_padded(tmp_path, capsys):
    """Our rule (InterGen instead drops < 15 frames and zero-pads): a sequence shorter than
    one clip is skipped as too_short with its length; --clip-frames moves the bar."""
    raw = tmp_path / "interhuman"
    splits = {"train": ["1", "2", "3"]}
    write_interhuman_root(raw, ids=("1",), num_frames=14, splits=splits)
    write_interhuman_root(raw, ids=("2",), num_frames=15, splits=splits, seed=1)
    write_interhuman_root(raw, ids=("3",), num_frames=40, splits=splits, seed=2)
    common = ["ingest", "--source", "interhuman", "--root", str(raw), "--stride", "40"]
    assert main([*common, "--out", str(tmp_path / "m15"), "--clip-frames", "15"]) == 0
    out = capsys.readouterr().out
    assert _skip_lines(out) == {"too_short": 1} and "from 2 sequences" in out
    assert "too_short: shorter than one clip (--clip-frames); clips are never padded" in out
    skipped = json.loads((tmp_path / "m15/meta/skipped.json").read_text())
    assert [(s["source_id"], s["reason"]) for s in skipped] == [
        ("1", "14 frames, shorter than one window of 15")]
    assert {c.source_id: c.num_frames for c in load_motion_folder(tmp_path / "m15")} == {
        "2": 15, "3": 15}
    assert main([*common, "--out", str(tmp_path / "m40"), "--clip-frames", "40",
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert _skip_lines(out) == {"too_short": 2} and "would write 1 clip" in out
