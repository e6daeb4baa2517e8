"""The diffusion teacher: its loss learns, sampling is seeded per clip, CFG and the PF velocity."""

from __future__ import annotations

import pytest
import torch

from sketch2colab.models.denoiser import DenoiserConfig
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.models.diffusion import VPConfig, VPSchedule
from sketch2colab.models.features import CONTACT_JOINTS
from sketch2colab.models.teacher import DiffusionTeacher, foot_contact_loss, masked_mse, per_clip_normal

from generation_factories import D_LAT, EMB, H, O, SIL, SMALL, T, fake_decode, make_conditions


def make_teacher(seed: int = 0, **overrides) -> DiffusionTeacher:
    torch.manual_seed(seed)
    return DiffusionTeacher(DenoiserConfig(**{**SMALL, **overrides}), VPConfig(), D_LAT, H, O, SIL, EMB)


def replay_draws(teacher: DiffusionTeacher, z0: torch.Tensor, seed: int):
    """(τ, ε, z_τ) that ``teacher.loss`` draws from a generator seeded ``seed`` (after the dropout draw)."""
    g = torch.Generator().manual_seed(seed)
    torch.rand(z0.shape[0], generator=g)  # condition dropout
    tau = 1e-3 + (1 - 1e-3) * torch.rand(z0.shape[0], generator=g)
    noise = torch.randn(z0.shape, generator=g)
    return tau, noise, teacher.schedule.add_noise(z0, noise, tau).float()


def test_masked_mse_averages_present_slots_only():
    pred, target = torch.zeros(1, 2, 3, 4), torch.zeros(1, 2, 3, 4)
    pred[:, :, 0] = 2.0  # error 4 on every entry of slot 0
    pred[:, :, 2] = 100.0  # absent slot
    mask = torch.tensor([[True, True, False]])
    assert float(masked_mse(pred, target, mask)) == pytest.approx(2.0)  # (4 + 0) / 2 slots


def test_the_loss_learns_a_fixed_batch():
    teacher = make_teacher(cond_dropout=0.0, self_condition=1.0, widths=(48, 48))
    z0 = torch.randn(2, T, H + O, D_LAT)
    mask = torch.ones(2, H + O, dtype=torch.bool)
    cond = make_conditions()
    opt = torch.optim.Adam(teacher.parameters(), lr=3e-3)
    losses = []
    for _ in range(40):  # the same τ, noise and self-conditioning draw every step: a regression
        loss, parts = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(0))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]
    assert parts["self_conditioned"] == 1.0  # the distances came from the first pass's estimate


def test_v_prediction_teacher_trains_on_v_and_gives_eps():
    """diffusion.prediction = loss = "v": the loss is the masked MSE of the network's output
    against v = √ᾱ ε − √(1 − ᾱ) z_0, and eps() is √(1 − ᾱ) z_τ + √ᾱ v̂; with loss = "eps" the
    same draws give the ε-MSE of that ε̂."""
    torch.manual_seed(0)
    teacher = DiffusionTeacher(DenoiserConfig(**{**SMALL, "cond_dropout": 0.0, "self_condition": 0.0}),
                               VPConfig(prediction="v", loss="v"), D_LAT, H, O, SIL, EMB)
    for p in teacher.net.parameters():  # make the zero-initialised head non-zero
        p.data.add_(0.05 * torch.randn_like(p))
    z0, mask, cond = torch.randn(2, T, H + O, D_LAT), torch.ones(2, H + O, dtype=torch.bool), make_conditions()
    loss, parts = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(5))
    tau, noise, z_tau = replay_draws(teacher, z0, 5)
    s = teacher.schedule
    with torch.no_grad():
        out = teacher.prediction(z_tau, tau, cond, mask)
        eps = teacher.eps(z_tau, tau, cond, mask)
    ab = s.alpha_bar(tau).float()[:, None, None, None]
    assert float(loss.detach()) == pytest.approx(float(((out - (ab.sqrt() * noise - (1 - ab).sqrt() * z0)) ** 2).mean()), rel=1e-5)
    assert set(parts) == {"v_mse", "self_conditioned"}
    assert torch.allclose(eps, (1 - ab).sqrt() * z_tau + ab.sqrt() * out, atol=1e-6)
    teacher.schedule = VPSchedule(VPConfig(prediction="v", loss="eps"))
    loss, parts = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(5))
    assert float(loss.detach()) == pytest.approx(float(((eps - noise) ** 2).mean()), rel=1e-5)
    assert set(parts) == {"eps_mse", "self_conditioned"}


def test_foot_contact_loss_hand_case():
    """MDM's L_foot: one foot joint moves 0.1 m between frames 0 and 1 and 0.3 m between 1 and 2, in
    contact at frames 0 and 2; frame 2 is the last (no step after it), so only frame 0's step
    counts: 0.1² over 1 entry. The absent human's motion and contacts count for nothing."""
    pos = torch.zeros(1, 2, 3, 22, 3)
    j = CONTACT_JOINTS[2]
    pos[0, 0, 1, j, 0], pos[0, 0, 2, j, 0] = 0.1, 0.4
    pos[0, 1, :, j, 0] = torch.tensor([0.0, 5.0, 9.0])  # human 1 moves a lot but is absent
    contacts = torch.zeros(1, 2, 3, 4)
    contacts[0, 0, [0, 2], 2] = 1.0
    contacts[0, 1] = 1.0
    loss = foot_contact_loss(pos, contacts, torch.tensor([[True, False]]))
    assert float(loss) == pytest.approx(0.01)
    contacts[0, 0, 1, 2] = 1.0  # frame 1's step (0.3 m) now counts too: (0.01 + 0.09) / 2
    assert float(foot_contact_loss(pos, contacts, torch.tensor([[True, False]]))) == pytest.approx(0.05)
    none = foot_contact_loss(pos.requires_grad_(True), torch.zeros(1, 2, 3, 4), torch.ones(1, 2, dtype=torch.bool))
    assert float(none.detach()) == 0.0 and torch.autograd.grad(none.sum(), pos)[0].abs().sum() == 0


def test_the_foot_term_adds_alpha_bar_weighted_l_foot_of_the_clean_estimate():
    """foot_weight 0: the loss is the paper's, bit for bit; > 0: plus λ mean_b ᾱ_τ L_foot(D(ẑ_0)) with
    the same draws, L_foot taken 0 for clips with ᾱ_τ below foot_min_alpha_bar; it needs the contacts."""
    teacher = make_teacher(cond_dropout=0.0, self_condition=0.0)
    for p in teacher.net.parameters():
        p.data.add_(0.05 * torch.randn_like(p))
    z0, mask, cond = torch.randn(2, T, H + O, D_LAT), torch.ones(2, H + O, dtype=torch.bool), make_conditions()
    contacts = (torch.rand(2, H, 4 * T, 4, generator=torch.Generator().manual_seed(1)) > 0.5).float()
    plain, parts = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(3))
    off, _ = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(3), contacts, 0.0)
    assert torch.equal(plain, off) and "foot_contact" not in parts
    on, parts = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(3), contacts, 2.0, 0.5)
    tau, noise, z_tau = replay_draws(teacher, z0, 3)
    s = teacher.schedule
    with torch.no_grad():
        z0_hat = s.predict_z0(z_tau, teacher.eps(z_tau, tau, cond, mask), tau)
    ab = s.alpha_bar(tau).float()
    near = ab >= 0.5
    assert near.any() and not near.all()  # this draw has one clip on each side of the cut
    foot = foot_contact_loss(fake_decode(z0_hat, mask)["positions"], contacts, mask[:, :H]) * near
    expected = plain + 2.0 * (ab * foot).mean()
    assert float(on.detach()) == pytest.approx(float(expected.detach()), rel=1e-5) and float(foot.sum()) > 0
    assert parts["foot_contact"] == pytest.approx(float(foot[near].mean()), rel=1e-5)
    every, _ = teacher.loss(z0, cond, mask, fake_decode, torch.Generator().manual_seed(3), contacts, 2.0, 0.0)
    all_feet = foot_contact_loss(fake_decode(z0_hat, mask)["positions"], contacts, mask[:, :H])
    assert float(every.detach()) == pytest.approx(float((plain + 2.0 * (ab * all_feet).mean()).detach()), rel=1e-5)
    with pytest.raises(ValueError, match="foot_contacts"):
        teacher.loss(z0, cond, mask, fake_decode, None, None, 1.0)


def test_samples_are_seeded_per_clip_whatever_the_batch():
    teacher = make_teacher().eval()
    cond, mask = make_conditions(), torch.ones(2, H + O, dtype=torch.bool)
    mask[1, 2] = False

    def run(index, seeds):
        gens = [torch.Generator().manual_seed(s) for s in seeds]
        return teacher.sample(cond.select(index), mask[index], (T, H + O, D_LAT), fake_decode, gens,
                              sampler="ddim", steps=4)
    both = run(torch.tensor([0, 1]), [11, 12])
    alone = run(torch.tensor([1]), [12])
    assert torch.allclose(both[1:], alone, atol=1e-5)
    assert torch.equal(run(torch.tensor([0, 1]), [11, 12]), both)
    assert not torch.allclose(run(torch.tensor([0, 1]), [13, 12])[0], both[0])
    assert float(both[1, :, 2].abs().max()) == 0.0  # an absent slot stays empty


@pytest.mark.parametrize("sampler, steps", [("ddim", 4), ("ddpm", 1000)])
def test_clip_z0_keeps_the_sample_within_its_bound(sampler, steps):
    teacher = make_teacher().eval()
    cond, mask = make_conditions(1), torch.ones(1, 3, dtype=torch.bool)
    teacher.guided_eps = lambda z, *args: torch.full_like(z, 3.0)  # ε̂ far from any noise: ẑ_0 far out

    def run(clip):
        teacher.schedule = VPSchedule(VPConfig(clip_z0=clip))
        gens = [torch.Generator().manual_seed(0)]
        return teacher.sample(cond, mask, (T, 3, D_LAT), fake_decode, gens, sampler=sampler, steps=steps)
    assert float(run(0.5).abs().max()) <= 0.5 + 1e-5  # the last update returns ẑ_0 itself (ᾱ_0 = 1)
    assert float(run(0.0).abs().max()) > 0.5
    z, eps, tau = torch.randn(2, 4), 3.0 * torch.randn(2, 4), torch.tensor([0.3, 0.9])
    clipped = VPSchedule(VPConfig(clip_z0=1.0))
    z0 = clipped.predict_z0(z, clipped.clip_eps(z, eps, tau, 1.0), tau)
    torch.testing.assert_close(z0, clipped.predict_z0(z, eps, tau).clamp(-1.0, 1.0))
    with pytest.raises(ConfigError, match="clip_z0"):
        VPConfig(clip_z0=-1.0)


def test_ddpm_needs_the_full_grid_and_unknown_samplers_are_refused():
    teacher = make_teacher().eval()
    cond, mask = make_conditions(1), torch.ones(1, 3, dtype=torch.bool)
    gens = [torch.Generator().manual_seed(0)]
    with pytest.raises(ValueError, match="1000"):
        teacher.sample(cond, mask, (T, 3, D_LAT), fake_decode, gens, sampler="ddpm", steps=50)
    with pytest.raises(ValueError, match="heun"):
        teacher.sample(cond, mask, (T, 3, D_LAT), fake_decode, gens, sampler="heun", steps=5)


def test_guided_eps_with_weight_one_is_conditional_and_pf_velocity_is_s7():
    teacher = make_teacher()
    with torch.no_grad():
        for p in teacher.parameters():
            if p.abs().max() == 0:
                p.normal_(0, 0.05)
    z, tau = torch.randn(2, T, 3, D_LAT), torch.tensor([0.3, 0.8])
    mask, cond = torch.ones(2, 3, dtype=torch.bool), make_conditions()
    with torch.no_grad():
        eps = teacher.eps(z, tau, cond, mask)
        assert torch.allclose(teacher.guided_eps(z, tau, cond, mask, None, 1.0), eps)
        uncond = teacher.eps(z, tau, None, mask)
        assert torch.allclose(teacher.guided_eps(z, tau, cond, mask, None, 1.6), uncond + 1.6 * (eps - uncond),
                              atol=1e-5)
        v = teacher.pf_velocity(z, tau, cond, mask)
        s = teacher.schedule
        beta, sigma = s.beta(tau).view(-1, 1, 1, 1), (1 - s.alpha_bar(tau)).sqrt().view(-1, 1, 1, 1)
        assert torch.allclose(v, (-0.5 * beta * (z - eps / sigma)).float(), atol=1e-4)


def test_per_clip_normal_uses_each_generator():
    a = per_clip_normal((3,), [torch.Generator().manual_seed(1), torch.Generator().manual_seed(2)])
    b = per_clip_normal((3,), [torch.Generator().manual_seed(2)])
    assert torch.equal(a[1], b[0])


def test_score_is_minus_eps_over_sigma():
    """∇ log p_τ ≈ −ε̂ / √(1 − ᾱ_τ) (micro-Langevin's score), zero at absent slots."""
    teacher = make_teacher().eval()
    z = torch.randn(2, T, H + O, D_LAT)
    mask = torch.ones(2, H + O, dtype=torch.bool)
    mask[1, -1] = False
    tau = torch.tensor([0.001, 0.3])
    cond = make_conditions()
    with torch.no_grad():
        eps = teacher.eps(z, tau, cond, mask)
        score = teacher.score(z, tau, cond, mask)
    sigma = (1.0 - VPSchedule(VPConfig()).alpha_bar(tau)).sqrt().float()
    expected = -eps / sigma[:, None, None, None]
    torch.testing.assert_close(score[0], expected[0])
    torch.testing.assert_close(score[1, :, :-1], expected[1, :, :-1])
    assert (score[1, :, -1] == 0).all()
