"""The training harness end to end on tiny data made by the real stages (``training_chain``):
``s2c train vqvae`` / ``s2c train align`` through the CLI, exact resume, DDP on two gloo processes."""

from __future__ import annotations

import csv
import json
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from safetensors.torch import load_file

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion_shards import load_motion_folder
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.pipelines.cli import main
from sketch2colab.pipelines.training import harness
from sketch2colab.pipelines.training.experiment import load_experiment, run_stage

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "tiny.toml")
# The tiny config's shapes, shrunk further so each step takes milliseconds.
SMALL_VQVAE = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
               "vqvae.train.batch_size=8", "vqvae.train.log_every=1", "vqvae.train.warmup_steps=2"]
SMALL_ALIGN = ["align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2",
               "align.train.batch_size=8", "align.train.log_every=1"]


def _data(chain) -> list[str]:
    return [f"data.motion_dir={chain['motion']}", f"data.storyboard_dir={chain['storyboard']}",
            "data.window_stride=16"]


def _argv(stage: str, sets: list[str], *extra: str) -> list[str]:
    argv = ["train", stage, "--config", CONFIG, *extra]
    for item in sets:
        argv += ["--set", item]
    return argv


def _rows(run_dir: Path, split: str) -> list[tuple[int, str, float]]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [(int(r["step"]), r["name"], float(r["value"])) for r in csv.DictReader(f) if r["split"] == split]


def _weights(run_dir: Path, name: str = "model.safetensors") -> dict[str, torch.Tensor]:
    return load_file(str(harness.latest_checkpoint(run_dir) / name))


def _assert_same_weights(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


@pytest.fixture(scope="module")
def trained(training_chain, tmp_path_factory):
    """`s2c train vqvae` then `s2c train align` (reading z from that VQ-VAE) for a few steps."""
    root = tmp_path_factory.mktemp("train_cli")
    vq, al = root / "vqvae", root / "align"
    vq_sets = _data(training_chain) + SMALL_VQVAE + [f"vqvae.train.out_dir={vq}", "vqvae.train.steps=4",
                                                     "vqvae.train.eval_every=4", "vqvae.train.checkpoint_every=2"]
    al_sets = _data(training_chain) + SMALL_ALIGN + [f"align.train.out_dir={al}", "align.train.steps=3",
                                                     "align.train.eval_every=3", f"align.vqvae_checkpoint={vq}"]
    return {"vqvae": vq, "align": al, "vq_sets": vq_sets,
            "status": (main(_argv("vqvae", vq_sets)), main(_argv("align", al_sets)))}


def test_cli_trains_both_stages_and_writes_run_folders(trained):
    assert trained["status"] == (0, 0)
    for stage, steps in (("vqvae", 4), ("align", 3)):
        run = trained[stage]
        assert json.loads((run / "latest.json").read_text()) == {"step": steps,
                                                                 "checkpoint": f"checkpoints/step-{steps:06d}"}
        folder = run / "checkpoints" / f"step-{steps:06d}"
        extra = ("stats.json", "latent_stats.json") if stage == "vqvae" else ()
        for name in ("model.safetensors", "ema.safetensors", "state.pt", "config.json") + extra:
            assert (folder / name).is_file(), folder / name
        config = json.loads((folder / "config.json").read_text())
        assert config["stage"] == stage and config["train"]["steps"] == steps
        assert [s for s, n, _ in _rows(run, "train") if n == "loss"] == list(range(1, steps + 1))
        assert not list(run.glob("checkpoints/*.tmp"))
    assert (trained["vqvae"] / "checkpoints" / "step-000002").is_dir()  # checkpoint_every = 2


def test_cli_reports_val_figures_in_metrics_csv(trained):
    vq = {n: v for s, n, v in _rows(trained["vqvae"], "val") if s == 4}
    for name in ("mpjpe_mm", "object_position_error_mm", "accel_mm", "accel_gt_mm", "accel_ratio",
                 "codebook_usage_l0", "perplexity_l0", "codebook_usage_l1", "perplexity_l1"):
        assert np.isfinite(vq[name]), name
    assert 0 < vq["codebook_usage_l0"] <= 1 and 1 <= vq["perplexity_l0"] <= 32
    al = {n: v for s, n, v in _rows(trained["align"], "val") if s == 3}
    for name in ("lift_kf_mpjpe_mm", "lift_tr_mpjpe_mm", "kf_top1", "kf_top5", "tr_top1", "tr_top5",
                 "o_top1", "o_top5"):
        assert np.isfinite(al[name]), name
    assert al["kf_gallery"] >= 2 and 0 <= al["kf_top1"] <= al["kf_top5"] <= 1
    assert [n for _, n, _ in _rows(trained["vqvae"], "time")] == ["elapsed_s"]


def test_cli_prints_the_figures_at_the_end(training_chain, trained, tmp_path, capsys):
    sets = trained["vq_sets"] + [f"vqvae.train.out_dir={tmp_path / 'vq'}", "vqvae.train.steps=1"]
    assert main(_argv("vqvae", sets)) == 0
    out = capsys.readouterr().out
    assert "val MPJPE:" in out and "val object position error:" in out and "codebook level 1:" in out
    assert "val mean |Δ²p|: decoded" in out
    sets = _data(training_chain) + SMALL_ALIGN + [f"align.train.out_dir={tmp_path / 'al'}", "align.train.steps=1",
                                                 "align.vqvae_checkpoint="]
    assert main(_argv("align", sets)) == 0
    out = capsys.readouterr().out
    assert "val lift MPJPE: keyposes" in out and "val 2D->3D retrieval, keyposes: top-1" in out


def test_frozen_decoder_loads_and_decodes_to_motion(training_chain, trained):
    decoder = FrozenDecoder.load(trained["vqvae"])
    assert not any(p.requires_grad for p in decoder.parameters())
    clip = next(iter(load_motion_folder(training_chain["motion"], "val")))
    z, mask = decoder.encode_clip(torch.tensor(clip.positions), torch.tensor(clip.rotations_6d),
                                  torch.tensor(clip.object_poses), torch.tensor(clip.object_anchors), clip.fps)
    cfg = decoder.config
    assert clip.num_frames == 120 and z.shape == (1, 30, 3, cfg.latent_dim)  # T_lat = N / 2**num_down
    assert z.shape[1:] == decoder.latent_shape(clip.num_frames)
    z = z.clone().requires_grad_(True)
    motion = decoder.decode(z, mask)
    n = clip.num_frames
    assert motion["positions"].shape == (1, 2, n, 22, 3) and motion["rotations_6d"].shape == (1, 2, n, 22, 6)
    assert motion["object_poses"].shape == (1, 1, n, 7)
    assert motion["object_anchors"].shape == (1, 1, n) + clip.object_anchors.shape[2:]
    assert all(torch.isfinite(v).all() for v in motion.values())
    torch.testing.assert_close(motion["object_poses"][..., 3:].norm(dim=-1), torch.ones(1, 1, n))
    motion["positions"].sum().backward()  # guidance differentiates D(z̃) with respect to z̃
    assert z.grad is not None and z.grad.abs().sum() > 0
    # the rotation-free decode (S12's distances, the teacher's foot term): the same fields, the same gradient
    z_light = z.detach().clone().requires_grad_(True)
    light = decoder.decode_positions(z_light, mask)
    assert sorted(light) == sorted(k for k in motion if k != "rotations_6d")
    for key, value in light.items():
        assert torch.equal(value, motion[key]), key
    light["positions"].sum().backward()
    assert torch.equal(z_light.grad, z.grad)


def _val_batch(chain, decoder: FrozenDecoder, split: str = "train") -> dict:
    from sketch2colab.pipelines.training.data import DataConfig, MotionWindowDataset, collate_batch, read_split

    clips, _ = read_split(DataConfig(motion_dir=str(chain["motion"])), split, False)
    c = decoder.config
    ds = MotionWindowDataset(clips, decoder.stats, DataConfig(), c.max_humans, c.max_objects, window_frames=120)
    return collate_batch([ds[i] for i in range(len(ds))], c.max_humans, c.max_objects)


def test_frozen_decoder_quantize_snaps_a_latent_onto_the_code_lattice(training_chain, trained):
    """quantize(z̃) is Σ_l codebook_l[index_l] (Eq. S2) of the residual quantiser, standardised; absent
    slots stay 0 and the codebooks do not move."""
    decoder = FrozenDecoder.load(trained["vqvae"])
    batch = _val_batch(training_chain, decoder)
    mask = batch["entity_mask"].clone()
    mask[0, 2] = False
    z = decoder.encode(batch["features"], mask)
    moved = z + 0.3 * torch.randn(z.shape, generator=torch.Generator().manual_seed(0)) * mask[:, None, :, None]
    before = {k: v.clone() for k, v in decoder.state_dict().items()}
    snapped = decoder.quantize(moved, mask)
    assert snapped[0, :, 2].abs().max() == 0 and not torch.allclose(snapped, moved, atol=1e-3)
    indices = decoder.model.quantize(decoder.destandardize(moved, mask), mask)["indices"]  # (B, T, V, L)
    layers = decoder.model.quantizer.layers
    by_hand = sum(layer.codebook[indices[..., level]] for level, layer in enumerate(layers))
    by_hand = by_hand * mask[:, None, :, None]
    torch.testing.assert_close(decoder.destandardize(snapped, mask), by_hand, rtol=1e-5, atol=1e-5)
    assert all(torch.equal(before[k], v) for k, v in decoder.state_dict().items())


def test_frozen_decoder_gives_standardised_latents(training_chain, trained):
    decoder = FrozenDecoder.load(trained["vqvae"])
    batch = _val_batch(training_chain, decoder)
    mask = batch["entity_mask"].clone()
    mask[0, 2] = False  # drop one clip's object: its slot must be exactly 0
    z_std = decoder.encode(batch["features"], mask)
    assert z_std[0, :, 2].abs().max() == 0
    # the latent statistics are those of z over the training clips: there z̃ has mean 0, std 1
    tok = batch["entity_mask"][:, None, :, None].expand_as(z_std)
    z_all = decoder.encode(batch["features"], batch["entity_mask"])
    human = z_all[:, :, :2][tok[:, :, :2]].reshape(-1, decoder.config.latent_dim)
    np.testing.assert_allclose(human.mean(0).numpy(), 0.0, atol=1e-3)
    np.testing.assert_allclose(human.std(0, unbiased=False).numpy(), 1.0, atol=1e-3)
    raw = decoder.encode_raw(batch["features"], mask)
    torch.testing.assert_close(decoder.destandardize(z_std, mask), raw)
    a, b = decoder.decode(z_std, mask), decoder.decode_raw(raw, mask)
    torch.testing.assert_close(a["positions"], b["positions"])
    stats = json.loads((harness.latest_checkpoint(trained["vqvae"]) / "latent_stats.json").read_text())
    assert len(stats["human_mean"]) == decoder.config.latent_dim


def test_frozen_decoder_cannot_be_unfrozen(training_chain, trained):
    decoder = FrozenDecoder.load(trained["vqvae"])
    assert not isinstance(decoder, torch.nn.Module)  # a model holding it does not register it
    before = {k: v.clone() for k, v in decoder.state_dict().items()}
    decoder.train()
    assert not decoder.model.training
    decoder.model.train()  # even reaching inside, the quantiser's codebooks do not move
    batch = _val_batch(training_chain, decoder)
    for _ in range(3):
        decoder.model(batch["features"], batch["entity_mask"])
    _assert_same_weights(decoder.state_dict(), before)
    assert FrozenDecoder.load(trained["vqvae"]).fingerprint == decoder.fingerprint  # stable across loads
    holder = torch.nn.Module()
    holder.decoder = decoder
    assert list(holder.state_dict()) == [] and list(holder.parameters()) == []


def test_frozen_decoder_refuses_checkpoints_it_cannot_read(trained, tmp_path):
    import shutil

    folder = tmp_path / "old"
    shutil.copytree(harness.latest_checkpoint(trained["vqvae"]), folder)
    info = json.loads((folder / "config.json").read_text())
    del info["feature_version"]  # a checkpoint of the first feature layout (absolute positions)
    (folder / "config.json").write_text(json.dumps(info))
    with pytest.raises(InputFormatError, match="feature layout 1"):
        FrozenDecoder.load(folder)
    (folder / "latent_stats.json").unlink()
    with pytest.raises(InputFormatError, match="latent_stats.json"):
        FrozenDecoder.load(folder)


def test_align_leaves_the_vqvae_bit_identical_and_records_it_by_fingerprint(training_chain, trained, tmp_path):
    from sketch2colab.models.decoder_api import FrozenAligner
    from sketch2colab.pipelines.training.stage_align import AlignStage

    config = load_experiment(CONFIG, _data(training_chain) + SMALL_ALIGN + [
        f"align.train.out_dir={tmp_path / 'al'}", "align.train.steps=3", f"align.vqvae_checkpoint={trained['vqvae']}"])
    stage = AlignStage(config.data, config.align)
    before = {k: v.clone() for k, v in stage.decoder.state_dict().items()}
    on_disk = load_file(str(harness.latest_checkpoint(trained["vqvae"]) / "ema.safetensors"))
    harness.fit(stage)  # calls train() on the align model every step
    _assert_same_weights(stage.decoder.state_dict(), before)  # weights and EMA codebooks
    _assert_same_weights(stage.decoder.state_dict(), on_disk)
    folder = harness.latest_checkpoint(tmp_path / "al")
    for name in ("model.safetensors", "ema.safetensors"):
        keys = load_file(str(folder / name)).keys()
        assert keys and all(k.startswith("aligner.") for k in keys)  # no VQ-VAE copy
    info = json.loads((folder / "config.json").read_text())
    decoder = FrozenDecoder.load(trained["vqvae"])
    assert info["vqvae_fingerprint"] == decoder.fingerprint
    assert Path(info["vqvae_checkpoint"]) == harness.latest_checkpoint(trained["vqvae"]).resolve()
    aligner = FrozenAligner.load(tmp_path / "al", decoder=decoder)
    assert not aligner.aligner.training and not any(p.requires_grad for p in aligner.parameters())
    batch = _val_batch(training_chain, decoder)
    f = aligner.project_latent(decoder.encode(batch["features"], batch["entity_mask"]), batch["entity_mask"])
    assert f.shape == (len(batch["features"]), 32)
    other = FrozenDecoder.load(harness.latest_checkpoint(trained["vqvae"]).parent / "step-000002")
    with pytest.raises(InputFormatError, match="fingerprint"):
        aligner.check_decoder(other)


def test_cli_resume_equals_uninterrupted(training_chain, tmp_path):
    # constant LR: a cosine schedule ends at train.steps, so extending steps on resume changes it
    base = _data(training_chain) + SMALL_VQVAE + ["vqvae.train.eval_every=3", "vqvae.train.checkpoint_every=3",
                                                  "vqvae.train.lr_schedule=constant"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(_argv("vqvae", base + [f"vqvae.train.out_dir={full}", "vqvae.train.steps=7"])) == 0
    assert main(_argv("vqvae", base + [f"vqvae.train.out_dir={part}", "vqvae.train.steps=3"])) == 0
    assert main(_argv("vqvae", base + [f"vqvae.train.out_dir={part}", "vqvae.train.steps=7"], "--resume")) == 0
    assert _rows(part, "train") == _rows(full, "train")  # the same losses, bit for bit, at every step
    assert _rows(part, "val") == _rows(full, "val")
    _assert_same_weights(_weights(part), _weights(full))
    _assert_same_weights(_weights(part, "ema.safetensors"), _weights(full, "ema.safetensors"))


def test_interrupted_run_resumes_exactly(training_chain, tmp_path, monkeypatch):
    sets = _data(training_chain) + SMALL_VQVAE + ["vqvae.train.steps=7", "vqvae.train.checkpoint_every=3",
                                                  "vqvae.train.eval_every=100"]
    full, part = tmp_path / "full", tmp_path / "part"
    run_stage("vqvae", load_experiment(CONFIG, sets + [f"vqvae.train.out_dir={full}"]))
    from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage

    original, calls = VQVAEStage.train_step, []

    def dies_at_step_5(self, model, batch):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return original(self, model, batch)

    monkeypatch.setattr(VQVAEStage, "train_step", dies_at_step_5)
    part_cfg = load_experiment(CONFIG, sets + [f"vqvae.train.out_dir={part}"])
    with pytest.raises(KeyboardInterrupt):
        run_stage("vqvae", part_cfg)
    assert json.loads((part / "latest.json").read_text())["step"] == 3
    monkeypatch.setattr(VQVAEStage, "train_step", original)
    run_stage("vqvae", part_cfg, resume=True)
    assert _rows(part, "train") == _rows(full, "train")
    _assert_same_weights(_weights(part), _weights(full))
    _assert_same_weights(_weights(part, "ema.safetensors"), _weights(full, "ema.safetensors"))


def test_cli_user_errors_exit_2(training_chain, trained, tmp_path, capsys, monkeypatch):
    assert main(_argv("vqvae", [f"vqvae.train.out_dir={tmp_path}"])) == 2
    assert "data.motion_dir is not set" in capsys.readouterr().err
    monkeypatch.chdir(tmp_path)  # the default align.vqvae_checkpoint, runs/tiny/vqvae, is not here
    assert main(_argv("align", _data(training_chain) + [f"align.train.out_dir={tmp_path / 'al'}"])) == 2
    err = capsys.readouterr().err
    assert "align.vqvae_checkpoint = 'runs/tiny/vqvae'" in err and "relative to the working directory" in err
    assert len(err.strip().splitlines()) == 1
    assert main(_argv("vqvae", trained["vq_sets"])) == 2  # the run exists and --resume was not given
    err = capsys.readouterr().err
    assert "already holds a run; pass --resume" in err and len(err.strip().splitlines()) == 1
    assert main(_argv("vqvae", trained["vq_sets"] + ["vqvae.train.max_minutes=-1"])) == 2


# --- DDP: two CPU processes on the gloo backend ------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, sets: list[str], out: str) -> None:
    import os

    import torch.distributed as dist
    from safetensors.torch import save_file

    from sketch2colab.pipelines.training import harness as h
    from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank),
                      WORLD_SIZE=str(world))
    torch.set_num_threads(1)
    config = load_experiment(CONFIG, sets)
    stage = VQVAEStage(config.data, config.vqvae)
    built = []
    build, save = stage.build_model, h.save_training_state
    stage.build_model = lambda: built.append(build()) or built[-1]

    def recording_save(folder, *args, **kwargs):
        with open(Path(out) / f"saved-by-rank{rank}.txt", "a") as f:
            f.write(f"{folder.name}\n")
        return save(folder, *args, **kwargs)

    h.save_training_state = recording_save
    h.fit(stage)
    save_file({k: v.contiguous() for k, v in built[0].state_dict().items()}, str(Path(out) / f"rank{rank}.safetensors"))
    dist.destroy_process_group()


def test_ddp_two_gloo_processes(training_chain, tmp_path):
    run = tmp_path / "run"
    sets = _data(training_chain) + SMALL_VQVAE + [f"vqvae.train.out_dir={run}", "vqvae.train.steps=4",
                                                  "vqvae.train.checkpoint_every=2", "vqvae.train.eval_every=4",
                                                  "vqvae.train.batch_size=4"]
    # fork: the workers inherit the imported modules instead of re-importing them (seconds each)
    mp.start_processes(_ddp_worker, args=(2, _free_port(), sets, str(tmp_path)), nprocs=2, join=True,
                       start_method="fork")
    assert (tmp_path / "saved-by-rank0.txt").read_text().split() == ["step-000002", "step-000004"]
    assert not (tmp_path / "saved-by-rank1.txt").exists()  # checkpoints are written by rank 0 only
    assert json.loads((run / "latest.json").read_text())["step"] == 4
    losses = [(s, v) for s, n, v in _rows(run, "train") if n == "loss"]
    assert [s for s, _ in losses] == [1, 2, 3, 4]  # one row per step: only rank 0 logs
    assert all(np.isfinite(v) for _, v in losses)
    assert {n for s, n, _ in _rows(run, "val")} >= {"mpjpe_mm", "perplexity_l0"}
    rank0, rank1 = (load_file(str(tmp_path / f"rank{r}.safetensors")) for r in (0, 1))
    _assert_same_weights(rank0, rank1)  # gradients were all-reduced: the replicas stayed equal
    _assert_same_weights(rank0, _weights(run))
    init = load_experiment(CONFIG, sets)
    torch.manual_seed(init.vqvae.train.seed)
    from sketch2colab.models.vqvae import MotionVQVAE

    fresh = MotionVQVAE(init.vqvae.model).state_dict()
    assert any(not torch.equal(fresh[k], rank0[k]) for k in fresh if fresh[k].is_floating_point())


def test_configs_load_and_paper_carries_supp_s42_values():
    tiny = load_experiment(CONFIG)
    assert tiny.data.window_frames % 2 ** tiny.vqvae.model.num_down == 0
    paper = load_experiment(Path(CONFIG).with_name("paper.toml"))
    assert tiny.data.clip_frames == paper.data.clip_frames == 120  # N in every config (Table S6)
    assert tiny.data.clip_frames // 2 ** tiny.vqvae.model.num_down == 30  # T_lat
    a = paper.align
    assert (a.train.lr, a.train.batch_size, a.train.steps) == (1e-4, 64, 100_000)  # Supp. S4.2
    assert (a.model.embed_dim, a.model.temperature, a.model.lambda_nce) == (256, 0.07, 0.1)  # S2.5.5
    assert paper.vqvae.train.batch_size == 64
    assert a.train.ema_decay == paper.vqvae.train.ema_decay == 0.999


def test_lr_schedule_hand_case():
    cosine = harness.TrainConfig(steps=100, warmup_steps=10, lr_schedule="cosine", lr_final_ratio=0.1)
    # warm-up (s + 1) / 10, then 0.1 + 0.9 * (1 + cos(pi * (s + 1 - 10) / 90)) / 2
    assert harness.lr_factor(0, cosine) == pytest.approx(0.1)
    assert harness.lr_factor(9, cosine) == pytest.approx(1.0)
    assert harness.lr_factor(54, cosine) == pytest.approx(0.55)
    assert harness.lr_factor(99, cosine) == pytest.approx(0.1)
    constant = harness.TrainConfig(steps=100, warmup_steps=10)
    assert [harness.lr_factor(s, constant) for s in (4, 9, 99)] == pytest.approx([0.5, 1.0, 1.0])
    with pytest.raises(ConfigError, match="lr_schedule"):
        harness.TrainConfig(lr_schedule="step")


def test_max_minutes_stops_early_and_resume_finishes(training_chain, tmp_path):
    run = tmp_path / "run"
    sets = _data(training_chain) + SMALL_VQVAE + [f"vqvae.train.out_dir={run}", "vqvae.train.steps=5",
                                                  "vqvae.train.max_minutes=1e-9"]
    metrics = run_stage("vqvae", load_experiment(CONFIG, sets))
    assert json.loads((run / "latest.json").read_text())["step"] == 1  # out of time after one step
    assert "mpjpe_mm" in metrics  # evaluated where it stopped
    run_stage("vqvae", load_experiment(CONFIG, sets[:-1]), resume=True)
    assert json.loads((run / "latest.json").read_text())["step"] == 5
    assert [s for s, n, _ in _rows(run, "train") if n == "loss"] == [1, 2, 3, 4, 5]


def test_max_minutes_on_the_cpu_clock_stops_early(training_chain, tmp_path):
    run = tmp_path / "run"
    sets = _data(training_chain) + SMALL_VQVAE + [f"vqvae.train.out_dir={run}", "vqvae.train.steps=5",
                                                  "vqvae.train.max_minutes=1e-9", "vqvae.train.max_minutes_clock=cpu"]
    run_stage("vqvae", load_experiment(CONFIG, sets))
    assert json.loads((run / "latest.json").read_text())["step"] == 1  # one step costs more than 1e-9 CPU minutes
    with pytest.raises(ConfigError, match="max_minutes_clock"):
        harness.TrainConfig(max_minutes_clock="gpu")
