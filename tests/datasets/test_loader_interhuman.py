"""InterHuman loader: Z-up -> Y-up round trips, root estimate, splits, bad inputs."""

from __future__ import annotations

import pickle
import re

import numpy as np
import pytest
from factories import interhuman_person_rows, write_interhuman_root

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.interhuman import (
    InterHumanSource, Z_UP_TO_Y_UP, estimate_root_rotation, person_motion_y_up,
)
from sketch2colab.datasets.rotations import A2R, R2six
from sketch2colab.datasets.sources import skip_kind
from sketch2colab.datasets.splits import derive_splits, paper_split
from sketch2colab.datasets.skeleton import REST_POSE


def _processed(root, sid, h=1):
    return root / "motions_processed" / f"person{h}" / f"{sid}.npy"


def _skip_reasons(source):
    return {s.source_id: s.reason for s in source.scan_skips()}


def test_round_trip_with_raw_root_orient(tmp_path):
    truth = write_interhuman_root(tmp_path)
    source = InterHumanSource(tmp_path)
    assert (source.dataset, source.fps, source.objects()) == ("interhuman", 30.0, {})
    assert source.sequence_ids() == ["1", "2", "3", "4"] and source.scan_skips() == []
    for sid, want in truth.items():
        clip = source.load_sequence(sid)
        assert (clip.clip_id, clip.source_id, clip.dataset, clip.fps) == (sid, sid, "interhuman",
                                                                          30.0)
        assert clip.text.split("\n") == [f"two people greet {sid}", "they shake hands",
                                         "one waves at the other"]
        assert clip.action == "" and clip.num_objects == 0
        np.testing.assert_allclose(clip.positions, want["positions"], atol=1e-5)
        np.testing.assert_allclose(clip.rotations_6d, R2six(want["global_r"]), atol=1e-5)
        assert clip.positions[..., 1].min() == pytest.approx(0.0, abs=1e-6)
    splits = {sid: source.load_sequence(sid).split for sid in truth}
    assert splits == {"1": "train", "2": "val", "3": "test", "4": "train"}


def test_round_trip_with_estimated_root(tmp_path):
    truth = write_interhuman_root(tmp_path, ids=("7", "8"), raw_ids=("8",))
    source = InterHumanSource(tmp_path)
    for sid in ("7", "8"):
        clip = source.load_sequence(sid)
        np.testing.assert_allclose(clip.rotations_6d, R2six(truth[sid]["global_r"]), atol=1e-5)


def test_raw_pkl_with_one_person_uses_the_estimate_for_the_other(tmp_path):
    truth = write_interhuman_root(tmp_path, ids=("5",))
    raw = tmp_path / "motions" / "5.pkl"
    data = pickle.loads(raw.read_bytes())
    data["person1"]["root_orient"] = np.zeros_like(data["person1"]["root_orient"])  # used as is
    del data["person2"]
    raw.write_bytes(pickle.dumps(data))
    clip = InterHumanSource(tmp_path).load_sequence("5")
    np.testing.assert_allclose(clip.rotations_6d[0, :, 0], R2six(Z_UP_TO_Y_UP)[None].repeat(8, 0),
                               atol=1e-6)  # R_y = C A2R(0) = C
    np.testing.assert_allclose(clip.rotations_6d[1], R2six(truth["5"]["global_r"][1]), atol=1e-5)


def test_z_up_to_y_up_hand_case():
    rows, _, _ = interhuman_person_rows(A2R(np.zeros((1, 22, 3))), np.zeros((1, 3)))
    rows[0, :66] = np.tile([1.0, 2.0, 3.0], 22)          # every joint at (1, 2, 3), Z up
    positions, _ = person_motion_y_up(rows, root_orient=np.zeros((1, 3)))
    np.testing.assert_allclose(positions[0, 0], [1.0, 3.0, -2.0])  # (x, z, -y)
    assert np.allclose(Z_UP_TO_Y_UP @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])  # +Z up -> +Y up


def test_local_6d_layout_hand_case():
    local = A2R(np.zeros((1, 22, 3)))
    local[0, 1] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]       # left hip: Rx(90)
    rows, _, _ = interhuman_person_rows(local, np.zeros((1, 3)))
    np.testing.assert_allclose(rows[0, 186:192], [1, 0, 0, 0, 0, 1])  # [R00,R01,R10,R11,R20,R21]
    root_z = A2R(np.array([[0.0, 0.0, np.pi / 2]]))                  # 90 deg about +Z (up)
    _, glob = person_motion_y_up(rows, root_orient=np.array([[0.0, 0.0, np.pi / 2]]))
    np.testing.assert_allclose(glob[0, 0], Z_UP_TO_Y_UP @ root_z[0], atol=1e-9)
    np.testing.assert_allclose(glob[0, 4], Z_UP_TO_Y_UP @ root_z[0] @ local[0, 1], atol=1e-9)
    # by hand: C Rz(90) = rows (Rz row 0, Rz row 2, -Rz row 1)
    np.testing.assert_allclose(glob[0, 0], [[0, -1, 0], [0, 0, 1], [-1, 0, 0]], atol=1e-9)


def test_estimate_root_rotation_hand_case_and_properties():
    ry90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    rotated = REST_POSE @ ry90.T + [0.3, 0.9, -1.0]
    np.testing.assert_allclose(estimate_root_rotation(rotated), ry90, atol=1e-9)
    rng = np.random.default_rng(0)
    truth = A2R(rng.normal(0.0, 1.5, (4, 5, 3)))                            # (4, 5, 3, 3)
    points = np.einsum("...ij,kj->...ki", truth, REST_POSE)                 # (4, 5, 22, 3)
    np.testing.assert_allclose(estimate_root_rotation(points), truth, atol=1e-9)
    noisy = points + rng.normal(0.0, 0.005, points.shape)
    mirrored = points * [-1.0, 1.0, 1.0]                                    # a reflection
    for est in (estimate_root_rotation(noisy), estimate_root_rotation(mirrored)):
        np.testing.assert_allclose(np.linalg.det(est), 1.0, atol=1e-9)   # proper rotations
        np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", est, est),
                                   np.broadcast_to(np.eye(3), est.shape), atol=1e-9)
    angle = np.arccos(np.clip((np.einsum("...ji,...ji->...", estimate_root_rotation(noisy),
                                         truth) - 1) / 2, -1, 1))
    assert angle.max() < 0.2  # 5 mm noise on 7-12 cm offsets


def test_ignore_list_and_unlisted_ids_are_recorded(tmp_path):
    write_interhuman_root(tmp_path, ids=("1", "2", "3", "4"),
                          splits={"train": ["1", "2"], "val": [], "test": ["3"]}, ignore=("2",))
    source = InterHumanSource(tmp_path)
    assert source.sequence_ids() == ["1", "3"]
    assert _skip_reasons(source) == {"2": "listed in ignore_list.txt",
                                     "4": "in none of train.txt / val.txt / test.txt"}
    assert {s.source_id: s.kind for s in source.scan_skips()} == {"2": "ignored", "4": "unlisted"}
    with pytest.raises(InputFormatError, match="scan_skips"):
        source.load_sequence("2")


def test_missing_files_are_recorded(tmp_path):
    write_interhuman_root(tmp_path, ids=("1", "2", "3"))
    _processed(tmp_path, "1", 2).unlink()
    (tmp_path / "annots" / "2.txt").unlink()
    _processed(tmp_path, "9", 2).write_bytes(_processed(tmp_path, "3", 2).read_bytes())
    reasons = _skip_reasons(InterHumanSource(tmp_path))
    assert reasons["1"].endswith("person2/1.npy: missing")
    assert reasons["2"].endswith("annots/2.txt: missing descriptions")
    assert reasons["9"].endswith("person1/9.npy: missing")
    assert InterHumanSource(tmp_path).sequence_ids() == ["3"]


def _save(path, array):
    np.save(path, array)


@pytest.mark.parametrize("change, message", [
    (lambda rows: rows[:, :491], r"shape \(T, 492\)"),
    (lambda rows: rows[0], r"shape \(T, 492\)"),
    (lambda rows: np.where(np.arange(492) == 200, np.nan, rows), "NaN or inf"),
    (lambda rows: np.where(np.arange(492) == 5, np.inf, rows), "NaN or inf"),
    (lambda rows: rows.astype(np.int32), "floating point"),
    (lambda rows: rows[:0], r"shape \(T, 492\)"),
])
def test_bad_processed_motion(tmp_path, change, message):
    write_interhuman_root(tmp_path, ids=("1",), splits={"train": ["1"]})
    path = _processed(tmp_path, "1")
    _save(path, change(np.load(path)))
    with pytest.raises(InputFormatError, match=message) as info:
        InterHumanSource(tmp_path).load_sequence("1")
    assert "person1/1.npy" in str(info.value) and "\n" not in str(info.value)


def test_corrupt_processed_files_and_annots(tmp_path):
    write_interhuman_root(tmp_path, ids=("1", "3"), splits={"train": ["1", "3"]})
    _processed(tmp_path, "1").write_bytes(b"\x93NUMPY\x01\x00garbage")
    (tmp_path / "annots" / "3.txt").write_text("\n  \n")
    source = InterHumanSource(tmp_path)
    with pytest.raises(InputFormatError, match="1.npy: cannot read the motion"):
        source.load_sequence("1")
    with pytest.raises(InputFormatError, match="3.txt: holds no description"):
        source.load_sequence("3")


def test_processed_frame_count_mismatch_between_people(tmp_path):
    write_interhuman_root(tmp_path, ids=("1",), splits={"train": ["1"]})
    _save(_processed(tmp_path, "1", 2), np.load(_processed(tmp_path, "1", 2))[:-2])
    with pytest.raises(InputFormatError, match="6 frames but person1 has 8") as info:
        InterHumanSource(tmp_path).load_sequence("1")
    assert skip_kind(info.value) == "frame_mismatch"


def _shorter_root_orient(data):
    data["person2"]["root_orient"] = data["person2"]["root_orient"][:-1]
    return data


def _nan_root_orient(data):
    data["person1"]["root_orient"][3, 0] = np.nan
    return data


def _text_root_orient(data):
    data["person1"]["root_orient"] = "not numbers"
    return data


@pytest.mark.parametrize("change, detail", [
    (_shorter_root_orient, r"person2.root_orient must be finite with shape \(8, 3\) to match "
                           r"the processed motion, got \(7, 3\)"),
    (_nan_root_orient, "person1.root_orient must be finite"),
    (_text_root_orient, "person1.root_orient is not numeric"),
    (lambda data: [1, 2], "expected a dict with 'person1'/'person2', got list"),
    (None, "cannot read the raw motion"),
])
def test_unusable_raw_pkl_falls_back_to_the_processed_data(tmp_path, change, detail):
    """The processed motion is the reference; a pkl that disagrees with it is ignored, as if
    absent (root rotation estimated), and the fallback is recorded."""
    write_interhuman_root(tmp_path, ids=("2",), splits={"train": ["2"]})
    raw = tmp_path / "motions" / "2.pkl"
    pkl = raw.read_bytes()
    raw.write_bytes(b"not a pickle" if change is None else
                    pickle.dumps(change(pickle.loads(pkl))))
    clip, repairs = InterHumanSource(tmp_path).load_sequence_with_repairs("2")
    assert [(r.source_id, r.kind) for r in repairs] == [("2", "raw_pkl_ignored")]
    assert re.search(detail, repairs[0].detail) and "2.pkl" in repairs[0].detail
    assert "used the processed data only" in repairs[0].detail
    raw.unlink()
    without, none = InterHumanSource(tmp_path).load_sequence_with_repairs("2")
    assert none == []
    np.testing.assert_array_equal(clip.rotations_6d, without.rotations_6d)
    np.testing.assert_array_equal(clip.positions, without.positions)
    raw.write_bytes(pkl)
    assert InterHumanSource(tmp_path).load_sequence_with_repairs("2")[1] == []


def test_missing_and_empty_roots(tmp_path):
    with pytest.raises(InputFormatError, match="person1: folder not found"):
        InterHumanSource(tmp_path / "nowhere")
    (tmp_path / "motions_processed" / "person1").mkdir(parents=True)
    with pytest.raises(InputFormatError, match="person2: folder not found"):
        InterHumanSource(tmp_path)
    (tmp_path / "motions_processed" / "person2").mkdir()
    with pytest.raises(InputFormatError, match="no <id>.npy motions"):
        InterHumanSource(tmp_path)


def _intergen_layout(root, ids, train, ignore=()):
    """The lists of InterGen's own data/inter_human_processed/: train.txt and
    ignore_list.txt only (here in split/, as the InterHuman release ships its lists)."""
    write_interhuman_root(root, ids=ids, splits={"train": list(train)}, ignore=ignore)
    (root / "split").mkdir()
    for name in ("val.txt", "test.txt"):
        (root / name).unlink()
    for name in ("train.txt", "ignore_list.txt"):
        (root / name).rename(root / "split" / name)


def test_only_train_and_ignore_list_ingests_every_sequence(tmp_path):
    ids = tuple(str(i) for i in range(1, 13))
    _intergen_layout(tmp_path, ids, train=ids[:8], ignore=("12",))
    source = InterHumanSource(tmp_path, split_seed=4)
    assert source.sequence_ids() == sorted(ids[:11])
    assert _skip_reasons(source) == {"12": "listed in ignore_list.txt"}
    splits = {sid: source.load_sequence(sid).split for sid in source.sequence_ids()}
    assert {sid for sid, s in splits.items() if s == "train"} == set(ids[:8])
    # ids 9..12 are in no list: val/test derived 5 : 15 over them (12 included, then ignored)
    want = derive_splits(ids[8:], 4, ("val", "test"))
    assert sorted(want.values()) == ["test", "test", "test", "val"]
    assert {sid: splits[sid] for sid in ids[8:11]} == {sid: want[sid] for sid in ids[8:11]}
    notes = source.describe()
    assert notes["derived_splits"] == ["val", "test"]
    assert notes["splits"]["train"] == "listed in split/train.txt"
    assert notes["splits"]["val"] == notes["splits"]["test"]
    assert notes["splits"]["val"].startswith("derived: the 4 ids found in no present list, "
                                             "shared by val/test in the paper's proportions "
                                             "5 : 15 (seed 4")
    again = InterHumanSource(tmp_path, split_seed=4)
    assert {sid: again.load_sequence(sid).split for sid in again.sequence_ids()} == splits


def test_no_split_lists_is_the_paper_split(tmp_path):
    ids = tuple(str(i) for i in range(20))
    write_interhuman_root(tmp_path, ids=ids, num_frames=2)
    for name in ("train.txt", "val.txt", "test.txt"):
        (tmp_path / name).unlink()
    source = InterHumanSource(tmp_path, split_seed=2)
    assert {sid: source.load_sequence(sid).split for sid in ids} == paper_split(ids, 2)
    assert source.describe()["derived_splits"] == ["train", "val", "test"]


def test_only_val_missing_puts_every_unlisted_id_in_val(tmp_path):
    write_interhuman_root(tmp_path, ids=("1", "2", "3", "4"),
                          splits={"train": ["1"], "test": ["2"]})
    (tmp_path / "val.txt").unlink()
    source = InterHumanSource(tmp_path)
    assert {sid: source.load_sequence(sid).split for sid in source.sequence_ids()} == {
        "1": "train", "2": "test", "3": "val", "4": "val"}
    assert source.scan_skips() == []


def test_split_lists_in_split_folder(tmp_path):
    write_interhuman_root(tmp_path, ids=("1", "2", "3"), ignore=("3",))
    (tmp_path / "split").mkdir()
    for name in ("train.txt", "val.txt", "test.txt", "ignore_list.txt"):
        (tmp_path / name).rename(tmp_path / "split" / name)
    source = InterHumanSource(tmp_path)
    assert source.sequence_ids() == ["1", "2"]
    assert _skip_reasons(source) == {"3": "listed in ignore_list.txt"}
