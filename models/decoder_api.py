"""The frozen VQ-VAE decoder D (and encoder) as later stages use it (Supp. S2.3, S2.5.1).

``FrozenDecoder.load(ckpt_dir)`` reads a folder written by ``s2c train vqvae`` — a run folder
(it follows ``latest.json``) or one checkpoint folder — and gives:

    decode(z)        z (B, T_lat, V, d) -> motion tensors in world units (Π(z) = D(z), S2.5.1)
    encode(features) normalised features (B, V, N, D) -> z = Σ_l z^(l) (Eqs. S2, S11)
    encode_clip(...) raw MotionClip arrays -> z

All parameters are frozen (requires_grad False, eval mode); gradients still flow from the
decoded motion back to z, which guidance needs.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.features import (FeatureStats, human_features, normalize, object_features,
                                          pack_entities, unpack_motion)
from sketch2colab.models.vqvae import MotionVQVAE, VQVAEConfig

_WEIGHTS = ("ema.safetensors", "model.safetensors")


def _checkpoint_folder(path: Path) -> Path:
    latest = path / "latest.json"
    if latest.is_file():
        return path / json.loads(latest.read_text())["checkpoint"]
    return path


class FrozenDecoder(torch.nn.Module):
    """A trained :class:`MotionVQVAE`, frozen, with its normalisation statistics."""

    def __init__(self, model: MotionVQVAE, stats: FeatureStats) -> None:
        super().__init__()
        self.model, self.stats = model.eval(), stats
        for p in self.model.parameters():
            p.requires_grad_(False)
        mean, std = stats.slot_tensors(model.config.max_humans, model.config.max_objects)
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    @property
    def config(self) -> VQVAEConfig:
        return self.model.config

    @classmethod
    def load(cls, ckpt_dir: str | Path, device: str | torch.device = "cpu") -> "FrozenDecoder":
        """Load from a ``s2c train vqvae`` run or checkpoint folder (EMA weights when present)."""
        folder = _checkpoint_folder(Path(ckpt_dir))
        weights = next((folder / w for w in _WEIGHTS if (folder / w).is_file()), None)
        if weights is None or not (folder / "config.json").is_file() or not (folder / "stats.json").is_file():
            raise InputFormatError(f"{ckpt_dir}: not a VQ-VAE checkpoint (needs config.json, stats.json "
                                   f"and model weights); run `s2c train vqvae` first")
        info = json.loads((folder / "config.json").read_text())
        if info.get("stage") != "vqvae":
            raise InputFormatError(f"{ckpt_dir}: checkpoint of stage {info.get('stage')!r}, expected 'vqvae'")
        m = info["model"]
        model = MotionVQVAE(VQVAEConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in m.items()}))
        model.load_state_dict(load_file(str(weights)))
        stats = FeatureStats.from_dict(json.loads((folder / "stats.json").read_text()))
        return cls(model, stats).to(device)

    def decode(self, z: torch.Tensor, entity_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """D(z) -> motion: positions (B, H, N, 22, 3) m, rotations_6d (B, H, N, 22, 6),
        velocities, foot_contacts, object_poses (B, O, N, 7), object_anchors (B, O, N, K_o, 3).

        Args:
            z: (B, T_lat, V, d) aggregated latent.
            entity_mask: (B, V) present slots (default: all).
        """
        feats = self.model.decode(z, entity_mask)
        return unpack_motion(feats, self.mean, self.std, self.config.max_humans)

    def encode(self, features: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, V, N, D), mask (B, V) -> quantised z (B, T_lat, V, d)."""
        return self.model.quantize(self.model.encode_continuous(features, entity_mask), entity_mask)["z"]

    def encode_clip(self, positions: torch.Tensor, rotations_6d: torch.Tensor, object_poses: torch.Tensor,
                    object_anchors: torch.Tensor, fps: float) -> tuple[torch.Tensor, torch.Tensor]:
        """One clip's raw fields ((H, N, 22, 3), (H, N, 22, 6), (O, N, 7), (O, N, K_o, 3)) -> z (1, T_lat, V, d), mask (1, V)."""
        feats, mask = pack_entities(human_features(positions, rotations_6d, fps),
                                    object_features(object_poses, object_anchors),
                                    self.config.max_humans, self.config.max_objects)
        feats, mask = feats[None].to(self.mean.device), mask[None].to(self.mean.device)
        return self.encode(normalize(feats, self.mean, self.std, mask), mask), mask
