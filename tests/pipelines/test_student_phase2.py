"""The student's phase 2 end to end on tiny data: `s2c train ctmc` + `s2c train surrogate` ->
`s2c train student` across the phase boundary -> `s2c sample`; what the checkpoint holds, exact
resume across the boundary, the π stop-gradient schedule, and the one-line errors."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from factories import train_cli as _train
from sketch2colab.models.ctmc_api import FrozenCTMC
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.experiment import STAGES, load_experiment

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "tiny.toml")
SMALL = {
    "vqvae": ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
              "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2", "vqvae.train.steps=3"],
    "align": ["align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8",
              "align.train.steps=2"],
    "teacher": ["teacher.model.widths=[16, 24]", "teacher.model.heads=2", "teacher.model.time_dim=32",
                "teacher.model.route_dim=32", "teacher.train.batch_size=8", "teacher.train.warmup_steps=2",
                "teacher.train.steps=3"],
    "ctmc": ["ctmc.model.hidden=16", "ctmc.model.solver_steps=6", "ctmc.model.stride=2", "ctmc.train.batch_size=8",
             "ctmc.train.warmup_steps=2", "ctmc.stats_batches=2", "ctmc.train.steps=3"],
    "surrogate": ["surrogate.model.rank=4", "surrogate.model.groups=4", "surrogate.train.batch_size=4",
                  "surrogate.train.warmup_steps=2", "surrogate.num_probes=2", "surrogate.train.steps=3"],
}
STUDENT = ["student.model.widths=[16, 24]", "student.model.heads=2", "student.model.time_dim=32",
           "student.model.route_dim=32", "student.model.num_phases=3", "student.train.batch_size=8",
           "student.train.warmup_steps=2", "student.train.lr_schedule=constant",  # resume: same curve
           "student.train.log_every=1", "student.train.eval_every=2",
           "student.train.checkpoint_every=2", "student.objective.phase1_steps=2",
           "student.objective.ctmc_stop_grad_steps=1", "student.objective.potential.width=16"]
PHASE2_TERMS = {"lyap", "ctmc", "lat", "consist", "er", "potential", "er_key_2d", "er_tr_3d", "er_contact",
                "er_contact_distance", "er_penetration", "ctmc_kolmogorov", "w_cnt", "w_hold"}


def _rows(run_dir: Path, split: str) -> list[tuple[int, str, float]]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [(int(r["step"]), r["name"], float(r["value"])) for r in csv.DictReader(f) if r["split"] == split]


@pytest.fixture(scope="module")
def runs(training_chain, tmp_path_factory):
    root = tmp_path_factory.mktemp("student_phase2")
    data = [f"data.motion_dir={training_chain['motion']}", f"data.storyboard_dir={training_chain['storyboard']}"]
    frozen = {"vqvae": [], "align": [f"align.vqvae_checkpoint={root / 'vqvae'}"]}
    for stage in ("teacher", "ctmc", "surrogate"):
        frozen[stage] = [f"{stage}.vqvae_checkpoint={root / 'vqvae'}", f"{stage}.align_checkpoint={root / 'align'}"]
    for stage in ("vqvae", "align", "teacher", "ctmc", "surrogate"):
        assert _train(stage, data + SMALL[stage] + frozen[stage] + [f"{stage}.train.out_dir={root / stage}"]) == 0
    sets = data + STUDENT + [f"student.{k}_checkpoint={root / k}" for k in ("vqvae", "align", "teacher", "ctmc",
                                                                              "surrogate")]
    out = root / "student"
    status = _train("student", sets + [f"student.train.out_dir={out}", "student.train.steps=4"])
    return {"root": root, "sets": sets, "student": out, "status": status, **training_chain}


def test_train_student_crosses_into_phase_2_and_logs_every_term(runs):
    assert runs["status"] == 0
    rows = _rows(runs["student"], "train")
    names = {step: {n for s, n, _ in rows if s == step} for step in range(1, 5)}
    assert {"rf", "distill"} <= names[1] and not names[1] & PHASE2_TERMS  # phase 1: L_RF + λ L_distill
    assert PHASE2_TERMS <= names[3] and PHASE2_TERMS <= names[4]
    values = {(s, n): v for s, n, v in rows}
    assert all(torch.isfinite(torch.tensor(v)) for v in values.values())
    assert values[(4, "w_cnt")] > 0 and values[(4, "w_hold")] > 0


def test_checkpoint_keeps_the_student_apart_and_the_joint_ctmc_loadable(runs):
    folder = harness.latest_checkpoint(runs["student"])
    student = load_file(str(folder / "ema.safetensors"))
    assert student and all(k.startswith("net.") for k in student)  # what `s2c sample` loads, alone
    extra = load_file(str(folder / "training_only_ema.safetensors"))
    assert any(k.startswith("training_only.potential.") for k in extra)
    assert {"training_only.w_cnt", "training_only.w_hold"} <= set(extra)
    info = json.loads((folder / "config.json").read_text())
    assert info["ctmc_trained"] == "ctmc" and info["contact_gate"]["w_cnt"] > 0
    assert Path(info["ctmc_checkpoint"]) == (runs["root"] / "ctmc").resolve()
    joint = FrozenCTMC.load(folder / info["ctmc_trained"])
    for key, value in joint.ctmc.state_dict().items():
        assert torch.equal(value, extra[f"training_only.ctmc.{key}"]), key
    pretrained = FrozenCTMC.load(runs["root"] / "ctmc").ctmc.state_dict()
    assert any(not torch.equal(pretrained[k], v) for k, v in joint.ctmc.state_dict().items())  # η moved in phase 2
    out = runs["root"] / "gen"
    assert main(["sample", "--checkpoint", str(runs["student"]), "--storyboard", str(runs["storyboard"]),
                 "--out", str(out), "--split", "val", "--steps", "3"]) == 0


def test_resume_across_the_phase_boundary_equals_uninterrupted(runs):
    part = runs["root"] / "student-part"
    sets = runs["sets"] + [f"student.train.out_dir={part}"]
    assert _train("student", sets + ["student.train.steps=2"]) == 0  # phase 1 only
    assert _train("student", sets + ["student.train.steps=4"], "--resume") == 0  # phase 2 after the resume
    assert _rows(part, "train") == _rows(runs["student"], "train")
    for name in ("model.safetensors", "ema.safetensors", "training_only.safetensors",
                 "training_only_ema.safetensors", "ctmc/ema.safetensors"):
        a = load_file(str(harness.latest_checkpoint(part) / name))
        b = load_file(str(harness.latest_checkpoint(runs["student"]) / name))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), name


def _eta_gradient(stage, model, batch, step: int) -> float:
    """|∂L/∂η| summed, after one train_step at ``step`` (None grads count 0)."""
    model.zero_grad(set_to_none=True)
    stage.begin_step(step)
    loss, _ = stage.train_step(model, batch)
    loss.backward()
    return sum(float(p.grad.abs().sum()) for p in model.training_only.ctmc.parameters() if p.grad is not None)


def test_pi_gets_no_gradient_before_the_stop_gradient_step_and_does_after(runs):
    from generation_factories import randomize

    # λ_CTMC = 0: η's only gradient is the student's losses through π (S44 mixing, S45 gate)
    config = load_experiment(CONFIG, runs["sets"] + ["student.objective.lambda_ctmc=0",
                                                    f"student.train.out_dir={runs['root'] / 'unused'}"])
    stage = STAGES["student"](config.data, config.student)
    torch.manual_seed(0)
    model = stage.build_model()
    randomize(model.net)  # zero-initialised output heads would give v = 0 and hide the π path
    batch = next(iter(stage.build_loader("train")))
    assert _eta_gradient(stage, model, batch, 0) == 0.0  # phase 1: the pretrained CTMC, π without gradient
    assert model.training_only.potential.token[0].weight.grad is None  # V_ψ is not trained in phase 1
    assert _eta_gradient(stage, model, batch, 2) == 0.0  # phase-2 step 0 < ctmc_stop_grad_steps = 1
    assert _eta_gradient(stage, model, batch, 3) > 0.0  # from then on π carries the student's gradients
    joint = load_experiment(CONFIG, runs["sets"] + [f"student.train.out_dir={runs['root'] / 'unused'}"])
    stage = STAGES["student"](joint.data, joint.student)
    batch = next(iter(stage.build_loader("train")))  # (the loader registers its clips' storyboards)
    assert _eta_gradient(stage, model, batch, 2) > 0.0  # λ_CTMC > 0: L_CTMC trains η from phase 2 on


def test_the_phase_2_loss_is_s55_with_the_configured_weights(runs):
    sets = runs["sets"] + ["student.objective.lambda_lyap=0.7", "student.objective.lambda_lat=0.3",
                           "student.objective.lambda_consist=0.2", "student.objective.lambda_ctmc=0.4",
                           "student.objective.lambda_potential=0.6", f"student.train.out_dir={runs['root'] / 'unused'}"]
    config = load_experiment(CONFIG, sets)
    stage = STAGES["student"](config.data, config.student)
    torch.manual_seed(0)
    model = stage.build_model()
    batch = next(iter(stage.build_loader("train")))
    stage.begin_step(3)
    loss, p = stage.train_step(model, batch)
    o = config.student.objective
    expected = (p["rf"] + o.lambda_distill * p["distill"] + o.lambda_lyap * p["lyap"] + o.lambda_ctmc * p["ctmc"]
                + o.lambda_lat * p["lat"] + o.lambda_consist * p["consist"] + p["er"]
                + o.lambda_potential * p["potential"])  # Eq. (S55), plus V_ψ's energy matching
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-5)
    er = sum(getattr(o.energy_surrogates, k) * p[f"er_{k}"] for k in ("key_2d", "key_3d", "tr_2d", "tr_3d",
                                                                       "contact", "contact_distance", "penetration"))
    assert p["er"] == pytest.approx(er, rel=1e-5)


def test_phase_2_without_ctmc_or_surrogate_uses_the_exact_vjp_and_the_mean_of_the_sub_fields(runs):
    out = runs["root"] / "student-plain"
    sets = [s for s in runs["sets"] if not s.startswith(("student.ctmc_checkpoint", "student.surrogate_checkpoint"))]
    assert _train("student", sets + [f"student.train.out_dir={out}", "student.train.steps=3"]) == 0
    names = {n for s, n, _ in _rows(out, "train") if s == 3}
    assert {"lyap", "lat", "consist", "er", "potential"} <= names and not names & {"ctmc", "w_cnt"}
    folder = harness.latest_checkpoint(out)
    assert not (folder / "ctmc").exists() and "ctmc_trained" not in json.loads((folder / "config.json").read_text())


def test_user_errors_exit_2_with_one_line(runs, capsys):
    cases = [(["student.model.num_phases=2"], "num_phases"),
             ([f"student.ctmc_checkpoint={runs['root'] / 'teacher'}"], "expected 'ctmc'"),
             (["student.objective.consist_overlap=64"], "consist_overlap"),
             (["student.objective.lambda_lyap=-1"], "lambda_lyap")]
    for extra, message in cases:
        capsys.readouterr()
        out = runs["root"] / "bad"
        assert _train("student", runs["sets"] + extra + [f"student.train.out_dir={out}"]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, (extra, err)
