"""Interaction energies: contact, spacing and the CTMC contact gate (Supp. S2.5.4, S2.6).

Designated pairs come as index tensors, one row per pair, padded with an ``active`` mask
(B, P, N) that also encodes when (which frames) each pair is meant to be in contact / apart.
Pair kinds and their distances d_{n,uv} (metres):

* joint–anchor ``[h, j, o, a]``: ‖p_{n,j}^{(h)} − Y_{n,a}^{(o)}‖ (e.g. hand–anchor);
* joint–joint ``[h, j, h', j']``: ‖p_{n,j}^{(h)} − p_{n,j'}^{(h')}‖ (e.g. hand–hand);
* joint–surface ``[h, j, o]``: the signed distance of the joint to object o's SDF;
* contact ``[h, j, o]`` (:func:`contact_distances`): the gap between the body's surface at
  the joint (radius :data:`.body.JOINT_RADII`) and object o's surface: a gripping hand is
  ≈ 0 from the object, while its wrist joint is a hand's half-thickness away;
* spacing (:func:`spacing_distances`): the gap between body h's surface at each joint and
  the nearest other body's capsule surface.

The paper lets d_{n,uv} be "measured along an SDF for object surfaces"; the builder of
:mod:`.targets` designates contact and spacing pairs with these surface gaps, because with
joint centres neither term can be lowest on real motion: a wrist is ≥ 4 cm from what its hand
holds (target m_cnt s_3D ≈ 3 mm), and two people's closest joints are ≥ 6 cm apart while
m_sp s_3D ≈ 1 cm, so E_sp could never fire. Concatenate kinds' (B, P, N) distances along P
before calling the energies.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from sketch2colab.models.energies.body import JOINT_RADII
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import active_mean, safe_norm
from sketch2colab.models.energies.sdf import SDFGrid, body_gaps, grid_sdf, world_to_object

# The deployed S = 3 CTMC's composite states (Supp. S2.6), in this index order.
CTMC_STATES: tuple[str, ...] = ("approach_withdraw", "contact_release", "hold_carry")


def huber(r: torch.Tensor, delta: float) -> torch.Tensor:
    """ψ_δ(r) of Eq. (S26): r²/(2δ) for |r| <= δ, |r| − δ/2 otherwise (both δ/2 at |r| = δ)."""
    quadratic = r.square() / (2.0 * delta)
    return torch.where(r.abs() <= delta, quadratic, r.abs() - delta / 2.0)


def _pair_joints(positions: torch.Tensor, humans: torch.Tensor,
                 joints: torch.Tensor) -> torch.Tensor:
    """(B, P, N, 3) paths of joints ``joints`` (B, P) of humans ``humans`` (B, P)."""
    batch = torch.arange(positions.shape[0], device=positions.device)[:, None]
    return positions.transpose(2, 3)[batch, humans, joints]  # (B, H, 22, N, 3) -> (B, P, N, 3)


def joint_anchor_distances(positions: torch.Tensor, anchors: torch.Tensor,
                           pairs: torch.Tensor) -> torch.Tensor:
    """Joint–anchor distances.

    Args:
        positions: (B, H, N, 22, 3) metres.
        anchors: (B, O, N, K_o, 3) world anchors Y, metres.
        pairs: (B, P, 4) int64 rows [h, j, o, a].

    Returns:
        (B, P, N) metres.
    """
    batch = torch.arange(positions.shape[0], device=positions.device)[:, None]
    joint = _pair_joints(positions, pairs[..., 0], pairs[..., 1])
    anchor = anchors.transpose(2, 3)[batch, pairs[..., 2], pairs[..., 3]]  # (B, P, N, 3)
    return safe_norm(joint - anchor)


def joint_joint_distances(positions: torch.Tensor, pairs: torch.Tensor) -> torch.Tensor:
    """Joint–joint distances for rows [h, j, h', j'] of ``pairs`` (B, P, 4); (B, P, N) metres."""
    first = _pair_joints(positions, pairs[..., 0], pairs[..., 1])
    second = _pair_joints(positions, pairs[..., 2], pairs[..., 3])
    return safe_norm(first - second)


def joint_surface_distances(positions: torch.Tensor, object_poses: torch.Tensor,
                            grids: SDFGrid, pairs: torch.Tensor) -> torch.Tensor:
    """Signed joint–object-surface distances through the object's SDF grid.

    Args:
        positions: (B, H, N, 22, 3) metres.
        object_poses: (B, O, N, 7).
        grids: SDF grids of the objects.
        pairs: (B, P, 3) int64 rows [h, j, o].

    Returns:
        (B, P, N) metres, negative inside the object.
    """
    b, p = pairs.shape[:2]
    batch = torch.arange(b, device=positions.device)[:, None]
    obj = pairs[..., 2]
    joint = _pair_joints(positions, pairs[..., 0], pairs[..., 1])  # (B, P, N, 3)
    local = world_to_object(joint[..., None, :], object_poses[batch, obj])[..., 0, :]
    dist = grid_sdf(local.flatten(0, 1), grids.values[batch, obj].flatten(0, 1),
                    grids.origin[batch, obj].flatten(0, 1),
                    grids.voxel_size[batch, obj].flatten(0, 1))  # (B·P, N)
    return dist.reshape(b, p, -1)


def contact_distances(positions: torch.Tensor, object_poses: torch.Tensor, grids: SDFGrid,
                      pairs: torch.Tensor) -> torch.Tensor:
    """Gaps between the body surface at joints and object surfaces: D_obj(p_j) − ρ_j.

    Args:
        positions: (B, H, N, 22, 3) metres.
        object_poses: (B, O, N, 7).
        grids: SDF grids of the objects.
        pairs: (B, P, 3) int64 rows [h, j, o].

    Returns:
        (B, P, N) metres; negative where the body's sphere at joint j enters the object.
    """
    radii = torch.tensor(JOINT_RADII, dtype=positions.dtype, device=positions.device)
    centre = joint_surface_distances(positions, object_poses, grids, pairs)  # (B, P, N)
    return centre - radii[pairs[..., 1]][..., None]


def spacing_distances(positions: torch.Tensor, margin: torch.Tensor,
                      human_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Gaps between each joint's body surface and the other bodies: D_body^(h')(p_j) − ρ_j.

    One spacing pair per (human h, joint j): u = the sphere of radius ρ_j
    (:data:`.body.JOINT_RADII`) of body h at joint j, v = the nearest other capsule body.

    Args:
        positions: (B, H, N, 22, 3) metres.
        margin: (B,) metres; gaps up to this are exact, larger ones may be +inf
            (:func:`.sdf.body_gaps`; pass m_sp s_3D for E_sp).
        human_mask: (B, H) bool, real humans (default: all); padded ones are +inf.

    Returns:
        (B, H·22, N) metres, pair p = h · 22 + j.
    """
    radii = torch.tensor(JOINT_RADII, dtype=positions.dtype, device=positions.device)
    gaps = body_gaps(positions, radii.view(1, 1, 1, -1), positions, margin,
                     human_mask)  # (B, H, N, 22)
    return gaps.transpose(2, 3).flatten(1, 2)


def contact_energy(distances: torch.Tensor, active: torch.Tensor, s_3d: torch.Tensor,
                   cfg: EnergyConfig = DEFAULT_CONFIG,
                   frame_gate: torch.Tensor | None = None) -> torch.Tensor:
    """E_cnt of Eq. (S27): ψ_δ(d/s_3D − m_cnt) averaged over active (n, pair).

    Args:
        distances: (B, P, N) d_{n,uv}, metres.
        active: (B, P, N) bool, contact pairs and frames.
        s_3d: (B,) metres.
        cfg: supplies m_cnt and δ.
        frame_gate: optional (B, N) per-frame S45 multiplier g_n (:func:`ctmc_contact_gate` of
            the occupancy at each frame). Each element's penalty is scaled by its frame's g_n
            while Z stays the count of active elements, so a gate constant over the clip gives
            exactly g · E_cnt, the printed (S45).

    Returns:
        (B,) energy.
    """
    residual = distances / s_3d.view(-1, 1, 1) - cfg.m_cnt
    penalty = huber(residual, cfg.delta)
    if frame_gate is not None:
        penalty = penalty * frame_gate[:, None, :].to(penalty.dtype)  # (B, 1, N): every pair alike
    return active_mean(penalty, active)


def spacing_energy(distances: torch.Tensor, active: torch.Tensor, s_3d: torch.Tensor,
                   cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """E_sp of Eq. (S28): ψ_δ([m_sp − d/s_3D]_+) averaged over active (n, pair).

    Args:
        distances: (B, P, N) metres.
        active: (B, P, N) bool, spacing pairs and frames.
        s_3d: (B,) metres.
        cfg: supplies m_sp and δ.

    Returns:
        (B,) energy.
    """
    shortfall = (cfg.m_sp - distances / s_3d.view(-1, 1, 1)).clamp_min(0.0)
    return active_mean(huber(shortfall, cfg.delta), active)


def ctmc_contact_gate(occupancy: torch.Tensor, w_cnt: torch.Tensor | float,
                      w_hold: torch.Tensor | float, iteration: int | None = None,
                      cfg: EnergyConfig = DEFAULT_CONFIG, contact_state: int = 1,
                      hold_state: int = 2) -> torch.Tensor:
    """Multiplier w_cnt π_t(contact) + w_hold π_t(hold) of Eq. (S45) for E_cnt.

    The weights are learned and must stay >= 0: they enter as unconstrained parameters and
    the gate uses softplus(w) (initialise a parameter for weight w with
    :func:`gate_parameter`). π_t is stop-gradiented for the first ``cfg.pi_detach_iterations``
    student iterations (the paper's 10k): the trainer passes its iteration count; ``None``
    (sampling, nothing is learned) stops it too.

    Args:
        occupancy: (..., S) CTMC state occupancy π_t (rows on the simplex): (B, S) per clip,
            or (B, N, S) per frame for the per-frame gate of :func:`contact_energy`.
        w_cnt, w_hold: unconstrained parameters of w_cnt, w_hold (scalars or 0-d tensors).
        iteration: the student's training iteration, or None.
        cfg: supplies the stop-gradient schedule.
        contact_state, hold_state: indices of the states along the last axis (default:
            :data:`CTMC_STATES`).

    Returns:
        (...,) gate: (B,) or (B, N).
    """
    pi_gradient = iteration is not None and iteration >= cfg.pi_detach_iterations
    pi = occupancy if pi_gradient else occupancy.detach()

    def positive(w: torch.Tensor | float) -> torch.Tensor:
        return F.softplus(torch.as_tensor(w, dtype=pi.dtype, device=pi.device))

    return positive(w_cnt) * pi[..., contact_state] + positive(w_hold) * pi[..., hold_state]


def gate_parameter(weight: float) -> float:
    """The unconstrained parameter w with softplus(w) = ``weight`` > 0 (inverse softplus)."""
    if not weight > 0:
        raise ValueError(f"a contact-gate weight must be > 0, got {weight!r}")
    return float(weight) + math.log(-math.expm1(-float(weight)))
