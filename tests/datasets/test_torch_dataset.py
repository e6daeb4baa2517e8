"""The torch Dataset over motion shards: items match the shards, workers, pickling."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from factories import make_clip
from sketch2colab.datasets import load_motion_folder
from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion_shards import write_motion_shard
from sketch2colab.datasets.shard_folder import FolderInfo, shard_path, write_info
from sketch2colab.datasets.torch_dataset import MotionShardDataset


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("motion")
    for index, split in enumerate(("train", "train", "val")):
        clips = [make_clip(12, seed=10 * index + k, clip_id=f"{split}-{index}-{k}")
                 .replace(split=split, action=f"a{k}") for k in range(5)]
        write_motion_shard(clips, shard_path(root, split, index), row_group_size=2)
    write_info(root, FolderInfo(kind="motion", format_version="1.0", stage="t", code_version="0"))
    return root


def test_items_match_load_motion_folder(folder):
    ds = MotionShardDataset(folder, split="train")
    clips = list(load_motion_folder(folder, split="train"))
    assert len(ds) == len(clips) == 10
    for i in (0, 3, 9, 4):  # out of order across row groups and shards
        item, clip = ds[i], clips[i]
        assert item["clip_id"] == clip.clip_id and item["action"] == clip.action
        for name in ("positions", "rotations_6d", "object_poses", "object_anchors"):
            assert isinstance(item[name], torch.Tensor) and item[name].dtype == torch.float32
            np.testing.assert_array_equal(item[name].numpy(), getattr(clip, name))
    assert item["fps"].item() == pytest.approx(30.0) and item["object_names"] == ["box001"]


def test_items_are_copies_of_the_cache(folder):
    ds = MotionShardDataset(folder)
    ds[0]["positions"].zero_()
    assert ds[0]["positions"].abs().sum() > 0


def test_pickling_drops_open_files(folder):
    ds = MotionShardDataset(folder)
    ds[0]
    assert ds._files  # a handle is open in this process
    clone = pickle.loads(pickle.dumps(ds))
    assert clone._files == {} and clone._groups == {}
    np.testing.assert_array_equal(clone[7]["positions"].numpy(), ds[7]["positions"].numpy())


def test_dataloader_with_workers_collates_every_clip_once(folder):
    ds = MotionShardDataset(folder)
    ds[0]  # parent has open handles; forked workers must not reuse them
    loader = DataLoader(ds, batch_size=4, num_workers=2, shuffle=False)
    batches = list(loader)
    assert batches[0]["positions"].shape == (4, 2, 12, 22, 3)
    ids = [i for b in batches for i in b["clip_id"]]
    assert ids == [c.clip_id for c in load_motion_folder(folder)]


def test_empty_split_is_an_error(folder):
    with pytest.raises(InputFormatError, match="no clips in split test"):
        MotionShardDataset(folder, split="test")
