"""`s2c train` feedback: a finished run on --resume, cumulative elapsed_s, why a split is empty,
DataLoader workers on a small machine (the tiny data of ``training_chain``: 32-frame clips)."""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import shutil
from pathlib import Path

import pytest
import torch

from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage

SMALL = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
         "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2", "vqvae.train.lr_schedule=constant"]


def _argv(stage: str, sets: list[str], *extra: str, config: str = "tiny") -> list[str]:
    argv = ["train", stage, "--config", config, *extra]
    for item in sets:
        argv += ["--set", item]
    return argv


def _vqvae(chain, run: Path, steps: int) -> list[str]:
    return _argv("vqvae", [f"data.motion_dir={chain['motion']}", *SMALL, f"vqvae.train.out_dir={run}",
                           f"vqvae.train.steps={steps}", f"vqvae.train.eval_every={steps}",
                           f"vqvae.train.checkpoint_every={steps}"])


def _elapsed(run: Path) -> dict[int, float]:
    with (run / "metrics.csv").open(newline="") as f:
        return {int(r["step"]): float(r["value"]) for r in csv.DictReader(f) if r["name"] == "elapsed_s"}


@pytest.fixture(scope="module")
def one_step_run(training_chain, tmp_path_factory):
    """A finished 1-step VQ-VAE run, trained on a fake clock of 100 s per reading, and what it printed."""
    run = tmp_path_factory.mktemp("one_step") / "run"
    clock = itertools.count(0.0, 100.0)
    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as patch, contextlib.redirect_stdout(printed):
        patch.setattr(harness.time, "monotonic", lambda: next(clock))
        assert main(_vqvae(training_chain, run, 1)) == 0
    return run, printed.getvalue()


def test_resume_of_a_finished_run_says_so_and_trains_nothing(training_chain, one_step_run, tmp_path,
                                                             capsys, monkeypatch):
    run = tmp_path / "run"
    shutil.copytree(one_step_run[0], run)
    rows = (run / "metrics.csv").read_text()

    def no_loader(*args, **kwargs):
        raise AssertionError("a finished run builds no loader")

    monkeypatch.setattr(VQVAEStage, "build_loader", no_loader)
    assert main(_vqvae(training_chain, run, 1) + ["--resume"]) == 0
    out = capsys.readouterr().out
    assert f"{run}: already at step 1 of 1; nothing to train (raise vqvae.train.steps to train further)" in out
    assert (run / "metrics.csv").read_text() == rows
    figures = [line for line in out.splitlines() if line.startswith("{")]
    assert figures == [line for line in one_step_run[1].splitlines() if line.startswith("{")]  # same val figures


def test_elapsed_s_adds_up_over_resumed_invocations(training_chain, one_step_run, tmp_path, monkeypatch):
    run = tmp_path / "run"
    shutil.copytree(one_step_run[0], run)
    first = _elapsed(run)[1]
    assert first >= 100.0  # the first invocation's fake clock: 100 s per reading
    slow = itertools.count(0.0, 1e-3)  # the second: a millisecond per reading
    monkeypatch.setattr(harness.time, "monotonic", lambda: next(slow))
    assert main(_vqvae(training_chain, run, 2) + ["--resume"]) == 0
    times = _elapsed(run)
    saved = torch.load(run / "checkpoints" / "step-000001" / "state.pt", weights_only=True)["elapsed_s"]
    assert times[1] == first <= saved  # the checkpoint is written after the evaluation that logs
    assert saved < times[2] < saved + 1.0  # the second invocation continues the checkpoint's count


@pytest.mark.parametrize("stage, frames, message", [
    ("vqvae", ("clip_frames", "window_frames"),
     "its {clips} clips are 120 frames long, shorter than one window of data.window_frames = 160 frames; "
     "ingest again with --clip-frames 160 (or more), or set --set data.window_frames=120"),
    ("align", ("clip_frames",),
     "its storyboards are of 120-frame clips, and this stage trains on whole clips of exactly "
     "data.clip_frames = 160 frames; ingest again with --clip-frames 160 and re-run s2c storyboard, "
     "or set --set data.clip_frames=120"),
])
def test_an_empty_training_split_says_why_and_what_to_change(training_chain, tmp_path, capsys, stage, frames,
                                                            message):
    sets = [f"data.motion_dir={training_chain['motion']}", f"data.storyboard_dir={training_chain['storyboard']}",
            *(f"data.{key}=160" for key in frames), f"{stage}.train.out_dir={tmp_path / stage}",
            "align.vqvae_checkpoint="]
    assert main(_argv(stage, sets)) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: stage {stage}: the training split has no items: ") and err.count("\n") == 1
    from sketch2colab.datasets import load_motion_folder

    assert message.format(clips=len(list(load_motion_folder(training_chain["motion"], "train")))) in err


def test_paper_config_on_short_clips_explains_the_window(training_chain, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(harness, "usable_cpus", lambda: 2)
    sets = [f"data.motion_dir={training_chain['motion']}", f"vqvae.train.out_dir={tmp_path / 'paper'}",
            "data.clip_frames=240", "data.window_frames=240"]
    assert main(_argv("vqvae", sets, config="paper")) == 2
    captured = capsys.readouterr()
    assert ("train.num_workers = 4: starting 1 DataLoader worker, as this process may use 2 CPUs "
            "(one is the training process's)") in captured.out
    assert "shorter than one window of data.window_frames = 240 frames; ingest again with --clip-frames 240" in captured.err


def test_loader_workers_leave_one_cpu_to_training(monkeypatch):
    for usable, requested, expected in ((2, 4, 1), (1, 4, 0), (16, 4, 4), (8, 0, 0)):
        monkeypatch.setattr(harness, "usable_cpus", lambda: usable)
        assert harness.loader_workers(requested) == expected
    monkeypatch.setattr(harness, "usable_cpus", lambda: 2)
    loader = harness.make_loader(list(range(8)), harness.TrainConfig(num_workers=4, batch_size=2),
                                 lambda items: items, shuffle=False)
    assert loader.num_workers == 1
