"""`s2c train surrogate` end to end on tiny data: vqvae -> align -> surrogate through the CLI, the
checkpoint (only B_ρ, the frozen runs named), FrozenSurrogate (frozen, refuses another VQ-VAE),
exact resume, and one-line errors."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from factories import train_cli as _train
from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.models.sampler import GuidanceConfig, GuidedHeunSampler, SamplerParts
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.stage_surrogate import EVAL_TS, FrozenSurrogate

SMALL_VQVAE = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
               "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2"]
SMALL_ALIGN = ["align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8"]
SMALL_SURROGATE = ["surrogate.model.rank=4", "surrogate.model.groups=4", "surrogate.train.batch_size=4",
                   "surrogate.train.warmup_steps=2", "surrogate.train.log_every=1", "surrogate.num_probes=2"]


@pytest.fixture(scope="module")
def runs(training_chain, tmp_path_factory):
    root = tmp_path_factory.mktemp("surrogate")
    data = [f"data.motion_dir={training_chain['motion']}", f"data.storyboard_dir={training_chain['storyboard']}"]
    vq, al = root / "vqvae", root / "align"
    assert _train("vqvae", data + SMALL_VQVAE + [f"vqvae.train.out_dir={vq}", "vqvae.train.steps=3"]) == 0
    assert _train("align", data + SMALL_ALIGN + [f"align.train.out_dir={al}", "align.train.steps=2",
                                                 f"align.vqvae_checkpoint={vq}"]) == 0
    sets = data + SMALL_SURROGATE + [f"surrogate.vqvae_checkpoint={vq}", f"surrogate.align_checkpoint={al}",
                                     "surrogate.train.eval_every=3", "surrogate.train.checkpoint_every=3"]
    return {"root": root, "vqvae": vq, "align": al, "sets": sets}


def _rows(run_dir: Path, split: str) -> list[tuple[int, str, float]]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [(int(r["step"]), r["name"], float(r["value"])) for r in csv.DictReader(f) if r["split"] == split]


def _weights(run_dir: Path, name: str) -> dict[str, torch.Tensor]:
    return load_file(str(harness.latest_checkpoint(run_dir) / name))


def test_trains_through_the_cli_and_the_checkpoint_holds_only_b_rho(runs, capsys):
    out = runs["root"] / "run"
    capsys.readouterr()
    assert _train("surrogate", runs["sets"] + [f"surrogate.train.out_dir={out}", "surrogate.train.steps=4"]) == 0
    printed = capsys.readouterr().out
    assert "val cosine(B_ρ u" in printed and str(out) in printed
    folder = harness.latest_checkpoint(out)
    info = json.loads((folder / "config.json").read_text())
    assert info["stage"] == "surrogate" and Path(info["vqvae_checkpoint"]) == runs["vqvae"].resolve()
    assert info["vqvae_fingerprint"] == FrozenDecoder.load(runs["vqvae"]).fingerprint
    assert info["num_probes"] == 2 and info["model"]["rank"] == 4
    keys = set(load_file(str(folder / "ema.safetensors")))
    assert keys == {"in_human", "in_object", "kernel", "out_raw", "gn_weight", "gn_bias"}  # nothing frozen copied
    val = {name: value for _, name, value in _rows(out, "val")}
    assert {f"cosine_t{t}" for t in EVAL_TS} | {"probe_cosine", "rel_err"} <= set(val)
    assert all(-1.0 <= val[f"cosine_t{t}"] <= 1.0 for t in EVAL_TS) and val["rel_err"] > 0
    train = [value for _, name, value in _rows(out, "train") if name == "fit"]
    assert len(train) == 4 and all(v > 0 for v in train)


def test_resume_equals_uninterrupted(runs):
    # constant LR: a cosine schedule ends at train.steps, so extending steps on resume changes it
    sets = runs["sets"] + ["surrogate.train.lr_schedule=constant"]
    full, part = runs["root"] / "full", runs["root"] / "part"
    assert _train("surrogate", sets + [f"surrogate.train.out_dir={full}", "surrogate.train.steps=6"]) == 0
    assert _train("surrogate", sets + [f"surrogate.train.out_dir={part}", "surrogate.train.steps=3"]) == 0
    assert _train("surrogate", sets + [f"surrogate.train.out_dir={part}", "surrogate.train.steps=6"], "--resume") == 0
    assert _rows(part, "train") == _rows(full, "train")  # the same losses, bit for bit
    assert _rows(part, "val") == _rows(full, "val")
    for name in ("model.safetensors", "ema.safetensors"):
        a, b = _weights(part, name), _weights(full, name)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_frozen_surrogate_is_frozen_fills_the_sampler_slot_and_checks_the_vqvae(runs):
    out = runs["root"] / "frozen"
    assert _train("surrogate", runs["sets"] + [f"surrogate.train.out_dir={out}", "surrogate.train.steps=2"]) == 0
    decoder = FrozenDecoder.load(runs["vqvae"])
    surrogate = FrozenSurrogate.load(out, decoder)
    assert surrogate.train() is surrogate and not surrogate.model.training
    assert not any(p.requires_grad for p in surrogate.model.parameters())
    c = decoder.config
    b, t_lat, v = 2, c.num_latent(32), c.max_humans + c.max_objects
    mask = torch.tensor([[True, True, True], [True, True, False]])
    velocity = lambda z, t, pi, d: torch.zeros_like(z)  # noqa: E731
    energy = lambda motion, t, pi: motion["positions"].square().flatten(1).sum(1)  # noqa: E731
    parts = SamplerParts(velocity=velocity, decode=decoder.decode, entity_mask=mask, raw_energy=energy,
                         jacobian_transpose=lambda z, m, g: surrogate(z, m, g, mask))
    u = GuidedHeunSampler(parts, GuidanceConfig(eta_raw=1.0, eta_lat=0.0)).guidance(
        torch.randn(b, t_lat, v, c.latent_dim), torch.ones(b), None)
    assert u.shape == (b, t_lat, v, c.latent_dim) and u.abs().sum() > 0 and u[1, :, 2].abs().max() == 0
    assert FrozenSurrogate.load(out).info["vqvae_fingerprint"] == decoder.fingerprint  # loads its own VQ-VAE

    moved = runs["root"] / "other-vqvae"
    shutil.copytree(harness.latest_checkpoint(out), moved)
    info = json.loads((moved / "config.json").read_text())
    info["vqvae_fingerprint"] = "0" * 16
    (moved / "config.json").write_text(json.dumps(info))
    with pytest.raises(InputFormatError, match="fingerprint 0000000000000000"):
        FrozenSurrogate.load(moved, decoder)
    with pytest.raises(InputFormatError, match="expected 'surrogate'"):
        FrozenSurrogate.load(runs["vqvae"])


def test_user_errors_give_one_line_and_exit_2(runs, capsys):
    cases = [(["surrogate.model.groups=3"], "divide"), (["surrogate.num_probes=0"], "num_probes"),
             (["surrogate.probe_weights=[1.0, 1.0]"], "probe_weights"),
             (["surrogate.vqvae_checkpoint="], "surrogate.vqvae_checkpoint is not set"),
             ([f"surrogate.vqvae_checkpoint={runs['root'] / 'nowhere'}"], "no such run folder")]
    for extra, message in cases:
        capsys.readouterr()
        sets = runs["sets"] + [f"surrogate.train.out_dir={runs['root'] / 'bad'}", "surrogate.train.steps=1"] + extra
        assert _train("surrogate", sets) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("error:") and message in err and "\n" not in err, (extra, err)
