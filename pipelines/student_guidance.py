"""The guided student's parts of Algorithm S1 (Supp. S4.4; Eqs. S36–S38, S43–S45, S50–S52).

A student checkpoint names the runs its sampler uses (``student.ctmc_checkpoint``,
``student.surrogate_checkpoint``, recorded resolved in its ``config.json``).
:meth:`GuidanceRuns.load` loads them for the sampling settings (``SamplingDefaults.guidance``)
and checks them against the student's VQ-VAE and phase count; :func:`guided_parts` turns one
batch of storyboards into the energy, Jacobian and CTMC callables of ``models/sampler.py``:

    raw energy   Σ_r λ_r(t) E_r(D(z)) of ``models.energies`` (time weights S50–S52) on targets
                 built from the storyboards alone (``build_guidance_targets``), their 3D proxies
                 swapped for the aligner's lifts (``GuidanceTargets.with_lifted``; the oracle
                 diagnostic keeps the stored ones); E_cnt gated per frame by π (S45,
                 ``phases.frame_contact_gate``) unless the gate is switched off
    Jacobian     B_ρ (``FrozenSurrogate``; the decode then runs without autograd) or the exact
                 VJP through D (``guidance.jacobian``)
    CTMC         ``FrozenCTMC.step_for`` with the storyboards' contact windows, every
                 ``guidance.ctmc_stride`` steps (S43); S is the CTMC run's

What the sampler used is :meth:`GuidanceRuns.describe` (written to the generated folder's info).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.models.ctmc_api import FrozenCTMC
from sketch2colab.models.decoder_api import FrozenDecoder
from sketch2colab.models.energies import (DEFAULT_CONFIG, GuidanceTargets, build_guidance_targets,
                                          energy_terms, total_energy)
from sketch2colab.models.phases import frame_contact_gate
from sketch2colab.models.sampler import GuidanceConfig, SamplerParts
from sketch2colab.pipelines.training.stage_surrogate import FrozenSurrogate
from sketch2colab.storyboard.types import Storyboard


@dataclass
class GuidanceRuns:
    """The CTMC and surrogate runs one student samples with (None: not used).

    Attributes:
        ctmc: the frozen CTMC, None without one (none named, ``guidance.ctmc = false``, or S = 1).
        surrogate: the frozen B_ρ, None for ``guidance.jacobian = exact``.
        ctmc_path, surrogate_path: their run folders ("" when not used).
    """

    ctmc: FrozenCTMC | None
    surrogate: FrozenSurrogate | None
    ctmc_path: str = ""
    surrogate_path: str = ""

    @classmethod
    def load(cls, folder: Path, info: Mapping, decoder: FrozenDecoder, guidance: GuidanceConfig,
             num_phases: int, device: torch.device | str = "cpu") -> "GuidanceRuns":
        """Load the runs ``info`` (the student checkpoint's config.json) names, as ``guidance`` asks.

        Raises:
            InputFormatError: ``jacobian = surrogate`` without a surrogate run; a run trained on
                another VQ-VAE; a CTMC whose S differs from the student's phase sub-fields.
        """
        surrogate, surrogate_path = None, ""
        if guidance.jacobian == "surrogate":
            surrogate_path = str(info.get("surrogate_checkpoint") or "")
            if not surrogate_path:
                raise InputFormatError(f"{folder}: sampling.guidance.jacobian = surrogate, but this student names no "
                                       f"surrogate run (student.surrogate_checkpoint); sample with --set "
                                       f"guidance.jacobian=exact or retrain the student naming a `s2c train surrogate` run")
            surrogate = FrozenSurrogate.load(surrogate_path, decoder, device)
        ctmc, ctmc_path = None, str(info.get("ctmc_checkpoint") or "") if guidance.ctmc else ""
        if ctmc_path:
            ctmc = FrozenCTMC.load(ctmc_path, device)
            ctmc.check_decoder(decoder.fingerprint)
            if num_phases > 1 and ctmc.num_states != num_phases:
                raise InputFormatError(f"{folder}: the student has {num_phases} phase sub-fields but its CTMC run "
                                       f"{ctmc_path} has S = {ctmc.num_states} states; train the student with "
                                       f"student.model.num_phases = {ctmc.num_states}")
            if ctmc.num_states == 1:
                ctmc, ctmc_path = None, ""
        return cls(ctmc, surrogate, ctmc_path, surrogate_path)

    @property
    def num_states(self) -> int:
        """S of the CTMC used (1: none)."""
        return self.ctmc.num_states if self.ctmc is not None else 1

    def describe(self, guidance: GuidanceConfig) -> dict:
        """What the sampler uses, for the generated folder's info.json."""
        return {"surrogate_checkpoint": self.surrogate_path, "ctmc_checkpoint": self.ctmc_path,
                "num_states": self.num_states, "contact_gate_used": guidance.contact_gate and self.ctmc is not None}


def storyboard_targets(storyboards: Sequence[Storyboard], objects: Mapping, object_names: Sequence[Sequence[str]],
                       lifted: Mapping[str, torch.Tensor] | None, slot_mask: torch.Tensor, max_humans: int,
                       max_objects: int, device: torch.device | str) -> GuidanceTargets:
    """The energies' targets from the storyboards alone, with the aligner's 3D lifts.

    Args:
        storyboards, objects, object_names: the batch (``SampleRequest``).
        lifted: ``aligner.encode_2d(batch)`` (``kf_3d`` (B, K, H, 22, 3), ``tr_3d`` (B, S, P, 3)),
            or None to keep the storyboards' stored 3D targets (the oracle diagnostic).
        slot_mask: (B, S) the batch's ``tr_mask``.
        max_humans, max_objects: the decoder's slots.
        device: of the tensors.
    """
    targets = build_guidance_targets(storyboards, objects or None, object_names, max_humans, max_objects,
                                     device=device)
    if lifted is None:
        return targets
    return targets.with_lifted(lifted["kf_3d"].float(), lifted["tr_3d"].float(), slot_mask)


def raw_energy_fn(targets: GuidanceTargets, guidance: GuidanceConfig):
    """raw_energy(motion, t, π) -> (B,) Σ_r λ_r(t) E_r with E_cnt gated per frame by π (S45)."""
    def raw_energy(motion: dict, t: torch.Tensor, pi: torch.Tensor | None) -> torch.Tensor:
        gate = None if pi is None else frame_contact_gate(pi, targets.num_frames, guidance.w_cnt, guidance.w_hold)
        terms = energy_terms(motion, targets, DEFAULT_CONFIG, gate)  # (S22)–(S33), (S45)
        return total_energy(terms, t, DEFAULT_CONFIG)  # (S50)–(S52)

    return raw_energy


def guided_parts(parts: SamplerParts, runs: GuidanceRuns, targets: GuidanceTargets,
                 guidance: GuidanceConfig) -> SamplerParts:
    """``parts`` (velocity, decode, E_lat, distances) with the raw energy, Jacobian and CTMC added."""
    mask = parts.entity_mask
    parts.raw_energy = raw_energy_fn(targets, guidance)
    if runs.surrogate is not None:
        surrogate = runs.surrogate

        def jacobian_transpose(z: torch.Tensor, motion: dict, grads: dict) -> torch.Tensor:
            return surrogate(z, motion, grads, mask)  # B_ρ ∇_M E (S36)

        parts.jacobian_transpose, parts.decode_without_graph = jacobian_transpose, True
    if runs.ctmc is not None:
        parts.ctmc_step = runs.ctmc.step_for(mask, targets.contact_window, guidance.ctmc_stride)  # (S43)
        parts.num_states = runs.ctmc.num_states
    return parts
