"""The latent denoiser: S12 entity attention, S13 keyframe gate, path phase, masking, CFG, routes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.models.denoiser import (Conditions, DenoiserConfig, classifier_free_guidance, entity_distances,
                                          keyframe_gate, menger_curvature, path_phase)
from sketch2colab.models.denoiser.blocks import EntityAttention
from sketch2colab.models.denoiser.conditions import clip_text_embeddings
from sketch2colab.models.evaluator_text import TextEmbeddingCache

from generation_factories import B, D_LAT, H, O, T, make_conditions, make_net, randomize


def test_entity_attention_matches_a_hand_computed_s12():
    torch.manual_seed(0)
    att = EntityAttention(8, heads=1, distance_bias=True)
    randomize(att)
    with torch.no_grad():
        att.rho.fill_(math.log(math.e ** 2.0 - 1.0))  # λ = softplus(ρ) = 2 per metre
    h = torch.randn(1, 1, 3, 8)
    dist = torch.tensor([[[0.0, 1.0, 3.0], [1.0, 0.0, 2.0], [3.0, 2.0, 0.0]]])[None]  # (1, 1, 3, 3)
    mask = torch.ones(1, 3, dtype=torch.bool)
    x = F.layer_norm(h[0, 0], (8,), att.norm.weight, att.norm.bias)
    q, k, v = (x @ att.qkv.weight.T + att.qkv.bias).chunk(3, dim=-1)
    weights = torch.softmax(q @ k.T / math.sqrt(8) - 2.0 * dist[0, 0], dim=-1)  # Eq. (S12)
    expected = h[0, 0] + att.out(weights @ v)
    assert torch.allclose(att(h, mask, dist)[0, 0], expected, atol=1e-6)


def test_a_far_entity_gets_no_attention_at_large_lambda():
    torch.manual_seed(0)
    att = randomize(EntityAttention(8, heads=2, distance_bias=True))
    with torch.no_grad():
        att.rho.fill_(50.0)  # λ ≈ 50 per metre
    h = torch.randn(1, 1, 3, 8)
    changed = h.clone()
    changed[0, 0, 2] = torch.randn(8) * 5  # entity 2's features, 10 m away from the others
    dist = torch.tensor([[0.0, 0.5, 10.0], [0.5, 0.0, 10.0], [10.0, 10.0, 0.0]])[None, None]
    mask = torch.ones(1, 3, dtype=torch.bool)
    a, b = att(h, mask, dist), att(changed, mask, dist)
    assert torch.allclose(a[0, 0, :2], b[0, 0, :2], atol=1e-6)
    with torch.no_grad():
        att.rho.fill_(-30.0)  # λ ≈ 0: the same change now reaches entities 0 and 1
    assert not torch.allclose(att(h, mask, dist)[0, 0, :2], att(changed, mask, dist)[0, 0, :2], atol=1e-3)


def test_lambda_is_nonnegative_and_absent_without_distance_bias():
    att = EntityAttention(8, 2, distance_bias=True)
    with torch.no_grad():
        att.rho.fill_(-100.0)
    assert (att.lam() >= 0).all()
    assert EntityAttention(8, 2, distance_bias=False).lam() is None


def test_keyframe_gate_s13_at_a_chosen_step():
    gate = keyframe_gate(torch.tensor([[0.5, 0.0]]), torch.tensor([[True, False]]), num_steps=30, sigma=0.025)
    q = 15  # (q - 1) / (T_lat - 1) = 14 / 29
    assert float(gate[0, q - 1, 0]) == pytest.approx(math.exp(-0.5 * ((14 / 29 - 0.5) / 0.025) ** 2), rel=1e-6)
    assert float(gate[0, :, 1].abs().max()) == 0.0  # a padded keyframe gates nothing


def test_path_phase_on_a_straight_line():
    line = torch.stack([torch.linspace(0, 2, 9), torch.zeros(9), torch.zeros(9)], -1)[None, None]  # 2 m along x
    phase = path_phase(line, torch.tensor([[[0.2, 0.8]]]), num_steps=31)  # clock q/30
    clock = torch.linspace(0, 1, 31)
    s = ((clock - 0.2) / 0.6).clamp(0, 1)
    assert torch.allclose(phase.phase[0, 0, :, 0], s, atol=1e-6)
    inside = (clock >= 0.2 - 1e-6) & (clock <= 0.8 + 1e-6)
    assert torch.equal(phase.inside[0, 0], inside)
    assert torch.allclose(phase.phase[0, 0, :, 1], torch.where(inside, 2.0 / 0.6, 0.0), atol=1e-5)
    assert float(phase.phase[0, 0, :, 2].abs().max()) < 1e-6  # κ = 0
    assert torch.allclose(phase.position[0, 0, :, 0], 2 * s, atol=1e-5)


def test_path_phase_curvature_on_a_circle_is_one_over_radius():
    r = 1.5
    ang = torch.linspace(0, math.pi, 181)
    arc = torch.stack([r * torch.cos(ang), torch.zeros_like(ang), r * torch.sin(ang)], -1)[None, None]
    phase = path_phase(arc, torch.tensor([[[0.0, 1.0]]]), num_steps=20)
    assert torch.allclose(phase.phase[0, 0, :, 2], torch.full((20,), 1 / r), rtol=1e-3)
    assert torch.allclose(menger_curvature(arc)[0, 0], torch.full((181,), 1 / r), rtol=1e-3)
    assert torch.allclose(phase.position[0, 0].norm(dim=-1), torch.full((20,), r), rtol=1e-3)


def test_entity_distances_have_zero_diagonal_and_pool_frames():
    pos = torch.zeros(1, 3, 120, 3)
    pos[0, 1, :, 0] = 2.0
    pos[0, 2, :60, 2] = 1.0  # entity 2 is 1 m along z in the first half only
    d = entity_distances(pos, num_steps=30)
    assert d.shape == (1, 30, 3, 3)
    assert torch.allclose(d.diagonal(dim1=-2, dim2=-1), torch.zeros(1, 30, 3))
    assert torch.allclose(d[0, :, 0, 1], torch.full((30,), 2.0))
    assert float(d[0, 0, 0, 2]) == pytest.approx(1.0) and float(d[0, -1, 0, 2]) == pytest.approx(0.0)


@pytest.mark.parametrize("routes", ["unified", "parallel_controlnets", "trajectory_only"])
def test_a_padded_entity_slot_does_not_change_present_outputs(routes):
    net = randomize(make_net(routes=routes)).eval()
    z = torch.randn(B, T, H + O, D_LAT)
    mask = torch.ones(B, H + O, dtype=torch.bool)
    mask[:, 2] = False
    cond = make_conditions()
    other = z.clone()
    other[:, :, 2] = 100 * torch.randn(B, T, D_LAT)  # garbage in the padded object slot
    dist = torch.rand(B, T, 3, 3)
    dist2 = dist.clone()
    dist2[:, :, 2, :] = dist2[:, :, :, 2] = 7.0
    with torch.no_grad():
        a, b = net(z, torch.rand(B), cond, mask, dist), net(other, torch.rand(B).fill_(0.3), cond, mask, dist2)
        a = net(z, torch.full((B,), 0.3), cond, mask, dist)
    assert torch.allclose(a[:, :, :, :2], b[:, :, :, :2], atol=1e-5)
    assert float(b[:, :, :, 2].abs().max()) == 0.0


def test_fresh_routes_are_a_no_op_and_cfg_weight_one_is_the_conditional_output():
    net = make_net()
    with torch.no_grad():  # a trained-looking backbone, but fresh (zero-initialised) route outputs
        g = torch.Generator().manual_seed(3)
        for name, p in net.named_parameters():
            if p.abs().max() == 0 and not name.startswith(("routes.", "route_", "bias_")):
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
    z, mask, t = torch.randn(B, T, 3, D_LAT), torch.ones(B, 3, dtype=torch.bool), torch.rand(B)
    with torch.no_grad():
        cond_out, uncond_out = net(z, t, make_conditions(), mask), net(z, t, None, mask)
    assert float(cond_out.abs().max()) > 0
    assert torch.allclose(cond_out, uncond_out, atol=1e-6)
    assert torch.allclose(classifier_free_guidance(cond_out, uncond_out + 1.0, 1.0), cond_out, atol=1e-6)


@pytest.mark.parametrize("routes", ["unified", "parallel_controlnets", "trajectory_only"])
def test_dropped_conditions_equal_the_unconditional_pass_and_conditions_matter(routes):
    net = randomize(make_net(routes=routes)).eval()
    z, mask, t = torch.randn(B, T, 3, D_LAT), torch.ones(B, 3, dtype=torch.bool), torch.rand(B)
    cond = make_conditions()
    with torch.no_grad():
        uncond = net(z, t, None, mask)
        dropped = net(z, t, cond.unconditional(), mask)
        full = net(z, t, cond, mask)
        other = net(z, t, make_conditions(seed=5), mask)
    assert torch.allclose(dropped, uncond, atol=1e-6)
    assert not torch.allclose(full, other, atol=1e-3)


def _count_route_calls(net) -> list:
    calls = []
    net.routes.register_forward_hook(lambda *_: calls.append(1))
    return calls


def test_route_features_are_computed_once_per_conditions_without_autograd_and_match_a_fresh_pass():
    net = randomize(make_net()).eval()
    calls = _count_route_calls(net)
    z, mask = torch.randn(B, T, 3, D_LAT), torch.ones(B, 3, dtype=torch.bool)
    cond = make_conditions()
    with torch.no_grad():
        outs = [net(z * s, torch.full((B,), s), cond, mask) for s in (0.9, 0.5, 0.1)]  # three solver steps
        fresh = [net(z * s, torch.full((B,), s), replace(cond), mask) for s in (0.9, 0.5, 0.1)]  # new objects
    assert len(calls) == 1 + 3  # one for the three steps on `cond`, one per fresh copy
    for a, b in zip(outs, fresh):
        assert torch.equal(a, b)
    assert cond.with_unconditional is cond.with_unconditional  # the CFG batch is built once too
    both = Conditions.concat(cond, cond.unconditional())
    assert all(torch.equal(getattr(cond.with_unconditional, f), getattr(both, f))
               for f in ("keep", "paths_3d", "keyposes_3d", "embeddings"))


def test_cached_route_features_follow_in_place_weight_updates_and_training_recomputes_them():
    net = randomize(make_net()).eval()
    calls = _count_route_calls(net)
    z, mask, t = torch.randn(B, T, 3, D_LAT), torch.ones(B, 3, dtype=torch.bool), torch.rand(B)
    cond = make_conditions()
    with torch.no_grad():
        before = net(z, t, cond, mask)
        net.routes.tr[0].weight.add_(0.5)  # what an optimizer step or load_state_dict does
        after = net(z, t, cond, mask)
        fresh = net(z, t, replace(cond), mask)
    assert len(calls) == 3 and not torch.allclose(before, after) and torch.equal(after, fresh)
    out = net(z, t, cond, mask)  # autograd on: recomputed, and the routes get gradients
    out.square().sum().backward()
    assert len(calls) == 4
    assert float(net.routes.tr[0].weight.grad.abs().sum()) > 0


def test_the_text_route_is_a_fresh_no_op_then_acts_only_on_clips_with_text():
    z, mask, t = torch.randn(B, T, 3, D_LAT), torch.ones(B, 3, dtype=torch.bool), torch.rand(B)
    cond = make_conditions()
    other_text = replace(cond, text=torch.roll(cond.text, 1, dims=0))
    fresh = make_net(text_route=True)
    with torch.no_grad():
        assert torch.equal(fresh(z, t, cond, mask), fresh(z, t, other_text, mask))  # zero-initialised output
    net = randomize(make_net(text_route=True)).eval()
    no_text = replace(cond, text_mask=torch.tensor([False, True]))
    with torch.no_grad():
        full, changed = net(z, t, cond, mask), net(z, t, other_text, mask)
        a, b = net(z, t, no_text, mask), net(z, t, replace(no_text, text=other_text.text), mask)
        dropped = net(z, t, replace(other_text, keep=torch.zeros(B, dtype=torch.bool)), mask)
    assert not torch.allclose(full, changed, atol=1e-4)  # the text is used ...
    assert torch.equal(a[0], b[0]) and not torch.allclose(a[1], b[1], atol=1e-4)  # ... only where a clip has one
    assert torch.allclose(dropped, net(z, t, None, mask), atol=1e-6)  # and dropped with the other conditions (CFG)
    plain = sum(p.numel() for p in make_net().parameters())
    assert sum(p.numel() for p in make_net(text_route=True).parameters()) > plain  # off: no text weights


def test_clip_text_embeddings_average_the_descriptions_and_mark_clips_without_text():
    class Fixed:  # a SentenceEncoder stand-in: fixed unit rows per description
        name, version, dim = "fixed", "0", 4
        rows = {"a man lifts a box": [1.0, 0.0, 0.0, 0.0], "he lifts it": [0.0, 1.0, 0.0, 0.0],
                "move1 carry together": [0.0, 0.0, 0.0, 1.0]}

        def encode(self, texts):
            return np.array([self.rows[t] for t in texts], np.float32)

    text, present = clip_text_embeddings(["a man lifts a box\nhe lifts it", "", "move1_carry_together"],
                                         TextEmbeddingCache(Fixed(), dim=4))
    r = 1 / math.sqrt(2)
    assert torch.allclose(text, torch.tensor([[r, r, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]))
    assert present.tolist() == [True, False, True]


@pytest.mark.parametrize("overrides", [dict(routes="parallel_controlnets"), dict(routes="trajectory_only"),
                                       dict(temporal_bias=False, distance_bias=False), dict(num_phases=3),
                                       dict(text_route=True)])
def test_every_switch_builds_and_trains_its_routes(overrides):
    net = make_net(**overrides)
    z, mask, t = torch.randn(B, T, 3, D_LAT), torch.ones(B, 3, dtype=torch.bool), torch.rand(B)
    out = net(z, t, make_conditions(), mask, torch.rand(B, T, 3, 3))
    assert out.shape == (B, overrides.get("num_phases", 1), T, 3, D_LAT)
    (out - torch.randn(out.shape)).square().mean().backward()
    grads = {n: p.grad for n, p in net.named_parameters() if p.grad is not None}
    # the zero-initialised output layer receives gradient: training moves it off zero
    assert float(grads["head.base.weight"].abs().max()) > 0


def test_bad_denoiser_config_is_refused_with_the_value():
    with pytest.raises(ConfigError, match="routes"):
        DenoiserConfig(routes="bogus")
    with pytest.raises(ConfigError, match="widths"):
        DenoiserConfig(widths=(30,), heads=4)
