"""The student's phase 2 (Supp. S4.2, S4.3): the full objective S49 / S55 on one batch.

    L = L_RF + λ_dist L_distill                                  (phase 1, ``FlowStudent.phase1_loss``)
      + λ_Lyap L_Lyap      (S39, S40; ∇𝒱 = ∇V_ψ + B_ρ ∇_M Σ λ_r(t) E_r (S45-gated E_cnt) + λ_lat ∇E_lat)
      + λ_CTMC L_CTMC      (S46 on the batch's RF paths, η trained jointly; only with a CTMC run)
      + λ_lat L_lat        (S34 on f_γ(ẑ_0), the frozen aligner's latent head and 3D embeddings)
      + λ_cons L_consist   (S53, windows of L frames overlapping by L_ov)
      + Σ_r λ_r L_Er       (S4.3's supervised energy surrogates, ``student_objective.energy_surrogate_loss``)
      + λ_V L_V            (V_ψ's energy matching, ``models/potential.py``; ours, see below)

with ẑ_0 = z_t − t v_φ the student's clean estimate at the same (z_t, t) as L_RF.

What trains what. φ (the student) gets every term but L_CTMC and L_V. ψ (V_ψ) gets L_Lyap and
L_V: S39 says V_ψ is "trained by energy-equilibrium matching"; L_Lyap alone would let ψ drive
∇V_ψ to zero, so L_V trains it alongside (weight λ_V, ours: the paper gives none). η (the CTMC)
gets L_CTMC and, once π is no longer stop-gradiented, the student's losses through π (S44
mixing, S45 gate). w_cnt, w_hold (S45) get L_Lyap through the gated E_cnt.

The π stop-gradient schedule (S45: "for the first 10k student iterations"). It is counted from
the first phase-2 step: the CTMC joins training in phase 2 (S4.2: pretrained "before jointly
training with the student"), so counted from step 0 it would end inside phase 1 (200k steps)
and change nothing. In phase 1 the pretrained CTMC gives π without gradient and η is not trained.

L_consist reading (S53: "encode each window into latents, run the student to produce decoded
windows"). Each window of the clip's features is encoded by the frozen VQ-VAE on its own; its
noisy state uses the same t and the same noise z_1 cut to the window's latent steps (so the
windows differ only by what the encoder and the student see), and the student runs with the
null condition: the storyboard is a whole-clip condition (keyframe locations in [0, N],
trajectory intervals) that a window cannot be given as is; CFG dropout trains that condition.

Targets. Raw energies (L_Lyap) and L_Er use :func:`build_guidance_targets` from the batch's
storyboards with their stored 3D targets (the ground truth the training data has; the sampler
swaps in the aligner's lifts). Energy constants are ``energies.DEFAULT_CONFIG``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping

import torch
from torch import nn

from sketch2colab.datasets.motion import MotionClip
from sketch2colab.models.align import condition_masks, latent_energy, latent_loss
from sketch2colab.models.ctmc import CTMC, PathRollout, ctmc_loss, grid_index, path_rollout
from sketch2colab.models.energies import (DEFAULT_CONFIG, GuidanceTargets, build_guidance_targets, energy_terms,
                                          gate_parameter, total_energy)
from sketch2colab.models.flow import clean_estimate, interpolate
from sketch2colab.models.phases import pool_to_latent
from sketch2colab.models.potential import PotentialConfig, ResidualPotential
from sketch2colab.models.student import FlowStudent
from sketch2colab.models.student_objective import (EnergySurrogateWeights, consistency_loss, contact_gate,
                                                   energy_surrogate_loss, lyapunov_loss, potential_gradient,
                                                   window_starts)
from sketch2colab.pipelines.training.generation_data import FrozenInputs
from sketch2colab.storyboard.types import Storyboard


class Phase2Parts(nn.Module):
    """What phase 2 trains beside the student: V_ψ, the CTMC (η) and the S45 gate weights.

    Held as the student's ``training_only`` submodule (``harness.TRAINING_ONLY``): optimised,
    averaged and resumed with it, saved apart from the student's inference weights.

    Attributes:
        potential: V_ψ.
        ctmc: the CTMC loaded from the pretraining run, or None (no CTMC run named).
        w_cnt, w_hold: unconstrained 0-d parameters; the gate uses softplus(w) >= 0 (S45).
    """

    def __init__(self, latent_dim: int, potential: PotentialConfig, ctmc: CTMC | None, gate_init: float) -> None:
        super().__init__()
        self.potential = ResidualPotential(latent_dim, potential)
        self.ctmc = ctmc
        self.w_cnt = nn.Parameter(torch.tensor(gate_parameter(gate_init)))
        self.w_hold = nn.Parameter(torch.tensor(gate_parameter(gate_init)))

    def gate_weights(self) -> dict[str, float]:
        """The current w_cnt, w_hold >= 0 (after softplus)."""
        return {name: float(nn.functional.softplus(getattr(self, name).detach())) for name in ("w_cnt", "w_hold")}


@dataclass
class BatchContext:
    """What phase 2 needs of one batch beside the latents: targets, embeddings, CTMC inputs.

    Attributes:
        targets: the guidance targets of the batch's storyboards (module docstring).
        s2d, s3d: the frozen aligner's 2D / 3D storyboard embeddings per condition, (B, d_e) each.
        present: (B,) bool per condition (``align.condition_masks``).
        contact_window: (B, H, 2, N) bool.
        truth: ground-truth ``positions`` (B, H, N, 22, 3) and ``object_poses`` (B, O, N, 7).
    """

    targets: GuidanceTargets
    s2d: dict[str, torch.Tensor]
    s3d: dict[str, torch.Tensor]
    present: dict[str, torch.Tensor]
    contact_window: torch.Tensor
    truth: dict[str, torch.Tensor]


class TargetBuilder:
    """Guidance targets for batches of clip ids, from the storyboards and object tables of a split."""

    def __init__(self, frozen: FrozenInputs, objects: Mapping) -> None:
        self.frozen, self.objects = frozen, objects
        self.clips: dict[str, tuple[Storyboard, tuple[str, ...]]] = {}

    def add(self, clips: list[MotionClip], storyboards: Mapping[str, Storyboard]) -> None:
        """Register the clips (and their storyboards) a loader can yield."""
        for clip in clips:
            if clip.clip_id in storyboards:
                self.clips[clip.clip_id] = (storyboards[clip.clip_id], tuple(clip.object_names))

    def context(self, batch: dict) -> BatchContext:
        """The :class:`BatchContext` of a collated batch (on the batch's device)."""
        device = batch["entity_mask"].device
        boards = [self.clips[c][0] for c in batch["clip_id"]]
        names = [self.clips[c][1] for c in batch["clip_id"]]
        d = self.frozen.decoder.config
        targets = build_guidance_targets(boards, self.objects or None, names, d.max_humans, d.max_objects,
                                         device=device)
        with torch.no_grad():
            s2d, s3d = self.frozen.aligner.encode_2d(batch), self.frozen.aligner.encode_3d(batch)
        window = batch["contact_window"] if "contact_window" in batch else targets.contact_window
        return BatchContext(targets, s2d, s3d, condition_masks(batch), window,
                            {"positions": batch["positions"], "object_poses": batch["object_poses"]})


@dataclass
class PathDraw:
    """The batch's RF paths and, with a CTMC, its rollout and π at each clip's own t."""

    t: torch.Tensor
    z1: torch.Tensor
    rollout: PathRollout | None = None
    pi: torch.Tensor | None = None


def draw_ctmc(ctmc: CTMC | None, decode, z0: torch.Tensor, path: tuple[torch.Tensor, torch.Tensor],
              mask: torch.Tensor, window: torch.Tensor, train_eta: bool, pi_gradient: bool) -> PathDraw:
    """The CTMC rollout along the batch's straight paths (S43 on the CTMC grid) and π(t_b) (S44).

    Args:
        ctmc: the trainable CTMC or None.
        decode: the frozen decoder's ``decode``.
        z0: (B, T, V, d) encoded clips; path: (t (B,), z_1 (B, T, V, d)).
        mask: (B, V); window: (B, H, 2, N) contact windows.
        train_eta: build the rollout's graph (L_CTMC trains η: phase 2).
        pi_gradient: let π carry that graph into the student's losses (after the stop-gradient steps).
    """
    t, z1 = path
    if ctmc is None:
        return PathDraw(t, z1)
    keep = mask[:, None, :, None].to(z0.dtype)
    with torch.autocast(z0.device.type, enabled=False), torch.set_grad_enabled(train_eta):
        rollout = path_rollout(ctmc, decode, z0.float(), (z1 * keep).float(), mask, window)
    pi = rollout.at_index(grid_index(t, ctmc.cfg).to(z0.device))
    return PathDraw(t, z1, rollout, pi if pi_gradient else pi.detach())


def consistency_term(student: FlowStudent, frozen: FrozenInputs, batch: dict, draw: PathDraw,
                     window: int, overlap: int) -> torch.Tensor:
    """L_consist of S53 (module docstring): decoded windows' disagreement where they overlap."""
    mask, features = batch["entity_mask"], batch["features"]  # features (B, V, N, D)
    n = features.shape[2]
    starts = window_starts(n, window, overlap)
    t_lat = draw.z1.shape[1]
    ratio = n // t_lat
    human = mask[:, :frozen.decoder.config.max_humans].to(features.dtype)[:, :, None, None, None]
    decoded = []
    for s in starts:
        z0 = frozen.decoder.encode(features[:, :, s:s + window], mask)  # (B, L / r, V, d)
        z1 = draw.z1[:, s // ratio:(s + window) // ratio]
        pi = None if draw.pi is None else draw.pi[:, s // ratio:(s + window) // ratio]
        zt = interpolate(z0, z1, draw.t) * mask[:, None, :, None].to(z0.dtype)
        v = student.velocity(zt, draw.t, None, mask, pi)
        positions = frozen.decoder.decode(clean_estimate(zt, draw.t, v), mask)["positions"] * human
        decoded.append(positions.permute(0, 2, 1, 3, 4).flatten(2))  # (B, H, L, 22, 3) -> (B, L, H·66)
    return consistency_loss(decoded, starts)


def lyapunov_term(parts: Phase2Parts, frozen: FrozenInputs, ctx: BatchContext, zt: torch.Tensor, t: torch.Tensor,
                  v: torch.Tensor, mask: torch.Tensor, pi: torch.Tensor | None, jacobian_transpose,
                  lambda_lat: float, kappa: float, gate_iteration: int, stop_grad_steps: int
                  ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """L_Lyap (S40) at (z_t, t) with ∇𝒱 of S39 and the S45-gated E_cnt; returns it and the gate."""
    targets, decoder, aligner = ctx.targets, frozen.decoder, frozen.aligner

    def ungated(motion: dict, tt: torch.Tensor) -> torch.Tensor:
        terms = energy_terms(motion, targets)
        return total_energy({k: e for k, e in terms.items() if k != "cnt"}, tt)

    def contact(motion: dict, tt: torch.Tensor) -> torch.Tensor:  # λ_int E_cnt (the total's weighting)
        return total_energy({"cnt": energy_terms(motion, targets)["cnt"]}, tt)

    def lat(z: torch.Tensor) -> torch.Tensor:  # Eq. (S35)
        return latent_energy(aligner.project_latent(z, mask), ctx.s2d, ctx.present)

    gate = None  # no CTMC: E_cnt ungated, as the sampler without a CTMC run
    if pi is not None:
        cfg = dataclasses.replace(DEFAULT_CONFIG, pi_detach_iterations=stop_grad_steps)
        gate = contact_gate(pi, ctx.contact_window, parts.w_cnt, parts.w_hold, gate_iteration, cfg)
    grad = potential_gradient(zt, mask, t, parts.potential.gradient, decoder.decode, ungated, jacobian_transpose,
                              lat, lambda_lat, contact_energy=contact, contact_gate=gate)
    return lyapunov_loss(grad, v, mask, kappa), gate


def ctmc_term(ctmc: CTMC, draw: PathDraw, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
    """L_CTMC (S46) of the batch's rollout against its pseudo-labels (float32, like pretraining)."""
    rollout = draw.rollout
    targets = pool_to_latent(batch["phase_targets"].float(), rollout.occupancy.shape[2])
    with torch.autocast(draw.t.device.type, enabled=False):
        loss, parts = ctmc_loss(rollout.occupancy, rollout.rates, targets, ctmc.cfg)
    return loss, {f"ctmc_{k}": v for k, v in parts.items()}


def supervised_terms(frozen: FrozenInputs, ctx: BatchContext, z0_hat: torch.Tensor, mask: torch.Tensor,
                     weights: EnergySurrogateWeights) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
    """(L_lat of S34 on f_γ(ẑ_0), Σ_r λ_r L_Er on D(ẑ_0), their logged parts)."""
    a = frozen.aligner.cfg
    l_lat = latent_loss(frozen.aligner.project_latent(z0_hat, mask), ctx.s3d, ctx.present, a.temperature,
                        a.lambda_nce)
    predicted = frozen.decoder.decode(z0_hat, mask)
    l_er, parts = energy_surrogate_loss(predicted, ctx.truth, ctx.targets, weights)
    return l_lat, l_er, parts
