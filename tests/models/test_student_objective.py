"""Phase-2 terms: the Lyapunov loss of S40 on the sampler's clock, the S39 gradient with the S45 gate, the S53
windows, L_CTMC's gradients (S46), the supervised energy surrogates L_Er (S4.3)."""

from __future__ import annotations

import pytest
import torch

from sketch2colab.models.ctmc import CTMCConfig, ctmc_loss, integrate, rate_matrix
from sketch2colab.models.energies import (DEFAULT_CONFIG, EnergyConfig, build_guidance_targets, energy_terms,
                                          gate_parameter)
from sketch2colab.models.energies.ground_truth import ground_truth_motion, noisy_motion
from sketch2colab.models.student_objective import (EnergySurrogateWeights, consistency_loss, contact_distance_loss,
                                                   contact_gate, energy_surrogate_loss, lyapunov_loss,
                                                   potential_gradient, window_starts)


def test_lyapunov_loss_is_zero_when_the_potential_descends_along_the_sampling_direction():
    g = torch.randn(2, 3, 2, 4)
    mask = torch.ones(2, 2, dtype=torch.bool)
    # The sampler moves along −v: v = +2 g means it moves along −2 g, steepest descent: no penalty.
    assert float(lyapunov_loss(g, 2.0 * g, mask, kappa=0.5)) == 0.0
    # v = −g means it moves up the potential: penalised by (κ‖g‖² + ‖g‖²)².
    norm2 = g.square().flatten(1).sum(1)
    assert float(lyapunov_loss(g, -g, mask, kappa=0.5)) == pytest.approx(float(((1.5 * norm2) ** 2).mean()), rel=1e-5)


def test_lyapunov_loss_gradcheck():
    g = torch.randn(2, 3, 2, 2, dtype=torch.float64, requires_grad=True)
    v = torch.randn(2, 3, 2, 2, dtype=torch.float64, requires_grad=True)
    mask = torch.tensor([[True, True], [True, False]])
    assert torch.autograd.gradcheck(lambda a, b: lyapunov_loss(a, b, mask, 0.1), (g, v))


def test_potential_gradient_sums_its_parts_and_routes_raw_energies():
    z = torch.randn(2, 3, 2, 4)
    mask = torch.ones(2, 2, dtype=torch.bool)
    decode = lambda zz, m: {"positions": 2.0 * zz}  # noqa: E731  (∂D/∂z = 2)
    raw = lambda motion, t: motion["positions"].square().flatten(1).sum(1)  # noqa: E731  E = ‖D(z)‖²
    lat = lambda zz: (zz - 1.0).square().flatten(1).sum(1)  # noqa: E731
    grad = potential_gradient(z, mask, torch.ones(2), None, decode, raw, None, lat, lambda_lat=0.5)
    expected = 2.0 * (2.0 * 2.0 * z) + 0.5 * 2.0 * (z - 1.0)  # (∂D/∂z)ᵀ ∇_M E + λ_lat ∇E_lat
    assert torch.allclose(grad, expected, atol=1e-5)
    half = lambda zz, motion, grads: 0.5 * grads["positions"]  # noqa: E731  a surrogate B
    routed = potential_gradient(z, mask, torch.ones(2), None, decode, raw, half, None)
    assert torch.allclose(routed, 0.5 * (2.0 * 2.0 * z), atol=1e-5)


def test_windows_and_consistency_of_overlaps():
    assert window_starts(120, 64, 32) == [0, 32, 56]
    assert window_starts(64, 64, 0) == [0]
    track = torch.arange(120.0)[None, :, None]  # one clip whose windows agree exactly
    starts = window_starts(120, 64, 32)
    windows = [track[:, s:s + 64] for s in starts]
    assert float(consistency_loss(windows, starts)) == 0.0
    windows[1] = windows[1] + 1.0  # window 1 off by one everywhere: every overlapping frame counts 1
    assert float(consistency_loss(windows, starts)) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        window_starts(32, 64, 16)


def test_potential_gradient_gates_the_contact_energy_and_keeps_the_gates_graph():
    z = torch.randn(2, 3, 2, 4)
    mask = torch.ones(2, 2, dtype=torch.bool)
    decode = lambda zz, m: {"positions": 2.0 * zz}  # noqa: E731  (∂D/∂z = 2)
    ungated = lambda motion, t: motion["positions"].square().flatten(1).sum(1)  # noqa: E731  ∇_M = 2 M
    contact = lambda motion, t: motion["positions"].flatten(1).sum(1)  # noqa: E731  ∇_M = 1
    gate = torch.tensor([0.5, 2.0], requires_grad=True)
    grad = potential_gradient(z, mask, torch.ones(2), None, decode, ungated, None, None,
                              contact_energy=contact, contact_gate=gate)
    expected = 2.0 * (2.0 * 2.0 * z) + gate.detach().view(2, 1, 1, 1) * 2.0  # B ∇ E + g B ∇ E_cnt
    assert torch.allclose(grad, expected, atol=1e-5)
    d_gate, = torch.autograd.grad(grad.sum(), gate)  # ∂/∂g_b Σ g_b · 2 = 2 × (elements of clip b)
    assert torch.allclose(d_gate, torch.full((2,), 2.0 * 3 * 2 * 4))


def test_contact_gate_averages_pi_over_the_intended_contact_steps_and_follows_the_schedule():
    pi = torch.tensor([[[0.6, 0.3, 0.1], [0.2, 0.5, 0.3]]], requires_grad=True)  # (B=1, T_lat=2, S=3)
    window = torch.zeros(1, 2, 2, 8, dtype=torch.bool)  # N = 8 frames, 4 per latent step
    window[0, 1, 0, 5] = True  # one hand in intended contact at frame 5: latent step 1 only
    w_cnt, w_hold = torch.tensor(gate_parameter(2.0)), torch.tensor(gate_parameter(0.5))
    cfg = EnergyConfig(pi_detach_iterations=10)
    gate = contact_gate(pi, window, w_cnt, w_hold, iteration=10, cfg=cfg)
    assert float(gate.detach()) == pytest.approx(2.0 * 0.5 + 0.5 * 0.3, rel=1e-6)  # π of step 1 only
    d_pi, = torch.autograd.grad(gate.sum(), pi)
    assert torch.allclose(d_pi, torch.tensor([[[0.0, 0.0, 0.0], [0.0, 2.0, 0.5]]]), atol=1e-6)
    assert not contact_gate(pi, window, w_cnt, w_hold, iteration=9, cfg=cfg).requires_grad  # before: π stopped
    no_window = contact_gate(pi, torch.zeros_like(window), w_cnt, w_hold, iteration=10, cfg=cfg)
    assert float(no_window.detach()) == pytest.approx(2.0 * 0.4 + 0.5 * 0.2, rel=1e-6)  # mean over both steps
    two = contact_gate(pi[..., :2].detach() / pi[..., :2].detach().sum(-1, keepdim=True), window, w_cnt, w_hold,
                       None, cfg)  # S = 2: the contact state merges hold, no hold group
    assert float(two) == pytest.approx(2.0 * 0.5 / 0.7, rel=1e-5)


def test_ctmc_loss_gradcheck_through_the_rollout():
    torch.manual_seed(0)
    cfg = CTMCConfig(num_states=3, solver_steps=6, stride=2)
    raw = (0.3 + torch.rand(cfg.grid_steps + 1, 2, 2, 6, dtype=torch.float64)).requires_grad_(True)
    targets = torch.softmax(torch.randn(2, 2, 3, dtype=torch.float64), -1)

    def loss(off_diagonal):
        rates = rate_matrix(off_diagonal, 3)  # (J + 1, B, T_lat, S, S)
        return ctmc_loss(integrate(rates, cfg.grid_delta), rates, targets, cfg)[0]

    assert torch.autograd.gradcheck(loss, (raw,))


def test_energy_surrogates_on_ground_truth_and_their_weighting(ground_truth_clips):
    clips, boards, objects = ground_truth_clips["core4d"]
    targets = build_guidance_targets(boards, objects, [c.object_names for c in clips], dtype=torch.float64)
    truth = ground_truth_motion(clips)
    weights = EnergySurrogateWeights(key_2d=2.0, key_3d=0.5, tr_2d=3.0, tr_3d=0.25, contact=1.5,
                                     contact_distance=4.0, penetration=0.1)
    loss, parts = energy_surrogate_loss(truth, truth, targets, weights)
    assert parts["er_contact_distance"] == 0.0  # the prediction's gaps are the ground truth's
    terms = energy_terms(truth, targets)
    for key, name in (("key_2d", "key_2d"), ("key_3d", "key_3d"), ("tr_2d", "tr_2d"), ("tr_3d", "tr_3d"),
                      ("contact", "cnt"), ("penetration", "pen")):
        assert parts[f"er_{key}"] == pytest.approx(float(terms[name].mean()), rel=1e-9, abs=1e-12)
    moved = noisy_motion(truth, torch.Generator().manual_seed(0))
    loss, parts = energy_surrogate_loss(moved, truth, targets, weights)
    expected = sum(getattr(weights, k) * parts[f"er_{k}"] for k in ("key_2d", "key_3d", "tr_2d", "tr_3d", "contact",
                                                                    "contact_distance", "penetration"))
    assert float(loss) == pytest.approx(expected, rel=1e-9) and parts["er_contact_distance"] > 0


def test_contact_distance_loss_is_the_huber_of_the_gap_error(ground_truth_clips, monkeypatch):
    """A hand case: with gaps replaced by each wrist's x coordinate, shifting every joint by 2 mm in x
    makes every gap error 2 mm: the loss is ψ_δ(0.002 / s_3D) = (0.002 / s_3D)² / (2δ) per clip
    (the quadratic branch: 0.002 / s_3D < δ = 0.02 for these bodies)."""
    import sketch2colab.models.student_objective as objective

    clips, boards, objects = ground_truth_clips["core4d"]
    targets = build_guidance_targets(boards, objects, [c.object_names for c in clips], dtype=torch.float64)
    monkeypatch.setattr(objective, "hand_object_gaps",
                        lambda pos, poses, t: pos[..., [20, 21], 0].permute(0, 1, 3, 2).flatten(1, 2))
    truth = ground_truth_motion(clips)
    moved = {**truth, "positions": truth["positions"] + torch.tensor([0.002, 0.0, 0.0], dtype=torch.float64)}
    r = 0.002 / targets.s_3d
    assert bool((r < DEFAULT_CONFIG.delta).all())
    assert torch.allclose(contact_distance_loss(moved, truth, targets), r.square() / (2 * DEFAULT_CONFIG.delta))
