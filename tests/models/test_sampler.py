"""Algorithm S1: signs (guidance lowers the energies along the sampler's direction), Heun accuracy,
the CTMC stride, the u_raw clip (S36)."""

from __future__ import annotations

import math

import pytest
import torch

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.models.sampler import (GuidanceConfig, GuidedHeunSampler, SamplerParts,
                                         exact_jacobian_transpose, micro_langevin)

B, T, V, D = 2, 5, 3, 4
TARGET = torch.linspace(-1, 1, B * 2 * 8 * 3).reshape(B, 2, 8, 3)  # (B, H, N, 3)


def decode(z: torch.Tensor, mask: torch.Tensor) -> dict:
    """A nonlinear toy decoder: 2 'humans' of 8 frames from the first 2 slots."""
    pos = torch.tanh(z[:, :, :2, :3]).repeat_interleave(2, dim=1)[:, :8]  # (B, 8, 2, 3)
    return {"positions": pos.permute(0, 2, 1, 3)}


def raw_energy(motion: dict, t: torch.Tensor, pi) -> torch.Tensor:
    return (motion["positions"] - TARGET).square().flatten(1).sum(1)


def latent_energy(z: torch.Tensor) -> torch.Tensor:
    return (z - 0.3).square().flatten(1).sum(1)


def parts(velocity=lambda z, t, pi, d: 0.5 * z, **kw) -> SamplerParts:
    mask = torch.ones(B, V, dtype=torch.bool)
    return SamplerParts(velocity=velocity, decode=decode, entity_mask=mask, **kw)


def one_step(sampler: GuidedHeunSampler, z: torch.Tensor, steps: int = 10) -> torch.Tensor:
    """The first Heun step of a ``steps``-step run (t = 1 -> 1 - 1/steps)."""
    t1, t0 = torch.ones(B), torch.full((B,), 1 - 1 / steps)
    d1, _ = sampler.drift(z, t1, None, None)
    d2, _ = sampler.drift(z - d1 / steps, t0, None, None)
    return z - 0.5 * (d1 + d2) / steps


@pytest.mark.parametrize("jacobian", ["exact", "toy"])
def test_one_guided_step_lowers_both_energies_along_the_sampling_direction(jacobian):
    torch.manual_seed(0)
    z = torch.randn(B, T, V, D)
    jt = None if jacobian == "exact" else exact_jacobian_transpose
    unguided = GuidedHeunSampler(parts(), GuidanceConfig(eta_raw=0.0, eta_lat=0.0))
    guided = GuidedHeunSampler(parts(raw_energy=raw_energy, latent_energy=latent_energy, jacobian_transpose=jt),
                               GuidanceConfig(eta_raw=0.5, eta_lat=0.5))
    plain, steered = one_step(unguided, z), one_step(guided, z)
    assert bool((raw_energy(decode(steered, None), None, None) < raw_energy(decode(plain, None), None, None)).all())
    assert bool((latent_energy(steered) < latent_energy(plain)).all())


def test_each_guidance_term_alone_lowers_its_own_energy():
    torch.manual_seed(1)
    z = torch.randn(B, T, V, D)
    base = one_step(GuidedHeunSampler(parts(), GuidanceConfig(eta_raw=0.0, eta_lat=0.0)), z)
    raw_only = one_step(GuidedHeunSampler(parts(raw_energy=raw_energy), GuidanceConfig(eta_raw=0.5, eta_lat=0.0)), z)
    lat_only = one_step(GuidedHeunSampler(parts(latent_energy=latent_energy), GuidanceConfig(eta_raw=0.0, eta_lat=0.5)), z)
    assert bool((raw_energy(decode(raw_only, None), None, None) < raw_energy(decode(base, None), None, None)).all())
    assert bool((latent_energy(lat_only) < latent_energy(base)).all())


def test_heun_is_second_order_on_a_linear_flow():
    """dz/dt = z from t = 1 to 0: z(0) = z(1) / e; halving Δ divides the error by about 4."""
    z1 = torch.ones(B, T, V, D)
    errors = []
    for steps in (10, 20):
        z0, _, _ = GuidedHeunSampler(parts(velocity=lambda z, t, pi, d: z)).sample(z1.clone(), steps)
        errors.append(float((z0 - z1 / math.e).abs().max()))
    assert errors[1] < errors[0] / 3.5


def test_ctmc_runs_every_stride_steps_and_pi_mixes_nothing_when_absent():
    calls = []

    def ctmc_step(pi, z, motion, t, delta):
        calls.append(round(float(t[0]) * 30))
        nxt = pi.clone()
        nxt[..., 0] += 0.01
        return nxt / nxt.sum(-1, keepdim=True)

    seen = []
    sampler = GuidedHeunSampler(parts(velocity=lambda z, t, pi, d: seen.append(pi) or 0 * z, ctmc_step=ctmc_step,
                                      num_states=3), GuidanceConfig(ctmc_stride=3))
    _, pi, trace = sampler.sample(torch.zeros(B, T, V, D), 30)
    assert calls == list(range(30, 0, -3))  # q = 30, 27, ..., 3
    assert pi.shape == (B, T, 3) and torch.allclose(pi.sum(-1), torch.ones(B, T))
    assert torch.allclose(seen[0], torch.full((B, T, 3), 1 / 3))  # π^(Q) uniform at the first velocity
    assert len(trace.occupancy) == 30


@pytest.mark.parametrize("raw", [True, False])
def test_the_ctmc_reuses_the_guidance_decode_of_the_state(raw):
    """Lines 5–9 read D(z^(q)), which line 11 already decoded: one decode per state, not two."""
    decoded, given = [], []

    def counting_decode(z, mask):
        decoded.append(z.clone())
        return decode(z, mask)

    def ctmc_step(pi, z, motion, t, delta):
        given.append((z.clone(), motion["positions"].clone()))
        return pi

    sampler = GuidedHeunSampler(
        SamplerParts(velocity=lambda z, t, pi, d: 0.5 * z, decode=counting_decode, entity_mask=torch.ones(B, V, dtype=torch.bool),
                     raw_energy=raw_energy if raw else None, ctmc_step=ctmc_step, num_states=3),
        GuidanceConfig(eta_raw=0.5, eta_lat=0.0, ctmc_stride=3))
    torch.manual_seed(2)
    sampler.sample(torch.randn(B, T, V, D), 6)
    assert len(given) == 2  # q = 6, 3
    assert len(decoded) == (2 * 6 if raw else 2)  # predictor + corrector per step; else only the CTMC's
    for z, positions in given:  # the CTMC got D of the state it was called at
        torch.testing.assert_close(positions, decode(z, None)["positions"], rtol=0, atol=0)
        assert any(torch.equal(z, seen) for seen in decoded)


def test_raw_energy_at_estimate_shares_its_decode_with_the_distance_cache():
    """With raw_energy_at = "estimate" the S12 cache takes D_q from the raw energies' decode of the
    clamped clean estimate: the same samples (bit for bit) as decoding that estimate a second
    time, with one decode per stage instead of two; the estimate is clamped to ±5 in both."""
    from sketch2colab.models.flow import clean_estimate

    def toy_distances(motion):
        return motion["positions"].mean(dim=(2, 3))  # (B, 2): stands in for D_q

    def run(share: bool):
        decoded, given = [], []

        def counting_decode(z, mask):
            decoded.append(z.clone())
            return decode(z, mask)

        def velocity(z, t, pi, d):
            given.append(None if d is None else d.clone())
            return 0.5 * z - 3.0 * t[:, None, None, None] * z + (0 if d is None else d.sum(-1)[:, None, None, None])

        def distances(z, v, t):
            return toy_distances(counting_decode(clean_estimate(z, t, v).clamp(-5.0, 5.0), None))

        sampler = GuidedHeunSampler(
            SamplerParts(velocity=velocity, decode=counting_decode, entity_mask=torch.ones(B, V, dtype=torch.bool),
                         raw_energy=raw_energy, distances=distances,
                         estimate_distances=toy_distances if share else None),
            GuidanceConfig(eta_raw=0.5, eta_lat=0.0, raw_energy_at="estimate"))
        torch.manual_seed(4)
        z, _, _ = sampler.sample(4.0 * torch.randn(B, T, V, D), 5)
        return z, decoded, given

    shared, apart = run(True), run(False)
    assert any(bool((seen.abs() == 5.0).any()) for seen in shared[1])  # the clamp was active
    torch.testing.assert_close(shared[0], apart[0], rtol=0, atol=0)
    assert len(shared[2]) == len(apart[2]) == 10 and shared[2][0] is None
    for mine, theirs in zip(shared[2][1:], apart[2][1:]):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=0)
    assert (len(shared[1]), len(apart[1])) == (2 * 5, 4 * 5)


def test_u_raw_is_clipped_to_five_per_clip():
    huge = lambda motion, t, pi: 1e6 * raw_energy(motion, t, pi)  # noqa: E731
    sampler = GuidedHeunSampler(parts(raw_energy=huge), GuidanceConfig(eta_raw=1.0, eta_lat=0.0))
    u = sampler.guidance(torch.randn(B, T, V, D), torch.ones(B), None)
    assert torch.allclose(u.flatten(1).norm(dim=1), torch.full((B,), 5.0), rtol=1e-5)


def test_exact_jacobian_transpose_is_the_vjp():
    z = torch.randn(B, T, V, D, requires_grad=True)
    motion = decode(z, None)
    cot = {"positions": torch.randn_like(motion["positions"])}
    expected = torch.autograd.grad((motion["positions"] * cot["positions"]).sum(), z, retain_graph=True)[0]
    assert torch.allclose(exact_jacobian_transpose(z, motion, cot), expected)


def test_bad_guidance_config_is_refused():
    with pytest.raises(ConfigError, match="jacobian"):
        GuidanceConfig(jacobian="approx")
    with pytest.raises(ConfigError, match="eta_raw"):
        GuidanceConfig(eta_raw=-1)
    with pytest.raises(ConfigError, match="langevin"):
        GuidanceConfig(langevin_steps=-1)
    with pytest.raises(ConfigError, match="langevin"):
        GuidanceConfig(langevin_step_size=0.0)
    assert GuidanceConfig().langevin_steps == 0  # off by default (S4.4)


def test_micro_langevin_hand_computed():
    """Two steps z ← z + (s/2) score(z) + √s ξ with score(z) = −z (the N(0, I) score), s = 0.04."""
    z0 = torch.tensor([[[[1.0], [2.0]]]])  # (1, 1, 2, 1): slot 1 absent
    draws = iter([torch.full_like(z0, 0.5), torch.full_like(z0, -1.0)])
    mask = torch.tensor([[True, False]])
    out = micro_langevin(z0, lambda z: -z, 2, 0.04, lambda: next(draws), mask)
    first = 1.0 + 0.02 * -1.0 + 0.2 * 0.5       # 1.08
    second = first + 0.02 * -first + 0.2 * -1.0  # 0.8584
    assert out[0, 0, 0, 0].item() == pytest.approx(second)
    assert out[0, 0, 1, 0].item() == 0.0


def test_micro_langevin_samples_the_target_distribution():
    """Many small steps on the score of N(μ = 2, σ² = 0.25) from N(0, 1): mean and variance arrive."""
    g = torch.Generator().manual_seed(0)
    z = torch.randn(4000, 1, 1, 1, generator=g)
    out = micro_langevin(z, lambda x: -(x - 2.0) / 0.25, 400, 0.01,
                         lambda: torch.randn(z.shape, generator=g), torch.ones(4000, 1, dtype=torch.bool))
    assert out.mean().item() == pytest.approx(2.0, abs=0.03)
    assert out.var().item() == pytest.approx(0.25 / (1 - 0.01 / (4 * 0.25)), rel=0.08)  # ULA: σ²/(1 − s/(4σ²))


def test_the_literal_reading_of_line_14_would_climb_the_energy():
    """Why the drift subtracts the guidance: z − Δ (v + η u_raw) moves up the raw energy."""
    torch.manual_seed(2)
    z = torch.randn(B, T, V, D)
    sampler = GuidedHeunSampler(parts(raw_energy=raw_energy), GuidanceConfig(eta_raw=0.5, eta_lat=0.0))
    eta_u = sampler.guidance(z, torch.ones(B), None)  # η_raw u_raw, u_raw = −B ∇_M E (S36)
    v = 0.5 * z
    literal, ours, plain = z - 0.1 * (v + eta_u), z - 0.1 * (v - eta_u), z - 0.1 * v
    energy = lambda x: raw_energy(decode(x, None), None, None)  # noqa: E731
    assert bool((energy(literal) > energy(plain)).all()) and bool((energy(ours) < energy(plain)).all())


def test_u_raw_clip_hand_case():
    """S36: a clip whose ‖B ∇_M E‖ = 10 > 5 is rescaled to norm 5 along its direction; one of norm 1
    is unchanged."""
    field = torch.zeros(B, T, V, D)
    field[0, 0, 0, :2] = torch.tensor([6.0, 8.0])  # ‖·‖ = 10 -> (3, 4)
    field[1, 0, 0, :2] = torch.tensor([0.6, 0.8])  # ‖·‖ = 1 -> unchanged
    sampler = GuidedHeunSampler(parts(raw_energy=raw_energy, jacobian_transpose=lambda z, m, g: -field,
                                      decode_without_graph=True), GuidanceConfig(eta_raw=1.0, eta_lat=0.0))
    u = sampler.guidance(torch.zeros(B, T, V, D), torch.ones(B), None)  # η_raw u_raw = −(−field), clipped
    expected = torch.zeros(B, T, V, D)
    expected[0, 0, 0, :2] = torch.tensor([3.0, 4.0])
    expected[1, 0, 0, :2] = torch.tensor([0.6, 0.8])
    assert torch.allclose(u, expected)


def test_the_surrogate_route_decodes_without_a_graph_and_gets_the_motion_gradient():
    seen = {}

    def surrogate(z, motion, grads):
        seen["leaf"] = motion["positions"].is_leaf and motion["positions"].grad_fn is None
        seen["grad"] = grads["positions"].clone()
        return torch.zeros_like(z)

    z = torch.randn(B, T, V, D)
    sampler = GuidedHeunSampler(parts(raw_energy=raw_energy, jacobian_transpose=surrogate, decode_without_graph=True),
                                GuidanceConfig(eta_raw=1.0, eta_lat=0.0))
    sampler.guidance(z, torch.ones(B), None)
    assert seen["leaf"]  # no decoder graph was built
    torch.testing.assert_close(seen["grad"], 2 * (decode(z, None)["positions"] - TARGET))  # ∇_M E exactly


def test_energies_are_traced_only_when_asked():
    calls = []
    counted = lambda motion, t, pi: calls.append(1) or raw_energy(motion, t, pi)  # noqa: E731
    sampler = GuidedHeunSampler(parts(raw_energy=counted, latent_energy=latent_energy),
                                GuidanceConfig(eta_raw=0.0, eta_lat=0.0))
    _, _, trace = sampler.sample(torch.zeros(B, T, V, D), 4)
    assert trace.raw_energy == [] and trace.latent_energy == [] and calls == []  # η = 0: never evaluated
    _, _, trace = sampler.sample(torch.zeros(B, T, V, D), 4, trace_energies=True)
    assert len(trace.raw_energy) == len(trace.latent_energy) == 4 and trace.raw_energy[0].shape == (B,)


def test_raw_energy_at_estimate_is_the_state_guidance_at_the_clean_estimate():
    """u_raw of "estimate" at (z, t) = u_raw of "state" at ẑ_0 = z − t v, by hand (∂ẑ_0/∂z ≈ I)."""
    torch.manual_seed(2)
    z, v, t = torch.randn(B, T, V, D), torch.randn(B, T, V, D), torch.tensor([0.7, 0.3])
    config = dict(eta_raw=0.5, eta_lat=0.0, max_raw_norm=1e6)
    at_state = GuidedHeunSampler(parts(raw_energy=raw_energy), GuidanceConfig(**config))
    at_estimate = GuidedHeunSampler(parts(raw_energy=raw_energy), GuidanceConfig(raw_energy_at="estimate", **config))
    estimate = z - t[:, None, None, None] * v
    expected = at_state.guidance(estimate, t, None)
    zg = estimate.clone().requires_grad_(True)  # −η ∇E(D(ẑ_0)) written out
    by_hand = -0.5 * torch.autograd.grad(raw_energy(decode(zg, None), t, None).sum(), zg)[0]
    torch.testing.assert_close(at_estimate.guidance(z, t, None, v=v), expected)
    torch.testing.assert_close(expected, by_hand)
    with pytest.raises(ValueError, match="needs v_mix"):
        at_estimate.guidance(z, t, None)
    with pytest.raises(ConfigError, match="raw_energy_at"):
        GuidanceConfig(raw_energy_at="noise")


def test_raw_energy_at_estimate_lowers_the_energy_of_the_next_clean_estimate():
    """One guided Heun step lowers E(D(ẑ_0)) at the state it reaches, against the unguided step."""
    torch.manual_seed(3)
    z = torch.randn(B, T, V, D)
    velocity = parts().velocity  # v = z / 2: ẑ_0(z, t) = (1 − t / 2) z
    unguided = GuidedHeunSampler(parts(), GuidanceConfig(eta_raw=0.0, eta_lat=0.0))
    guided = GuidedHeunSampler(parts(raw_energy=raw_energy),
                               GuidanceConfig(eta_raw=0.5, eta_lat=0.0, raw_energy_at="estimate"))
    t_next = torch.full((B,), 0.9)

    def estimate_energy(state):
        return raw_energy(decode(state - t_next[:, None, None, None] * velocity(state, t_next, None, None), None),
                          t_next, None)

    assert bool((estimate_energy(one_step(guided, z)) < estimate_energy(one_step(unguided, z))).all())
