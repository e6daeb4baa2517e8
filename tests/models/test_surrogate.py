"""The Jacobian surrogate B_ρ (Supp. S3, Eqs. S47, S48): shapes, linearity, absent slots, the
block-Toeplitz / low-rank / GroupNorm structure by hand, TV, the loss, and training on toy decoders."""

from __future__ import annotations

import pytest
import torch

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.models.surrogate import (JacobianSurrogate, SurrogateConfig, batch_cosine, human_channels,
                                           motion_probes, object_channels, pack_cotangents, surrogate_loss)

B, H, O, K_O, D, S = 2, 2, 1, 2, 8, 2   # clips, humans, objects, anchors, latent channels, frames per step
T = 8                                   # latent steps
N = T * S                               # motion frames


def make(seed: int = 0, **config) -> JacobianSurrogate:
    torch.manual_seed(seed)
    cfg = SurrogateConfig(**{"rank": 4, "groups": 2, **config})
    return JacobianSurrogate(cfg, D, H, O, S, K_O).double()


def cotangents(seed: int = 0, batch: int = B) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    shapes = {"positions": (batch, H, N, 22, 3), "rotations_6d": (batch, H, N, 22, 6),
              "object_poses": (batch, O, N, 7), "object_anchors": (batch, O, N, K_O, 3)}
    return {k: torch.randn(s, generator=g, dtype=torch.float64) for k, s in shapes.items()}


def latent(batch: int = B, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, T, H + O, D, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


def dense_reference(model: JacobianSurrogate, grads: dict) -> torch.Tensor:
    """(B_ρ u)[q, v] = Σ_τ U W_τ V_typeᵀ u[s (q − 3) + τ, v] written as the module docstring's loop."""
    humans, objects = pack_cotangents(grads, B, N, H, O, K_O, model.kernel)
    blocks_h, blocks_o = model.blocks()  # (7s, d, D_h), (7s, d, D_o)
    out = torch.zeros(B, T, H + O, D, dtype=torch.float64)
    half = model.config.kernel_size // 2
    for q in range(T):
        for tau in range(blocks_h.shape[0]):
            n = S * (q - half) + tau
            if 0 <= n < N:
                out[:, q, :H] += humans[:, :, n] @ blocks_h[tau].t()
                out[:, q, H:] += objects[:, :, n] @ blocks_o[tau].t()
    return out


def test_shapes_and_the_formula_of_the_docstring():
    model, grads = make(), cotangents()
    out = model(latent(), None, grads)
    assert out.shape == (B, T, H + O, D)
    torch.testing.assert_close(out, dense_reference(model, grads))
    assert human_channels() == 198 and object_channels(K_O) == 7 + 3 * K_O


def test_linear_in_the_cotangents_and_missing_keys_count_zero():
    model, u, v = make(), cotangents(1), cotangents(2)
    z = latent()
    mixed = {k: 2.0 * u[k] - 0.5 * v[k] for k in u}
    torch.testing.assert_close(model(z, None, mixed), 2.0 * model(z, None, u) - 0.5 * model(z, None, v))
    only_positions = {"positions": u["positions"]}
    zeros = {k: torch.zeros_like(x) if k != "positions" else x for k, x in u.items()}
    torch.testing.assert_close(model(z, None, only_positions), model(z, None, zeros))


def test_latent_variant_is_linear_in_u_starts_static_and_reads_z():
    static, varying = make(3), make(3, conditioning="latent")
    u, z = cotangents(4), latent()
    torch.testing.assert_close(varying(z, None, u), static(z, None, u))  # zero-initialised gains
    with torch.no_grad():
        for p in varying.gain.parameters():
            p.normal_(0.0, 0.3)
    assert not torch.allclose(varying(z, None, u), varying(latent(seed=9), None, u))
    v = cotangents(5)
    torch.testing.assert_close(varying(z, None, {k: u[k] + 3 * v[k] for k in u}),
                               varying(z, None, u) + 3 * varying(z, None, v))


def test_absent_slots_give_zero_and_their_cotangents_change_nothing():
    model, u = make(), cotangents()
    mask = torch.tensor([[True, False, True], [True, True, False]])
    out = model(latent(), None, u, mask)
    assert out[0, :, 1].abs().max() == 0 and out[1, :, 2].abs().max() == 0
    changed = {k: x.clone() for k, x in u.items()}
    changed["positions"][0, 1] += 5.0          # clip 0's absent human
    changed["object_anchors"][1, 0] -= 3.0     # clip 1's absent object
    torch.testing.assert_close(model(latent(), None, changed, mask), out)


def test_block_toeplitz_support_and_shift():
    """A unit cotangent at frame n reaches latent steps |q − n // s| <= 3 only; moving it by s
    frames moves the response by one latent step (away from the ends)."""
    model = make()
    z = latent(1)

    def response(frame: int) -> torch.Tensor:
        u = {"positions": torch.zeros(1, H, N, 22, 3, dtype=torch.float64)}
        u["positions"][0, 0, frame, 5, 1] = 1.0
        return model(z, None, u)[0, :, 0]  # (T, d)

    frame = 7
    r = response(frame)
    reached = {q for q in range(T) if r[q].abs().max() > 0}
    assert reached <= set(range(frame // S - 3, frame // S + 4)) and frame // S in reached
    torch.testing.assert_close(response(frame + S)[1:], r[:-1])


def test_every_block_has_rank_at_most_r():
    model = make(rank=3)
    blocks_h, blocks_o = model.blocks()
    assert blocks_h.shape == (model.config.kernel_size * S, D, human_channels())
    ranks = torch.linalg.matrix_rank(torch.cat([blocks_h, blocks_o], dim=2))
    assert int(ranks.max()) <= 3 and int(ranks.max()) == 3


def test_group_norm_standardises_each_group_of_latent_channels():
    model = make(groups=2)
    with torch.no_grad():
        model.gn_weight.copy_(torch.arange(1.0, D + 1))
        model.gn_bias.fill_(0.5)
    raw = model.out_raw.detach().reshape(2, D // 2, -1)  # (groups, channels per group, r)
    mean, var = raw.mean(1, keepdim=True), raw.var(1, unbiased=False, keepdim=True)
    standard = ((raw - mean) / (var + 1e-5).sqrt()).reshape(D, -1)  # GroupNorm's eps = 1e-5
    expected = torch.arange(1.0, D + 1, dtype=torch.float64)[:, None] * standard + 0.5
    torch.testing.assert_close(model.out_factor(), expected)
    assert torch.equal(make(groups=0).out_factor(), make(groups=0).out_raw)


def test_total_variation_by_hand():
    model = make(groups=0)
    with torch.no_grad():
        model.kernel.copy_(torch.ones_like(model.kernel))
    assert float(model.total_variation().detach()) == 0.0  # a constant kernel has no variation
    with torch.no_grad():
        model.kernel.zero_()
        model.kernel[..., 3] = torch.eye(model.config.rank)  # one non-zero tap: block B_3 = U Vᵀ
    b3 = torch.cat([model.out_raw @ model.in_human.t(), model.out_raw @ model.in_object.t()], dim=1)
    taps = model.kernel.shape[-1]
    expected = 2 * b3.abs().sum() / ((taps - 1) * b3.numel())  # it enters |B_3 − B_2| and |B_4 − B_3|
    torch.testing.assert_close(model.total_variation(), expected)


def test_bad_configs_are_refused():
    with pytest.raises(ConfigError, match="kernel_size"):
        SurrogateConfig(kernel_size=6)
    with pytest.raises(ConfigError, match="conditioning"):
        SurrogateConfig(conditioning="dynamic")
    with pytest.raises(ConfigError, match="divide"):
        JacobianSurrogate(SurrogateConfig(groups=3), 8, H, O, S, K_O)


def _matrix_decoder(mats: dict[str, torch.Tensor]):
    """The linear decoder z -> {key: z_flat @ Mᵀ} (B, ...motion shape) of one matrix per motion key."""
    shapes = {k: x.shape[1:] for k, x in cotangents(batch=1).items()}

    def decode(z: torch.Tensor, mask=None) -> dict:
        flat = z.reshape(z.shape[0], -1)  # (B, T·V·d)
        return {k: (flat @ m.t()).reshape(z.shape[0], *shapes[k]) for k, m in mats.items()}

    return decode


def toy_linear_decoder(operator: JacobianSurrogate):
    """A linear D with (∂D/∂z)ᵀ = ``operator``: ⟨u, D(z)⟩ = ⟨operator u, z⟩ for every u.

    D's matrix is read off by applying the adjoint of ``operator`` to the latent basis vectors.
    """
    basis = torch.eye(T * (H + O) * D, dtype=torch.float64).reshape(-1, T, H + O, D)  # (T·V·d, T, V, d)
    u = {k: torch.zeros(len(basis), *x.shape[1:], dtype=torch.float64, requires_grad=True)
         for k, x in cotangents(batch=1).items()}
    pairing = (operator(basis, None, u) * basis).sum()
    columns = torch.autograd.grad(pairing, list(u.values()))  # D(e_i) for every basis vector e_i
    return _matrix_decoder({k: c.detach().reshape(len(basis), -1).t() for k, c in zip(u, columns)})


def dense_linear_decoder(seed: int):
    """A linear decoder with a dense random Jacobian (no Toeplitz or low-rank structure)."""
    g = torch.Generator().manual_seed(seed)
    return _matrix_decoder({k: torch.randn(x[0].numel(), T * (H + O) * D, generator=g, dtype=torch.float64)
                            for k, x in cotangents(batch=1).items()})


def fit_and_measure(decode, steps: int, seed: int = 0) -> tuple[float, float]:
    """Train a fresh B_ρ on probes of ``decode`` with L_B (Adam); val cosine before and after."""
    model = make(seed + 10)
    mask = torch.ones(B, H + O, dtype=torch.bool)
    opt = torch.optim.Adam(model.parameters(), lr=2e-2)
    gen = torch.Generator().manual_seed(seed)

    def val_cosine() -> float:
        z = latent(seed=99).requires_grad_(True)
        motion = decode(z)
        _, parts = surrogate_loss(model, z, motion, mask, 8, 1.0, 0.0, torch.Generator().manual_seed(7))
        return parts["probe_cosine"]

    before = val_cosine()
    for step in range(steps):
        z = latent(seed=step).requires_grad_(True)
        loss, _ = surrogate_loss(model, z, decode(z), mask, 4, 1.0, 1e-4, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return before, val_cosine()


def test_training_recovers_a_jacobian_it_can_represent():
    """Toy LINEAR decoder whose Jacobian transpose is a B_ρ of the same structure: L_B drives the
    probe cosine from ~0 to ~1; the same training on a dense random decoder cannot."""
    truth = make(seed=42)
    before, after = fit_and_measure(toy_linear_decoder(truth), steps=200)
    assert abs(before) < 0.3 and after > 0.99, (before, after)
    _, dense_after = fit_and_measure(dense_linear_decoder(5), steps=200)
    assert dense_after < 0.5, dense_after


def test_loss_is_zero_fit_for_the_exact_operator():
    truth = make(seed=1)
    decode = toy_linear_decoder(truth)
    mask = torch.tensor([[True, True, True], [True, False, True]])
    z = latent().requires_grad_(True)
    _, parts = surrogate_loss(truth, z, decode(z), mask, 3, 2.0, 0.0, torch.Generator().manual_seed(0))
    assert parts["fit"] < 1e-20 and parts["probe_cosine"] > 1 - 1e-9
    _, off = surrogate_loss(make(seed=2), z, decode(z), mask, 3, 2.0, 0.0, torch.Generator().manual_seed(0))
    assert off["fit"] > 1e-3


@pytest.mark.parametrize("name, index", [("kernel", (0, slice(None), 5)), ("out_raw", (slice(None), 1)),
                                         ("in_object", (slice(0, 6), 2))])
def test_loss_gradient_checks(name, index):
    """gradcheck of L_B (fit + TV, through GroupNorm) with respect to a slice of one factor."""
    student, decode = make(seed=2), toy_linear_decoder(make(seed=1))
    mask = torch.tensor([[True, True, True], [True, False, True]])
    z = latent().requires_grad_(True)
    motion = decode(z)
    original = getattr(student, name)

    def loss_of(part: torch.Tensor) -> torch.Tensor:
        full = original.detach().clone()
        full[index] = part
        del student._parameters[name]
        setattr(student, name, full)
        try:
            return surrogate_loss(student, z, motion, mask, 2, 1.0, 0.5, torch.Generator().manual_seed(3))[0]
        finally:
            delattr(student, name)
            student.register_parameter(name, original)

    assert torch.autograd.gradcheck(loss_of, (original.detach()[index].clone().requires_grad_(True),))


def test_probes_are_zero_at_absent_slots_and_scaled_by_sigma():
    motion = cotangents(batch=3)
    mask = torch.tensor([[True, True, True], [True, False, False], [True, True, True]])
    probes = motion_probes(motion, mask, H, 0.5, torch.Generator().manual_seed(0))
    assert probes["positions"][1, 1].abs().max() == 0 and probes["object_poses"][1].abs().max() == 0
    big = torch.cat([p.flatten() for p in probes.values()])
    assert 0.45 < float(big[big != 0].std()) < 0.55
    per_key = motion_probes(motion, mask, H, {"positions": 2.0, "rotations_6d": 0.0, "object_poses": 1.0,
                                               "object_anchors": 1.0}, torch.Generator().manual_seed(0))
    assert per_key["rotations_6d"].abs().max() == 0
    torch.testing.assert_close(per_key["positions"], 4.0 * probes["positions"])  # same draws, σ 2 vs 0.5
    assert torch.allclose(batch_cosine(torch.ones(2, 3), torch.ones(2, 3) * 4), torch.ones(2))
