"""The flow student: the phase mixture of Eq. (S44), CFG, and its phase-1 objective (S6 + S10)."""

from __future__ import annotations

import torch

from sketch2colab.models.denoiser import DenoiserConfig
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.models.flow import TimeMap
from sketch2colab.models.student import FlowStudent, mix_phases
from sketch2colab.models.teacher import DiffusionTeacher

from generation_factories import D_LAT, EMB, H, O, SIL, SMALL, T, fake_decode, make_conditions


def test_mix_phases_is_a_convex_combination_per_latent_step():
    fields = torch.zeros(1, 2, 3, 1, 1)  # (B, S, T, V, d)
    fields[0, 0], fields[0, 1] = 1.0, 3.0
    pi = torch.tensor([[[1.0, 0.0], [0.5, 0.5], [0.25, 0.75]]])  # (B, T, S)
    assert torch.allclose(mix_phases(fields, pi)[0, :, 0, 0], torch.tensor([1.0, 2.0, 2.5]))
    assert torch.allclose(mix_phases(fields, None)[0, :, 0, 0], torch.full((3,), 2.0))  # uniform


def _student(**overrides) -> FlowStudent:
    torch.manual_seed(0)
    return FlowStudent(DenoiserConfig(**{**SMALL, **overrides}), D_LAT, H, O, SIL, EMB)


def test_guided_velocity_with_weight_one_is_conditional():
    student = _student(num_phases=3)
    with torch.no_grad():
        for p in student.parameters():
            if p.abs().max() == 0:
                p.normal_(0, 0.05)
    z, t, mask = torch.randn(2, T, 3, D_LAT), torch.tensor([0.2, 0.9]), torch.ones(2, 3, dtype=torch.bool)
    pi = torch.softmax(torch.randn(2, T, 3), -1)
    cond = make_conditions()
    with torch.no_grad():
        v = student.velocity(z, t, cond, mask, pi)
        assert torch.allclose(student.guided_velocity(z, t, cond, mask, pi, None, 1.0), v)
        u = student.velocity(z, t, None, mask, pi)
        # float32: the conditional half of the batch-of-4 pass differs from this batch-of-2
        # pass by ~1e-5 (1.3e-5 with 8 trajectory joints per human), doubled by ω = 2
        assert torch.allclose(student.guided_velocity(z, t, cond, mask, pi, None, 2.0), u + 2.0 * (v - u), atol=1e-4)


def test_phase1_loss_learns_a_fixed_batch_and_reports_both_terms():
    student = _student(widths=(48, 48), cond_dropout=0.0, self_condition=1.0)
    teacher = DiffusionTeacher(DenoiserConfig(**SMALL), VPConfig(), D_LAT, H, O, SIL, EMB).eval()
    tm = TimeMap(teacher.schedule, grid=2000)
    z0, mask, cond = torch.randn(2, T, 3, D_LAT), torch.ones(2, 3, dtype=torch.bool), make_conditions()
    opt = torch.optim.Adam(student.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss, parts = student.phase1_loss(z0, cond, mask, fake_decode, teacher, tm, 0.5,
                                          generator=torch.Generator().manual_seed(0))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.6 * losses[0]
    assert parts["rf"] >= 0 and parts["distill"] >= 0
