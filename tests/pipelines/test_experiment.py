"""`s2c experiment` end to end on tiny widths and a few steps: every stage, every column, the
baseline rows, resume, the ablation and baseline switches, mean ± std over seeds, and bad options."""

from __future__ import annotations

import contextlib
import io
import json
import re

import numpy as np
import pytest

from sketch2colab.datasets.generated_shards import load_generation_records
from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.datasets.shard_folder import list_shards
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.evaluation.report import COLUMNS, EXTRA_COLUMNS
from sketch2colab.pipelines.experiment_report import S5_ROWS, S7_ROWS, summarize
from sketch2colab.pipelines.energy_trace import UNGUIDED
from sketch2colab.pipelines.experiment_stage import (BASELINES, RETRAIN_ABLATIONS, SAMPLING_ABLATIONS,
                                                     ExperimentOptions, build_plan, generated_rows)
from sketch2colab.pipelines.training import harness

# Tiny widths and 2 steps per stage: the chain, not the quality (benchmarks/paper_table.py).
TINY = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
        "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2", "vqvae.model.kmeans_init=false",
        "align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8",
        "teacher.model.widths=[16, 24]", "teacher.model.heads=2", "teacher.model.time_dim=32",
        "teacher.model.route_dim=32", "teacher.train.batch_size=8", "teacher.train.warmup_steps=2",
        "student.model.widths=[16, 24]", "student.model.heads=2", "student.model.time_dim=32",
        "student.model.route_dim=32", "student.train.batch_size=8", "student.train.warmup_steps=2",
        "ctmc.model.hidden=16", "ctmc.model.solver_steps=6", "ctmc.model.stride=2", "ctmc.train.batch_size=8",
        "ctmc.train.warmup_steps=2", "ctmc.stats_batches=2", "surrogate.model.rank=4", "surrogate.model.groups=4",
        "surrogate.train.batch_size=4", "surrogate.train.warmup_steps=2", "surrogate.num_probes=2",
        "evaluator.model.width=32", "evaluator.model.layers=1", "evaluator.model.heads=2",
        "evaluator.model.embed_dim=16", "evaluator.train.warmup_steps=2",
        "sketch2anim_int.model.control_dim=16", "sketch2anim_int.train.batch_size=8",
        "sketch2anim_int.train.warmup_steps=2", "retrieval_adapt.model.encoder.width=32",
        "retrieval_adapt.model.encoder.layers=1", "retrieval_adapt.model.encoder.heads=2",
        "retrieval_adapt.model.tuner.widths=[16, 24]", "retrieval_adapt.model.tuner.time_dim=16",
        "retrieval_adapt.train.batch_size=8", "retrieval_adapt.train.warmup_steps=2"]
STEPS = [f"{s}.train.{k}=2" for s in ("vqvae", "align", "teacher", "ctmc", "surrogate", "student", "evaluator",
                                      "sketch2anim_int", "retrieval_adapt")
         for k in ("steps", "eval_every", "checkpoint_every", "log_every")]


def experiment_argv(out, raw, *extra: str) -> list[str]:
    argv = ["experiment", "--config", "tiny", "--out", str(out), "--raw", str(raw), "--seeds", "1",
            "--teacher-sampler", "ddim", "--teacher-steps", "2", "--student-steps", "2", *extra]
    for item in TINY + STEPS:
        argv += ["--set", item]
    return argv


@pytest.fixture(scope="module")
def experiment(training_chain, tmp_path_factory):
    """One tiny experiment with the sampling-time ablations: (folder, argv, status, printed)."""
    out = tmp_path_factory.mktemp("experiment")
    raw = training_chain["motion"].parent / "raw" / "core4d"  # the session chain's built-in CORE4D data
    argv = experiment_argv(out, raw, "--ablations", "sampling")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        status = main(argv)
    return out, argv, status, printed.getvalue()


def _table(report: str, title: str) -> list[list[str]]:
    block = report.split(f"## {title}")[1].split("\n## ")[0]
    return [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines() if line.startswith("| ")]


def test_experiment_writes_every_table_and_column(experiment):
    out, _, status, printed = experiment
    assert status == 0, printed
    report = (out / "report.md").read_text()
    table2 = _table(report, "Table 2")
    header, rows = table2[0], table2[1:]
    assert header[1:] == [h + (f" ({u})" if u else "") for _, h, u in COLUMNS]
    names = [r[0] for r in rows]
    assert names == ["ground truth", "VQ-VAE reconstruction", "RetrievAdapt", "Sketch2Anim-INT",
                     "COLLAGE teacher (DDIM-2)", "Sketch2Colab student (Heun-2, guided)"]
    for row in rows:  # every column filled: a number, never "–"
        assert all(re.fullmatch(r"-?\d+(\.\d+)?", cell) for cell in row[1:]), row
    variants = [r[0] for r in _table(report, "Table S5")[1:]]
    assert variants == ["(full) (Heun-2, guided)", "w/o energy", "w/o COLLAGE grounding"]  # π-gate: Table S7
    s6 = _table(report, "Table S6")
    assert s6[0][1:4] == ["Sampler steps", "Inf. time (s / clip, this machine)",
                          "Train time (s wall / s CPU, this machine)"]
    assert [r[0] for r in s6[1:]] == names[1:]
    # RetrievAdapt: the tiny config's tuner.steps; Sketch2Anim-INT samples as the teacher (DDIM-2 here)
    assert [r[1] for r in s6[1:]] == ["encode + decode", "5 (DDIM)", "2 (DDIM)", "2 (DDIM)", "2 (HEUN)"]
    for row in s6[2:4]:  # the baselines: seconds per clip and training seconds measured in this run
        seconds = float(row[2])
        wall, cpu = (float(x) for x in re.fullmatch(r"(\S+) / (\S+)(?: \(.*\))?", row[3]).groups())
        assert seconds > 0 and wall > 0 and cpu > 0, row
    assert s6[3][3].endswith("(controls only; frozen backbone: the teacher)")
    assert [r[0] for r in _table(report, "Table S7")[1:]] == ["3 (A/C/H)", "3 (A/C/H) w/o π-gate"]
    further = _table(report, "Further figures")[0]
    assert {"Diversity →", "MModality ↑", "FMD ↓", "Contact F1 ↑"} <= set(further)
    assert "Rows not run: " in report and "; w/o CTMC (retrains the student" in report  # listed, not missing
    for name in BASELINES:  # Tables S1 / S2 need a second dataset
        assert f"{name} (CORE4D-only) (Table S1, training_set = core4d: with one dataset it equals the {name} row " \
               f"(all = that dataset); this experiment ingests one dataset (core4d))" in report
        assert f"{name} (InterHuman-only) (Table S2, training_set = interhuman: needs interhuman data next to " \
               f"the core4d folder; this" in report
    assert "RetrievAdapt and Sketch2Anim-INT: trained on this experiment's one dataset (core4d" in report
    assert (out / "plots" / "error_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "plots" / "energy_trace.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "![energy vs solver step](plots/energy_trace.png) — the guided student against itself unguided" in report
    traces = json.loads((out / "eval" / "seed-0" / "student" / "energy_trace.json").read_text())
    assert set(traces) == {"guided", "unguided"} and traces["unguided"]["overrides"][-2:] == list(UNGUIDED)
    for trace in traces.values():  # --student-steps 2: the states at t = 1 and t = 1/2, per traced clip
        assert trace["steps"] == 2 and trace["t"] == [1.0, 0.5] and 1 <= len(trace["clip_ids"]) <= 4
        for key in ("raw", "latent"):
            values = np.asarray(trace[key])
            assert values.shape == (2, len(trace["clip_ids"])) and np.isfinite(values).all() and (values >= 0).all()
    # the first state z^(Q) is the same seeded noise with or without guidance
    np.testing.assert_allclose(traces["guided"]["raw"][0], traces["unguided"]["raw"][0], rtol=1e-5)
    assert len(EXTRA_COLUMNS) and (out / "metrics.csv").read_text().startswith("method,")


def test_experiment_prints_one_progress_line_per_stage(experiment):
    out, _, _, printed = experiment
    lines = [line for line in printed.splitlines() if re.match(r"\[\d+/\d+\] ", line)]
    plan = build_plan(ExperimentOptions(config="tiny", out=out, seeds=1, ablations="sampling", raw="x"))
    assert len(lines) == len(plan)
    assert all(" -> " in line and re.search(r"elapsed \d+ s\)$", line) for line in lines)
    timings = json.loads((out / "timings.json").read_text())
    assert timings["train teacher (seed 0)"]["wall_s"] > 0


def test_baseline_rows_sample_the_test_split_with_their_own_runs(experiment):
    out = experiment[0]
    seed = out / "runs" / "seed-0"
    refs = {c.clip_id for c in load_motion_folder(out / "motion", "test")}
    for stage, made in (("sketch2anim-int", ("ddim", 2)), ("retrieval-adapt", ("ddim", 5))):
        info = json.loads((harness.latest_checkpoint(seed / stage) / "config.json").read_text())
        assert info["stage"] == stage and info["train"]["steps"] == 2 and info["train"]["seed"] == 0
        teacher = json.loads((harness.latest_checkpoint(seed / "teacher") / "config.json").read_text())
        assert all(info[k] == teacher[k] for k in ("vqvae_fingerprint", "align_fingerprint"))  # the shared runs
        folder = out / "generated" / "seed-0" / stage
        records = list(load_generation_records(folder))
        assert {(r.sampler, r.steps) for r in records} == {made}
        assert sorted(r.reference_clip_id for r in records) == sorted(refs)
        assert all(np.isfinite(c.positions).all() for c in load_motion_folder(folder, "test"))
        metrics = json.loads((out / "eval" / "seed-0" / stage / "metrics.json").read_text())["aggregate"]
        name = next(n for n, s in BASELINES.items() if s == stage)
        assert np.isfinite(metrics[name]["key_2d"]) and np.isfinite(metrics[name]["traj_2d"])
    backbone = json.loads((harness.latest_checkpoint(seed / "sketch2anim-int") / "config.json").read_text())
    assert backbone["backbone_checkpoint"] == str(harness.latest_checkpoint(seed / "teacher").resolve())


def test_the_reconstruction_row_is_a_generated_folder_of_the_test_clips(experiment, training_chain):
    out = experiment[0]
    folder = out / "generated" / "vqvae-reconstruction"
    refs = {c.clip_id: c for c in load_motion_folder(out / "motion", "test")}
    clips = list(load_motion_folder(folder, "test"))
    assert sorted(c.clip_id.split("#")[0] for c in clips) == sorted(refs)
    for clip in clips:
        ref = refs[clip.clip_id.split("#")[0]]
        assert clip.positions.shape == ref.positions.shape and np.isfinite(clip.positions).all()
    assert {r.sampler for r in load_generation_records(folder)} == {"vqvae"}


def test_sampling_ablations_are_recorded_in_the_generated_folders(experiment):
    out = experiment[0]
    for name, sets in SAMPLING_ABLATIONS.items():
        if sets is None:
            continue
        matches = [p for p in (out / "generated" / "seed-0").iterdir() if p.name.startswith("student-")]
        info = [json.loads((p / "meta" / "info.json").read_text())["config"]["sample"]["overrides"] for p in matches]
        assert list(sets) in info, name
    for sets in (*(s for s in SAMPLING_ABLATIONS.values() if s), *RETRAIN_ABLATIONS.values()):
        assert all("=" in item for item in sets)
    assert all(item.startswith("guidance.") for s in SAMPLING_ABLATIONS.values() if s for item in s)
    known = {*SAMPLING_ABLATIONS, *RETRAIN_ABLATIONS}
    assert set(S5_ROWS) <= known and {n for n in S7_ROWS.values() if n} <= known  # the tables name real rows


def test_experiment_rerun_resumes_without_redoing_work(experiment, capsys):
    out, argv, _, _ = experiment
    folders = [out / "generated" / "seed-0" / row for row in ("student", *BASELINES.values())]
    shards = {p: p.read_bytes() for f in folders for p in list_shards(f)}
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.count("(done before;") >= 7  # the evaluations (and the built-in data) are kept
    assert {p: p.read_bytes() for f in folders for p in list_shards(f)} == shards
    for log in ("train-teacher-seed-0", "train-sketch2anim-int-seed-0", "train-retrieval-adapt-seed-0"):
        assert "already at step 2 of 2; nothing to train" in (out / "logs" / f"{log}.log").read_text(), log


def test_seeds_summarize_as_mean_and_sample_std():
    rows = [{"key_2d": 1.0, "fid": float("nan")}, {"key_2d": 3.0, "fid": 2.0}]
    summary = summarize(rows)
    assert summary["key_2d"] == pytest.approx((2.0, np.sqrt(2.0)))  # std with ddof = 1
    assert summary["fid"] == 2.0  # one finite seed: a plain value
    assert summarize([{"key_2d": 0.5}]) == {"key_2d": 0.5}


def test_experiment_bad_options_exit_2(tmp_path, capsys):
    for extra, message in ((["--stages", "bogus"], "bogus"), (["--seeds", "0"], ">= 1"),
                           (["--baselines", "some"], "--baselines")):
        capsys.readouterr()
        assert main(["experiment", "--out", str(tmp_path / "e"), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert message in err and "\n" not in err


def test_all_ablations_retrain_the_student_and_the_ctmc_where_they_say(tmp_path):
    plan = build_plan(ExperimentOptions(config="tiny", out=tmp_path, seeds=2, ablations="all"))
    names = [s.name for s in plan]
    assert names[:3] == ["synth", "ingest", "storyboard"]
    for seed in (0, 1):
        for stage in ("teacher", "ctmc", "surrogate", "student"):
            assert f"train {stage} (seed {seed})" in names
    students = [s for s in plan if s.stage == "student" and s.name.startswith("train student-")]
    assert len(students) == 2 * len(RETRAIN_ABLATIONS)
    no_ctmc = next(s for s in students if s.name == "train student-no-ctmc (seed 0)")
    sets = [no_ctmc.argv[i + 1] for i, a in enumerate(no_ctmc.argv) if a == "--set"]
    assert sets[-2:] == ["student.model.num_phases=1", f"student.train.out_dir={no_ctmc.out}"]
    assert sets.index("student.ctmc_checkpoint=") > max(i for i, x in enumerate(sets)
                                                         if x.startswith("student.ctmc_checkpoint=/"))
    s2 = next(s for s in students if s.name == "train student-s-2 (seed 0)")
    ctmc_dir = tmp_path / "runs" / "seed-0" / "ctmc-s-2"
    assert f"student.ctmc_checkpoint={ctmc_dir}" in s2.argv
    # the student's phase fields match the S of the CTMC it is given (tiny config: S = 3)
    assert [a for a in s2.argv if a.startswith("student.model.num_phases=")] == ["student.model.num_phases=2"]
    full = next(s for s in plan if s.name == "train student (seed 0)")
    assert "student.model.num_phases=3" in full.argv
    ctmc = next(s for s in plan if s.out == ctmc_dir)
    assert "ctmc.model.num_states=2" in ctmc.argv and ctmc.argv[1] == "ctmc"
    rows = [s for s in plan if s.stage == "evaluate" and s.name.startswith("evaluate ")]
    assert len(rows) == 1 + 2 * (2 + len(BASELINES) + len(SAMPLING_ABLATIONS) + len(RETRAIN_ABLATIONS))
    traces = [s.name for s in plan if s.stage == "evaluate" and s.name.startswith("energy trace")]
    assert traces == ["energy trace student (seed 0)", "energy trace student (seed 1)"]  # the full row per seed


def test_baselines_train_per_seed_on_that_seeds_teacher_and_sample_like_the_paper(tmp_path):
    opts = ExperimentOptions(config="tiny", out=tmp_path, seeds=2)
    plan = {s.name: s for s in build_plan(opts)}
    runs = tmp_path / "runs"
    for seed in (0, 1):
        s2a, ra = plan[f"train sketch2anim-int (seed {seed})"], plan[f"train retrieval-adapt (seed {seed})"]
        assert s2a.argv[:2] == ["train", "sketch2anim-int"] and ra.argv[:2] == ["train", "retrieval-adapt"]
        assert f"sketch2anim_int.backbone_checkpoint={runs / f'seed-{seed}' / 'teacher'}" in s2a.argv
        for step, table in ((s2a, "sketch2anim_int"), (ra, "retrieval_adapt")):
            assert {f"{table}.vqvae_checkpoint={runs / 'vqvae'}", f"{table}.align_checkpoint={runs / 'align'}",
                    f"{table}.train.seed={seed}", f"{table}.train.out_dir={step.out}"} <= set(step.argv)
        names = list(plan)  # after the seed's teacher, before its rows are sampled
        assert names.index(f"train teacher (seed {seed})") < names.index(s2a.name) < names.index(
            f"sample sketch2anim-int (seed {seed})")
    rows = {(r.name, r.seed): r for r in generated_rows(opts)}
    assert (rows["Sketch2Anim-INT", 1].sampler, rows["Sketch2Anim-INT", 1].steps) == ("ddpm", 1000)
    assert (rows["RetrievAdapt", 1].sampler, rows["RetrievAdapt", 1].steps) == ("ddim", 5)
    assert "--steps" not in plan["sample sketch2anim-int (seed 1)"].argv  # DDPM: every step of its schedule
    none = ExperimentOptions(config="tiny", out=tmp_path, seeds=2, baselines="none")
    assert not [s for s in build_plan(none) if s.stage in BASELINES.values() or "RetrievAdapt" in s.what]
    assert {r.name for r in generated_rows(none)}.isdisjoint(BASELINES)


@pytest.mark.slow
def test_experiment_with_every_ablation_fills_tables_s5_and_s7(training_chain, tmp_path):
    raw = training_chain["motion"].parent / "raw" / "core4d"
    assert main(experiment_argv(tmp_path, raw, "--ablations", "all")) == 0
    report = (tmp_path / "report.md").read_text()
    variants = [r[0] for r in _table(report, "Table S5")[1:]]
    assert variants == ["(full) (Heun-2, guided)", *S5_ROWS]
    assert [r[0] for r in _table(report, "Table S7")[1:]] == ["No CTMC", "3 (A/C/H)", "3 (A/C/H) w/o π-gate",
                                                              "2", "4", "5"]
    not_run = report.split("Rows not run: ")[1].split("\n")[0]
    ran = [*RETRAIN_ABLATIONS, *(name for name, sets in SAMPLING_ABLATIONS.items() if sets)]
    assert not [name for name in ran if f"{name} (" in not_run], not_run  # only Tables S1 / S2 are left


def test_plots_draw_the_reliability_diagram_when_occupancies_are_recorded(training_chain, tmp_path):
    from sketch2colab.datasets.generated_shards import GenerationRecord, generated_clip_id, write_generated_shard
    from sketch2colab.datasets.shard_folder import FORMAT_VERSIONS, FolderInfo, shard_path, write_info
    from sketch2colab.pipelines.experiment_plots import write_plots
    from sketch2colab.pipelines.experiment_stage import Row

    clips = list(load_motion_folder(training_chain["motion"], "val"))
    folder = tmp_path / "gen"
    write_info(folder, FolderInfo(kind="generated", format_version=FORMAT_VERSIONS["generated"], stage="sample",
                                  code_version="0"))
    occupancy = np.tile(np.array([0.2, 0.5, 0.3], np.float32), (clips[0].num_frames // 4, 1))
    copies = [c.replace(clip_id=generated_clip_id(c.clip_id, 0)) for c in clips]
    records = [GenerationRecord(g.clip_id, c.clip_id, 0, 1, "heun", 2, 1.6, 0.1, occupancy) for g, c in zip(copies, clips)]
    write_generated_shard(shard_path(folder, "val", 0), copies, records)
    row = Row("copy", "student", folder, tmp_path / "eval", 0, tmp_path, "heun", 2)
    lines = write_plots([row], training_chain["motion"], "val", tmp_path / "report")
    assert any(line.startswith("![reliability diagram](plots/reliability.png)") for line in lines)
    assert (tmp_path / "report" / "plots" / "reliability.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "report" / "plots" / "error_curves.png").is_file()
