"""The Supp. S4.6 baselines end to end on tiny data: `s2c train sketch2anim-int` / `retrieval-adapt`
on whole 120-frame clips of the CORE4D-format and InterHuman-format folders (alone or their
union), then `s2c sample --checkpoint RUN` and the motion tools on what they wrote."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file

from factories import train_cli as _train
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.generated_shards import load_generation_records
from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.baseline_data import select_training_set
from sketch2colab.pipelines.training.data import DataConfig

SMALL = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
         "vqvae.train.batch_size=8", "vqvae.train.warmup_steps=2", "vqvae.train.steps=3",
         "align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.train.batch_size=8",
         "align.train.steps=2",
         "teacher.model.widths=[16, 24]", "teacher.model.heads=2", "teacher.model.time_dim=32",
         "teacher.model.route_dim=32", "teacher.train.batch_size=8", "teacher.train.warmup_steps=2",
         "teacher.train.steps=3"]


@pytest.fixture(scope="module")
def runs(training_chain, interhuman_chain, tmp_path_factory):
    """VQ-VAE, aligner and teacher trained on the union of both folders (a few steps each)."""
    root = tmp_path_factory.mktemp("baselines")
    motion = [str(training_chain["motion"]), str(interhuman_chain["motion"])]
    boards = [str(training_chain["storyboard"]), str(interhuman_chain["storyboard"])]
    data = [f"data.motion_dirs={json.dumps(motion)}", f"data.storyboard_dirs={json.dumps(boards)}"]
    paths = {name: root / name for name in ("vqvae", "align", "teacher")}
    frozen = [f"{stage}.{key}_checkpoint={paths[key]}" for stage in ("align", "teacher", "sketch2anim_int",
                                                                     "retrieval_adapt")
              for key in ("vqvae", "align") if not (stage == "align" and key == "align")]
    sets = data + SMALL + frozen + [f"{name}.train.out_dir={path}" for name, path in paths.items()]
    status = tuple(_train(name, sets) for name in paths)
    return {**paths, "root": root, "status": status, "sets": sets, "core4d": training_chain,
            "interhuman": interhuman_chain}


def _sample(run: Path, storyboard: Path, out: Path, *extra: str) -> int:
    return main(["sample", "--checkpoint", str(run), "--storyboard", str(storyboard), "--out", str(out),
                 "--split", "val", *extra])


S2A = ["sketch2anim_int.model.control_dim=16", "sketch2anim_int.train.batch_size=8",
       "sketch2anim_int.train.warmup_steps=2", "sketch2anim_int.train.steps=3"]


def test_sketch2anim_int_trains_only_its_controls_and_samples(runs):
    assert runs["status"] == (0, 0, 0)
    run = runs["root"] / "s2a"
    sets = runs["sets"] + S2A + [f"sketch2anim_int.backbone_checkpoint={runs['teacher']}",
                                 f"sketch2anim_int.train.out_dir={run}"]
    assert _train("sketch2anim-int", sets) == 0
    folder = harness.latest_checkpoint(run)
    info = json.loads((folder / "config.json").read_text())
    assert info["stage"] == "sketch2anim-int" and info["training_set"] == "all"
    assert Path(info["backbone_checkpoint"]) == harness.latest_checkpoint(runs["teacher"]).resolve()
    # the backbone is the teacher's, unchanged: frozen through training (and EMA)
    teacher = load_file(str(harness.latest_checkpoint(runs["teacher"]) / "ema.safetensors"))
    ours = load_file(str(folder / "ema.safetensors"))
    assert all(ours[k].equal(v) for k, v in teacher.items())
    # ... and the controls moved away from their (zero-initialised) start
    assert any(ours[k].abs().sum() > 0 for k in ours if k.startswith("controls.control_out"))
    metrics = [line for line in (run / "metrics.csv").read_text().splitlines() if ",train," in line]
    assert any(",traj," in line for line in metrics) and any(",key," in line for line in metrics)
    out = runs["root"] / "gen-s2a"
    assert _sample(run, runs["core4d"]["storyboard"], out, "--sampler", "ddim", "--steps", "3",
                   "--motion", str(runs["core4d"]["motion"])) == 0
    records = list(load_generation_records(out))
    assert {r.sampler for r in records} == {"ddim"} and all(r.steps == 3 for r in records)
    clips = list(load_motion_folder(out))
    refs = {c.clip_id: c for c in load_motion_folder(runs["core4d"]["motion"], "val")}
    assert len(clips) == len(refs) and all(np.isfinite(c.positions).all() for c in clips)
    assert all(c.positions.shape == refs[c.clip_id.split("#")[0]].positions.shape for c in clips)


def test_sketch2anim_int_training_set_switch(runs, capsys):
    base = runs["sets"] + S2A + [f"sketch2anim_int.backbone_checkpoint={runs['teacher']}",
                                 "sketch2anim_int.train.steps=1"]
    run = runs["root"] / "s2a-core4d"
    assert _train("sketch2anim-int", base + ["sketch2anim_int.training_set=core4d",
                                             f"sketch2anim_int.train.out_dir={run}"]) == 0
    data = json.loads((harness.latest_checkpoint(run) / "config.json").read_text())["data"]
    assert data["motion_dir"] == str(runs["core4d"]["motion"]) and data["motion_dirs"] == []
    capsys.readouterr()
    assert _train("sketch2anim-int", base + ["sketch2anim_int.training_set=core5d",
                                             f"sketch2anim_int.train.out_dir={run}-bad"]) == 2
    assert "training_set" in capsys.readouterr().err
    assert _train("sketch2anim-int", base + [f"sketch2anim_int.backbone_checkpoint={runs['vqvae']}",
                                             f"sketch2anim_int.train.out_dir={run}-bad2"]) == 2


def test_training_sets_pick_folders_by_their_ingest_source(training_chain, interhuman_chain):
    core, ih = (str(training_chain["motion"]), str(training_chain["storyboard"])), \
        (str(interhuman_chain["motion"]), str(interhuman_chain["storyboard"]))
    union = DataConfig(motion_dirs=[core[0], ih[0]], storyboard_dirs=[core[1], ih[1]])
    assert select_training_set(union, "all", "x") == union
    assert select_training_set(union, "interhuman", "x").folders == (ih,)
    assert select_training_set(union, "core4d", "x").motion_dir == core[0]
    with pytest.raises(ConfigError, match="x.training_set = 'interhuman'.*ingested from interhuman"):
        select_training_set(DataConfig(motion_dir=core[0], storyboard_dir=core[1]), "interhuman", "x")


@pytest.mark.slow
def test_sketch2anim_int_samples_with_ddpm_1000(runs):
    run = runs["root"] / "s2a-ddpm"
    sets = runs["sets"] + S2A + [f"sketch2anim_int.backbone_checkpoint={runs['teacher']}",
                                 f"sketch2anim_int.train.out_dir={run}", "sketch2anim_int.train.steps=1"]
    assert _train("sketch2anim-int", sets) == 0
    out = runs["root"] / "gen-s2a-ddpm"
    assert _sample(run, runs["core4d"]["storyboard"], out, "--motion", str(runs["core4d"]["motion"])) == 0
    assert {(r.sampler, r.steps) for r in load_generation_records(out)} == {("ddpm", 1000)}


RA = ["retrieval_adapt.model.encoder.width=32", "retrieval_adapt.model.encoder.layers=1",
      "retrieval_adapt.model.encoder.heads=2", "retrieval_adapt.model.tuner.widths=[16, 24]",
      "retrieval_adapt.model.tuner.time_dim=16", "retrieval_adapt.train.batch_size=8",
      "retrieval_adapt.train.warmup_steps=2", "retrieval_adapt.train.steps=3"]


def test_retrieval_adapt_trains_indexes_its_training_clips_and_samples(runs):
    run = runs["root"] / "ra"
    assert _train("retrieval-adapt", runs["sets"] + RA + [f"retrieval_adapt.train.out_dir={run}"]) == 0
    folder = harness.latest_checkpoint(run)
    info = json.loads((folder / "config.json").read_text())
    assert info["stage"] == "retrieval-adapt" and info["baseline"]["tuner"]["steps"] == 5
    ids = json.loads((folder / "index.json").read_text())["clip_ids"]
    train = [c.clip_id for source in ("core4d", "interhuman") for c in load_motion_folder(runs[source]["motion"], "train")]
    assert sorted(ids) == sorted(train)
    index = load_file(str(folder / "index.safetensors"))
    assert index["descriptors"].shape == (len(ids), 1280)
    assert np.allclose(index["descriptors"].norm(dim=1).numpy(), 1.0, atol=1e-5)
    out = runs["root"] / "gen-ra"
    assert _sample(run, runs["core4d"]["storyboard"], out, "--motion", str(runs["core4d"]["motion"])) == 0
    records = list(load_generation_records(out))
    assert {(r.sampler, r.steps) for r in records} == {("ddim", 5)}  # the run's tuner.steps
    refs = {c.clip_id: c for c in load_motion_folder(runs["core4d"]["motion"], "val")}
    clips = list(load_motion_folder(out))
    assert len(clips) == len(refs) and all(np.isfinite(c.positions).all() for c in clips)
    assert main(["sample", "--checkpoint", str(run), "--storyboard", str(runs["core4d"]["storyboard"]),
                 "--out", str(out) + "-bad", "--split", "val", "--sampler", "ddpm"]) == 2
