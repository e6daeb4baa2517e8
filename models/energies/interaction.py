"""Interaction energies: contact, spacing and the CTMC contact gate (Supp. S2.5.4, S2.6).

Designated pairs come as index tensors, one row per pair, padded with an ``active`` mask
(B, P, N) that also encodes when (which frames) each pair is meant to be in contact / apart.
Pair kinds and their distances d_{n,uv} (metres):

* joint–anchor ``[h, j, o, a]``: ‖p_{n,j}^{(h)} − Y_{n,a}^{(o)}‖ (e.g. hand–anchor);
* joint–joint ``[h, j, h', j']``: ‖p_{n,j}^{(h)} − p_{n,j'}^{(h')}‖ (e.g. hand–hand);
* joint–surface ``[h, j, o]``: the signed distance of the joint to object o's SDF.

Concatenate the kinds' (B, P, N) distances along P before calling the energies.
"""

from __future__ import annotations

import torch

from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.normalization import active_mean, safe_norm
from sketch2colab.models.energies.sdf import SDFGrid, grid_sdf, world_to_object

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


def contact_energy(distances: torch.Tensor, active: torch.Tensor, s_3d: torch.Tensor,
                   cfg: EnergyConfig = DEFAULT_CONFIG) -> torch.Tensor:
    """E_cnt of Eq. (S27): ψ_δ(d/s_3D − m_cnt) averaged over active (n, pair).

    Args:
        distances: (B, P, N) d_{n,uv}, metres.
        active: (B, P, N) bool, contact pairs and frames.
        s_3d: (B,) metres.
        cfg: supplies m_cnt and δ.

    Returns:
        (B,) energy.
    """
    residual = distances / s_3d.view(-1, 1, 1) - cfg.m_cnt
    return active_mean(huber(residual, cfg.delta), active)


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
                      w_hold: torch.Tensor | float, detach: bool = False,
                      contact_state: int = 1, hold_state: int = 2) -> torch.Tensor:
    """Multiplier w_cnt π_t(contact) + w_hold π_t(hold) of Eq. (S45) for E_cnt.

    Args:
        occupancy: (B, S) CTMC state occupancy π_t (rows on the simplex).
        w_cnt, w_hold: learned non-negative scalars.
        detach: stop the gradient through π_t (the first 10k student iterations).
        contact_state, hold_state: indices of the states (default: :data:`CTMC_STATES`).

    Returns:
        (B,) gate.
    """
    pi = occupancy.detach() if detach else occupancy
    return w_cnt * pi[:, contact_state] + w_hold * pi[:, hold_state]
