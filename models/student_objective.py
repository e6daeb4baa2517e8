"""The student's phase-2 terms (Supp. S2.5.7, S4.3): L_Lyap (S39, S40), L_consist (S53), the
supervised energy surrogates L_Er, and their total with the S54 weights (S49, S55).

Sign convention of the Lyapunov loss. S40 as printed penalises max{0, ∇𝒱 · v + κ‖∇𝒱‖²}: zero
exactly when ∇𝒱 · v <= −κ‖∇𝒱‖², i.e. when 𝒱 decreases along +v. Our sampler moves along −v
(t from 1 to 0, z ← z − Δ v; ``models/sampler.py``), so 𝒱 decreases along the direction the
sampler actually moves when ∇𝒱 · (−v) <= −κ‖∇𝒱‖², and the loss we minimise is

    L_Lyap = E_t [ max{0, κ‖∇_z 𝒱‖² − ∇_z 𝒱 · v_φ}² ].

The gradient of 𝒱 (S39) is assembled by :func:`potential_gradient`: ∇V_ψ directly, the raw
energies' ∇_M Σ λ_r(t) E_r routed to latent space by the Jacobian surrogate B_ρ (or the exact
vector–Jacobian product), and ∇E_lat directly; E_cnt carries the S45 gate (:func:`contact_gate`).

The supervised energy surrogates L_Er (S4.3, :func:`energy_surrogate_loss`) are the guidance
energies themselves evaluated on the decode of the student's clean estimate ẑ_0 = z_t − t v_φ
against targets built from the ground truth and the synthetic storyboard: keyframes and
trajectories in 2D (the drawn storyboard) and 3D (the stored ground-truth K_3D and paths),
contact (E_cnt with the storyboard's contact windows as binary labels, plus the hand–object
gap against the ground truth's), penetration (E_pen via the scene SDF). Gradients reach φ
through the exact decoder (B_ρ serves only the ∇_z of S39).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import WRISTS
from sketch2colab.models.energies import (DEFAULT_CONFIG, EnergyConfig, GuidanceTargets, active_mean,
                                          ctmc_contact_gate, energy_terms, guard_scale, huber)
from sketch2colab.models.energies.terms import MIN_S_3D, hand_object_gaps
from sketch2colab.models.phases import pool_to_latent, state_groups
from sketch2colab.models.sampler import MOTION_KEYS


def lyapunov_loss(grad_potential: torch.Tensor, velocity: torch.Tensor, entity_mask: torch.Tensor,
                  kappa: float) -> torch.Tensor:
    """L_Lyap of Eq. (S40) for a sampler moving along −v (module docstring).

    Args:
        grad_potential: (B, T, V, d) ∇_z 𝒱(z, t).
        velocity: (B, T, V, d) v_φ(z, t | C).
        entity_mask: (B, V) present slots.
        kappa: margin κ > 0.

    Returns:
        scalar, the mean over clips of the squared hinge.
    """
    w = entity_mask[:, None, :, None].to(velocity.dtype)
    dot = (grad_potential * velocity * w).flatten(1).sum(1)  # (B,)
    norm2 = (grad_potential.square() * w).flatten(1).sum(1)
    return F.relu(kappa * norm2 - dot).square().mean()


def _routed(zg: torch.Tensor, motion: dict, energy: torch.Tensor,
            jacobian_transpose: Callable[[torch.Tensor, dict, dict], torch.Tensor] | None) -> torch.Tensor:
    """B ∇_M energy (B, T, V, d): the motion cotangents of Σ_b energy_b routed to the latent by
    B_ρ (``jacobian_transpose``) or, when it is None, the exact vector–Jacobian product."""
    keys = [k for k in MOTION_KEYS if k in motion and motion[k].requires_grad]
    grads = torch.autograd.grad(energy.sum(), [motion[k] for k in keys], retain_graph=True, allow_unused=True)
    grads = {k: torch.zeros_like(motion[k]) if g is None else g for k, g in zip(keys, grads)}
    if jacobian_transpose is not None:
        return jacobian_transpose(zg, motion, grads)
    out = torch.autograd.grad([motion[k] for k in keys], zg, [grads[k] for k in keys], retain_graph=True,
                              allow_unused=True)[0]
    return torch.zeros_like(zg) if out is None else out


def potential_gradient(z: torch.Tensor, entity_mask: torch.Tensor, t: torch.Tensor,
                       residual: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None,
                       decode: Callable[[torch.Tensor, torch.Tensor], dict] | None,
                       raw_energy: Callable[[dict, torch.Tensor], torch.Tensor] | None,
                       jacobian_transpose: Callable[[torch.Tensor, dict, dict], torch.Tensor] | None,
                       latent_energy: Callable[[torch.Tensor], torch.Tensor] | None,
                       lambda_lat: float = 0.1, *,
                       contact_energy: Callable[[dict, torch.Tensor], torch.Tensor] | None = None,
                       contact_gate: torch.Tensor | None = None) -> torch.Tensor:
    """∇_z 𝒱(z, t) of Eq. (S39) = ∇V_ψ + B_ρ ∇_M Σ λ_r(t) E_r + λ_lat ∇E_lat.

    ``residual`` is ``ResidualPotential.gradient`` (its graph kept, so L_Lyap trains ψ); the
    raw and latent terms are constants for the losses (no graph through the decoder or B_ρ).
    Any part may be None (left out).

    The S45 gate: ``raw_energy`` is then the ungated part of Σ λ_r(t) E_r and
    ``contact_energy`` the weighted E_cnt it gates; the gate g (B,) (w_cnt π(contact) +
    w_hold π(hold)) does not depend on z, so ∇_z (g E_cnt) = g ∇_z E_cnt, and that product keeps
    g's graph: L_Lyap trains w_cnt, w_hold and, once π is no longer stop-gradiented, η.
    """
    total = torch.zeros_like(z)
    if residual is not None:
        total = total + residual(z, entity_mask)
    if decode is not None and (raw_energy is not None or contact_energy is not None):
        with torch.enable_grad():
            zg = z.detach().requires_grad_(True)
            motion = decode(zg, entity_mask)
            if raw_energy is not None:
                total = total + _routed(zg, motion, raw_energy(motion, t), jacobian_transpose).detach()
            if contact_energy is not None:
                gate = 1.0 if contact_gate is None else contact_gate.to(z.dtype).view(-1, 1, 1, 1)
                total = total + gate * _routed(zg, motion, contact_energy(motion, t), jacobian_transpose).detach()
    if latent_energy is not None and lambda_lat > 0:
        with torch.enable_grad():
            zg = z.detach().requires_grad_(True)
            total = total + lambda_lat * torch.autograd.grad(latent_energy(zg).sum(), zg)[0].detach()
    return total * entity_mask[:, None, :, None].to(z.dtype)


def window_starts(num_frames: int, length: int, overlap: int) -> list[int]:
    """Starts of the overlapping windows of S53: stride L − L_ov, the last one flush with the clip.

    E.g. N = 120, L = 64, L_ov = 32 -> [0, 32, 56].
    """
    if not 0 <= overlap < length <= num_frames:
        raise ValueError(f"need 0 <= overlap < length <= num_frames, got {overlap}, {length}, {num_frames}")
    starts = list(range(0, num_frames - length + 1, length - overlap))
    if starts[-1] != num_frames - length:
        starts.append(num_frames - length)
    return starts


def consistency_loss(windows: list[torch.Tensor], starts: list[int]) -> torch.Tensor:
    """L_consist of Eq. (S53): mean squared disagreement of consecutive decoded windows where they overlap.

    Args:
        windows: decoded windows M̂^(w), each (B, L, C) (frames on axis 1, motion channels flattened).
        starts: their first frames (:func:`window_starts`).

    Returns:
        scalar: Σ_w Σ_{n ∈ overlap(w)} ‖M̂_n^(w) − M̂_n^(w+1)‖² / Z_cons (Z_cons = overlapping frames × clips).
    """
    total, count = windows[0].new_zeros(()), 0
    length = windows[0].shape[1]
    for (a, wa), (b, wb) in zip(zip(starts, windows), zip(starts[1:], windows[1:])):
        overlap = a + length - b
        if overlap <= 0:
            continue
        diff = wa[:, b - a:] - wb[:, :overlap]  # (B, overlap, C)
        total = total + diff.square().sum()
        count += overlap * wa.shape[0]
    return total / max(count, 1)


def contact_gate(occupancy: torch.Tensor, contact_window: torch.Tensor, w_cnt: torch.Tensor,
                 w_hold: torch.Tensor, iteration: int | None, cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """The S45 multiplier of E_cnt for each clip from the per-latent-step occupancy.

    E_cnt is one value per clip (the mean over its intended-contact frames, S27), so the gate
    is too: the occupancy of each level (``phases.state_groups``: contact, hold) averaged over
    the latent steps that hold an intended-contact frame of any hand (over all steps in a clip
    without one, where E_cnt is 0 anyway), then ``energies.ctmc_contact_gate``, which applies
    softplus to the unconstrained w's and stops the gradient through π while ``iteration`` <
    ``cfg.pi_detach_iterations``.

    Args:
        occupancy: (B, T_lat, S) π.
        contact_window: (B, H, 2, N) bool, the storyboards' intended contact per hand.
        w_cnt, w_hold: unconstrained 0-d parameters.
        iteration: the student's iteration as the stop-gradient schedule counts it (None: no gradient).
        cfg: supplies ``pi_detach_iterations``.

    Returns:
        (B,) gate.
    """
    b, t_lat, s = occupancy.shape
    groups = state_groups(s)
    levels = torch.stack([occupancy[..., list(groups[name])].sum(-1) if groups[name] else occupancy[..., 0] * 0
                          for name in ("approach", "contact", "hold")], -1)  # (B, T_lat, 3)
    frames = contact_window.any(1).any(1).to(occupancy.dtype)  # (B, N)
    steps = pool_to_latent(frames[..., None], t_lat)[..., 0] > 0  # (B, T_lat)
    steps = torch.where(steps.any(1, keepdim=True), steps, torch.ones_like(steps)).to(occupancy.dtype)
    per_clip = (levels * steps[..., None]).sum(1) / steps.sum(1, keepdim=True)  # (B, 3)
    return ctmc_contact_gate(per_clip, w_cnt, w_hold, iteration, cfg, contact_state=1, hold_state=2)


@dataclass(frozen=True)
class EnergySurrogateWeights:
    """λ_r of the supervised energy surrogates L_Er in S49 / S55 (the paper gives no values).

    Ours: the maxima of the guidance schedule S50–S52 as constants (keyframes λ_key^max = 1,
    trajectories λ_tr^max = 1, penetration as a physics term λ_phys^max = 0.1), and E_int's
    constant weight 1 for the contact terms. 0 leaves a term out.

    Attributes:
        key_2d, key_3d: E_key^2D / E_key^3D of the prediction against the synthetic storyboard's
            2D keyposes and the ground-truth 3D keyposes (S22, S23).
        tr_2d, tr_3d: E_tr^2D / E_tr^3D against the drawn strokes and the ground-truth 3D paths (S24, S25).
        contact: E_cnt with the storyboard's binary contact labels (its intended-contact windows, S27).
        contact_distance: Huber (δ of S26) of the predicted minus the ground-truth hand–object
            gap over every frame, in s_3D units ("approximate distances" of S4.3).
        penetration: E_pen against the scene SDF (ground, object grids, other bodies; S30).
    """

    key_2d: float = 1.0
    key_3d: float = 1.0
    tr_2d: float = 1.0
    tr_3d: float = 1.0
    contact: float = 1.0
    contact_distance: float = 1.0
    penetration: float = 0.1

    def __post_init__(self) -> None:
        bad = {k: v for k, v in self.__dict__.items() if not v >= 0}
        if bad:
            raise ConfigError(f"student.objective.energy_surrogates: weights must be >= 0, got {bad}")


_SURROGATE_TERMS = (("key_2d", "key_2d"), ("key_3d", "key_3d"), ("tr_2d", "tr_2d"), ("tr_3d", "tr_3d"),
                    ("contact", "cnt"), ("penetration", "pen"))


def contact_distance_loss(predicted: dict, truth: dict, targets: GuidanceTargets,
                          cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """(B,) mean over real hands and frames of ψ_δ((gap_pred − gap_true) / s_3D), 0 without objects.

    Gaps are ``energies.terms.hand_object_gaps`` (hand surface to the nearest object, metres).
    """
    pos = predicted["positions"]
    if targets.grids is None or "object_poses" not in predicted:
        return pos.flatten(1)[:, :0].sum(1)
    gap = hand_object_gaps(pos, predicted["object_poses"], targets)  # (B, H·2, N)
    with torch.no_grad():
        true_gap = hand_object_gaps(truth["positions"].to(pos.dtype), truth["object_poses"].to(pos.dtype), targets)
    s_3d = guard_scale(targets.s_3d, MIN_S_3D).view(-1, 1, 1)
    active = (targets.human_mask.repeat_interleave(len(WRISTS), 1)[..., None]
              & targets.object_mask.any(1)[:, None, None]).expand_as(gap)
    return active_mean(huber((gap - true_gap) / s_3d, cfg.delta), active)


def energy_surrogate_loss(predicted: dict, truth: dict, targets: GuidanceTargets, weights: EnergySurrogateWeights,
                          cfg: EnergyConfig = DEFAULT_CONFIG) -> tuple[torch.Tensor, dict[str, float]]:
    """Σ_r λ_r L_Er of S49: the supervised energy surrogates of S4.3 on a predicted motion.

    Args:
        predicted: decoded motion of the student's clean estimate ẑ_0 = z_t − t v (the keys of
            ``energies.energy_terms``), differentiable.
        truth: the clip's ground-truth motion (``positions`` (B, H, N, 22, 3), ``object_poses``
            (B, O, N, 7)) for the contact distances.
        targets: the batch's guidance targets with the ground-truth 3D proxies (what
            ``build_guidance_targets`` gives from the storyboards' stored K_3D and 3D paths).
        weights: λ_r.
        cfg: the energies' constants.

    Returns:
        the scalar (mean over clips) and each unweighted term's batch mean (``er_<name>``).
    """
    terms = energy_terms(predicted, targets, cfg)
    loss, parts = predicted["positions"].new_zeros(()), {}
    for key, name in _SURROGATE_TERMS:
        value = terms[name].mean()
        parts[f"er_{key}"] = float(value.detach())
        loss = loss + getattr(weights, key) * value
    if weights.contact_distance > 0:
        value = contact_distance_loss(predicted, truth, targets, cfg).mean()
        parts["er_contact_distance"] = float(value.detach())
        loss = loss + weights.contact_distance * value
    return loss, parts
