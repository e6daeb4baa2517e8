"""Interaction energies, Eqs. (S26)–(S29), and the CTMC contact gate of (S45)."""

import pytest
import torch

from factories import make_energy_batch
from sketch2colab.models.energies import (
    EnergyConfig, SDFGrid, contact_energy, ctmc_contact_gate, gate_parameter, huber,
    joint_anchor_distances, joint_joint_distances, joint_surface_distances, spacing_energy,
    total_energy,
)


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_huber_both_branches_meet_at_delta():
    delta = 0.02
    r = _t([0.02, -0.02, 0.01, 0.05, 0.0])
    # at |r| = δ: r²/(2δ) = δ/2 = |r| − δ/2; inside 1e-4/0.04; outside 0.05 − 0.01
    assert torch.allclose(huber(r, delta), _t([0.01, 0.01, 0.0025, 0.04, 0.0]))
    below, above = huber(_t([delta - 1e-9]), delta), huber(_t([delta + 1e-9]), delta)
    assert below.item() == pytest.approx(above.item(), abs=1e-8)


def test_contact_and_spacing_hand_computed():
    cfg = EnergyConfig()
    s_3d = _t([0.5])
    distances = _t([[[0.005, 0.1], [0.0, 0.0]]])  # (B=1, P=2, N=2), metres
    active = torch.tensor([[[True, True], [False, False]]])
    # r = d/s − m_cnt = 0.0 and 0.19 -> ψ = 0 and 0.19 − 0.01; mean over 2 active elements
    assert contact_energy(distances, active, s_3d, cfg).item() == pytest.approx(0.18 / 2)
    # spacing: [0.04 − d/s]_+ = 0.03 and 0 -> ψ(0.03) = 0.03 − 0.01
    assert spacing_energy(distances, active, s_3d, cfg).item() == pytest.approx(0.02 / 2)
    nothing = torch.zeros_like(active)
    assert contact_energy(distances, nothing, s_3d, cfg).item() == 0.0


def test_pair_distances():
    b = make_energy_batch(clips=2, num_frames=4)
    pos, anchors = b["positions"], b["anchors"]
    pairs = torch.tensor([[[0, 20, 0, 8], [1, 21, 0, 9]]]).expand(2, 2, 4)
    d = joint_anchor_distances(pos, anchors, pairs)
    assert d.shape == (2, 2, 4)
    assert d[1, 1, 3].item() == pytest.approx((pos[1, 1, 3, 21] - anchors[1, 0, 3, 9]).norm().item())
    hh = joint_joint_distances(pos, torch.tensor([[[0, 20, 1, 21]]]).expand(2, 1, 4))
    assert hh[0, 0, 2].item() == pytest.approx((pos[0, 0, 2, 20] - pos[0, 1, 2, 21]).norm().item())


def test_joint_surface_distance_through_the_box_sdf():
    b = make_energy_batch(clips=1, num_frames=2, humans=1)
    grids = SDFGrid(b["sdf_values"], b["sdf_origin"], b["sdf_voxel"])
    positions = b["positions"].clone()
    centre = b["object_poses"][0, 0, :, :3]  # box centre per frame (identity rotation)
    positions[0, 0, :, 20] = centre + _t([0.0, 0.25, 0.0])  # 5 cm above the 0.4 m tall box
    positions[0, 0, :, 21] = centre  # at the centre: 0.2 m inside
    d = joint_surface_distances(positions, b["object_poses"], grids,
                                torch.tensor([[[0, 20, 0], [0, 21, 0]]]))
    assert torch.allclose(d[0, 0], _t([0.05, 0.05]), atol=1e-9)
    assert torch.allclose(d[0, 1], _t([-0.2, -0.2]), atol=1e-9)


def test_ctmc_gate_and_its_use_in_the_total():
    pi = _t([[0.2, 0.5, 0.3], [1.0, 0.0, 0.0]]).requires_grad_()
    w_cnt, w_hold = gate_parameter(2.0), gate_parameter(4.0)  # softplus(w) = 2, 4
    gate = ctmc_contact_gate(pi, w_cnt, w_hold, iteration=10_000)
    assert torch.allclose(gate, _t([2.0 * 0.5 + 4.0 * 0.3, 0.0]))
    terms = {"cnt": _t([1.0, 1.0]), "sp": _t([0.2, 0.2])}
    total = total_energy(terms, _t([0.0, 0.0]), contact_gate=gate)
    assert torch.allclose(total, gate + 0.5 * 0.2)


def test_ctmc_gate_weights_stay_non_negative():
    pi = _t([[0.2, 0.5, 0.3]])
    raw = _t([-30.0, -5.0]).requires_grad_()  # would be negative weights if used as they are
    gate = ctmc_contact_gate(pi, raw[0], raw[1], iteration=10_000)
    assert gate.item() > 0
    grad, = torch.autograd.grad(gate.sum(), raw)
    assert (grad > 0).all()  # softplus: a weight pushed low can still grow back (no dead clamp)
    with pytest.raises(ValueError, match="must be > 0"):
        gate_parameter(-1.0)


def test_ctmc_gate_stops_the_gradient_through_pi_on_the_trainers_schedule():
    pi = _t([[0.2, 0.5, 0.3]]).requires_grad_()
    w = gate_parameter(1.0)
    cfg = EnergyConfig()
    assert cfg.pi_detach_iterations == 10_000  # the paper's first 10k student iterations
    for iteration, flows in ((None, False), (0, False), (9_999, False), (10_000, True),
                             (250_000, True)):
        gate = ctmc_contact_gate(pi, w, w, iteration=iteration, cfg=cfg)
        assert gate.requires_grad == flows, iteration
    early = EnergyConfig(pi_detach_iterations=0)
    assert ctmc_contact_gate(pi, w, w, iteration=0, cfg=early).requires_grad
    with pytest.raises(ValueError, match="pi_detach_iterations"):
        EnergyConfig(pi_detach_iterations=-1)


def test_batched_equals_per_clip_loop():
    gen = torch.Generator().manual_seed(0)
    d = torch.rand(3, 4, 5, generator=gen, dtype=torch.float64) * 0.05
    active = torch.rand(3, 4, 5, generator=gen) > 0.3
    s = _t([0.3, 0.5, 0.4])
    for fn in (contact_energy, spacing_energy):
        full = fn(d, active, s)
        for c in range(3):
            assert fn(d[c:c + 1], active[c:c + 1], s[c:c + 1]).item() == pytest.approx(full[c].item())


def test_gradcheck_contact_spacing_and_surface():
    gen = torch.Generator().manual_seed(3)
    d = (torch.rand(2, 3, 4, generator=gen, dtype=torch.float64) * 0.06).requires_grad_()
    active = torch.ones(2, 3, 4, dtype=torch.bool)
    s = _t([0.4, 0.45])
    assert torch.autograd.gradcheck(lambda x: contact_energy(x, active, s), (d,))
    assert torch.autograd.gradcheck(lambda x: spacing_energy(x, active, s), (d,))
    b = make_energy_batch(clips=1, num_frames=2, humans=1)
    grids = SDFGrid(b["sdf_values"], b["sdf_origin"], b["sdf_voxel"])
    pos = b["positions"].clone()
    pos[0, 0, :, 20] = b["object_poses"][0, 0, :, :3] + _t([0.13, 0.27, 0.07])
    pos.requires_grad_()
    pairs = torch.tensor([[[0, 20, 0]]])
    assert torch.autograd.gradcheck(
        lambda p: joint_surface_distances(p, b["object_poses"], grids, pairs), (pos,))


def test_zero_on_ground_truth_where_expected():
    b = make_energy_batch(clips=2, num_frames=4)
    s_3d = b["s_3d"]
    # contact pairs exactly at the margin: d = m_cnt · s_3D -> ψ_δ(0) = 0
    at_margin = (0.01 * s_3d).view(2, 1, 1).expand(2, 3, 4)
    assert torch.equal(contact_energy(at_margin, torch.ones(2, 3, 4, dtype=torch.bool), s_3d),
                       torch.zeros(2, dtype=torch.float64))
    # the factory's two people stand 1.2 m apart: no hand–hand or pelvis spacing violation
    pairs = torch.tensor([[[0, 20, 1, 20], [0, 21, 1, 21], [0, 0, 1, 0]]]).expand(2, 3, 4)
    d = joint_joint_distances(b["positions"], pairs)
    assert torch.equal(spacing_energy(d, torch.ones_like(d, dtype=torch.bool), s_3d),
                       torch.zeros(2, dtype=torch.float64))


def test_pair_distances_batched_equal_per_clip_loop():
    b = make_energy_batch(clips=3, num_frames=4)
    grids = SDFGrid(b["sdf_values"], b["sdf_origin"], b["sdf_voxel"])
    anchor_pairs = torch.tensor([[[0, 20, 0, 1], [1, 21, 0, 3]], [[1, 20, 0, 0], [0, 0, 0, 9]],
                                 [[0, 15, 0, 2], [1, 11, 0, 4]]])
    joint_pairs = torch.tensor([[[0, 20, 1, 21]], [[1, 0, 0, 15]], [[0, 10, 1, 11]]])
    surface_pairs = torch.tensor([[[0, 20, 0]], [[1, 21, 0]], [[0, 0, 0]]])
    full = (joint_anchor_distances(b["positions"], b["anchors"], anchor_pairs),
            joint_joint_distances(b["positions"], joint_pairs),
            joint_surface_distances(b["positions"], b["object_poses"], grids, surface_pairs))
    for c in range(3):
        s = slice(c, c + 1)
        one = (joint_anchor_distances(b["positions"][s], b["anchors"][s], anchor_pairs[s]),
               joint_joint_distances(b["positions"][s], joint_pairs[s]),
               joint_surface_distances(b["positions"][s], b["object_poses"][s],
                                       SDFGrid(*(g[s] for g in grids)), surface_pairs[s]))
        for looped, batched in zip(one, full):
            torch.testing.assert_close(looped, batched[s])


def test_gradcheck_huber_and_ctmc_gate():
    r = _t([-0.05, -0.013, 0.004, 0.017, 0.031]).requires_grad_()  # both branches, both signs
    assert torch.autograd.gradcheck(lambda x: huber(x, 0.02), (r,))
    pi = _t([[0.2, 0.5, 0.3], [0.6, 0.1, 0.3]]).requires_grad_()
    weights = _t([1.5, 0.7]).requires_grad_()
    assert torch.autograd.gradcheck(
        lambda p, w: ctmc_contact_gate(p, w[0], w[1], iteration=10_000), (pi, weights))


def test_gradcheck_contact_and_spacing_through_pair_distances():
    # E_cnt and E_sp as functions of the decoded joints and anchors (what guidance differentiates)
    b = make_energy_batch(clips=1, num_frames=3)
    gen = torch.Generator().manual_seed(5)
    pos = b["positions"] + 0.01 * torch.randn(b["positions"].shape, generator=gen,
                                              dtype=torch.float64)
    pos[0, 1, :, 20] = pos[0, 0, :, 20] + _t([0.006, 0.003, -0.002])  # hands 7 mm apart
    pos = pos.requires_grad_()
    anchors = b["anchors"].clone()
    anchors[0, 0, :, 8] = b["positions"][0, 0, :, 20] + _t([0.004, 0.002, -0.003])
    anchors = anchors.requires_grad_()
    anchor_pairs = torch.tensor([[[0, 20, 0, 8], [1, 21, 0, 9]]])
    hand_pairs = torch.tensor([[[0, 20, 0, 21], [0, 20, 1, 20]]])  # 2nd pair: two people
    active = torch.ones(1, 2, 3, dtype=torch.bool)

    def energies(p, a):
        contact = contact_energy(joint_anchor_distances(p, a, anchor_pairs), active, b["s_3d"])
        spacing = spacing_energy(joint_joint_distances(p, hand_pairs), active, b["s_3d"])
        return torch.cat([contact, spacing])

    values = energies(pos, anchors)
    assert (values > 0).all()  # both terms active, so the check sees non-zero gradients
    assert torch.autograd.gradcheck(energies, (pos, anchors))


def test_contact_energy_per_frame_gate_hand_computed():
    cfg = EnergyConfig()
    s_3d = _t([1.0])
    distances = _t([[[0.02, 0.11]]])  # (B=1, P=1, N=2): r = d − m_cnt = 0.01, 0.1
    active = torch.ones(1, 1, 2, dtype=torch.bool)
    # ψ = 0.01² / 0.04 = 0.0025 (inside δ) and 0.1 − 0.01 = 0.09; Z = 2 active elements
    assert contact_energy(distances, active, s_3d, cfg).item() == pytest.approx(0.04625)
    gate = _t([[2.0, 0.5]])  # g_n per frame (S45): (2 · 0.0025 + 0.5 · 0.09) / 2, Z unchanged
    assert contact_energy(distances, active, s_3d, cfg, gate).item() == pytest.approx(0.025)
    constant = _t([[0.3, 0.3]])  # a gate constant over the clip is the printed g · E_cnt
    assert contact_energy(distances, active, s_3d, cfg, constant).item() == pytest.approx(0.3 * 0.04625)


def test_contact_gate_takes_per_frame_occupancy():
    pi = _t([[[0.2, 0.3, 0.5], [0.6, 0.4, 0.0]]])  # (B=1, N=2, S=3)
    gate = ctmc_contact_gate(pi, gate_parameter(2.0), gate_parameter(4.0))
    assert gate.shape == (1, 2) and torch.allclose(gate, _t([[2 * 0.3 + 4 * 0.5, 2 * 0.4]]))
