"""Training on clips without objects (InterHuman, O = 0) and on several motion folders at once
(the CORE4D + InterHuman union of Tables S2 / S4), end to end through ``s2c train``; the
``[data]`` settings that select them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from factories import train_cli
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.pipelines.training.data import (DataConfig, MotionWindowDataset, collate_batch, read_split,
                                                  window_starts)
from sketch2colab.pipelines.training.experiment import load_experiment

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "tiny.toml")
SMALL = ["vqvae.model.width=32", "vqvae.model.latent_dim=16", "vqvae.model.codebook_sizes=[32, 32]",
         "vqvae.train.batch_size=8", "vqvae.train.log_every=1", "vqvae.train.warmup_steps=2",
         "vqvae.train.steps=3", "vqvae.train.eval_every=3",
         "align.model.width=32", "align.model.embed_dim=32", "align.model.heads=2", "align.model.lift_width=16",
         "align.train.batch_size=8", "align.train.log_every=1", "align.train.steps=2", "align.train.eval_every=2"]


def _train(stage: str, sets: list[str]) -> int:
    return train_cli(stage, SMALL + sets)


def _val(run: Path) -> dict[str, float]:
    lines = [line.split(",") for line in (run / "metrics.csv").read_text().splitlines()[1:]]
    return {n: float(v) for _, split, n, v in lines if split == "val"}


def test_vqvae_and_align_train_on_interhuman_clips_without_objects(interhuman_chain, tmp_path):
    clips, _ = read_split(DataConfig(motion_dir=str(interhuman_chain["motion"])), "train", False)
    assert clips and all(c.num_objects == 0 and c.object_anchors.shape[2] == 0 for c in clips)
    data = [f"data.motion_dir={interhuman_chain['motion']}", f"data.storyboard_dir={interhuman_chain['storyboard']}"]
    vq, al = tmp_path / "vq", tmp_path / "al"
    assert _train("vqvae", data + [f"vqvae.train.out_dir={vq}"]) == 0  # stopped with a traceback before
    figures = _val(vq)
    assert np.isfinite(figures["mpjpe_mm"]) and "object_position_error_mm" not in figures
    decoder = FrozenDecoder.load(vq)
    stats = json.loads((decoder.checkpoint / "latent_stats.json").read_text())
    assert stats["object_std"] == [1.0] * decoder.config.latent_dim  # no object tokens: left unscaled
    assert _train("align", data + [f"align.train.out_dir={al}", f"align.vqvae_checkpoint={vq}"]) == 0
    assert np.isfinite(_val(al)["lift_kf_mpjpe_mm"])


def test_mixed_core4d_and_interhuman_folders_train_both_stages(training_chain, interhuman_chain, tmp_path):
    motion = [str(training_chain["motion"]), str(interhuman_chain["motion"])]
    boards = [str(training_chain["storyboard"]), str(interhuman_chain["storyboard"])]
    data = [f"data.motion_dirs={json.dumps(motion)}", f"data.storyboard_dirs={json.dumps(boards)}"]
    cfg = load_experiment(CONFIG, data)
    clips, sbs = read_split(cfg.data, "train", True)
    assert {c.num_objects for c in clips} == {0, 1} and set(sbs) == {c.clip_id for c in clips}
    ds = MotionWindowDataset(clips, _stats(clips), cfg.data, 2, 1, storyboards=sbs)
    batch = collate_batch([ds[i] for i in range(len(ds))], 2, 1)  # failed in the feature statistics before
    assert batch["object_anchors"].shape[-2:] == (10, 3) and batch["entity_mask"][:, 2].unique().numel() == 2
    vq, al = tmp_path / "vq", tmp_path / "al"
    assert _train("vqvae", data + [f"vqvae.train.out_dir={vq}"]) == 0
    assert np.isfinite(_val(vq)["mpjpe_mm"])
    assert _train("align", data + [f"align.train.out_dir={al}", f"align.vqvae_checkpoint={vq}"]) == 0
    assert np.isfinite(_val(al)["lift_tr_mpjpe_mm"])


def _stats(clips):
    from sketch2colab.pipelines.training.data import compute_feature_stats

    return compute_feature_stats(clips)


def test_data_config_folder_forms_and_their_errors():
    assert DataConfig(motion_dir="a", storyboard_dir="b").folders == (("a", "b"),)
    both = DataConfig(motion_dirs=["a", "c"], storyboard_dirs=["b", "d"])
    assert both.folders == (("a", "b"), ("c", "d")) and both.motion_dirs == ("a", "c")
    assert DataConfig(motion_dirs=["a"]).folders == (("a", ""),)
    with pytest.raises(ConfigError, match="not both"):
        DataConfig(motion_dir="a", motion_dirs=["b"])
    with pytest.raises(ConfigError, match="one folder per data.motion_dirs entry"):
        DataConfig(motion_dirs=["a", "b"], storyboard_dirs=["c"])
    with pytest.raises(ConfigError, match="data.motion_dirs: expected a list of strings"):
        load_experiment(CONFIG, ["data.motion_dirs=a"])  # the config's type check, before DataConfig
    with pytest.raises(ConfigError, match="list of folder names"):
        DataConfig(motion_dirs="a")
    with pytest.raises(ConfigError, match="window_frames .* must be <= data.clip_frames"):
        DataConfig(window_frames=240)


def test_duplicate_clips_across_folders_are_refused(training_chain):
    twice = DataConfig(motion_dirs=[str(training_chain["motion"])] * 2)
    with pytest.raises(InputFormatError, match="more than one of data.motion_dirs"):
        read_split(twice, "train", False)


def test_window_starts_cover_the_whole_clip():
    assert window_starts(120, 40, 30) == [0, 30, 60, 80]  # the last window ends at the last frame
    assert window_starts(120, 40, 40) == [0, 40, 80]
    assert window_starts(120, 120, 30) == [0]
    assert window_starts(30, 40, 8) == []


def test_align_items_are_whole_120_frame_clips(training_chain):
    cfg = DataConfig(motion_dir=str(training_chain["motion"]), storyboard_dir=str(training_chain["storyboard"]),
                     window_frames=40)
    clips, sbs = read_split(cfg, "train", True)
    ds = MotionWindowDataset(clips, _stats(clips), cfg, 2, 1, storyboards=sbs)
    item = ds[0]
    assert len(ds) == len(clips) and item["positions"].shape[1] == 120
    assert item["tr_interval"].shape == (2 * len(TRAJECTORY_JOINTS), 2) and (item["tr_interval"] <= 119).all()
    motion_only = MotionWindowDataset(clips, _stats(clips), cfg, 2, 1)
    assert len(motion_only) == len(clips) * len(window_starts(120, 40, cfg.window_stride))
    assert torch.is_tensor(collate_batch([motion_only[0]], 2, 1)["features"])


def test_storyboard_arrays_are_made_once_per_clip_read_only_and_equal_to_a_fresh_make(training_chain):
    from sketch2colab.pipelines.training.data import storyboard_arrays

    cfg = DataConfig(motion_dir=str(training_chain["motion"]), storyboard_dir=str(training_chain["storyboard"]))
    clips, sbs = read_split(cfg, "train", True)
    ds = MotionWindowDataset(clips, _stats(clips), cfg, 2, 1, storyboards=sbs)
    first, again = ds[1], ds[1]
    fresh = storyboard_arrays(sbs[first["clip_id"]], ds.clips[1], cfg, 2)
    assert set(fresh) <= set(first)
    for name, array in fresh.items():
        np.testing.assert_array_equal(first[name], array)
        assert again[name] is first[name] and not first[name].flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        first["tr_2d"][0, 0, 0] = 1.0
    batch = collate_batch([first, again], 2, 1)  # the batch owns its copy
    batch["tr_2d"][0] += 1.0
    np.testing.assert_array_equal(ds[1]["tr_2d"], fresh["tr_2d"])


def test_batch_row_is_the_batch_of_that_item_alone(training_chain):
    from sketch2colab.pipelines.training.data import batch_row

    cfg = DataConfig(motion_dir=str(training_chain["motion"]), storyboard_dir=str(training_chain["storyboard"]))
    clips, sbs = read_split(cfg, "train", True)
    ds = MotionWindowDataset(clips, _stats(clips), cfg, 2, 1, storyboards=sbs)
    items = [ds[i] for i in range(6)]
    assert len({it["kf_time"].shape[0] for it in items}) > 1  # rows padded to the batch's K
    batch = collate_batch(items, 2, 1)
    for i, item in enumerate(items):
        row, alone = batch_row(batch, i), collate_batch([item], 2, 1)
        assert row.keys() == alone.keys()
        for name, value in alone.items():
            if torch.is_tensor(value):
                assert torch.equal(row[name], value), name
            else:
                assert row[name] == value, name


def test_sampling_items_carry_each_pairs_own_storyboard_also_another_clips(training_chain):
    """s2c sample's items (sample_stage._items): a (storyboard of clip j, clip i) pair — the
    shuffled-storyboard control — is conditioned on clip j's storyboard, not on clip i's own."""
    from types import SimpleNamespace

    from sketch2colab.pipelines.sample_stage import _items

    cfg = DataConfig(motion_dir=str(training_chain["motion"]), storyboard_dir=str(training_chain["storyboard"]))
    clips, sbs = read_split(cfg, "train", True)
    clips = clips[:3]
    generator = SimpleNamespace(data=cfg, frozen=SimpleNamespace(decoder=SimpleNamespace(
        config=SimpleNamespace(max_humans=2, max_objects=1), stats=_stats(clips))))
    boards = [sbs[c.clip_id] for c in clips]
    rolled = boards[1:] + boards[:1]
    own, shuffled = _items(list(zip(boards, clips)), generator), _items(list(zip(rolled, clips)), generator)
    for i, (a, b) in enumerate(zip(own, shuffled)):
        assert a["clip_id"] == b["clip_id"] == clips[i].clip_id  # the clip (metadata, seed) stays
        np.testing.assert_array_equal(a["kf_2d"], np.asarray(boards[i].keyposes_2d, np.float32))
        np.testing.assert_array_equal(b["kf_2d"], np.asarray(rolled[i].keyposes_2d, np.float32))
        np.testing.assert_array_equal(b["tr_2d"], own[(i + 1) % 3]["tr_2d"])
        np.testing.assert_array_equal(b["positions"], a["positions"])
