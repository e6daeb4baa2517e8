"""`s2c evaluate` on hand-made generated folders: a perfect copy, a shifted copy, bad inputs."""

from __future__ import annotations

import json

import numpy as np
import torch
import pytest

from factories import make_generated_folder
from sketch2colab.datasets.generated_shards import GenerationRecord, load_generation_records, write_generated_shard
from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.datasets.shard_folder import shard_path
from sketch2colab.datasets.skeleton import JOINT_INDEX, TRAJECTORY_JOINTS
from sketch2colab.models.metrics import cross_subset
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.evaluation.evaluate_stage import contact_frames, contact_probability_frames
from sketch2colab.pipelines.evaluation.report import format_value
from sketch2colab.pipelines.training.ctmc_data import object_boxes

NECK = JOINT_INDEX["neck"]


def _evaluate(chain, generated, out, *extra):
    return main(["evaluate", "--generated", str(generated), "--reference", str(chain["motion"]), "--storyboard",
                 str(chain["storyboard"]), "--out", str(out), "--split", "val", *extra])


def test_a_perfect_copy_scores_zero_control_error_and_fmd(training_chain, tmp_path):
    clips = list(load_motion_folder(training_chain["motion"], "val"))
    assert _evaluate(training_chain, make_generated_folder(tmp_path / "copy", clips), tmp_path / "report") == 0
    result = json.loads((tmp_path / "report" / "metrics.json").read_text())["aggregate"]["generated"]
    for key in ("key_3d", "traj_2d", "traj_3d", "obj_pos_3d", "anchor_err"):
        assert result[key] == pytest.approx(0.0, abs=1e-6), key
    assert result["fmd"] == pytest.approx(0.0, abs=1e-4)  # round-off of a rank-deficient covariance
    truth = json.loads((tmp_path / "report" / "metrics.json").read_text())["aggregate"]["ground truth"]
    assert result["key_2d"] == pytest.approx(truth["key_2d"])  # the drawn keyposes' own perturbation
    assert result["contact_f1"] == pytest.approx(1.0)  # the copy makes exactly the reference's contacts
    report = (tmp_path / "report" / "report.md").read_text()
    assert "| ground truth |" in report and "Key-2D ↓ (÷ s_2D)" in report
    assert (tmp_path / "report" / "metrics.csv").read_text().startswith("method,")


def test_a_shifted_copy_reports_the_known_offset(training_chain, tmp_path):
    clips = list(load_motion_folder(training_chain["motion"], "val"))
    gen = make_generated_folder(tmp_path / "shifted", clips, shift=(0.3, 0.0, 0.4))  # 0.5 m sideways
    assert _evaluate(training_chain, gen, tmp_path / "report") == 0
    result = json.loads((tmp_path / "report" / "metrics.json").read_text())["aggregate"]["generated"]
    assert result["traj_3d"] == pytest.approx(0.5, rel=1e-4)
    assert result["obj_pos_3d"] == pytest.approx(0.5, rel=1e-4) and result["anchor_err"] == pytest.approx(0.5, rel=1e-4)
    assert result["key_3d"] == pytest.approx(0.0, abs=1e-6)  # keypose errors are pelvis-aligned
    assert result["traj_2d"] > 0


def test_cross_protocol_measures_every_joint_at_the_constrained_frames(training_chain, tmp_path):
    """The neck (not a trajectory joint) moved 0.5 m: no Traj-3D error under Average, 0.5 m on
    1 of the 22 joints evaluated under Cross; each clip's subset recorded."""
    clips = list(load_motion_folder(training_chain["motion"], "val"))
    assert NECK not in TRAJECTORY_JOINTS
    results = {}
    for protocol in ("average", "cross"):
        gen = make_generated_folder(tmp_path / protocol, clips, shift=(0.5, 0.0, 0.0), joint=NECK, protocol=(protocol, 2))
        assert _evaluate(training_chain, gen, tmp_path / f"report-{protocol}") == 0
        results[protocol] = json.loads((tmp_path / f"report-{protocol}" / "metrics.json").read_text())
    assert results["average"]["aggregate"]["generated"]["traj_3d"] == pytest.approx(0.0, abs=1e-6)
    assert results["cross"]["aggregate"]["generated"]["traj_3d"] == pytest.approx(0.5 / 22, rel=1e-4)
    assert results["cross"]["aggregate"]["ground truth"]["traj_3d"] == pytest.approx(0.0, abs=1e-6)
    for row in results["cross"]["per_clip"]["generated"]:
        assert row["cross_joints"] == " ".join(map(str, cross_subset(row["reference_clip_id"], 2)))
    assert "cross_joints" not in results["average"]["per_clip"]["generated"][0]


def test_bad_inputs_give_one_line_errors(training_chain, tmp_path, capsys):
    clips = list(load_motion_folder(training_chain["motion"], "val"))
    orphan = clips[0].replace(clip_id="nowhere:0:0")
    cases = [(make_generated_folder(tmp_path / "orphan", [orphan]), "nowhere:0:0"),
             (make_generated_folder(tmp_path / "short", clips[:1], frames=clips[0].num_frames // 2), "frames"),
             (make_generated_folder(tmp_path / "cross", clips[:1], protocol=("cross", 0)), "--protocol cross")]
    for folder, message in cases:
        capsys.readouterr()
        assert _evaluate(training_chain, folder, tmp_path / "r", "--protocol", "average") == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err


def test_values_format_as_the_report_prints_them():
    assert format_value(float("nan")) == "–" and format_value(-1e-9) == "0.0000"
    assert format_value((0.12345, 0.01)) == "0.1235 ± 0.0100"


EVALUATOR_SMALL = ["evaluator.model.width=32", "evaluator.model.layers=1", "evaluator.model.heads=2",
                   "evaluator.model.embed_dim=16", "evaluator.train.warmup_steps=2", "evaluator.train.steps=4",
                   "evaluator.train.eval_every=4", "evaluator.train.checkpoint_every=4", "evaluator.train.log_every=4"]


def _train_evaluator(motion_dir, out_dir) -> int:
    argv = ["train", "evaluator", "--config", "tiny", "--set", f"data.motion_dir={motion_dir}",
            "--set", f"evaluator.train.out_dir={out_dir}"]
    for item in EVALUATOR_SMALL:
        argv += ["--set", item]
    return main(argv)


@pytest.fixture(scope="module")
def evaluator_run(training_chain, tmp_path_factory):
    run = tmp_path_factory.mktemp("evaluator") / "run"
    assert _train_evaluator(training_chain["motion"], run) == 0
    return run


def test_evaluator_fills_the_distribution_columns(training_chain, evaluator_run, tmp_path):
    clips = list(load_motion_folder(training_chain["motion"], "val"))
    gen = make_generated_folder(tmp_path / "copy", clips)
    argv = ["evaluate", "--generated", str(gen), "--reference", str(training_chain["motion"]), "--storyboard",
            str(training_chain["storyboard"]), "--out", str(tmp_path / "report"), "--split", "val",
            "--evaluator", str(evaluator_run)]
    assert main(argv) == 0
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())["aggregate"]
    result, truth = metrics["generated"], metrics["ground truth"]
    assert result["fid"] == pytest.approx(0.0, abs=1e-6)  # a copy has the reference's embeddings
    for key in ("r_precision_top1", "r_precision_top2", "mm_dist", "diversity"):
        assert np.isfinite(result[key]) and result[key] == pytest.approx(truth[key]), key
    assert result["r_precision_group"] == len(clips) < 32 and np.isnan(result["mmodality"])  # 1 sample per clip
    report = (tmp_path / "report" / "report.md").read_text()
    assert f"R-Precision / MM Dist groups of {len(clips)} (protocol 32)" in report


def test_an_evaluator_of_another_folder_is_refused(training_chain, interhuman_chain, evaluator_run, tmp_path,
                                                   capsys):
    clips = list(load_motion_folder(interhuman_chain["motion"], "test"))
    gen = make_generated_folder(tmp_path / "people", clips)
    base = ["evaluate", "--generated", str(gen), "--reference", str(interhuman_chain["motion"]), "--storyboard",
            str(interhuman_chain["storyboard"]), "--out", str(tmp_path / "r"), "--split", "val"]
    for run, message in ((evaluator_run, "was trained on"), (tmp_path / "nowhere", "not an evaluator")):
        capsys.readouterr()
        assert main(base + ["--evaluator", str(run)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, err


def test_recorded_phase_occupancies_give_ece_and_brier(training_chain, tmp_path):
    clips = list(load_motion_folder(training_chain["motion"], "val"))
    gen = make_generated_folder(tmp_path / "occ", clips)
    table = [c for c in load_motion_folder(gen, "val")]
    records = [r for r in load_generation_records(gen, "val")]
    t_lat = clips[0].num_frames // 4
    occupancy = np.tile(np.array([0.2, 0.5, 0.3], np.float32), (t_lat, 1))  # π(contact) + π(hold) = 0.8
    records = [GenerationRecord(**{**r.__dict__, "phase_occupancy": occupancy}) for r in records]
    write_generated_shard(shard_path(gen, "val", 0), table, records)
    assert _evaluate(training_chain, gen, tmp_path / "report") == 0
    result = json.loads((tmp_path / "report" / "metrics.json").read_text())["per_clip"]["generated"]
    contact = [contact_frames(c, object_boxes(training_chain["motion"])) for c in clips]
    for row, truth in zip(result, contact):
        assert row["brier"] == pytest.approx(float(np.mean((0.8 - truth) ** 2)), abs=1e-6)  # constant forecast
        assert np.isfinite(row["ece"])


def test_a_float32_occupancy_summing_past_one_is_a_probability():
    """π(contact) + π(hold) of a float32 occupancy can round past 1 (the CTMC's simplex
    projection is exact only in float64); the per-frame probability stays in [0, 1]."""
    occupancy = np.array([[0.0, 0.6, 0.4]] * 4, np.float32)
    occupancy[:, 1] = np.nextafter(np.float32(0.6), np.float32(1.0))  # sum 1 + ~6e-8
    assert float(torch.tensor(occupancy[:, 1:], dtype=torch.float64).sum(-1).max()) > 1.0
    prob = contact_probability_frames(occupancy, 16)
    assert prob.shape == (16,) and float(prob.max()) == 1.0 and float(prob.min()) >= 0.0
