"""`s2c demo` end to end on tiny settings: every stage runs and leaves its outputs."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import re
import shlex

import numpy as np
import pytest

from sketch2colab.datasets import load_motion_folder
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.cmd_demo import final_val_metrics
from sketch2colab.storyboard import load_storyboard_folder


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo run once: (its folder, its argv, its exit status, what it printed)."""
    out = tmp_path_factory.mktemp("demo")
    argv = ["demo", "--out", str(out), "--clips", "12", "--vqvae-steps", "4", "--align-steps", "3",
            "--teacher-steps", "2", "--ctmc-steps", "2", "--surrogate-steps", "2", "--student-steps", "2",
            "--evaluator-steps", "2", "--sample-steps", "2"]
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(argv)
    return out, argv, status, printed.getvalue()


def test_demo_runs_every_stage(demo, capsys):
    out, _, status, _ = demo
    assert status == 0
    motion = list(load_motion_folder(out / "motion" / "core4d"))
    people = list(load_motion_folder(out / "motion" / "interhuman"))
    boards = list(load_storyboard_folder(out / "storyboard" / "core4d"))
    assert motion and people and len(boards) == len(motion)
    assert {b.clip_id for b in boards} == {c.clip_id for c in motion}
    assert all(c.object_poses.shape[0] == 1 for c in motion)
    assert all(c.object_poses.shape[0] == 0 for c in people)
    png = (out / "strip.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    for stage in ("vqvae", "align"):
        latest = json.loads((out / "runs" / stage / "latest.json").read_text())
        assert latest["step"] == {"vqvae": 4, "align": 3}[stage]
        figures = final_val_metrics(out / "runs" / stage)
        assert figures and all(np.isfinite(v) for v in figures.values())
    assert "mpjpe_mm" in final_val_metrics(out / "runs" / "vqvae")
    for stage in ("teacher", "ctmc", "surrogate", "student", "evaluator"):
        assert json.loads((out / "runs" / stage / "latest.json").read_text())["step"] == 2, stage
    # the student names the CTMC run and keeps the configs' num_phases = 1: it takes the run's S (S44)
    student = json.loads((out / "runs" / "student" / "checkpoints" / "step-000002" / "config.json").read_text())
    ctmc = json.loads((out / "runs" / "ctmc" / "checkpoints" / "step-000002" / "config.json").read_text())
    assert student["model"]["num_phases"] == ctmc["model"]["num_states"] == 3
    tests = {c.clip_id for c in load_motion_folder(out / "motion" / "core4d", "test")}
    generated = list(load_motion_folder(out / "generated", "test"))
    assert {c.clip_id.split("#")[0] for c in generated} == tests and all(np.isfinite(c.positions).all()
                                                                        for c in generated)
    metrics = json.loads((out / "report" / "metrics.json").read_text())["aggregate"]
    assert set(metrics) == {"Sketch2Colab student (Heun-2)", "ground truth"}
    assert np.isfinite(metrics["Sketch2Colab student (Heun-2)"]["fid"])  # the evaluator's columns are filled
    from PIL import Image
    assert Image.open(out / "clip.gif").n_frames == generated[0].num_frames
    assert (out / "clip_strip.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_ends_with_the_report_table(demo):
    _, _, _, printed = demo
    tail = printed.split("demo finished in")[1]
    assert "| Sketch2Colab student (Heun-2) |" in tail and "| ground truth |" in tail and "Key-2D ↓ (÷ s_2D)" in tail


def test_demo_rerun_resumes_without_redoing_work(demo, capsys):
    out, argv, _, _ = demo
    before = {p: p.read_bytes() for p in (out / "motion").rglob("*.parquet")}
    rows = (out / "runs" / "vqvae" / "metrics.csv").read_text()
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "already complete" in printed  # ingest reused its shards
    assert "already at step 4 of 4; nothing to train" in printed and "already at step 3 of 3" in printed
    assert {p: p.read_bytes() for p in (out / "motion").rglob("*.parquet")} == before
    assert (out / "runs" / "vqvae" / "metrics.csv").read_text() == rows  # no extra steps trained


def test_demo_bad_options_exit_2(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--vqvae-steps", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err


def test_demo_prints_commands_a_user_can_paste(demo, capsys):
    out, _, _, printed = demo
    commands = [shlex.split(line[2:]) for line in printed.splitlines() if line.startswith("$ s2c ")]
    assert [c[1] for c in commands] == ["synth", "ingest", "ingest", "storyboard", "render", *["train"] * 7,
                                        "sample", "evaluate", "render", "render"]
    for argv in commands:
        if "--config" in argv:
            assert argv[argv.index("--config") + 1] == "tiny"  # the bundled name, not a site-packages path
        if argv[1] == "train":
            assert argv[-1] == "--resume"
    capsys.readouterr()
    for argv in commands[4:]:  # render, the trainings, sample, evaluate, render, pasted after the demo has run
        assert main(argv[1:]) == 0, argv
    pasted = capsys.readouterr().out
    assert "already at step 4 of 4" in pasted and "already at step 3 of 3" in pasted
    assert "0 shards written" in pasted  # sampling resumed: nothing left to do
    assert re.search(r"demo finished in \d+ s wall clock, \d+ s CPU", printed)
