"""The notebooks run top to bottom on tiny data (DESIGN.md: notebooks are executed by the tests).

The kernel is ``python3`` as jupyter_client resolves it: a spec whose command is ``python``
runs with the interpreter of the test process (nothing is installed).
"""

from collections import Counter
from pathlib import Path

import nbformat
import pytest
from factories import make_generated_folder, make_sb_motion_folder
from nbclient import NotebookClient

from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.pipelines import storyboard_stage
from sketch2colab.storyboard import StoryboardConfig, load_storyboard_folder

NOTEBOOKS = Path(__file__).parents[2] / "notebooks"


def _execute(name: str, cwd: Path) -> nbformat.NotebookNode:
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(notebook, kernel_name="python3", timeout=120,
                   resources={"metadata": {"path": str(cwd)}}).execute()
    return notebook


def _text(cell) -> str:
    return "".join(o.get("text", "") for o in cell.outputs if o.output_type == "stream")


def _images(cell) -> int:
    return sum("image/png" in o.get("data", {}) for o in cell.outputs)


def _cell(notebook, starts_with: str):
    return next(c for c in notebook.cells if c.cell_type == "code" and starts_with in c.source)


@pytest.fixture(scope="module")
def storyboard_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("nb")
    motion = make_sb_motion_folder(root / "motion", num_frames=40)
    storyboard_stage.run(motion, root / "sb", StoryboardConfig(), seed=3)
    return root / "sb"


def test_inspect_storyboards_runs_on_a_folder(storyboard_folder, tmp_path, monkeypatch):
    monkeypatch.setenv("S2C_STORYBOARD_DIR", str(storyboard_folder))
    monkeypatch.setenv("S2C_NUM_CLIPS", "2")
    notebook = _execute("inspect_storyboards.ipynb", tmp_path)
    boards = list(load_storyboard_folder(storyboard_folder))
    assert f"loaded {len(boards)} storyboards from {storyboard_folder}" in _text(_cell(notebook, "folder ="))
    summary = _cell(notebook, "summary = pd.DataFrame")
    html = summary.outputs[0]["data"]["text/html"]
    assert all(sb.clip_id in html for sb in boards)
    strips = _cell(notebook, "shown = boards[:NUM_CLIPS]")
    assert _images(strips) == 2 and "drew 2 strips" in _text(strips)
    overlay = _cell(notebook, "def distance_to_polyline")
    assert _images(overlay) == 1
    median = float(_text(overlay).split("median offset ")[1].split(" px")[0])
    assert 0.3 < median < 6.0  # jitter std 1-3 px plus 2 px Perlin: a few pixels, never zero
    counts = _cell(notebook, "keyframe_counts = Counter")
    assert _images(counts) == 1
    expected_k = dict(sorted(Counter(sb.num_keyframes for sb in boards).items()))
    expected_events = dict(Counter(e.kind for sb in boards for e in sb.events).most_common())
    assert f"keyframes per clip: {expected_k}" in _text(counts)
    assert f"events by type: {expected_events}" in _text(counts)
    cleanup = _cell(notebook, "tiny_data.cleanup()")
    assert _text(cleanup) == "" and list(load_storyboard_folder(storyboard_folder))  # a given folder stays


@pytest.mark.slow
def test_inspect_storyboards_builds_its_own_tiny_folder_and_removes_it(tmp_path, monkeypatch):
    monkeypatch.delenv("S2C_STORYBOARD_DIR", raising=False)
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setenv("TMPDIR", str(temp))  # the kernel's tempfile folder
    notebook = _execute("inspect_storyboards.ipynb", tmp_path)
    loaded = _text(_cell(notebook, "folder ="))
    assert loaded.startswith("loaded ") and f"from {temp}/s2c-notebook-" in loaded
    assert _images(_cell(notebook, "shown = boards[:NUM_CLIPS]")) >= 1
    assert _text(_cell(notebook, "tiny_data.cleanup()")).startswith(f"removed {temp}/s2c-notebook-")
    assert not list(temp.glob("s2c-notebook-*"))


def test_play_generated_motion_shows_a_clip_its_records_and_its_error(storyboard_folder, tmp_path, monkeypatch):
    motion = storyboard_folder.parent / "motion"
    clips = list(load_motion_folder(motion, "val"))
    make_generated_folder(tmp_path / "gen", clips, shift=(0.25, 0.0, 0.0), sampler="heun", steps=30, seed=7,
                          seconds=0.25)
    clips = list(load_motion_folder(tmp_path / "gen", "val"))
    for name, value in (("GENERATED_DIR", tmp_path / "gen"), ("REFERENCE_DIR", motion),
                        ("STORYBOARD_DIR", storyboard_folder), ("SPLIT", "val"), ("DEMO_DIR", tmp_path / "none")):
        monkeypatch.setenv(f"S2C_{name}", str(value))
    notebook = _execute("play_generated_motion.ipynb", tmp_path)
    assert f"loaded {len(clips)} generated clips" in _text(_cell(notebook, "generated = {"))
    html = _cell(notebook, "made = pd.DataFrame").outputs[0]["data"]["text/html"]
    assert all(c.clip_id in html for c in clips) and "heun" in html
    play = _cell(notebook, "frames = render_frames")
    assert any("image/gif" in o.get("data", {}) for o in play.outputs)
    assert f"played {clips[0].clip_id}: {clips[0].num_frames} frames" in _text(play)
    assert _images(_cell(notebook, "picks = np.linspace")) == 1
    errors = _text(_cell(notebook, "err = np.linalg.norm"))
    assert "mean MPJPE 250.0 mm, mean pelvis error 250.0 mm" in errors  # every joint moved 0.25 m


def test_play_generated_motion_says_what_to_run_without_a_folder(tmp_path, monkeypatch):
    for name in ("GENERATED_DIR", "REFERENCE_DIR", "STORYBOARD_DIR"):
        monkeypatch.delenv(f"S2C_{name}", raising=False)
    monkeypatch.setenv("S2C_DEMO_DIR", str(tmp_path / "no-demo"))
    with pytest.raises(Exception, match="s2c demo --out s2c-demo"):
        _execute("play_generated_motion.ipynb", tmp_path)
