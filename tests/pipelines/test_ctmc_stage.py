"""``s2c train ctmc`` end to end on tiny data (synth -> ingest -> storyboard -> vqvae -> align -> ctmc):
the run folder, val figures against the generator's phase labels, exact resume, the frozen CTMC
the sampler uses, and the one-line errors (S = 1 is "no CTMC")."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from factories import train_cli as _train
from sketch2colab.models.ctmc_api import FrozenCTMC, load_ctmc
from sketch2colab.models.phases import frames_from_latent
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.experiment import STAGES, load_experiment

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "tiny.toml")
SMALL_VQVAE = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
               "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2"]
SMALL_ALIGN = ["align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8"]
SMALL_CTMC = ["ctmc.model.hidden=16", "ctmc.model.solver_steps=6", "ctmc.model.stride=2", "ctmc.train.batch_size=8",
              "ctmc.train.warmup_steps=2", "ctmc.train.log_every=1", "ctmc.stats_batches=2",
              "ctmc.train.eval_every=3", "ctmc.train.checkpoint_every=3"]


def _rows(run_dir: Path, split: str) -> list[tuple[int, str, float]]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [(int(r["step"]), r["name"], float(r["value"])) for r in csv.DictReader(f) if r["split"] == split]


@pytest.fixture(scope="module")
def frozen_runs(training_chain, tmp_path_factory):
    root = tmp_path_factory.mktemp("ctmc")
    data = [f"data.motion_dir={training_chain['motion']}", f"data.storyboard_dir={training_chain['storyboard']}"]
    runs = {"vqvae": root / "vqvae", "align": root / "align"}
    assert _train("vqvae", data + SMALL_VQVAE + [f"vqvae.train.out_dir={runs['vqvae']}", "vqvae.train.steps=3"]) == 0
    assert _train("align", data + SMALL_ALIGN + [f"align.train.out_dir={runs['align']}", "align.train.steps=2",
                                                 f"align.vqvae_checkpoint={runs['vqvae']}"]) == 0
    raw = Path(training_chain["motion"]).parent / "raw" / "core4d"
    sets = data + SMALL_CTMC + [f"ctmc.vqvae_checkpoint={runs['vqvae']}", f"ctmc.align_checkpoint={runs['align']}",
                                f"ctmc.phase_labels_root={raw}"]
    return {**runs, "root": root, "sets": sets}


@pytest.fixture(scope="module")
def ctmc_run(frozen_runs):
    out = frozen_runs["root"] / "ctmc"
    status = _train("ctmc", frozen_runs["sets"] + [f"ctmc.train.out_dir={out}", "ctmc.train.steps=6"])
    return {"out": out, "status": status}


def test_ctmc_trains_and_its_checkpoint_holds_only_the_ctmc(frozen_runs, ctmc_run):
    assert ctmc_run["status"] == 0
    folder = harness.latest_checkpoint(ctmc_run["out"])
    info = json.loads((folder / "config.json").read_text())
    assert info["stage"] == "ctmc" and info["states"] == ["approach_withdraw", "contact_release", "hold_carry"]
    assert Path(info["vqvae_checkpoint"]) == frozen_runs["vqvae"].resolve()
    assert Path(info["align_checkpoint"]) == frozen_runs["align"].resolve()
    assert len(info["vqvae_fingerprint"]) == 16 and len(info["align_fingerprint"]) == 16
    assert len(info["feature_names"]) == 4 * 16 + 8 * 2
    weights = load_file(str(folder / "ema.safetensors"))
    assert {k for k in weights if not k.startswith("rates.")} == {"feature_mean", "feature_std"}
    assert not torch.equal(weights["feature_std"], torch.ones_like(weights["feature_std"]))  # statistics stored


def test_val_figures_include_calibration_truth_and_dwell(ctmc_run):
    names = {name for _, name, _ in _rows(ctmc_run["out"], "val")}
    assert {"loss", "final_acc", "level_acc", "window_level_acc", "contact_ece", "contact_brier", "truth_level_acc",
            "pseudo_truth_level_acc", "window_truth_level_acc", "truth_contact_ece", "truth_contact_brier", "dwell_approach_withdraw", "dwell_contact_release",
            "dwell_hold_carry"} <= names
    values = {name: v for step, name, v in _rows(ctmc_run["out"], "val") if step == 6}
    assert 0.0 <= values["final_acc"] <= 1.0 and 0.0 <= values["contact_ece"] <= 1.0
    assert values["pseudo_truth_level_acc"] > 0.6  # the pseudo-labels agree with the generator's phases
    train = {name for _, name, _ in _rows(ctmc_run["out"], "train")}
    assert {"kolmogorov", "supervision", "spectral_var", "dwell", "final_acc"} <= train


def test_describe_prints_the_figures(frozen_runs, ctmc_run, capsys):
    capsys.readouterr()
    assert _train("ctmc", frozen_runs["sets"] + [f"ctmc.train.out_dir={ctmc_run['out']}", "ctmc.train.steps=6"],
                  "--resume") == 0  # a finished run trains nothing and reports its last figures
    out = capsys.readouterr().out
    assert "final-π accuracy vs pseudo-labels" in out and "generator's phase labels" in out and "mean dwell" in out


def test_resume_equals_uninterrupted(frozen_runs, ctmc_run):
    part = frozen_runs["root"] / "ctmc-part"
    sets = frozen_runs["sets"] + [f"ctmc.train.out_dir={part}"]
    assert _train("ctmc", sets + ["ctmc.train.steps=3"]) == 0
    assert _train("ctmc", sets + ["ctmc.train.steps=6"], "--resume") == 0
    assert _rows(part, "train") == _rows(ctmc_run["out"], "train")            # bit for bit, every step
    assert _rows(part, "val") == _rows(ctmc_run["out"], "val")
    for name in ("model.safetensors", "ema.safetensors"):
        a = load_file(str(harness.latest_checkpoint(part) / name))
        b = load_file(str(harness.latest_checkpoint(ctmc_run["out"]) / name))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_frozen_ctmc_gives_the_sampler_its_step(frozen_runs, ctmc_run, training_chain):
    frozen = FrozenCTMC.load(ctmc_run["out"])
    frozen.train()
    assert not frozen.training and not any(p.requires_grad for p in frozen.parameters())
    config = load_experiment(CONFIG, frozen_runs["sets"] + [f"ctmc.train.out_dir={ctmc_run['out']}"])
    stage = STAGES["ctmc"](config.data, config.ctmc)
    frozen.check_decoder(stage.frozen.decoder.fingerprint)
    batch = next(iter(stage.build_loader("val")))
    mask, window = batch["entity_mask"], batch["contact_window"]
    z = torch.randn(*stage.frozen.decoder.encode(batch["features"], mask).shape) * mask[:, None, :, None]
    step = frozen.step_for(mask, window, stride=3)
    motion = stage.frozen.decoder.decode(z, mask)
    pi = torch.full((z.shape[0], z.shape[1], 3), 1 / 3)
    nxt = step(pi, z, motion, torch.ones(z.shape[0]), 1 / 30)
    assert nxt.shape == pi.shape and torch.allclose(nxt.sum(-1), torch.ones(z.shape[:2])) and (nxt >= 0).all()
    z0 = stage.frozen.decoder.encode(batch["features"], mask)
    t = torch.rand(z.shape[0])
    pi_t = frozen.occupancy_at(stage.frozen.decoder.decode, z0, z, t, mask, window)
    assert pi_t.shape == pi.shape and frames_from_latent(pi_t, 120).shape == (z.shape[0], 120, 3)
    trainable, _ = load_ctmc(ctmc_run["out"])
    assert all(p.requires_grad for p in trainable.parameters())


def test_user_errors_exit_2_with_one_line(frozen_runs, capsys):
    root = frozen_runs["root"]
    cases = [(["ctmc.model.num_states=1"], "no-CTMC setting"), (["ctmc.phase_labels_root=/no/such"], "no such folder"),
             (["ctmc.model.num_states=7"], "num_states"), (["ctmc.model.solver_steps=7"], "multiple of")]
    for extra, message in cases:
        capsys.readouterr()
        assert _train("ctmc", frozen_runs["sets"] + extra + [f"ctmc.train.out_dir={root / 'bad'}"]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, (extra, err)
