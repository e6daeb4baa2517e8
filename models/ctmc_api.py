"""The trained CTMC as the sampler and the student use it (Supp. S2.6, S4.4 Algorithm S1 lines 5–9).

``FrozenCTMC.load(run_dir)`` reads a folder written by ``s2c train ctmc`` (a run folder, whose
``latest.json`` it follows, or one checkpoint folder) and gives:

    step_for(entity_mask, contact_window, stride)   the sampler's ctmc_step(pi, z, motion, t, delta)
    occupancy_at(decode, z0, z1, t, ...)            π at each sample's own flow time on its RF path

:func:`load_ctmc` gives the same network trainable (the student's phase 2 trains η jointly);
:func:`occupancy_at` with ``detach=True`` stops gradients through π (the student's first
iterations, S45), and is differentiable in η otherwise.

Shapes: B clips, T_lat latent steps, V = H + O entity slots, d latent channels, N frames,
S states. π is (B, T_lat, S); ``phases.frames_from_latent`` spreads it over frames (B, N, S)
for the per-frame S45 gate, ``phases.contact_probability`` gives π(contact) + π(hold).
"""

from __future__ import annotations

import json
from contextlib import nullcontext
from pathlib import Path
from typing import Callable

import torch
from safetensors.torch import load_file

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.ctmc import CTMC, CTMCConfig, Decode, grid_index, kolmogorov_step, path_rollout

from sketch2colab.models.decoder_api import checkpoint_folder

# ctmc_step(pi, z, motion, t, delta) -> next pi, as ``models/sampler.py`` calls it
CTMCStep = Callable[[torch.Tensor, torch.Tensor, dict, torch.Tensor, float], torch.Tensor]
_WEIGHTS = ("ema.safetensors", "model.safetensors")


def load_ctmc(run_or_checkpoint_dir: str | Path, device: str | torch.device = "cpu") -> tuple[CTMC, dict]:
    """A trainable :class:`CTMC` with a ``s2c train ctmc`` run's weights (EMA when present) and
    feature statistics, and the run's ``config.json``."""
    folder = checkpoint_folder(Path(run_or_checkpoint_dir))
    weights = next((folder / w for w in _WEIGHTS if (folder / w).is_file()), None)
    if weights is None or not (folder / "config.json").is_file():
        raise InputFormatError(f"{run_or_checkpoint_dir}: not a CTMC checkpoint (needs config.json and "
                               f"model weights); run `s2c train ctmc` first")
    info = json.loads((folder / "config.json").read_text())
    if info.get("stage") != "ctmc":
        raise InputFormatError(f"{run_or_checkpoint_dir}: checkpoint of stage {info.get('stage')!r}, expected 'ctmc'")
    ctmc = CTMC(CTMCConfig(**info["model"]), int(info["latent_dim"]), int(info["max_humans"]))
    ctmc.load_state_dict(load_file(str(weights)))
    return ctmc.to(device), info


def make_ctmc_step(ctmc: CTMC, entity_mask: torch.Tensor, contact_window: torch.Tensor,
                   stride: int) -> CTMCStep | None:
    """The sampler's ``ctmc_step`` for one batch (Algorithm S1 line 6, Eq. S43), None for S = 1.

    Each call advances π by ``stride · delta``, the ODE time since the previous update (the
    CTMC grid of ``models/ctmc.py``; for stride 1 the printed step).

    Args:
        ctmc: the CTMC (frozen or trainable).
        entity_mask: (B, V) present slots of the batch.
        contact_window: (B, H, 2, N) bool, the storyboards' contact windows
            (``ctmc_features.storyboard_contact_windows`` per clip, or the guidance targets'
            ``contact_window``).
        stride: s, the sampler's CTMC stride (``GuidanceConfig.ctmc_stride``).

    Returns:
        ctmc_step(pi (B, T_lat, S), z (B, T_lat, V, d), motion = D(z), t (B,), delta) -> π (B, T_lat, S),
        or None when S = 1 (no CTMC: give the sampler ``ctmc_step=None``).
    """
    if ctmc.num_states == 1:
        return None

    def ctmc_step(pi: torch.Tensor, z: torch.Tensor, motion: dict, t: torch.Tensor, delta: float) -> torch.Tensor:
        h = ctmc.features(z, motion, entity_mask, contact_window)
        return kolmogorov_step(pi, ctmc(h), stride * delta)

    return ctmc_step


def occupancy_at(ctmc: CTMC, decode: Decode, z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor,
                 entity_mask: torch.Tensor, contact_window: torch.Tensor, detach: bool = False) -> torch.Tensor:
    """π at each sample's own flow time t along its RF path, as the sampler would have it there.

    The pretraining rollout (``ctmc.path_rollout``: z_t = (1 − t) z_0 + t z_1 on the CTMC grid,
    π from Uniform(S) at t = 1, S43 at every grid point above t), stopped at sample b's index
    ⌊t_b / Δ'⌋ (``ctmc.grid_index``).

    Args:
        ctmc: the CTMC.
        decode: D(z, entity_mask) -> motion (the frozen decoder's ``decode``).
        z0, z1: (B, T_lat, V, d) data latents and the noise of the student's paths.
        t: (B,) flow times in [0, 1].
        entity_mask: (B, V); contact_window: (B, H, 2, N).
        detach: stop gradients through π (S45's first student iterations); the rollout then
            runs without building a graph.

    Returns:
        (B, T_lat, S); S = 1 gives ones.
    """
    if ctmc.num_states == 1:
        return z0.new_ones(z0.shape[0], z0.shape[1], 1)
    index = grid_index(t, ctmc.cfg).to(z0.device)
    with torch.no_grad() if detach else nullcontext():
        rollout = path_rollout(ctmc, decode, z0, z1, entity_mask, contact_window, int(index.min()))
        return rollout.at_index(index)


class FrozenCTMC(torch.nn.Module):
    """A trained CTMC for sampling: eval mode, no gradients, ``train()`` a no-op.

    Attributes:
        ctmc: the frozen :class:`CTMC`.
        info: the run's ``config.json`` (model, labels, data, and the VQ-VAE / align runs with
            their fingerprints).
    """

    def __init__(self, ctmc: CTMC, info: dict) -> None:
        super().__init__()
        self.ctmc, self.info = ctmc, info
        for p in self.ctmc.parameters():
            p.requires_grad_(False)
        super().train(False)

    @classmethod
    def load(cls, run_or_checkpoint_dir: str | Path, device: str | torch.device = "cpu") -> "FrozenCTMC":
        """Load a ``s2c train ctmc`` run or checkpoint folder (EMA weights when present)."""
        return cls(*load_ctmc(run_or_checkpoint_dir, device))

    def train(self, mode: bool = True) -> "FrozenCTMC":
        return self

    @property
    def config(self) -> CTMCConfig:
        return self.ctmc.cfg

    @property
    def num_states(self) -> int:
        return self.ctmc.num_states

    @property
    def vqvae_fingerprint(self) -> str:
        return str(self.info.get("vqvae_fingerprint", ""))

    def check_decoder(self, fingerprint: str) -> None:
        """Raise InputFormatError unless the CTMC was trained on the VQ-VAE with this fingerprint."""
        if fingerprint != self.vqvae_fingerprint:
            raise InputFormatError(f"the CTMC run {self.info.get('train', {}).get('out_dir', '')} was trained on VQ-VAE "
                                   f"{self.info.get('vqvae_checkpoint')} (fingerprint {self.vqvae_fingerprint}), "
                                   f"not on this one ({fingerprint}); retrain it with `s2c train ctmc`")

    def step_for(self, entity_mask: torch.Tensor, contact_window: torch.Tensor, stride: int) -> CTMCStep | None:
        """:func:`make_ctmc_step` for this CTMC."""
        return make_ctmc_step(self.ctmc, entity_mask, contact_window, stride)

    @torch.no_grad()
    def occupancy_at(self, decode: Decode, z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor,
                     entity_mask: torch.Tensor, contact_window: torch.Tensor) -> torch.Tensor:
        """:func:`occupancy_at` (no gradient: the network is frozen)."""
        return occupancy_at(self.ctmc, decode, z0, z1, t, entity_mask, contact_window, detach=True)
