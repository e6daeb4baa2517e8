"""``s2c train align``: the paired 2D/3D storyboard encoders, the lift and f_γ (Supp. S2.4, S2.5.5, S4.2).

Loss = Σ_y InfoNCE(s_y^2D, s_y^3D) (L_align, y ∈ {kf, tr, o}) + w_lift (keypose + trajectory
lift MSE, metres², + w_bone × the bone-length prior of ``models/lift.py``) + w_lat L_lat
(Eq. S34, only with ``vqvae_checkpoint``: f_γ reads the STANDARDISED latent z̃ of the frozen
VQ-VAE, :class:`~sketch2colab.models.decoder_api.FrozenDecoder`). Items are whole
``data.clip_frames``-frame clips with their storyboards. Evaluation on val: 2D->3D retrieval
top-1 / top-5 per condition and lift MPJPE (mm, world coordinates) of keyposes and trajectories.

The frozen VQ-VAE is held by the stage, not by the trained model: its weights are not in
align checkpoints, which record its checkpoint folder and fingerprint instead
(``config.json``: ``vqvae_checkpoint``, ``vqvae_fingerprint``, ``latent_dim``);
:class:`~sketch2colab.models.decoder_api.FrozenAligner` loads them back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.align import (CONDITIONS, AlignConfig, StoryboardAligner, condition_masks,
                                       info_nce, latent_loss)
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.models.lift import bone_length_loss
from sketch2colab.pipelines.config import config_to_dict
from sketch2colab.pipelines.training.data import (DataConfig, MotionWindowDataset, collate_batch,
                                                  compute_feature_stats, read_split)
from sketch2colab.pipelines.training.harness import TrainConfig, make_loader
from sketch2colab.storyboard.types import Storyboard


@dataclass(frozen=True)
class AlignStageConfig:
    """``[align]``: ``[align.model]``, ``[align.train]`` and the VQ-VAE run f_γ reads z̃ from.

    ``vqvae_checkpoint`` is a ``s2c train vqvae`` run or checkpoint folder, relative to the
    working directory; "" trains without f_γ.
    """

    model: AlignConfig = field(default_factory=AlignConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/align", lr=1e-4))
    vqvae_checkpoint: str = ""


class AlignModel(nn.Module):
    """The trainable aligner. The frozen VQ-VAE stays outside (the stage encodes z̃ and passes it in)."""

    def __init__(self, cfg: AlignConfig, latent_dim: int | None) -> None:
        super().__init__()
        self.aligner = StoryboardAligner(cfg, latent_dim)

    def forward(self, batch: dict, z_std: torch.Tensor | None = None) -> dict:
        out = {"s2d": self.aligner.encode_2d(batch), "s3d": self.aligner.encode_3d(batch)}
        if z_std is not None:
            out["f_z"] = self.aligner.project_latent(z_std, batch["entity_mask"])
        return out


def load_frozen_decoder(config: "AlignStageConfig", model: AlignConfig) -> FrozenDecoder | None:
    """The VQ-VAE named by ``align.vqvae_checkpoint`` (None when it is ""), checked against the aligner's slots."""
    value = config.vqvae_checkpoint
    if not value:
        return None
    path = Path(value)
    hint = (f"align.vqvae_checkpoint = {value!r} ({path.resolve()}, relative to the working directory "
            f"{Path.cwd()})")
    if not path.exists():
        raise ConfigError(f"{hint} does not exist; train the VQ-VAE first (`s2c train vqvae`) or pass --set "
                          f"align.vqvae_checkpoint=VQVAE_RUN_DIR (\"\" trains without f_γ)")
    try:
        decoder = FrozenDecoder.load(path)
    except InputFormatError as err:
        raise InputFormatError(f"{hint}: {err}") from None
    if (decoder.config.max_humans, decoder.config.max_objects) != (model.max_humans, model.max_objects):
        raise ConfigError(f"align.model max_humans/max_objects {(model.max_humans, model.max_objects)} must match "
                          f"the VQ-VAE checkpoint's {(decoder.config.max_humans, decoder.config.max_objects)}")
    return decoder


def lift_errors(s2d: dict, batch: dict) -> dict[str, torch.Tensor]:
    """Per-point Euclidean lift errors (m) with masks: kf (B, K, H, 22), tr (B, S, P)."""
    kf_mask = (batch["kf_mask"][:, :, None] & batch["kf_human_mask"][:, None])[..., None].expand(
        *batch["kf_3d"].shape[:4])
    tr_mask = batch["tr_mask"][:, :, None].expand(*batch["tr_3d"].shape[:3])
    return {"kf": (s2d["kf_3d"] - batch["kf_3d"]).norm(dim=-1), "kf_mask": kf_mask,
            "tr": (s2d["tr_3d"] - batch["tr_3d"]).norm(dim=-1), "tr_mask": tr_mask}


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


class AlignStage:
    """The alignment-encoder training stage (see :class:`~.harness.Stage`)."""

    name = "align"

    def __init__(self, data: DataConfig, config: AlignStageConfig,
                 clips: dict[str, Sequence[MotionClip]] | None = None,
                 storyboards: dict[str, dict[str, Storyboard]] | None = None) -> None:
        m = config.model
        if (m.trajectory_points, m.silhouette_size) != (data.trajectory_points, data.silhouette_size):
            raise ConfigError(f"align.model trajectory_points/silhouette_size {(m.trajectory_points, m.silhouette_size)} "
                              f"must equal data's {(data.trajectory_points, data.silhouette_size)}")
        self.data, self.config, self.train = data, config, config.train
        self.decoder = load_frozen_decoder(config, m)
        if clips is None:
            read = {s: read_split(data, s, True) for s in ("train", "val")}
            clips, storyboards = {s: r[0] for s, r in read.items()}, {s: r[1] for s, r in read.items()}
        self.clips, self.storyboards = clips, storyboards
        self.stats = self.decoder.stats if self.decoder is not None else compute_feature_stats(clips["train"])

    def build_model(self) -> nn.Module:
        return AlignModel(self.config.model, self.decoder.config.latent_dim if self.decoder is not None else None)

    def latents(self, batch: dict) -> torch.Tensor | None:
        """z̃ (B, T_lat, V, d) of the batch's clips from the frozen VQ-VAE (None without one)."""
        if self.decoder is None:
            return None
        return self.decoder.to(batch["features"].device).encode(batch["features"], batch["entity_mask"])

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        m = self.config.model
        ds = MotionWindowDataset(self.clips[split], self.stats, self.data, m.max_humans, m.max_objects,
                                 storyboards=self.storyboards[split])
        return make_loader(ds, self.train, lambda items: collate_batch(items, m.max_humans, m.max_objects),
                           shuffle=split == "train", rank=rank, world=world)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        m = self.config.model
        out = model(batch, self.latents(batch))
        masks = condition_masks(batch)
        parts = {f"nce_{y}": info_nce(out["s2d"][y], out["s3d"][y], m.temperature, masks[y]) for y in CONDITIONS}
        err = lift_errors(out["s2d"], batch)
        parts["lift_kf"] = _masked_mean(err["kf"].pow(2), err["kf_mask"])
        parts["lift_tr"] = _masked_mean(err["tr"].pow(2), err["tr_mask"])
        parts["lift_bone"] = bone_length_loss(out["s2d"]["kf_3d"], err["kf_mask"][..., 0])
        lift = parts["lift_kf"] + parts["lift_tr"] + m.weight_bone * parts["lift_bone"]
        loss = sum(parts[f"nce_{y}"] for y in CONDITIONS) + m.weight_lift * lift
        if "f_z" in out:
            parts["latent"] = latent_loss(out["f_z"], out["s3d"], masks, m.temperature, m.lambda_nce)
            loss = loss + m.weight_latent * parts["latent"]
        return loss, {k: float(v.detach()) for k, v in parts.items()}

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        device = next(model.parameters()).device
        s2, s3, ms, errs = {y: [] for y in CONDITIONS}, {y: [] for y in CONDITIONS}, {y: [] for y in CONDITIONS}, []
        for batch in loader:
            batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            out, masks = model(batch, self.latents(batch)), condition_masks(batch)
            for y in CONDITIONS:
                s2[y].append(out["s2d"][y].float())
                s3[y].append(out["s3d"][y].float())
                ms[y].append(masks[y])
            e = lift_errors(out["s2d"], batch)
            errs.append([(e["kf"] * e["kf_mask"]).sum(), e["kf_mask"].sum(), (e["tr"] * e["tr_mask"]).sum(),
                         e["tr_mask"].sum()])
        tot = torch.tensor([[float(x) for x in row] for row in errs]).sum(0)
        metrics = {"lift_kf_mpjpe_mm": 1000.0 * float(tot[0] / tot[1].clamp_min(1.0)),
                   "lift_tr_mpjpe_mm": 1000.0 * float(tot[2] / tot[3].clamp_min(1.0))}
        for y in CONDITIONS:
            metrics.update(retrieval_topk(torch.cat(s2[y]), torch.cat(s3[y]), torch.cat(ms[y]), prefix=f"{y}_"))
        return metrics

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        """The val figures as one readable block (what ``s2c train align`` prints at the end)."""
        if "lift_kf_mpjpe_mm" not in metrics:
            return "no val figures (the val split has no storyboards)"
        lines = [f"val lift MPJPE: keyposes {metrics['lift_kf_mpjpe_mm']:.1f} mm, "
                 f"trajectories {metrics['lift_tr_mpjpe_mm']:.1f} mm"]
        names = {"kf": "keyposes", "tr": "trajectories", "o": "objects"}
        for y in CONDITIONS:
            if f"{y}_top1" in metrics:
                lines.append(f"val 2D->3D retrieval, {names[y]}: top-1 {100 * metrics[f'{y}_top1']:.1f} %, "
                             f"top-5 {100 * metrics[f'{y}_top5']:.1f} % (gallery of {int(metrics[f'{y}_gallery'])})")
        return "\n".join(lines)

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        dec = self.decoder
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "model": config_to_dict(self.config.model), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train),
            "vqvae_checkpoint": str(dec.checkpoint) if dec is not None else "",
            "vqvae_fingerprint": dec.fingerprint if dec is not None else "",
            "latent_dim": dec.config.latent_dim if dec is not None else None})


def retrieval_topk(query: torch.Tensor, keys: torch.Tensor, mask: torch.Tensor, prefix: str = "",
                   ks: tuple[int, ...] = (1, 5)) -> dict[str, float]:
    """2D->3D retrieval: fraction of queries whose own key ranks in the top k by cosine similarity.

    Ties are broken against the query: a key as similar as the positive ranks ahead of it, so
    an encoder that maps every clip to the same embedding scores 0, not 1.

    Args:
        query, keys: (M, d) paired embeddings; mask (M,) rows that take part.

    Returns:
        ``{prefix}top{k}`` for each k and ``{prefix}gallery`` = M (top-k is 1 whenever M <= k).
    """
    q, k = query[mask], keys[mask]
    if len(q) == 0:
        return {}
    sim = torch.nn.functional.normalize(q, dim=-1) @ torch.nn.functional.normalize(k, dim=-1).T  # (M, M)
    rank = (sim >= sim.diagonal()[:, None]).sum(1) - 1  # (M,) other keys at least as similar as the positive
    out = {f"{prefix}top{n}": float((rank < n).float().mean()) for n in ks}
    out[f"{prefix}gallery"] = float(len(q))
    return out
