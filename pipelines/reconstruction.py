"""The VQ-VAE reconstruction row of the experiment tables: reference clips encoded and decoded.

Sample-free: each reference clip of a split goes through the frozen VQ-VAE, z̃ = E(clip)
(standardised, Eq. S2) and back, D(z̃), and the decode is written as a generated-motion folder
(``datasets/generated_shards.py``: sampler ``"vqvae"``, 0 steps, sample 0 of its clip) with
the reference's object table, so ``s2c evaluate`` scores the latent space's ceiling like any
generator. Deterministic: a re-run with the same checkpoint and reference keeps the folder.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.generated_shards import KIND, GenerationRecord, generated_clip_id, write_generated_shard
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.motion_shards import load_motion_folder, motion_folder_fingerprint
from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, INFO_PATH, OBJECTS_PATH, FolderInfo, code_version,
                                                read_info, shard_path, write_info)
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.pipelines.sample_stage import generated_clip

SAMPLER = "vqvae"


def reconstruct_clip(decoder: FrozenDecoder, clip: MotionClip) -> MotionClip:
    """D(E(clip)) as a clip shaped like ``clip``, id ``<clip id>#0``."""
    t = {k: torch.tensor(np.asarray(getattr(clip, k)), dtype=torch.float32)
         for k in ("positions", "rotations_6d", "object_poses", "object_anchors")}
    with torch.no_grad():
        z, mask = decoder.encode_clip(t["positions"], t["rotations_6d"], t["object_poses"], t["object_anchors"],
                                      clip.fps)  # (1, T_lat, V, d), (1, V)
        motion = {k: v.float().cpu() for k, v in decoder.decode(z, mask).items()}
    return generated_clip(clip, motion, 0, generated_clip_id(clip.clip_id, 0))


def run(vqvae_run: str | Path, motion_dir: str | Path, out_dir: str | Path, split: str = "test") -> int:
    """Write the reconstructions of ``motion_dir``'s ``split`` clips to ``out_dir``; returns the clip count.

    Raises:
        InputFormatError: no clips in the split, or ``out_dir`` holds another reconstruction.
    """
    motion_dir, out_dir = Path(motion_dir), Path(out_dir)
    decoder = FrozenDecoder.load(vqvae_run)
    refs = list(load_motion_folder(motion_dir, split))
    if not refs:
        raise InputFormatError(f"{motion_dir}: no clips in the {split} split to reconstruct")
    inputs = {"motion": motion_folder_fingerprint(motion_dir), "checkpoint": decoder.fingerprint}
    settings = json.loads(json.dumps({"sample": {"split": split, "sampler": SAMPLER, "steps": 0},
                                      "checkpoint": str(Path(vqvae_run).resolve()), "generator": SAMPLER}))
    target = shard_path(out_dir, split, 0)
    if (out_dir / INFO_PATH).is_file():
        old = read_info(out_dir, KIND)
        if old.config != settings or old.input_fingerprints != inputs:
            raise InputFormatError(f"{out_dir}: holds another reconstruction; choose another folder or delete it")
        if target.is_file():
            return len(refs)
    clips, records = [], []
    for ref in refs:
        began = time.perf_counter()
        clips.append(reconstruct_clip(decoder, ref))
        records.append(GenerationRecord(clips[-1].clip_id, ref.clip_id, 0, 0, SAMPLER, 0, 0.0,
                                        time.perf_counter() - began, np.zeros((0, 0), np.float32)))
    write_info(out_dir, FolderInfo(kind=KIND, format_version=FORMAT_VERSIONS[KIND], stage="reconstruct",
                                   code_version=code_version(), config=settings, fps=refs[0].fps,
                                   input_fingerprints=inputs, rows_per_split={split: len(clips)}))
    if (motion_dir / OBJECTS_PATH).is_file():
        (out_dir / OBJECTS_PATH).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(motion_dir / OBJECTS_PATH, out_dir / OBJECTS_PATH)
    write_generated_shard(target, clips, records)
    return len(clips)
