"""Time-dependent weights (S50)–(S52), the total and u_raw (S36), and the config."""

import math

import pytest
import torch

from sketch2colab.models.energies import (
    EnergyConfig, TERM_NAMES, clip_per_clip_norm, exact_vjp, raw_guidance, time_weights,
    total_energy,
)


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_time_weights_hand_computed():
    w = time_weights(_t([0.0, 0.5, 1.0]))
    assert torch.allclose(w.key, _t([1.0, 0.25, 0.0]))
    assert torch.allclose(w.tr, _t([0.0, 1.0, 0.0]))
    logistic = [1 / (1 + math.exp(-x)) for x in (-6.0, -1.0, 4.0)]  # σ(10 (t − 0.6))
    assert torch.allclose(w.phys, 0.1 * _t(logistic))


def test_total_energy_combination():
    cfg = EnergyConfig(lambda_key_3d=2.0, lambda_tr_3d=3.0, lambda_sp=0.5, lambda_int=1.5)
    terms = {name: _t([float(i + 1)]) for i, name in enumerate(TERM_NAMES)}
    t = _t([0.5])
    lam = time_weights(t, cfg)
    expected = (lam.key * (1 + 2 * 2) + lam.tr * (3 + 3 * 4) + 1.5 * (5 + 0.5 * 6)
                + lam.phys * (7 + 8 + 9 + 10))
    assert torch.allclose(total_energy(terms, t, cfg), expected)
    assert torch.allclose(total_energy({"foot": _t([2.0])}, 1.0), 2.0 * time_weights(_t(1.0)).phys)


def test_total_energy_rejects_unknown_terms():
    with pytest.raises(ValueError, match="unknown energy terms \\['keys'\\]"):
        total_energy({"keys": _t([1.0])}, 0.5)
    with pytest.raises(ValueError, match="at least one"):
        total_energy({}, 0.5)


def test_raw_guidance_with_a_linear_decoder_is_minus_a_transpose_gradient():
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(4, 6, generator=gen, dtype=torch.float64)
    z = (0.01 * torch.randn(2, 3, 4, generator=gen, dtype=torch.float64)).requires_grad_()
    motion = z @ a  # decoder D(z) = z A, (B, 3, 6)
    target = torch.randn(2, 3, 6, generator=gen, dtype=torch.float64)
    energy = 0.5 * (motion - target).square().flatten(1).sum(1)  # (B,)
    u = raw_guidance(energy, (motion,), exact_vjp(z, (motion,)), max_norm=1e9)
    assert torch.allclose(u, -((motion - target) @ a.T))
    # equals −∇_z E computed directly, clip by clip
    direct = torch.autograd.grad(energy.sum(), z, retain_graph=True)[0]
    assert torch.allclose(u, -direct)


def test_raw_guidance_is_clipped_per_clip():
    z = _t([[3.0, 4.0], [0.3, 0.4]]).requires_grad_()
    motion = 1.0 * z
    energy = -(motion * _t([[30.0, 40.0], [0.3, 0.4]])).sum(1)  # gradients −(30, 40), −(0.3, 0.4)
    u = raw_guidance(energy, (motion,), exact_vjp(z, (motion,)))
    assert torch.allclose(u[0], _t([3.0, 4.0]))  # norm 50 -> 5, direction kept
    assert torch.allclose(u[1], _t([0.3, 0.4]))  # norm 0.5: untouched
    assert torch.allclose(clip_per_clip_norm(torch.zeros(2, 3), 5.0), torch.zeros(2, 3))


def test_config_validation_names_the_bad_value():
    with pytest.raises(ValueError, match="tau_seg must be > 0, got -1"):
        EnergyConfig(tau_seg=-1)
    with pytest.raises(ValueError, match="sg_window must be odd"):
        EnergyConfig(sg_window=6)
    with pytest.raises(ValueError, match="sg_edge_mode"):
        EnergyConfig(sg_edge_mode="wrap")
    with pytest.raises(ValueError, match="lambda_sp must be >= 0"):
        EnergyConfig(lambda_sp=-0.5)
    cfg = EnergyConfig()
    assert (cfg.tau_seg, cfg.m_cnt, cfg.m_sp, cfg.delta, cfg.lambda_sp) == (0.02, 0.01, 0.04,
                                                                             0.02, 0.5)
    assert (cfg.lambda_key_max, cfg.lambda_tr_max, cfg.lambda_phys_max) == (1.0, 1.0, 0.1)


def test_gradcheck_time_weights_total_and_clip():
    t = _t([0.15, 0.55, 0.9]).requires_grad_()
    assert torch.autograd.gradcheck(lambda x: torch.stack(time_weights(x)), (t,))
    gen = torch.Generator().manual_seed(7)
    terms = torch.rand(len(TERM_NAMES), 3, generator=gen, dtype=torch.float64).requires_grad_()
    gate = _t([0.3, 1.2, 0.8]).requires_grad_()
    cfg = EnergyConfig(lambda_key_3d=2.0, lambda_int=1.5)

    def total(values, times, contact_gate):
        return total_energy(dict(zip(TERM_NAMES, values)), times, cfg, contact_gate)

    assert torch.autograd.gradcheck(total, (terms, t, gate))
    field = torch.randn(2, 3, 4, generator=gen, dtype=torch.float64) * 3.0  # norms above 5
    field[1] *= 0.05  # and one below: passed through unchanged
    assert torch.autograd.gradcheck(lambda f: clip_per_clip_norm(f, 5.0), (field.requires_grad_(),))
