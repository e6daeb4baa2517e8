"""`s2c storyboard`, `s2c storyboard import-sketches` and `s2c render` end to end on tiny data."""

import cv2
import pytest
from factories import make_sb_motion_folder

from sketch2colab.pipelines.cli import main
from sketch2colab.storyboard import load_storyboard_folder
from sketch2colab.storyboard.examples import make_example_sketches


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    motion = make_sb_motion_folder(root / "motion", clips_per_shard=((("train", 0), 2),), num_frames=30)
    assert main(["storyboard", "--motion", str(motion), "--out", str(root / "sb"), "--workers", "2"]) == 0
    return root


def test_storyboard_then_render(chain, capsys):
    out = chain / "strip.png"
    assert main(["render", "--storyboard", str(chain / "sb"), "--clip", "train-0-1", "--out", str(out)]) == 0
    image = cv2.imread(str(out))
    board = next(b for b in load_storyboard_folder(chain / "sb") if b.clip_id == "train-0-1")
    assert image.shape[1] == 256 * board.num_keyframes
    assert "wrote" in capsys.readouterr().out


def test_only_reports_identical(chain, capsys):
    assert main(["storyboard", "--motion", str(chain / "motion"), "--out", str(chain / "sb"),
                 "--only", "train-0-0"]) == 0
    assert "identical to the stored row" in capsys.readouterr().out


def test_import_sketches_end_to_end(chain, capsys):
    make_example_sketches(chain / "sb", chain / "sketches", clips=1)
    assert main(["storyboard", "import-sketches", "--storyboard", str(chain / "sb"), "--sketches",
                 str(chain / "sketches"), "--out", str(chain / "sb2"), "--ratio", "1.0"]) == 0
    boards = list(load_storyboard_folder(chain / "sb2"))
    assert boards[0].hand_drawn.all() and not boards[1].hand_drawn.any()
    assert "replaced by hand-drawn frames" in capsys.readouterr().out


def test_config_overrides_reach_info(chain):
    out = chain / "sb_set"
    assert main(["storyboard", "--motion", str(chain / "motion"), "--out", str(out),
                 "--set", "perturb.break_probability=0.0", "--seed", "3"]) == 0
    import json
    info = json.loads((out / "meta/info.json").read_text())
    assert info["config"]["storyboard"]["perturb"]["break_probability"] == 0.0
    assert info["config"]["seed"] == 3


@pytest.mark.parametrize("argv, message", [
    (["storyboard", "--out", "x"], "needs --motion MOTION_DIR and --out SB_DIR"),
    (["storyboard", "--motion", "{root}/nowhere", "--out", "{root}/o"], "nowhere: no such folder"),
    (["storyboard", "--motion", "{root}/motion", "--out", "{root}/o", "--set", "perturb.nope=1"],
     "unknown"),
    (["storyboard", "--motion", "{root}/motion", "--out", "{root}/sb", "--only", "zzz"],
     "no storyboard for clip 'zzz'"),
    (["render", "--storyboard", "{root}/sb", "--clip", "zzz", "--out", "{root}/a.png"], "clip 'zzz'"),
    (["render", "--storyboard", "{root}/sb", "--clip", "train-0-0", "--out", "{root}/a.jpg"], ".png"),
    (["storyboard", "import-sketches", "--storyboard", "{root}/sb", "--sketches", "{root}/none",
      "--out", "{root}/o2"], "no such sketch folder"),
])
def test_user_errors_exit_2_with_one_line(chain, capsys, argv, message):
    argv = [a.format(root=chain) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and message in err and "\n" not in err


def test_help_shows_both_forms(capsys):
    with pytest.raises(SystemExit) as done:
        main(["storyboard", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    assert "--motion MOTION_DIR" in text and "import-sketches --storyboard SB_DIR" in text
