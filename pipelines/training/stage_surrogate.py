"""``s2c train surrogate``: the Jacobian surrogate B_ρ ≈ (∂D/∂z)ᵀ (Supp. S2.5.6, S3: Eqs. S36, S47, S48).

Reads motion + storyboard shards (whole clips of ``data.window_frames`` = N frames, as the
sampler generates them) and the frozen VQ-VAE and alignment runs named in the config (the
aligner is only checked against the VQ-VAE: B_ρ depends on the decoder alone). Each step:

1. states where the sampler uses B_ρ: z_t = (1 − t) z_0 + t z_1 (Eq. S4), z_0 the frozen
   VQ-VAE's encoding of the clip (``FrozenDecoder.encode``), z_1 ~ N(0, I) at present slots,
   t ~ U(0, 1), one t per clip;
2. ``num_probes`` cotangent probes u ~ N(0, σ_u² I) on the decoded motion (positions, 6D
   rotations, object poses, anchors), g_exact = ∇_z ⟨u, D(z_t)⟩ by autograd through the frozen
   decoder (Eq. S47);
3. L_B = mean ‖B_ρ u − g_exact‖² + λ_tv TV(B_ρ) (Eq. S48; the rank term is identically 0 for the
   factorised B_ρ: ``models/surrogate.py``).

Evaluation on val, with fixed states (t ∈ :data:`EVAL_TS`, fixed z_1) and fixed probes: the mean
cosine between B_ρ u and g_exact per t (``cosine_t0.1`` ...) and overall (``probe_cosine``), and
the relative squared error ‖B_ρ u − g‖² / ‖g‖² (``rel_err``). ``benchmarks/surrogate.py`` measures
B_ρ on the real guidance energies instead of random probes.

Checkpoints hold only B_ρ's weights; ``config.json`` names the VQ-VAE and align runs with their
fingerprints. :class:`FrozenSurrogate` loads a run for the sampler and refuses a VQ-VAE whose
fingerprint differs from the one B_ρ was trained against.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import torch
from safetensors.torch import load_file
from torch import nn
from torch.utils.data import DataLoader

from sketch2colab.datasets.anchors import NUM_ANCHORS
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.models.flow import interpolate
from sketch2colab.models.sampler import MOTION_KEYS, exact_jacobian_transpose
from sketch2colab.models.surrogate import (JacobianSurrogate, SurrogateConfig, batch_cosine, motion_probes,
                                           surrogate_loss)
from sketch2colab.pipelines.config import config_from_dict, config_to_dict
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.generation_data import FrozenInputs, storyboard_loader
from sketch2colab.pipelines.training.harness import TrainConfig, latest_checkpoint

EVAL_TS = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True)
class SurrogateStageConfig:
    """``[surrogate]``: ``[surrogate.model]`` (B_ρ's structure), ``[surrogate.train]``, the probes
    and TV weight of Eq. (S48), and the frozen runs it reads.

    Attributes:
        num_probes: cotangent probes per clip and iteration (S3: 4).
        sigma_u: σ_u of the probes u ~ N(0, σ_u² I) (not in the paper; it scales L_B's fit term
            by σ_u² and does not move its minimiser).
        lambda_tv: λ_tv of Eq. (S48) (not in the paper).
        probe_weights: relative σ of the probes on positions, rotations_6d, object_poses and
            object_anchors (``models.sampler.MOTION_KEYS`` order). (1, 1, 1, 1) is S47's isotropic
            N(0, σ_u² I); other values are a deviation that weights L_B's Frobenius fit towards the
            motion channels the guidance energies act on (``benchmarks/surrogate.py`` measures
            both). Validation always uses isotropic probes.
    """

    model: SurrogateConfig = field(default_factory=SurrogateConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(out_dir="runs/tiny/surrogate", lr=5e-4))
    vqvae_checkpoint: str = "runs/tiny/vqvae"
    align_checkpoint: str = "runs/tiny/align"
    num_probes: int = 4
    sigma_u: float = 1.0
    lambda_tv: float = 1e-3
    probe_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "probe_weights", tuple(float(w) for w in self.probe_weights))
        if len(self.probe_weights) != len(MOTION_KEYS) or min(self.probe_weights) < 0 or max(self.probe_weights) <= 0:
            raise ConfigError(f"surrogate.probe_weights needs {len(MOTION_KEYS)} values >= 0 (not all 0) for "
                              f"{', '.join(MOTION_KEYS)}, got {self.probe_weights}")
        if self.num_probes < 1:
            raise ConfigError(f"surrogate.num_probes must be >= 1, got {self.num_probes}")
        if not self.sigma_u > 0:
            raise ConfigError(f"surrogate.sigma_u must be > 0, got {self.sigma_u}")
        if not self.lambda_tv >= 0:
            raise ConfigError(f"surrogate.lambda_tv must be >= 0, got {self.lambda_tv}")


def build_surrogate(config: SurrogateConfig, decoder: FrozenDecoder) -> JacobianSurrogate:
    """B_ρ sized for the frozen decoder's latent space (d, slots, s = 2 ** num_down)."""
    c = decoder.config
    return JacobianSurrogate(config, c.latent_dim, c.max_humans, c.max_objects, 2 ** c.num_down, NUM_ANCHORS)


def rf_states(z0: torch.Tensor, entity_mask: torch.Tensor, t: torch.Tensor,
              generator: torch.Generator | None = None) -> torch.Tensor:
    """z_t = (1 − t) z_0 + t z_1 (Eq. S4), z_1 ~ N(0, I) at present slots (0 at absent ones)."""
    device = generator.device if generator is not None else z0.device
    z1 = torch.randn(z0.shape, generator=generator, device=device).to(z0)
    return interpolate(z0, z1 * entity_mask[:, None, :, None].to(z0.dtype), t)


class SurrogateStage:
    """The B_ρ training stage (see :class:`~.harness.Stage`)."""

    name = "surrogate"

    def __init__(self, data: DataConfig, config: SurrogateStageConfig) -> None:
        self.data, self.config, self.train = data, config, config.train
        self.frozen = FrozenInputs.load(config.vqvae_checkpoint, config.align_checkpoint, "surrogate")
        self.frozen.check_data(data)

    def build_model(self) -> nn.Module:
        return build_surrogate(self.config.model, self.frozen.decoder)

    def build_loader(self, split: str, rank: int = 0, world: int = 1) -> DataLoader:
        return storyboard_loader(self.data, self.frozen, self.train, split, rank, world)

    def _states(self, batch: dict, t: torch.Tensor, generator: torch.Generator | None = None):
        """(z_t requiring grad, D(z_t)) for the batch's clips at times t (B,)."""
        decoder, mask = self.frozen.to(batch["features"].device).decoder, batch["entity_mask"]
        with torch.no_grad():
            z0 = decoder.encode(batch["features"], mask)
        z = rf_states(z0, mask, t, generator).requires_grad_(True)
        with torch.enable_grad():
            return z, decoder.decode(z, mask)

    def train_step(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        mask, c = batch["entity_mask"], self.config
        z, motion = self._states(batch, torch.rand(mask.shape[0], device=mask.device))
        sigma = {k: c.sigma_u * w for k, w in zip(MOTION_KEYS, c.probe_weights)}
        return surrogate_loss(_unwrap(model), z, motion, mask, c.num_probes, sigma, c.lambda_tv, apply=model)

    @torch.no_grad()
    def evaluate(self, model: nn.Module, loader: DataLoader) -> dict[str, float]:
        surrogate = _unwrap(model)
        gen = torch.Generator().manual_seed(1234)
        sums: dict[str, float] = {f"cosine_t{t}": 0.0 for t in EVAL_TS}
        sums["rel_err"], count = 0.0, 0
        for batch in loader:
            device = next(surrogate.parameters()).device
            batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
            mask, b = batch["entity_mask"], batch["entity_mask"].shape[0]
            for t_value in EVAL_TS:
                with torch.enable_grad():
                    z, motion = self._states(batch, torch.full((b,), t_value, device=device), gen)
                    u = motion_probes(motion, mask, surrogate.max_humans, self.config.sigma_u, gen)
                    g = exact_jacobian_transpose(z, motion, u)
                pred = surrogate(z.detach(), motion, u, mask)
                sums[f"cosine_t{t_value}"] += float(batch_cosine(pred, g).sum())
                sums["rel_err"] += float(((pred - g).flatten(1).square().sum(1)
                                          / g.flatten(1).square().sum(1).clamp_min(1e-12)).sum())
            count += b
        if not count:
            return {}
        out = {k: v / count for k, v in sums.items()}
        out["rel_err"] /= len(EVAL_TS)
        out["probe_cosine"] = sum(out[f"cosine_t{t}"] for t in EVAL_TS) / len(EVAL_TS)
        return out

    @staticmethod
    def describe(metrics: dict[str, float]) -> str:
        if "probe_cosine" not in metrics:
            return "no val figures (the val split has no storyboard clips)"
        per_t = ", ".join(f"t={t}: {metrics[f'cosine_t{t}']:.3f}" for t in EVAL_TS)
        return (f"val cosine(B_ρ u, ∇_z<u, D(z)>) on random probes: {metrics['probe_cosine']:.3f} ({per_t}); "
                f"relative squared error {metrics['rel_err']:.3f}")

    def save_checkpoint(self, model: nn.Module, folder: Path) -> None:
        m = _unwrap(model)
        atomic_write_json(folder / "config.json", {
            "stage": self.name, "model": config_to_dict(self.config.model), "data": config_to_dict(self.data),
            "train": config_to_dict(self.train), "num_probes": self.config.num_probes,
            "sigma_u": self.config.sigma_u, "lambda_tv": self.config.lambda_tv,
            "probe_weights": list(self.config.probe_weights),
            "shape": {"latent_dim": m.latent_dim, "max_humans": m.max_humans, "max_objects": m.max_objects,
                      "stride": m.stride, "num_anchors": m.num_anchors},
            **self.frozen.describe()})


class FrozenSurrogate:
    """A trained B_ρ for sampling: eval mode, no parameter requires grad, ``train()`` a no-op.

    Calling it is the sampler's ``jacobian_transpose(z, motion, grads)`` slot (plus the optional
    ``entity_mask``); it stays differentiable with respect to its inputs (it is linear in them).
    """

    def __init__(self, model: JacobianSurrogate, info: dict, folder: Path) -> None:
        self.model, self.info, self.folder = model.eval(), info, folder
        for p in self.model.parameters():
            p.requires_grad_(False)

    @classmethod
    def load(cls, run_dir: str | Path, decoder: FrozenDecoder | None = None,
             device: torch.device | str = "cpu") -> "FrozenSurrogate":
        """Load a ``s2c train surrogate`` run (or checkpoint) folder, EMA weights when present.

        Args:
            run_dir: the run or checkpoint folder.
            decoder: the frozen VQ-VAE B_ρ will be used with; None loads the one its config names.
            device: where to put B_ρ.

        Raises:
            InputFormatError: not a surrogate checkpoint, or the VQ-VAE's fingerprint differs from
                the one B_ρ was trained against.
        """
        found = latest_checkpoint(Path(run_dir))
        folder = found if found is not None else Path(run_dir)
        info = _read_info(folder, run_dir)
        if decoder is None:
            decoder = FrozenDecoder.load(info["vqvae_checkpoint"])
        if decoder.fingerprint != info["vqvae_fingerprint"]:
            raise InputFormatError(f"{run_dir}: B_ρ was trained against the VQ-VAE {info['vqvae_checkpoint']} "
                                   f"with fingerprint {info['vqvae_fingerprint']}, this VQ-VAE has "
                                   f"{decoder.fingerprint}; retrain the surrogate on it")
        model = JacobianSurrogate(config_from_dict(SurrogateConfig, info["model"], "model"), **info["shape"])
        weights = folder / ("ema.safetensors" if (folder / "ema.safetensors").is_file() else "model.safetensors")
        model.load_state_dict(load_file(str(weights)))
        return cls(model.to(device), info, folder)

    def train(self, mode: bool = True) -> "FrozenSurrogate":
        """No-op: a frozen surrogate never leaves eval mode."""
        return self

    def to(self, device: torch.device | str) -> "FrozenSurrogate":
        self.model.to(device)
        return self

    def __call__(self, z: torch.Tensor, motion: Mapping[str, torch.Tensor] | None,
                 grads: Mapping[str, torch.Tensor], entity_mask: torch.Tensor | None = None) -> torch.Tensor:
        """B_ρ grads: (B, T_lat, V, d) (:meth:`JacobianSurrogate.forward`)."""
        return self.model(z, motion, grads, entity_mask)


def _read_info(folder: Path, run_dir: str | Path) -> dict:
    path = folder / "config.json"
    if not path.is_file():
        raise InputFormatError(f"{run_dir}: not a training run or checkpoint folder (no config.json); "
                               f"pass the folder `s2c train surrogate` wrote")
    info = json.loads(path.read_text())
    if info.get("stage") != "surrogate":
        raise InputFormatError(f"{run_dir}: checkpoint of stage {info.get('stage')!r}, expected 'surrogate'")
    return info


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
