"""The VP schedule, samplers and the PF velocity of Eq. (S7) (models/diffusion.py)."""

from __future__ import annotations

import math

import pytest
import torch

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.models.diffusion import VPConfig, VPSchedule, ddim_sample, ddpm_sample

SIGMA = 0.5  # data ~ N(0, σ² I): the optimal ε̂ is known in closed form


def optimal_eps(schedule: VPSchedule, z: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """E[ε | z_τ] for data N(0, σ² I): √(1 − ᾱ) z / (ᾱ σ² + 1 − ᾱ)."""
    ab = schedule.alpha_bar(tau).reshape(-1, *([1] * (z.dim() - 1)))
    return ((1.0 - ab).sqrt() * z / (ab * SIGMA ** 2 + 1.0 - ab)).to(z.dtype)


def test_schedule_is_the_papers_linear_betas_and_their_product():
    s = VPSchedule()
    assert torch.allclose(s.betas, torch.linspace(1e-4, 2e-2, 1000, dtype=torch.float64))
    # ᾱ at τ = 0.5 is the product of the first 500 (1 − β_i); ᾱ_0 = 1.
    expected = math.prod(1.0 - (1e-4 + (2e-2 - 1e-4) * i / 999) for i in range(500))
    assert float(s.alpha_bar(torch.tensor(0.5))) == pytest.approx(expected, rel=1e-12)
    assert float(s.alpha_bar(torch.tensor(0.0))) == 1.0
    # β(τ) on the first interval: −T log(1 − β_1) = −1000 log(1 − 1e-4).
    assert float(s.beta(torch.tensor(0.0004))) == pytest.approx(-1000 * math.log1p(-1e-4), rel=1e-12)


def test_log_alpha_bar_is_the_integral_of_beta():
    """ᾱ_τ = exp(−∫₀^τ β(s) ds), by a fine midpoint rule."""
    s = VPSchedule()
    for end in (0.3, 0.7234, 1.0):
        h = end / 200000
        mids = (torch.arange(200000, dtype=torch.float64) + 0.5) * h
        integral = float(s.beta(mids).sum() * h)
        assert -float(s.log_alpha_bar(torch.tensor(end, dtype=torch.float64))) == pytest.approx(integral, rel=1e-6)


def test_add_noise_and_predict_z0_round_trip():
    s = VPSchedule()
    z0, eps = torch.randn(4, 6, dtype=torch.float64), torch.randn(4, 6, dtype=torch.float64)
    tau = torch.tensor([0.01, 0.2, 0.6, 0.95])
    z = s.add_noise(z0, eps, tau)
    assert torch.allclose(s.predict_z0(z, eps, tau), z0, atol=1e-9)


def test_pf_velocity_transports_noise_to_the_gaussian_data():
    """Integrating Eq. (S7) with the optimal ε̂ from τ = 1 to 0 maps N(0, ᾱ_1 σ² + 1 − ᾱ_1) to N(0, σ²)."""
    s = VPSchedule()
    gen = torch.Generator().manual_seed(0)
    ab1 = float(s.alpha_bar(torch.tensor(1.0)))
    z = torch.randn(4000, 1, generator=gen, dtype=torch.float64) * math.sqrt(ab1 * SIGMA ** 2 + 1 - ab1)
    taus = torch.linspace(1.0, 1e-4, 401, dtype=torch.float64)
    for a, b in zip(taus[:-1], taus[1:]):  # Heun on dz/dτ = v^PF
        ta, tb = a.expand(len(z)), b.expand(len(z))
        va = s.pf_velocity(z, ta, optimal_eps(s, z, ta))
        zp = z + (b - a) * va
        z = z + (b - a) * 0.5 * (va + s.pf_velocity(zp, tb, optimal_eps(s, zp, tb)))
    assert float(z.std()) == pytest.approx(SIGMA, rel=0.02)


def test_ddpm_and_ddim_with_the_optimal_eps_sample_the_data_distribution():
    s = VPSchedule()
    gen = torch.Generator().manual_seed(1)
    eps_fn = lambda z, tau: optimal_eps(s, z, tau)  # noqa: E731
    start = torch.randn(4000, 1, generator=gen)
    ddpm = ddpm_sample(eps_fn, start.clone(), s, lambda: torch.randn(4000, 1, generator=gen))
    ddim = ddim_sample(eps_fn, start.clone(), s, steps=250)
    assert float(ddpm.std()) == pytest.approx(SIGMA, rel=0.03)
    assert float(ddim.std()) == pytest.approx(SIGMA, rel=0.03)
    assert abs(float(ddpm.mean())) < 0.02


def test_v_prediction_hand_case_and_identities():
    """v = √ᾱ ε − √(1 − ᾱ) z_0; ε̂ = √(1 − ᾱ) z_τ + √ᾱ v̂ recovers ε (and ẑ_0 = z_0) from the true v."""
    s = VPSchedule(VPConfig(prediction="v", loss="v"))
    tau = torch.tensor([0.5])
    ab = float(s.alpha_bar(tau))  # ᾱ_0.5 = 0.0785872… (the grid value)
    z0, eps = torch.tensor([[2.0]], dtype=torch.float64), torch.tensor([[-1.0]], dtype=torch.float64)
    z = s.add_noise(z0, eps, tau)
    _, v = s.prediction_loss(z, torch.zeros_like(z), z0, eps, tau)
    assert float(v) == pytest.approx(math.sqrt(ab) * -1.0 - math.sqrt(1 - ab) * 2.0, rel=1e-12)
    gen = torch.Generator().manual_seed(3)
    z0, eps = torch.randn(5, 7, generator=gen, dtype=torch.float64), torch.randn(5, 7, generator=gen, dtype=torch.float64)
    taus = torch.tensor([1e-3, 0.2, 0.5, 0.9, 1.0])
    z = s.add_noise(z0, eps, taus)
    _, v = s.prediction_loss(z, z, z0, eps, taus)
    eps_hat = s.eps_from_prediction(z, v, taus)
    assert torch.allclose(eps_hat, eps, atol=1e-9)
    assert torch.allclose(s.predict_z0(z, eps_hat, taus), z0, atol=1e-6)
    # an error in v̂ reaches ε̂ scaled by √ᾱ (≈ 0.0064 at τ = 1), not amplified
    moved = s.eps_from_prediction(z, v + 0.1, taus) - eps_hat
    assert torch.allclose(moved, 0.1 * s.alpha_bar(taus).sqrt()[:, None].expand_as(z), atol=1e-12)
    # the loss pairs: v-loss on a v-network is (v̂, v); ε-loss on it compares ε̂ with ε, i.e. ᾱ ‖v̂ − v‖²
    pred, target = s.prediction_loss(z, v + 0.1, z0, eps, taus)
    assert torch.allclose(pred - target, torch.full_like(z, 0.1), atol=1e-12)
    s_eps_loss = VPSchedule(VPConfig(prediction="v", loss="eps"))
    pred, target = s_eps_loss.prediction_loss(z, v + 0.1, z0, eps, taus)
    assert torch.equal(target, eps) and torch.allclose(pred - eps, moved, atol=1e-12)
    # an ε-network under the v-loss: v̂ = (ε̂ − √(1 − ᾱ) z_τ) / √ᾱ, so the true ε gives the true v
    pred, target = VPSchedule(VPConfig(loss="v")).prediction_loss(z, eps, z0, eps, taus)
    assert torch.allclose(pred, v, atol=1e-6) and torch.allclose(target, v, atol=1e-12)
    # "eps" / "eps" leaves the output and the target as they are
    e = VPSchedule()
    assert torch.equal(e.eps_from_prediction(z, eps, taus), eps)
    assert all(torch.equal(a, eps) for a in e.prediction_loss(z, eps, z0, eps, taus))


def test_ddim_with_the_optimal_v_samples_the_data_distribution():
    """The optimal v̂ for N(0, σ² I) data, through eps_from_prediction, drives DDIM to N(0, σ²)."""
    s = VPSchedule(VPConfig(prediction="v"))

    def eps_fn(z, tau):  # E[v | z] = √ᾱ E[ε | z] − √(1 − ᾱ) E[z_0 | z]
        ab = s.alpha_bar(tau).reshape(-1, 1).to(z.dtype)
        e = optimal_eps(s, z, tau)
        v = ab.sqrt() * e - (1 - ab).sqrt() * (z - (1 - ab).sqrt() * e) / ab.sqrt()
        return s.eps_from_prediction(z, v, tau)
    start = torch.randn(4000, 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    assert float(ddim_sample(eps_fn, start, s, steps=250).std()) == pytest.approx(SIGMA, rel=0.03)


def test_bad_schedule_and_steps_are_refused():
    with pytest.raises(ConfigError, match="prediction"):
        VPConfig(prediction="x0")
    with pytest.raises(ConfigError, match="loss"):
        VPConfig(loss="x0")
    with pytest.raises(ConfigError, match="beta_start"):
        VPConfig(beta_start=0.1, beta_end=0.01)
    with pytest.raises(ConfigError, match="DDIM steps"):
        ddim_sample(lambda z, t: z, torch.zeros(1, 1), VPSchedule(), steps=0)
