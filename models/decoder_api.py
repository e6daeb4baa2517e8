"""The frozen VQ-VAE (decoder D and encoder) and the frozen alignment encoders as later stages use them
(Supp. S2.3, S2.4, S2.5.1).

``FrozenDecoder.load(run_or_checkpoint_dir)`` reads a folder written by ``s2c train vqvae`` — a run
folder (it follows ``latest.json``) or one checkpoint folder — and gives:

    encode(features, mask)   normalised features (B, V, N, D) -> z̃ (B, T_lat, V, d), the
                             STANDARDISED aggregated latent (z - μ) / σ, z = Σ_l z^(l) (Eq. S2)
    decode(z̃, mask)          z̃ -> motion in world units (Π(z) = D(z), S2.5.1), differentiable
    encode_raw / decode_raw  the same on the raw latent z
    quantize(z̃, mask)        z̃ -> the standardised latent of its residual quantisation
    encode_clip(...)         raw MotionClip arrays -> z̃

``FrozenAligner.load(align_run_dir)`` gives the trained :class:`StoryboardAligner` of ``s2c train
align`` and the VQ-VAE checkpoint (path + fingerprint) it was trained against.

Frozen means frozen: neither class is a ``torch.nn.Module``, so a model that holds one as an
attribute does not register it — its weights never enter that model's ``state_dict`` (no copy
in later checkpoints), its optimiser or its ``train()`` calls. ``train(mode)`` is a no-op, no
parameter requires grad, the wrapped modules stay in eval mode and the quantiser's codebooks are
frozen (no EMA update, no k-means, no dead-code replacement). Gradients still flow from the
decoded motion back to z̃, which guidance needs. Later checkpoints record
``FrozenDecoder.checkpoint`` and ``FrozenDecoder.fingerprint`` (a hash of the weights, the
feature statistics and the latent statistics) instead of the weights.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Iterator

import torch
from safetensors.torch import load_file

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.align import AlignConfig, StoryboardAligner
from sketch2colab.models.features import (FEATURE_VERSION, FeatureStats, human_features, normalize,
                                          object_features, pack_entities, unpack_motion)
from sketch2colab.models.latents import LatentStats, destandardize, standardize
from sketch2colab.models.vqvae import MotionVQVAE, VQVAEConfig

_WEIGHTS = ("ema.safetensors", "model.safetensors")


def checkpoint_folder(path: str | Path) -> Path:
    """The checkpoint folder of a run folder (via ``latest.json``) or ``path`` itself, absolute."""
    path = Path(path)
    latest = path / "latest.json"
    if latest.is_file():
        path = path / json.loads(latest.read_text())["checkpoint"]
    return path.resolve()


def _read_checkpoint(path: str | Path, stage: str, needs: tuple[str, ...]) -> tuple[Path, dict, dict]:
    """(folder, config.json, weights) of a ``stage`` checkpoint; EMA weights when present."""
    folder = checkpoint_folder(path)
    weights = next((folder / w for w in _WEIGHTS if (folder / w).is_file()), None)
    missing = [n for n in ("config.json", *needs) if not (folder / n).is_file()]
    if weights is None or missing:
        raise InputFormatError(f"{path}: not a {stage} checkpoint (needs {', '.join(('config.json',) + needs)} "
                               f"and model weights; missing {missing or ['weights']}); run `s2c train {stage}` first")
    info = json.loads((folder / "config.json").read_text())
    if info.get("stage") != stage:
        raise InputFormatError(f"{path}: checkpoint of stage {info.get('stage')!r}, expected {stage!r}")
    return folder, info, load_file(str(weights))


def _build_config(cls: type, values: dict):
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _freeze(module: torch.nn.Module) -> torch.nn.Module:
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def fingerprint(state: dict[str, torch.Tensor], *stats: dict) -> str:
    """16 hex digits of SHA-256 over the tensors (sorted by name: name, dtype, shape, bytes) and
    the JSON of each statistics dict. Identical for identical checkpoints on any machine."""
    digest = hashlib.sha256()
    for key in sorted(state):
        t = state[key].detach().cpu().contiguous()
        digest.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    for s in stats:
        digest.update(json.dumps(s, sort_keys=True).encode())
    return digest.hexdigest()[:16]


class FrozenDecoder:
    """A trained :class:`MotionVQVAE`, frozen, with its feature and latent statistics."""

    def __init__(self, model: MotionVQVAE, stats: FeatureStats, latent_stats: LatentStats,
                 checkpoint: Path, fingerprint: str) -> None:
        self.model, self.stats, self.latent_stats = _freeze(model), stats, latent_stats
        model.freeze_codebooks = True  # even a stray model.train() cannot move the codebooks
        self.checkpoint, self.fingerprint = Path(checkpoint), fingerprint
        self._place(torch.device("cpu"))

    def _place(self, device: torch.device) -> None:
        c = self.config
        self.model.to(device)
        self.mean, self.std = self.stats.slot_tensors(c.max_humans, c.max_objects, device)
        self.latent_mean, self.latent_std = self.latent_stats.slot_tensors(c.max_humans, c.max_objects, device)

    @classmethod
    def load(cls, run_or_checkpoint_dir: str | Path, device: str | torch.device = "cpu") -> "FrozenDecoder":
        """Load from a ``s2c train vqvae`` run or checkpoint folder (EMA weights when present)."""
        folder, info, state = _read_checkpoint(run_or_checkpoint_dir, "vqvae", ("stats.json", "latent_stats.json"))
        if info.get("feature_version", 1) != FEATURE_VERSION:
            raise InputFormatError(f"{folder}: VQ-VAE of feature layout {info.get('feature_version', 1)}, this "
                                   f"toolkit reads layout {FEATURE_VERSION}; retrain it with `s2c train vqvae`")
        model = MotionVQVAE(_build_config(VQVAEConfig, info["model"]))
        try:
            model.load_state_dict(state)
        except RuntimeError as err:
            raise InputFormatError(f"{run_or_checkpoint_dir}: weights do not match its config.json "
                                   f"({str(err).splitlines()[0]})") from None
        stats_d = json.loads((folder / "stats.json").read_text())
        latent_d = json.loads((folder / "latent_stats.json").read_text())
        try:
            stats, latent = FeatureStats.from_dict(stats_d), LatentStats.from_dict(latent_d)
        except (KeyError, ValueError) as err:
            raise InputFormatError(f"{folder}: bad stats.json / latent_stats.json ({err}); retrain with "
                                   f"`s2c train vqvae`") from None
        return cls(model, stats, latent, folder, fingerprint(state, stats_d, latent_d)).to(device)

    @property
    def config(self) -> VQVAEConfig:
        return self.model.config

    @property
    def device(self) -> torch.device:
        return self.mean.device

    def to(self, device: str | torch.device) -> "FrozenDecoder":
        """Move to ``device`` (in place); returns self."""
        if torch.device(device) != self.device:
            self._place(torch.device(device))
        return self

    def train(self, mode: bool = True) -> "FrozenDecoder":
        """No-op: a frozen decoder never leaves eval mode."""
        return self

    def eval(self) -> "FrozenDecoder":
        return self

    def parameters(self) -> Iterator[torch.nn.Parameter]:
        return self.model.parameters()

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The wrapped VQ-VAE's weights and codebooks (what :attr:`fingerprint` hashes)."""
        return self.model.state_dict()

    def latent_shape(self, num_frames: int) -> tuple[int, int, int]:
        """(T_lat, V, d) of a clip of ``num_frames`` frames, T_lat = N / 2**num_down."""
        c = self.config
        return c.num_latent(num_frames), c.num_entities, c.latent_dim

    def standardize(self, z: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """z (B, T_lat, V, d) -> z̃ = (z - μ) / σ, 0 at absent slots (:mod:`~.latents`)."""
        return standardize(z, self.latent_mean, self.latent_std, entity_mask)

    def destandardize(self, z_std: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """z̃ -> z = z̃ σ + μ, 0 at absent slots."""
        return destandardize(z_std, self.latent_mean, self.latent_std, entity_mask)

    @torch.no_grad()
    def encode_raw(self, features: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, V, N, D), mask (B, V) -> quantised z = Σ_l z^(l) (B, T_lat, V, d) (Eq. S2)."""
        return self.model.quantize(self.model.encode_continuous(features, entity_mask), entity_mask)["z"]

    def encode(self, features: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """Normalised features (B, V, N, D) (``batch["features"]``), mask (B, V) -> z̃ (B, T_lat, V, d),
        standardised, exactly 0 at absent slots."""
        return self.standardize(self.encode_raw(features, entity_mask), entity_mask)

    @torch.no_grad()
    def quantize(self, z_std: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """z̃ (B, T_lat, V, d) -> the standardised latent of its residual quantisation Σ_l z^(l) (Eq. S2):
        the point of the code lattice the encoder's outputs are mapped to, which a generated latent
        need not lie on. The codebooks stay frozen."""
        z = self.model.quantize(self.destandardize(z_std, entity_mask), entity_mask)["z"]
        return self.standardize(z, entity_mask)

    def decode_raw(self, z: torch.Tensor, entity_mask: torch.Tensor | None = None,
                   rotations: bool = True) -> dict[str, torch.Tensor]:
        """D(z) on the raw latent z (B, T_lat, V, d); see :meth:`decode`."""
        feats = self.model.decode(z, entity_mask)
        return unpack_motion(feats, self.mean, self.std, self.config.max_humans, rotations)

    def decode(self, z_std: torch.Tensor, entity_mask: torch.Tensor | None = None,
               rotations: bool = True) -> dict[str, torch.Tensor]:
        """D(z̃ σ + μ) -> motion in the clip's world frame (metres, Y up; the storyboard camera's).

        Args:
            z_std: (B, T_lat, V, d) standardised latent z̃.
            entity_mask: (B, V) present slots (default: all).
            rotations: False leaves ``rotations_6d`` out (:meth:`decode_positions`).

        Returns:
            positions (B, H, N, 22, 3) m, rotations_6d (B, H, N, 22, 6), velocities
            (B, H, N, 22, 3) m/s, foot_contacts (B, H, N, 4) (soft, ~0/1), object_poses
            (B, O, N, 7), object_anchors (B, O, N, K_o, 3) m. Differentiable w.r.t. z̃.
        """
        if entity_mask is None:
            entity_mask = torch.ones(z_std.shape[0], z_std.shape[2], dtype=torch.bool, device=z_std.device)
        return self.decode_raw(self.destandardize(z_std, entity_mask), entity_mask, rotations)

    def decode_positions(self, z_std: torch.Tensor,
                         entity_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """:meth:`decode` without ``rotations_6d``, whose Gram-Schmidt projection (forward and
        backward) is the costly part of unpacking a decode: for the readers of positions, object
        poses and contacts only — S12's distance cache and the teacher's foot-contact term."""
        return self.decode(z_std, entity_mask, rotations=False)

    def encode_clip(self, positions: torch.Tensor, rotations_6d: torch.Tensor, object_poses: torch.Tensor,
                    object_anchors: torch.Tensor, fps: float) -> tuple[torch.Tensor, torch.Tensor]:
        """One clip's raw fields ((H, N, 22, 3), (H, N, 22, 6), (O, N, 7), (O, N, K_o, 3)) ->
        z̃ (1, T_lat, V, d), mask (1, V)."""
        feats, mask = pack_entities(human_features(positions, rotations_6d, fps),
                                    object_features(object_poses, object_anchors),
                                    self.config.max_humans, self.config.max_objects)
        feats, mask = feats[None].to(self.device), mask[None].to(self.device)
        return self.encode(normalize(feats, self.mean, self.std, mask), mask), mask


class FrozenAligner:
    """A trained :class:`StoryboardAligner` (``s2c train align``), frozen like :class:`FrozenDecoder`.

    Attributes:
        aligner: the aligner (eval mode, no parameter requires grad).
        checkpoint: its checkpoint folder.
        vqvae_checkpoint, vqvae_fingerprint: the VQ-VAE whose standardised latents its f_γ reads
            (None when it was trained without one).
    """

    def __init__(self, aligner: StoryboardAligner, checkpoint: Path, vqvae_checkpoint: Path | None,
                 vqvae_fingerprint: str | None) -> None:
        self.aligner = _freeze(aligner)
        self.checkpoint, self.vqvae_checkpoint, self.vqvae_fingerprint = checkpoint, vqvae_checkpoint, vqvae_fingerprint

    @classmethod
    def load(cls, run_or_checkpoint_dir: str | Path, device: str | torch.device = "cpu",
             decoder: FrozenDecoder | None = None) -> "FrozenAligner":
        """Load from a ``s2c train align`` run or checkpoint folder; with ``decoder``, check that it
        is the VQ-VAE the aligner was trained against (:meth:`check_decoder`)."""
        folder, info, state = _read_checkpoint(run_or_checkpoint_dir, "align", ())
        latent_dim = info.get("latent_dim")
        aligner = StoryboardAligner(_build_config(AlignConfig, info["model"]), latent_dim)
        prefix = "aligner."
        try:
            aligner.load_state_dict({k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)})
        except RuntimeError as err:
            raise InputFormatError(f"{run_or_checkpoint_dir}: weights do not match its config.json "
                                   f"({str(err).splitlines()[0]})") from None
        vq = info.get("vqvae_checkpoint") or None
        out = cls(aligner.to(device), folder, Path(vq) if vq else None, info.get("vqvae_fingerprint") or None)
        if decoder is not None:
            out.check_decoder(decoder)
        return out

    @property
    def config(self) -> AlignConfig:
        return self.aligner.cfg

    def check_decoder(self, decoder: FrozenDecoder) -> None:
        """Raise :class:`InputFormatError` unless ``decoder`` is the VQ-VAE this aligner was trained on."""
        if self.vqvae_fingerprint is None:
            raise InputFormatError(f"{self.checkpoint}: this aligner was trained without a VQ-VAE "
                                   f"(align.vqvae_checkpoint was empty), so its f_γ cannot read {decoder.checkpoint}")
        if decoder.fingerprint != self.vqvae_fingerprint:
            raise InputFormatError(
                f"{self.checkpoint}: trained against VQ-VAE {self.vqvae_checkpoint} (fingerprint "
                f"{self.vqvae_fingerprint}), given {decoder.checkpoint} (fingerprint {decoder.fingerprint}); "
                f"retrain align on this VQ-VAE or load the one it was trained on")

    def to(self, device: str | torch.device) -> "FrozenAligner":
        self.aligner.to(device)
        return self

    def train(self, mode: bool = True) -> "FrozenAligner":
        """No-op: a frozen aligner never leaves eval mode."""
        return self

    def eval(self) -> "FrozenAligner":
        return self

    def parameters(self) -> Iterator[torch.nn.Parameter]:
        return self.aligner.parameters()

    def encode_2d(self, batch: dict) -> dict[str, torch.Tensor]:
        """:meth:`StoryboardAligner.encode_2d`: embeddings ``kf``/``tr``/``o`` (B, d_e) and the lifts
        ``kf_3d`` (B, K, H, 22, 3), ``tr_3d`` (B, S, P, 3) in world metres."""
        return self.aligner.encode_2d(batch)

    def project_latent(self, z_std: torch.Tensor, entity_mask: torch.Tensor) -> torch.Tensor:
        """f_γ(z̃) (B, d_e) of the standardised latent (Eqs. S34, S35)."""
        return self.aligner.project_latent(z_std, entity_mask)

