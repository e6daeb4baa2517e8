"""What every generation stage (teacher, CTMC, surrogate, student) shares: the frozen VQ-VAE and
alignment encoders it reads, and its loader of whole storyboard clips.

:class:`FrozenInputs` loads both runs named in a stage's config (``vqvae_checkpoint``,
``align_checkpoint``), checks that the aligner was trained against this VQ-VAE, and records
both paths and fingerprints in the stage's checkpoints. :class:`FrozenInputCache` keeps what
those frozen networks make of each clip (z_0 and the lifted conditions), computed once per clip.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable

import torch
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.models.align import StoryboardAligner
from sketch2colab.models.decoder_api import FrozenAligner, FrozenDecoder, fingerprint
from sketch2colab.models.denoiser import Conditions
from sketch2colab.pipelines.training.data import DataConfig, MotionWindowDataset, batch_row, collate_batch, read_split
from sketch2colab.pipelines.training.harness import TrainConfig, make_loader


@dataclass
class FrozenInputs:
    """The frozen decoder D (and encoder) and the frozen storyboard aligner of one stage."""

    decoder: FrozenDecoder
    aligner: StoryboardAligner
    vqvae_path: Path
    align_path: Path
    align_fingerprint: str

    @classmethod
    def load(cls, vqvae_checkpoint: str, align_checkpoint: str, stage: str) -> "FrozenInputs":
        """Load both runs; errors name the config key to set."""
        for key, value in (("vqvae_checkpoint", vqvae_checkpoint), ("align_checkpoint", align_checkpoint)):
            if not value:
                raise ConfigError(f"{stage}.{key} is not set; pass --set {stage}.{key}=RUN_DIR")
            if not Path(value).is_dir():
                raise InputFormatError(f"{stage}.{key} = {value}: no such run folder "
                                       f"(relative paths are from the working directory {Path.cwd()})")
        decoder = FrozenDecoder.load(vqvae_checkpoint)
        aligner = FrozenAligner.load(align_checkpoint, decoder=decoder).aligner
        return cls(decoder, aligner, Path(vqvae_checkpoint).resolve(), Path(align_checkpoint).resolve(),
                   fingerprint(aligner.state_dict()))

    @property
    def silhouette_dim(self) -> int:
        return self.aligner.cfg.width

    @property
    def embed_dim(self) -> int:
        return self.aligner.cfg.embed_dim

    def to(self, device: torch.device | str) -> "FrozenInputs":
        self.decoder.to(device)
        self.aligner.to(device)
        return self

    def check_data(self, data: DataConfig) -> None:
        """The loader must cut storyboard arrays the way the aligner was trained on."""
        a = self.aligner.cfg
        if (a.trajectory_points, a.silhouette_size) != (data.trajectory_points, data.silhouette_size):
            raise ConfigError(f"data.trajectory_points / silhouette_size = {data.trajectory_points} / "
                              f"{data.silhouette_size}, but the align run {self.align_path} was trained with "
                              f"{a.trajectory_points} / {a.silhouette_size}")
        self.decoder.config.num_latent(data.clip_frames)

    def describe(self) -> dict[str, str]:
        """Paths and fingerprints of both runs, for ``config.json``."""
        return {"vqvae_checkpoint": str(self.vqvae_path), "vqvae_fingerprint": self.decoder.fingerprint,
                "align_checkpoint": str(self.align_path), "align_fingerprint": self.align_fingerprint}


def storyboard_loader(data: DataConfig, frozen: FrozenInputs, train: TrainConfig, split: str,
                      rank: int = 0, world: int = 1) -> DataLoader:
    """Whole clips of ``split`` (exactly ``data.clip_frames`` frames) with their storyboards."""
    clips, boards = read_split(data, split, True)
    c = frozen.decoder.config
    ds = MotionWindowDataset(clips, frozen.decoder.stats, data, c.max_humans, c.max_objects, storyboards=boards)
    return make_loader(ds, train, lambda items: collate_batch(items, c.max_humans, c.max_objects),
                       shuffle=split == "train", rank=rank, world=world)


Inputs = Callable[[dict, torch.device], tuple[torch.Tensor, Conditions]]


class FrozenInputCache:
    """A generation stage's (z_0, conditions) of each clip, computed once and then looked up.

    ``compute(batch, device)`` is the stage's own path — z_0 = E(x) by the frozen VQ-VAE encoder,
    the storyboard lifted by the frozen aligner (Supp. S2.4). Its result depends on nothing but
    the clip: the encoder and aligner are frozen (``FrozenDecoder`` / eval mode, no gradient),
    a generation stage reads whole clips (no window choice, no augmentation) and each clip has
    one storyboard. So every epoch after the first would recompute the same values; on the tiny
    config that was about a third of a teacher step's CPU time (``benchmarks/teacher_step_speed.py``).

    Keyed by clip id (unique within a motion folder). A clip not seen before is computed alone,
    as the batch of one ``collate_batch`` makes of it (:func:`~.data.batch_row`), so its values
    do not depend on which batch first held it: a resumed run looks up exactly what an
    uninterrupted one does. Rows are re-padded to each batch's largest keyframe count by
    :meth:`Conditions.concat` (padding masked, as ``collate_batch`` pads). Kept on the device the
    stage trains on: 27.5–29.1 kB per clip on the tiny config (:meth:`row_bytes`, printed by
    ``benchmarks/teacher_step_speed.py --breakdown``).
    """

    def __init__(self, compute: Inputs) -> None:
        self.compute = compute
        self._rows: dict[str, tuple[torch.Tensor, Conditions]] = {}

    def __len__(self) -> int:
        return len(self._rows)

    def row_bytes(self) -> list[int]:
        """Bytes held per cached clip (z_0 and every conditions tensor)."""
        return [sum(t.numel() * t.element_size() for t in (z0, *(getattr(c, f.name) for f in fields(c))))
                for z0, c in self._rows.values()]

    def __call__(self, batch: dict, device: torch.device) -> tuple[torch.Tensor, Conditions]:
        ids = list(batch["clip_id"])
        for i, clip in enumerate(ids):
            if clip not in self._rows:
                z0, cond = self.compute(batch_row(batch, i), device)
                self._rows[clip] = (z0.detach(), cond)
        rows = [self._rows[clip] for clip in ids]
        z0 = torch.cat([r[0] for r in rows]).to(device)
        return z0, Conditions.concat(*[r[1] for r in rows]).to(device)
