"""Hand-drawn frames: format round trip, replacement, and bad input."""

import json

import cv2
import numpy as np
import pytest
from factories import assert_storyboards_equal, make_clip, make_storyboard

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import FORMAT_VERSIONS, FolderInfo, shard_path, write_info
from sketch2colab.datasets.skeleton import JOINT_INDEX
from sketch2colab.storyboard import load_storyboard_folder
from sketch2colab.storyboard.examples import make_example_sketches, sketch_frames_of
from sketch2colab.storyboard.hand_drawn import (
    apply_sketches, choose_replacements, import_sketches, load_sketch_folder, read_sketch_frame,
)
from sketch2colab.storyboard.shards import write_storyboard_shard


def _sb_folder(root, boards):
    write_info(root, FolderInfo(kind="storyboard", format_version=FORMAT_VERSIONS["storyboard"],
                                stage="storyboard", code_version="0", config={"seed": 0}))
    write_storyboard_shard(shard_path(root, "train", 0), boards, ["train"] * len(boards))
    return root


@pytest.fixture()
def sketched(tmp_path):
    boards = [make_storyboard(make_clip(num_frames=20, clip_id="a"), num_keyframes=3),
              make_storyboard(make_clip(num_frames=20, clip_id="b", seed=3), num_keyframes=2, seed=4)]
    sb_dir = _sb_folder(tmp_path / "sb", boards)
    paths = make_example_sketches(sb_dir, tmp_path / "sketches", clips=1)
    return boards, sb_dir, tmp_path / "sketches", paths


def _edit(path, fn):
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def test_example_frames_round_trip(sketched):
    boards, _, _, paths = sketched
    assert len(paths) == 3 and all(p.with_suffix(".png").is_file() for p in paths)
    expected = sketch_frames_of(boards[0])
    for path, want in zip(paths, expected):
        got = read_sketch_frame(path)
        assert got.clip_id == "a" and got.location == pytest.approx(want.location)
        np.testing.assert_allclose(got.joints[want.drawn], want.joints[want.drawn], atol=1e-4)
        np.testing.assert_array_equal(got.drawn, want.drawn)
        assert [(s.human, s.joint) for s in got.strokes] == [(s.human, s.joint) for s in want.strokes]
        image = cv2.imread(str(got.image_path), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (512, 512) and image.min() < 100  # something is drawn


def test_example_strokes_cover_each_trajectory_once(sketched):
    boards, _, sketches, _ = sketched
    frames = load_sketch_folder(sketches)["a"]
    traj = boards[0].trajectories[0]
    drawn = [s for f in frames for s in f.strokes if (s.human, s.joint) == (traj.human, traj.joint)]
    points = np.concatenate([s.points for s in drawn])
    nearest = np.linalg.norm(traj.clean[:, None] - points[None], axis=-1).min(1)
    assert nearest.max() < 4 * 2.0  # every clean vertex is drawn, within 4 wobble sigmas
    assert len(points) <= len(traj.clean) + len(frames) - 1  # pieces share at most one end
    assert sum(s.arrow is not None for s in drawn) == 1


def test_ratio_one_replaces_every_keyframe_with_the_same_interface(sketched):
    boards, _, sketches, _ = sketched
    sb = boards[0]
    frames = load_sketch_folder(sketches)["a"]
    out = apply_sketches(sb, frames, 1.0, np.random.default_rng(0))
    assert out.hand_drawn.tolist() == [True, True, True]
    for name in ("keyposes_2d", "keypose_visibility", "keyposes_2d_clean", "keyframe_frames"):
        assert getattr(out, name).shape == getattr(sb, name).shape
        assert getattr(out, name).dtype == getattr(sb, name).dtype
    for k, frame in enumerate(frames):
        np.testing.assert_array_equal(out.keyposes_2d[k][frame.drawn], frame.joints[frame.drawn])
        np.testing.assert_array_equal(out.keypose_visibility[k], frame.drawn)
    np.testing.assert_array_equal(out.keyposes_2d_clean, sb.keyposes_2d_clean)
    t = out.trajectories[0]
    assert len(t.strokes) == sum(1 for f in frames for s in f.strokes if (s.human, s.joint) == (0, t.joint))
    assert t.strokes[0].dtype == np.float32 and t.arrow.shape == (2, 2)
    assert out.s_2d != sb.s_2d


def test_ratio_zero_keeps_the_storyboard(sketched):
    boards, _, sketches, _ = sketched
    out = apply_sketches(boards[0], load_sketch_folder(sketches)["a"], 0.0, np.random.default_rng(0))
    assert not out.hand_drawn.any()
    np.testing.assert_array_equal(out.keyposes_2d, boards[0].keyposes_2d)


def test_replacement_count_is_stochastic_rounding_of_the_ratio():
    # n = 3, ratio 0.78: 0.78 * 3 = 2.34 -> 2 with probability 0.66, 3 with 0.34.
    rng = np.random.default_rng(0)
    counts = np.array([len(choose_replacements(3, 0.78, rng)) for _ in range(4000)])
    assert set(counts.tolist()) == {2, 3}
    assert counts.mean() == pytest.approx(2.34, abs=0.03)
    picked = choose_replacements(5, 1.0, rng)
    assert picked.tolist() == [0, 1, 2, 3, 4]


def test_a_larger_canvas_is_scaled_to_the_storyboard(sketched, tmp_path):
    boards, _, _, paths = sketched
    doc = json.loads(paths[0].read_text())
    for human in doc["humans"]:
        human["joints"] = {n: None if v is None else [2 * v[0], 2 * v[1]] for n, v in human["joints"].items()}
    doc["strokes"], doc["canvas"], doc["image"] = [], [1024, 1024], "big.png"
    cv2.imwrite(str(tmp_path / "big.png"), np.full((1024, 1024), 255, np.uint8))
    (tmp_path / "big.json").write_text(json.dumps(doc))
    small = read_sketch_frame(paths[0])
    out = apply_sketches(boards[0], [read_sketch_frame(tmp_path / "big.json")], 1.0, np.random.default_rng(0))
    np.testing.assert_allclose(out.keyposes_2d[0][small.drawn], small.joints[small.drawn], atol=1e-3)


def test_null_joint_is_not_visible(sketched):
    boards, _, _, paths = sketched
    _edit(paths[1], lambda d: d["humans"][0]["joints"].update(left_wrist=None))
    frame = read_sketch_frame(paths[1])
    assert not frame.drawn[0, JOINT_INDEX["left_wrist"]]
    out = apply_sketches(boards[0], [frame], 1.0, np.random.default_rng(0))
    assert not out.keypose_visibility[1, 0, JOINT_INDEX["left_wrist"]]
    assert out.keyposes_2d[1, 0, JOINT_INDEX["left_wrist"]].tolist() == [0.0, 0.0]


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["humans"][0]["joints"].pop("left_knee"), "has no joint 'left_knee'"),
    (lambda d: d["humans"][1]["joints"].update(tail=[1, 2]), r"unknown joints \['tail'\]"),
    (lambda d: d.update(format="svg"), "not a hand-drawn frame"),
    (lambda d: d.update(canvas=[100, 100]), "is 512x512 px but 'canvas' says 100x100"),
    (lambda d: d.update(image="missing.png"), "image 'missing.png' is missing"),
    (lambda d: d["humans"][0]["joints"].update(head=[1.0]), r"humans\[0\].joints.head must be"),
    (lambda d: d["strokes"][0].update(joint="tail"), "unknown joint 'tail'"),
    (lambda d: d.pop("location"), "missing key 'location'"),
])
def test_bad_frames_are_one_line_errors_naming_the_file(sketched, edit, message):
    path = sketched[3][1]
    _edit(path, edit)
    with pytest.raises(InputFormatError, match=message) as err:
        read_sketch_frame(path)
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_location_far_from_every_keyframe_is_an_error(sketched):
    boards, _, _, paths = sketched
    _edit(paths[0], lambda d: d.update(location=7.3))
    with pytest.raises(InputFormatError, match="location 7.3 is not within 1 of any keyframe"):
        apply_sketches(boards[0], [read_sketch_frame(paths[0])], 1.0, np.random.default_rng(0))


def test_import_folder_round_trip(sketched, tmp_path):
    boards, sb_dir, sketches, _ = sketched
    counts = import_sketches(sb_dir, sketches, tmp_path / "sb2", ratio=1.0, seed=0)
    assert counts == {"clips": 1, "keyframes": 3}
    got = list(load_storyboard_folder(tmp_path / "sb2"))
    assert got[0].hand_drawn.all()
    assert_storyboards_equal(got[1], boards[1])   # a clip without sketches is untouched
    again = import_sketches(sb_dir, sketches, tmp_path / "sb3", ratio=1.0, seed=0)
    assert again == counts
    assert ((tmp_path / "sb2/data/train/shard-00000.parquet").read_bytes()
            == (tmp_path / "sb3/data/train/shard-00000.parquet").read_bytes())
    info = json.loads((tmp_path / "sb2/meta/info.json").read_text())
    assert info["stage"] == "import-sketches" and info["config"]["import_sketches"]["ratio"] == 1.0
    assert "sketches" in info["input_fingerprints"]


def test_unknown_clip_id_is_a_one_line_error(sketched, tmp_path):
    _, sb_dir, sketches, paths = sketched
    _edit(paths[0], lambda d: d.update(clip_id="nope"))
    with pytest.raises(InputFormatError, match="clip id 'nope' is not in the storyboard folder"):
        import_sketches(sb_dir, sketches, tmp_path / "sb2")


def test_out_must_differ_from_the_input(sketched):
    _, sb_dir, sketches, _ = sketched
    with pytest.raises(InputFormatError, match="--out must be a new folder"):
        import_sketches(sb_dir, sketches, sb_dir)


def _doc_example():
    """The JSON block of docs/hand_drawn_format.md's "Minimal example"."""
    from pathlib import Path
    text = (Path(__file__).parents[2] / "docs" / "hand_drawn_format.md").read_text()
    return json.loads(text.split("### Minimal example", 1)[1].split("```json", 1)[1].split("```", 1)[0])


def test_the_documented_example_is_a_valid_frame(tmp_path):
    doc = _doc_example()
    cv2.imwrite(str(tmp_path / doc["image"]), np.full((512, 512), 255, np.uint8))
    (tmp_path / "frame.json").write_text(json.dumps(doc))
    frame = read_sketch_frame(tmp_path / "frame.json")
    assert (frame.clip_id, frame.location, frame.canvas) == (  # the walkthrough's clip, see the doc
        "core4d:20231002/001:0", doc["location"], (512, 512))
    assert frame.joints.shape == (2, 22, 2) and frame.drawn.sum(1).tolist() == [22, 3]
    drawn_of_second = [JOINT_INDEX[n] for n in ("pelvis", "left_wrist", "right_wrist")]
    assert frame.drawn[1, drawn_of_second].all()
    np.testing.assert_array_equal(frame.joints[1, JOINT_INDEX["right_wrist"]], [372.0, 290.0])
    (stroke,) = frame.strokes
    assert (stroke.human, stroke.joint, stroke.points.shape) == (0, JOINT_INDEX["right_wrist"], (4, 2))
    np.testing.assert_array_equal(stroke.arrow, [[128.0, 302.0], [137.0, 294.0]])


def test_example_script_round_trip(tmp_path, capsys):
    """scripts/make_example_sketches.py -> import_sketches: the drawn frames come back as the
    keyframes of the clip, joint for joint."""
    import importlib.util
    from pathlib import Path
    script = Path(__file__).parents[2] / "scripts" / "make_example_sketches.py"
    spec = importlib.util.spec_from_file_location("make_example_sketches", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    boards = [make_storyboard(make_clip(num_frames=20, clip_id="a"), num_keyframes=3),
              make_storyboard(make_clip(num_frames=20, clip_id="b", seed=3), num_keyframes=2, seed=4)]
    sb_dir = _sb_folder(tmp_path / "sb", boards)
    assert module.main(["--storyboard", str(sb_dir), "--out", str(tmp_path / "sk"), "--clips", "2"]) == 0
    assert "wrote 5 hand-drawn frames" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "sk").iterdir()) == sorted(
        f"{c}_k{k}.{ext}" for c, n in (("a", 3), ("b", 2)) for k in range(n) for ext in ("json", "png"))
    counts = import_sketches(sb_dir, tmp_path / "sk", tmp_path / "sb2", ratio=1.0)
    assert counts == {"clips": 2, "keyframes": 5}
    sketches = load_sketch_folder(tmp_path / "sk")
    for sb, before in zip(load_storyboard_folder(tmp_path / "sb2"), boards):
        assert sb.hand_drawn.all()
        for k, frame in enumerate(sketches[sb.clip_id]):
            np.testing.assert_allclose(sb.keyposes_2d[k][frame.drawn], frame.joints[frame.drawn], atol=1e-4)
        np.testing.assert_array_equal(sb.keyposes_2d_clean, before.keyposes_2d_clean)
        np.testing.assert_array_equal(sb.silhouettes, before.silhouettes)
    assert module.main(["--storyboard", str(tmp_path / "missing"), "--out", str(tmp_path / "x")]) == 2
    assert "error:" in capsys.readouterr().err
