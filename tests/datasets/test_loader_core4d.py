"""CORE4D-Real loader: round trips on hand-built folders, every format rule, bad inputs."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh
from factories import core4d_person_poses, save_core4d_person, write_core4d_root

from sketch2colab.datasets.anchors import transform_points
from sketch2colab.datasets.core4d import (Core4DSource, load_object_transforms,
                                          load_person_motion, nearest_rotations)
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.rotations import Q2R, R2six
from sketch2colab.datasets.sources import skip_kind
from sketch2colab.datasets.splits import CORE4D_OFFICIAL_LISTS, paper_split

SEQ = "20231002/004"


@pytest.fixture()
def root(tmp_path):
    return tmp_path / "core4d"


def _motions(root):
    return root / "human_object_motions"


def _person(root, sid=SEQ, h=1):
    return _motions(root) / sid / f"person{h}_poses.npz"


def _edit_person(root, change, sid=SEQ, h=1):
    path = _person(root, sid, h)
    poses = np.load(path, allow_pickle=True)["arr_0"].item()
    change(poses)
    save_core4d_person(path, poses)


def _skip_reasons(source):
    return {s.source_id: s.reason for s in source.scan_skips()}


def test_round_trip_positions_rotations_objects(root):
    truth = write_core4d_root(root)
    source = Core4DSource(root)
    assert source.dataset == "core4d" and source.fps == 15.0
    assert source.sequence_ids() == sorted(truth) and source.scan_skips() == []
    asset = source.objects()["box021"]
    assert asset.category == "box" and asset.anchors.shape == (10, 3)
    for sid, want in truth.items():
        clip = source.load_sequence(sid)
        assert (clip.clip_id, clip.source_id, clip.dataset, clip.fps) == (sid, sid, "core4d", 15.0)
        assert (clip.action, clip.text, clip.object_names) == ("move1", "move1_carry", ("box021",))
        np.testing.assert_allclose(clip.positions, want["positions"], atol=1e-5)
        np.testing.assert_allclose(clip.rotations_6d, R2six(want["global_r"]), atol=1e-5)
        transforms = want["object_transforms"]
        np.testing.assert_allclose(clip.object_poses[0, :, :3], transforms[:, :3, 3], atol=1e-5)
        np.testing.assert_allclose(Q2R(clip.object_poses[0, :, 3:]), transforms[:, :3, :3],
                                   atol=1e-5)
        rot_t = transforms[:, :3, :3].transpose(0, 2, 1)
        world = asset.anchors @ rot_t + transforms[:, None, :3, 3]  # v_world = v R^T + t
        np.testing.assert_allclose(clip.object_anchors[0], world, atol=1e-5)


def test_hand_computed_global_rotation_chain(root):
    write_core4d_root(root, sequence_ids=(SEQ,), num_frames=1)
    aa = np.zeros((1, 22, 3))
    aa[0, 0] = [0.0, np.pi / 2, 0.0]   # root: 90 deg about +Y
    aa[0, 1] = [np.pi / 2, 0.0, 0.0]   # left hip: 90 deg about +X
    save_core4d_person(_person(root), core4d_person_poses(aa, np.zeros((1, 3))))
    rot = Core4DSource(root).load_sequence(SEQ).rotations_6d[0, 0]  # person 1, frame 0
    ry = [0.0, 0.0, 0.0, 1.0, -1.0, 0.0]         # Ry(90) = [[0,0,1],[0,1,0],[-1,0,0]]
    ry_rx = [0.0, 1.0, 0.0, 0.0, -1.0, 0.0]      # Ry Rx = [[0,1,0],[0,0,-1],[-1,0,0]]
    np.testing.assert_allclose(rot[0], ry, atol=1e-6)
    np.testing.assert_allclose(rot[2], ry, atol=1e-6)       # right hip: identity local
    np.testing.assert_allclose(rot[1], ry_rx, atol=1e-6)    # left hip
    np.testing.assert_allclose(rot[4], ry_rx, atol=1e-6)    # left knee inherits it
    np.testing.assert_allclose(rot[7], ry_rx, atol=1e-6)    # left ankle too


def test_body_pose_flat_63_and_missing_optional_keys(root):
    truth = write_core4d_root(root, sequence_ids=(SEQ,))

    def flatten_and_strip(poses):
        poses["body_pose"] = poses["body_pose"].reshape(len(poses["body_pose"]), 63)
        del poses["expression"]
    _edit_person(root, flatten_and_strip)
    assert "vertices" not in np.load(_person(root), allow_pickle=True)["arr_0"].item()
    clip = Core4DSource(root).load_sequence(SEQ)
    np.testing.assert_allclose(clip.rotations_6d, R2six(truth[SEQ]["global_r"]), atol=1e-5)


@pytest.mark.parametrize("obj_name, mesh_path", [
    ("Box021", "box/box021_m.obj"), ("box021", "Box/Box021_m.obj"), ("BOX021", "box/Box021_M.obj"),
])
def test_object_names_match_case_insensitively(root, obj_name, mesh_path):
    write_core4d_root(root, sequence_ids=(SEQ,), obj_name=obj_name, mesh_path=mesh_path)
    source = Core4DSource(root)
    assert source.sequence_ids() == [SEQ]
    assert source.load_sequence(SEQ).object_names == ("box021",)
    assert source.objects()["box021"].source_path.endswith(mesh_path)


def test_legacy_object_poses_name(root):
    truth = write_core4d_root(root, sequence_ids=(SEQ,))
    folder = _motions(root) / SEQ
    (folder / "smooth_objposes.npy").rename(folder / "object_poses_box021.npy")
    clip = Core4DSource(root).load_sequence(SEQ)
    np.testing.assert_allclose(clip.object_poses[0, :, :3],
                               truth[SEQ]["object_transforms"][:, :3, 3], atol=1e-5)


def test_smooth_objposes_wins_over_the_legacy_name(root):
    truth = write_core4d_root(root, sequence_ids=(SEQ,))
    np.save(_motions(root) / SEQ / "object_poses_Box021.npy", np.tile(np.eye(4), (6, 1, 1)))
    clip = Core4DSource(root).load_sequence(SEQ)
    np.testing.assert_allclose(clip.object_poses[0, :, :3],
                               truth[SEQ]["object_transforms"][:, :3, 3], atol=1e-5)


def _break_missing_person(root):
    _person(root, h=2).unlink()


def _break_metadata_json(root):
    (_motions(root) / SEQ / "object_metadata.json").write_text("{obj_name")


def _break_metadata_key(root):
    (_motions(root) / SEQ / "object_metadata.json").write_text('{"obj_model_path": "x"}')


def _break_unknown_mesh(root):
    (_motions(root) / SEQ / "object_metadata.json").write_text('{"obj_name": "chair007"}')


def _break_object_poses(root):
    (_motions(root) / SEQ / "smooth_objposes.npy").unlink()


def _break_mesh_file(root):
    (root / "object_models" / "box" / "box021_m.obj").write_text("f 1 2 3\n")


@pytest.mark.parametrize("breaker, reason, kind", [
    (_break_missing_person, "person2_poses.npz: missing", "missing_file"),
    (_break_metadata_json, "object_metadata.json: not valid JSON", "bad_metadata"),
    (_break_metadata_key, "needs a string 'obj_name'", "bad_metadata"),
    (_break_unknown_mesh, "unknown mesh for object 'chair007'", "mesh"),
    (_break_object_poses, "smooth_objposes.npy: missing", "missing_file"),
    (_break_mesh_file, "box021_m.obj: mesh has no triangles", "mesh"),
])
def test_scan_rejections_are_recorded(root, breaker, reason, kind):
    write_core4d_root(root, sequence_ids=(SEQ, "20231002/005"))
    breaker(root)
    source = Core4DSource(root)
    skips = _skip_reasons(source)
    assert SEQ in skips and reason in skips[SEQ], skips
    assert "\n" not in skips[SEQ]
    assert {s.kind for s in source.scan_skips() if s.source_id == SEQ} == {kind}
    assert {s.path for s in source.scan_skips() if s.source_id == SEQ} == {
        str(_motions(root) / SEQ)}
    assert SEQ not in source.sequence_ids()
    assert len(source.sequence_ids()) + len(skips) == 2  # nothing dropped silently
    with pytest.raises(InputFormatError, match="scan_skips"):
        source.load_sequence(SEQ)


def _nan(poses):
    poses["global_orient"][2, 1] = np.nan


def _inf(poses):
    poses["joints"][0, 3, 0] = np.inf


def _short_joints(poses):
    poses["joints"] = poses["joints"][:, :10]


def _bad_body_pose(poses):
    poses["body_pose"] = poses["body_pose"][:, :20]


def _frames_mismatch_keys(poses):
    poses["transl"] = poses["transl"][:-1]


def _int_betas(poses):
    poses["betas"] = np.zeros(poses["betas"].shape, np.int64)


@pytest.mark.parametrize("change, message", [
    (lambda p: p.pop("body_pose"), "missing key 'body_pose'"),
    (lambda p: p.pop("joints"), "missing key 'joints'"),
    (lambda p: p.pop("global_orient"), "missing key 'global_orient'"),
    (lambda p: p.pop("betas"), "missing key 'betas'"),
    (_nan, "global_orient contains NaN or inf"),
    (_inf, "joints contains NaN or inf"),
    (_short_joints, "at least 22 joints"),
    (_bad_body_pose, r"body_pose must have shape \(N, 21, 3\) or \(N, 63\)"),
    (_frames_mismatch_keys, "transl must have shape .* with N = 6"),
    (_int_betas, "betas must be floating point"),
])
def test_bad_person_content_raises_naming_the_file(root, change, message):
    write_core4d_root(root, sequence_ids=(SEQ,))
    _edit_person(root, change)
    source = Core4DSource(root)
    with pytest.raises(InputFormatError, match=message) as info:
        source.load_sequence(SEQ)
    assert "person1_poses.npz" in str(info.value) and "\n" not in str(info.value)


def test_corrupt_and_malformed_npz(root):
    write_core4d_root(root, sequence_ids=(SEQ,))
    path = _person(root)
    path.write_bytes(b"PK\x03\x04 definitely not a zip archive")
    with pytest.raises(InputFormatError, match="person1_poses.npz: cannot read") as info:
        load_person_motion(path)
    assert "\n" not in str(info.value)
    path.write_bytes(b"")
    with pytest.raises(InputFormatError, match="person1_poses.npz: cannot read"):
        load_person_motion(path)
    np.savez(path, poses=np.zeros(3))
    with pytest.raises(InputFormatError, match="no 'arr_0' entry"):
        load_person_motion(path)
    np.savez(path, np.zeros(3))  # arr_0 is not a 0-d object array: .item() fails
    with pytest.raises(InputFormatError, match="cannot read the pose file"):
        load_person_motion(path)
    np.savez(path, np.array("a string"))
    with pytest.raises(InputFormatError, match="holds a str"):
        load_person_motion(path)


def test_frame_count_mismatches(root):
    write_core4d_root(root, sequence_ids=(SEQ,))
    poses_path = _motions(root) / SEQ / "smooth_objposes.npy"
    np.save(poses_path, np.load(poses_path)[:-1])
    with pytest.raises(InputFormatError, match="person1 6, person2 6, object 5") as info:
        Core4DSource(root).load_sequence(SEQ)
    assert skip_kind(info.value) == "frame_mismatch"
    np.save(poses_path, np.tile(np.eye(4), (6, 1, 1)))
    short = core4d_person_poses(np.zeros((4, 22, 3)), np.zeros((4, 3)))
    save_core4d_person(_person(root, h=2), short)
    with pytest.raises(InputFormatError, match="person1 6, person2 4, object 6"):
        Core4DSource(root).load_sequence(SEQ)


@pytest.mark.parametrize("transforms, message", [
    (np.zeros((6, 3, 4)), r"shape \(N, 4, 4\)"),
    (np.tile(np.eye(4), (6, 1, 1)) * [[[1], [1], [2], [1]]],
     r"frame 0 is not a rigid transform: rotation block singular values off 1 by 1 > 0.2"),
    (np.tile(np.diag([1.0, 1.0, -1.0, 1.0]), (6, 1, 1)), r"det -1 <= 0 \(a reflection\)"),
    (np.tile(np.diag([1.0, 1.0, 0.0, 1.0]), (6, 1, 1)), r"det 0 <= 0"),  # degenerate
    (np.full((6, 4, 4), np.nan), "finite"),
])
def test_bad_object_poses(root, transforms, message):
    write_core4d_root(root, sequence_ids=(SEQ,))
    np.save(_motions(root) / SEQ / "smooth_objposes.npy", transforms)
    with pytest.raises(InputFormatError, match=message):
        Core4DSource(root).load_sequence(SEQ)


def _yaw(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def test_drifted_object_rotations_are_repaired_and_counted(root):
    """A linear blend of rotations 60 deg apart (singular values 1, cos 30, cos 30) is
    repaired to its polar factor, the yaw halfway; round-off-level frames are kept."""
    truth = write_core4d_root(root, sequence_ids=(SEQ,))
    path = _motions(root) / SEQ / "smooth_objposes.npy"
    transforms = truth[SEQ]["object_transforms"].copy()
    transforms[:, :3, :3] = _yaw(0.3)
    transforms[2, :3, :3] = 0.5 * (_yaw(0.3 - np.pi / 6) + _yaw(0.3 + np.pi / 6))  # lerp
    transforms[4, :3, :3] = _yaw(0.3) * (1.0 + 1e-7)                             # round-off
    np.save(path, transforms)
    loaded, repaired, drift = load_object_transforms(path)
    assert repaired == 1 and drift == pytest.approx(1.0 - np.cos(np.pi / 6))
    np.testing.assert_allclose(loaded[2, :3, :3], _yaw(0.3), atol=1e-12)
    np.testing.assert_array_equal(loaded[4], transforms[4])     # kept as it is
    np.testing.assert_array_equal(loaded[:, :3, 3], transforms[:, :3, 3])
    clip, repairs = Core4DSource(root).load_sequence_with_repairs(SEQ)
    assert [(r.source_id, r.kind, r.frames) for r in repairs] == [
        (SEQ, "object_rotation_reorthonormalised", 1)]
    assert "smooth_objposes.npy: 1 of 6 rotation blocks" in repairs[0].detail
    np.testing.assert_allclose(Q2R(clip.object_poses[0, 2, 3:]), _yaw(0.3), atol=1e-6)


@pytest.mark.parametrize("scale, repaired", [(0.81, True), (1.19, True), (0.79, False),
                                             (1.21, False)])
def test_rotation_drift_tolerance_boundary(root, scale, repaired):
    write_core4d_root(root, sequence_ids=(SEQ,))
    path = _motions(root) / SEQ / "smooth_objposes.npy"
    transforms = np.tile(np.eye(4), (6, 1, 1))
    transforms[3, :3, :3] = _yaw(1.0) @ np.diag([1.0, scale, 1.0])  # one singular value off
    np.save(path, transforms)
    if repaired:
        loaded, count, _ = load_object_transforms(path)
        assert count == 1
        np.testing.assert_allclose(loaded[3, :3, :3], _yaw(1.0), atol=1e-12)
    else:
        with pytest.raises(InputFormatError, match="frame 3 is not a rigid transform"):
            load_object_transforms(path)


def test_nearest_rotations_is_the_polar_factor():
    rng = np.random.default_rng(3)
    blocks = rng.normal(size=(50, 3, 3))
    nearest, drift, det = nearest_rotations(blocks)
    np.testing.assert_allclose(nearest @ np.swapaxes(nearest, 1, 2),
                               np.broadcast_to(np.eye(3), blocks.shape), atol=1e-12)
    # polar decomposition M = Q P with P symmetric positive semi-definite
    sym = np.swapaxes(nearest, 1, 2) @ blocks
    np.testing.assert_allclose(sym, np.swapaxes(sym, 1, 2), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(sym) >= -1e-12)
    np.testing.assert_allclose(drift, np.abs(np.linalg.svd(blocks)[1] - 1).max(-1))
    np.testing.assert_allclose(det, np.linalg.det(blocks))


def test_corrupt_object_poses_file(root):
    write_core4d_root(root, sequence_ids=(SEQ,))
    (_motions(root) / SEQ / "smooth_objposes.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(InputFormatError, match="smooth_objposes.npy: cannot read"):
        Core4DSource(root).load_sequence(SEQ)


def test_missing_and_empty_roots(root):
    with pytest.raises(InputFormatError, match="human_object_motions: folder not found"):
        Core4DSource(root)
    _motions(root).mkdir(parents=True)
    with pytest.raises(InputFormatError, match="no <date>/<seq> sequence folders"):
        Core4DSource(root)
    write_core4d_root(root, sequence_ids=(SEQ,))
    (_motions(root) / "20231009").mkdir()
    assert _skip_reasons(Core4DSource(root)) == {"20231009": "date folder holds no sequence "
                                                                "folders"}
    (root / "action_labels.json").unlink()
    with pytest.raises(InputFormatError, match="action_labels.json: action labels not found"):
        Core4DSource(root)


def test_paper_split_is_over_every_sequence_folder(root):
    ids = tuple(f"20231002/{i:03d}" for i in range(20))
    write_core4d_root(root, sequence_ids=ids, num_frames=2)
    _person(root, ids[0], 2).unlink()
    source = Core4DSource(root, split_mode="paper", split_seed=5)
    want = paper_split(ids, 5)
    got = {sid: source.load_sequence(sid).split for sid in source.sequence_ids()}
    assert got == {sid: want[sid] for sid in ids[1:]}
    assert set(want.values()) == {"train", "val", "test"}


def test_official_split_mode(root, tmp_path):
    write_core4d_root(root, sequence_ids=(SEQ, "20231002/005", "20231003_1/tst"), num_frames=2)
    lists = tmp_path / "lists"
    lists.mkdir()
    for (name, _), entries in zip(CORE4D_OFFICIAL_LISTS,
                                  (["20231002.004"], ["20231003_1.tst"], ["20240101.001"])):
        (lists / name).write_text(json.dumps(entries))
    source = Core4DSource(root, split_mode="official", official_lists_dir=lists)
    assert source.sequence_ids() == [SEQ, "20231003_1/tst"]
    assert source.load_sequence(SEQ).split == "train"
    assert source.load_sequence("20231003_1/tst").split == "test"
    assert "none of the official split lists" in _skip_reasons(source)["20231002/005"]
    assert [s.kind for s in source.scan_skips()] == ["unlisted"]
    for name, _ in CORE4D_OFFICIAL_LISTS:
        shutil.copy(lists / name, root / name)
    assert Core4DSource(root, split_mode="official").sequence_ids() == source.sequence_ids()
    (root / CORE4D_OFFICIAL_LISTS[0][0]).unlink()
    with pytest.raises(InputFormatError, match="train_sequence_names.json"):
        Core4DSource(root, split_mode="official")


def test_bad_split_mode(root):
    write_core4d_root(root, sequence_ids=(SEQ,))
    with pytest.raises(ConfigError, match="'random'"):
        Core4DSource(root, split_mode="random")


def test_anchors_move_with_the_object(root):
    write_core4d_root(root, sequence_ids=(SEQ,))
    source = Core4DSource(root)
    clip = source.load_sequence(SEQ)
    anchors = transform_points(clip.object_poses, source.objects()["box021"].anchors[None])
    np.testing.assert_allclose(clip.object_anchors, anchors, atol=1e-6)
    corners = trimesh.creation.box(extents=(0.6, 0.4, 0.3)).vertices  # the box is its OBB
    gaps = np.linalg.norm(source.objects()["box021"].anchors[:8, None] - corners[None], axis=-1)
    np.testing.assert_allclose(gaps.min(axis=1), 0.0, atol=1e-6)
