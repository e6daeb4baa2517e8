"""The Jacobian surrogate B_ρ ≈ (∂D/∂z)ᵀ (Supp. S2.5.6, S3: Eqs. S36, S47, S48).

B_ρ maps a cotangent on the decoded motion M_{1:N} (N × D_full) to latent space
(T_lat × V × d), so the sampler can route raw-space energy gradients into latent space without
a backward pass through the decoder (u_raw = −B_ρ ∇_M Σ_r λ_r(t) E_r, Eq. S36).

How "a low-rank, block-Toeplitz operator" (S3) is read here. The motion cotangent of entity slot
v (humans first, then objects, as the VQ-VAE's slots) at frame n is a vector u[n, v] of the
slot type's motion channels: a human's positions (22 × 3) and 6D rotations (22 × 6), D_h = 198;
an object's pose (7) and anchors (K_o × 3), D_o = 7 + 3 K_o. With s = N / T_lat motion frames
per latent step, ::

    (B_ρ u)[q, v] = Σ_{τ = 0}^{7s − 1}  U W_τ V_{type(v)}ᵀ u[s (q − 3) + τ, v]        (U: d × r, W_τ: r × r, V: D × r)

* block-Toeplitz: grouping the motion frames into blocks of s (one block per latent step), the
  block of B_ρ from motion block q' to latent step q depends only on q' − q, and is 0 unless
  |q' − q| <= 3: the temporal kernel has size 7 (latent steps, i.e. 7 s motion frames, centred
  on step q's own block). It is one strided 1D convolution (stride s, kernel 7 s).
* shared across entity channels: W, U are the same for every entity slot; only the motion-side
  factor V differs between the two slot types, whose motion channels differ. B_ρ does not mix
  slots (the decoder's entity attention is not modelled; ``benchmarks/surrogate.py`` prints the
  cosine of the exact product with its cross-slot terms removed, the ceiling this puts on B_ρ).
* low rank: every block U W_τ V_typeᵀ (d × D) has rank <= r = 16, through the rank-r channel
  factors U, V.
* GroupNorm across groups of latent channels: applied to the latent-side factor U, not to
  activations. A GroupNorm of B_ρ's output would make B_ρ u invariant to the scale of u (no
  longer a linear map, and S36's ‖u_raw‖ <= 5 clip would see a constant norm), so
  U = GroupNorm(U_raw) with ``groups`` groups of d / groups latent channels: each group's
  entries of each rank column are standardised, then scaled and shifted per latent channel
  (GroupNorm's affine γ, β). B_ρ stays exactly linear in u. ``groups = 0`` uses U_raw as is.

The two extra terms of Eq. (S48), on this parametrisation:

* TV(B_ρ): total variation of the operator along its temporal (Toeplitz) axis,
  mean_{τ, i, j} |(B_{τ+1} − B_τ)_{ij}| over adjacent per-frame blocks B_τ = U W_τ V_typeᵀ, both
  slot types (:meth:`JacobianSurrogate.total_variation`); it favours smooth temporal kernels.
* λ_rank ‖B_ρ − U Vᵀ‖²_F: B_ρ *is* its factorisation here (every block is U W_τ Vᵀ by
  construction), so the term is identically 0; it is not computed and has no weight in the config.

A z-dependent variant (``conditioning = "latent"``) is a deviation from S3, which describes a
static operator: a small per-slot convolution of z gives gains a(z) (B, V, r, T_lat) applied in
rank space after the temporal kernel, (B_ρ(z) u)[q, v] = U (a(z)[v, :, q] ⊙ (W ⋆ Vᵀu)[v, :, q]).
It is still linear in u, and starts as the static operator (a ≡ 1: the last layer is zero).

Notation (code -> paper): ``in_human`` / ``in_object`` -> V (per slot type), ``kernel`` -> the
W_τ, ``out_raw`` -> U before GroupNorm, ``rank`` -> r, ``stride`` -> s = N / T_lat.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from sketch2colab.datasets.anchors import NUM_ANCHORS
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import NUM_JOINTS
from sketch2colab.models.sampler import MOTION_KEYS, exact_jacobian_transpose
from sketch2colab.models.teacher import masked_mse

CONDITIONING = ("static", "latent")
HUMAN_KEYS = (("positions", 3), ("rotations_6d", 6))  # (key, channels per joint) of a human slot


@dataclass(frozen=True)
class SurrogateConfig:
    """Structure of B_ρ (Supp. S3; module docstring).

    Attributes:
        rank: r, the rank of the channel factors U, V (S3: 16).
        kernel_size: temporal support in latent steps (S3: 7; odd, centred).
        groups: GroupNorm groups over the d latent channels of U (must divide d; 0 = none).
        conditioning: "static" (S3) or "latent" (z-dependent rank gains; a deviation from S3).
        gain_width: hidden width of the gain network of the "latent" variant.
    """

    rank: int = 16
    kernel_size: int = 7
    groups: int = 8
    conditioning: str = "static"
    gain_width: int = 64

    def __post_init__(self) -> None:
        if self.rank < 1 or self.gain_width < 1:
            raise ConfigError(f"surrogate.model.rank and gain_width must be >= 1, got {self.rank}, "
                              f"{self.gain_width}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ConfigError(f"surrogate.model.kernel_size must be odd and >= 1, got {self.kernel_size}")
        if self.groups < 0:
            raise ConfigError(f"surrogate.model.groups must be >= 0 (0 = no GroupNorm), got {self.groups}")
        if self.conditioning not in CONDITIONING:
            raise ConfigError(f"surrogate.model.conditioning must be one of {CONDITIONING}, "
                              f"got {self.conditioning!r}")


def human_channels() -> int:
    """D_h, motion channels of a human slot per frame: positions and 6D rotations (198)."""
    return NUM_JOINTS * sum(width for _, width in HUMAN_KEYS)


def object_channels(num_anchors: int = NUM_ANCHORS) -> int:
    """D_o, motion channels of an object slot per frame: pose (7) and anchors (3 K_o)."""
    return 7 + 3 * num_anchors


def pack_cotangents(grads: Mapping[str, torch.Tensor], batch: int, num_frames: int, max_humans: int,
                    max_objects: int, num_anchors: int, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Motion cotangents by key -> per-slot channel vectors; a missing key counts as 0.

    Args:
        grads: any of positions (B, H, N, 22, 3), rotations_6d (B, H, N, 22, 6), object_poses
            (B, O, N, 7), object_anchors (B, O, N, K_o, 3) (the sampler's ``grads``).
        batch, num_frames, max_humans, max_objects, num_anchors: B, N, H, O, K_o.
        like: a tensor giving the dtype and device.

    Returns:
        humans (B, H, N, D_h) and objects (B, O, N, D_o).
    """
    def part(key: str, lead: int, width: int) -> torch.Tensor:
        if key in grads and grads[key] is not None:
            g = grads[key].to(like.dtype)
            return g.reshape(batch, lead, num_frames, -1)  # (B, S, N, J·c)
        return like.new_zeros(batch, lead, num_frames, width)

    humans = torch.cat([part(k, max_humans, NUM_JOINTS * w) for k, w in HUMAN_KEYS], dim=-1)
    objects = torch.cat([part("object_poses", max_objects, 7),
                         part("object_anchors", max_objects, 3 * num_anchors)], dim=-1)
    return humans, objects


class JacobianSurrogate(nn.Module):
    """B_ρ of Supp. S3 (structure and reading in the module docstring).

    Args:
        config: rank, kernel, GroupNorm groups, conditioning.
        latent_dim: d.
        max_humans, max_objects: the VQ-VAE's slots (V = H + O, humans first).
        stride: s = N / T_lat (2 ** num_down of the VQ-VAE).
        num_anchors: K_o.
    """

    def __init__(self, config: SurrogateConfig, latent_dim: int, max_humans: int, max_objects: int,
                 stride: int, num_anchors: int = NUM_ANCHORS) -> None:
        super().__init__()
        if config.groups and latent_dim % config.groups:
            raise ConfigError(f"surrogate.model.groups = {config.groups} must divide the VQ-VAE's latent_dim "
                              f"{latent_dim}")
        self.config, self.latent_dim, self.stride = config, latent_dim, stride
        self.max_humans, self.max_objects, self.num_anchors = max_humans, max_objects, num_anchors
        r, taps = config.rank, config.kernel_size * stride
        self.in_human = nn.Parameter(torch.randn(human_channels(), r) / human_channels() ** 0.5)
        self.in_object = nn.Parameter(torch.randn(object_channels(num_anchors), r) / object_channels(num_anchors) ** 0.5)
        self.kernel = nn.Parameter(torch.randn(r, r, taps) / (r * taps) ** 0.5)  # W_τ, (r_out, r_in, 7s)
        self.out_raw = nn.Parameter(torch.randn(latent_dim, r))  # U before GroupNorm
        self.gn_weight = nn.Parameter(torch.full((latent_dim,), r ** -0.5))
        self.gn_bias = nn.Parameter(torch.zeros(latent_dim))
        self.gain = _gain_net(latent_dim, r, config.gain_width) if config.conditioning == "latent" else None

    @property
    def num_entities(self) -> int:
        return self.max_humans + self.max_objects

    def out_factor(self) -> torch.Tensor:
        """U (d, r): GroupNorm over groups of latent channels of each rank column (module docstring)."""
        if not self.config.groups:
            return self.out_raw
        # GroupNorm's "batch" axis is the rank column, its channels the d latent channels.
        return F.group_norm(self.out_raw.t(), self.config.groups, self.gn_weight, self.gn_bias).t()  # (d, r)

    def blocks(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The per-frame blocks B_τ = U W_τ V_typeᵀ: humans (7s, d, D_h), objects (7s, d, D_o)."""
        uw = torch.einsum("dr,rst->tds", self.out_factor(), self.kernel)  # (7s, d, r)
        return uw @ self.in_human.t(), uw @ self.in_object.t()

    def total_variation(self) -> torch.Tensor:
        """TV(B_ρ) of Eq. (S48): mean |B_{τ+1} − B_τ| over adjacent temporal blocks, both slot types."""
        u = self.out_factor()
        dw = self.kernel[..., 1:] - self.kernel[..., :-1]  # (r, r, 7s − 1)
        udw = torch.einsum("dr,rst->tds", u, dw)  # (7s − 1, d, r)
        return torch.cat([(udw @ self.in_human.t()).abs().flatten(),
                          (udw @ self.in_object.t()).abs().flatten()]).mean()

    def forward(self, z: torch.Tensor, motion: Mapping[str, torch.Tensor] | None,
                grads: Mapping[str, torch.Tensor], entity_mask: torch.Tensor | None = None) -> torch.Tensor:
        """B_ρ applied to motion cotangents: the sampler's ``jacobian_transpose(z, motion, grads)`` slot.

        Args:
            z: (B, T_lat, V, d) the latent the motion was decoded from; only its shape is used,
                except by the "latent" variant, which reads it.
            motion: the decoded motion (unused: B_ρ needs only the cotangents); may be None.
            grads: cotangents by motion key (:func:`pack_cotangents`), e.g. ∂(Σ λ_r E_r)/∂M.
            entity_mask: (B, V) present slots; absent slots give exactly 0 (default: all present).

        Returns:
            (B, T_lat, V, d), linear in ``grads``.
        """
        b, t_lat, v, d = z.shape
        n = t_lat * self.stride
        if v != self.num_entities or d != self.latent_dim:
            raise ValueError(f"z has {v} slots x {d} channels, the surrogate was built for "
                             f"{self.num_entities} x {self.latent_dim}")
        humans, objects = pack_cotangents(grads, b, n, self.max_humans, self.max_objects, self.num_anchors,
                                          self.kernel)
        a = torch.cat([humans @ self.in_human, objects @ self.in_object], dim=1)  # (B, V, N, r)
        if entity_mask is not None:
            a = a * entity_mask[:, :, None, None].to(a.dtype)
        r = self.config.rank
        pad = (self.config.kernel_size // 2) * self.stride
        x = a.reshape(b * v, n, r).transpose(1, 2)  # (B·V, r, N)
        x = F.conv1d(x, self.kernel, stride=self.stride, padding=pad)  # (B·V, r, T_lat)
        x = x.reshape(b, v, r, t_lat)
        if self.gain is not None:
            x = x * (1.0 + self.gain(z.to(x.dtype).permute(0, 2, 3, 1).reshape(b * v, d, t_lat)).reshape(b, v, r, t_lat))
        out = torch.einsum("dr,bvrq->bqvd", self.out_factor(), x)  # (B, T_lat, V, d)
        if entity_mask is not None:
            out = out * entity_mask[:, None, :, None].to(out.dtype)
        return out


def _gain_net(latent_dim: int, rank: int, width: int) -> nn.Sequential:
    """z per slot (B·V, d, T_lat) -> rank gains − 1 (B·V, r, T_lat); starts at 0 (the static operator)."""
    last = nn.Conv1d(width, rank, 3, padding=1)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    return nn.Sequential(nn.Conv1d(latent_dim, width, 3, padding=1), nn.GELU(), last)


def motion_probes(motion: Mapping[str, torch.Tensor], entity_mask: torch.Tensor, max_humans: int,
                  sigma: float | Mapping[str, float],
                  generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """Random cotangents u ~ N(0, σ_u² I) on the motion tensors of Eq. (S47), 0 at absent slots.

    Args:
        motion: decoded motion by key (at least the keys of :data:`MOTION_KEYS` it has).
        entity_mask: (B, V) present slots, humans first.
        max_humans: H.
        sigma: σ_u, or one σ per motion key (a diagonal covariance: a deviation from S47's
            isotropic probes, see ``SurrogateStageConfig.probe_weights``).
        generator: torch generator (default: torch's global one, which the harness restores on resume).

    Returns:
        one probe per motion key, shaped like the motion tensor.
    """
    probes = {}
    for key in MOTION_KEYS:
        if key not in motion:
            continue
        m = motion[key]
        slots = entity_mask[:, :max_humans] if key in dict(HUMAN_KEYS) else entity_mask[:, max_humans:]
        device = generator.device if generator is not None else m.device
        noise = torch.randn(m.shape, generator=generator, dtype=m.dtype, device=device).to(m.device)
        scale = sigma[key] if isinstance(sigma, Mapping) else sigma
        probes[key] = scale * noise * slots.reshape(*slots.shape, *([1] * (m.dim() - 2))).to(m.dtype)
    return probes


def batch_cosine(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Cosine similarity of each clip's flattened fields: a, b (B, ...) -> (B,)."""
    a, b = a.flatten(1), b.flatten(1)
    return (a * b).sum(1) / (a.norm(dim=1) * b.norm(dim=1)).clamp_min(eps)


def surrogate_loss(surrogate: JacobianSurrogate, z: torch.Tensor, motion: Mapping[str, torch.Tensor],
                   entity_mask: torch.Tensor, num_probes: int, sigma: float | Mapping[str, float], lambda_tv: float,
                   generator: torch.Generator | None = None,
                   apply: nn.Module | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """L_B of Eq. (S48) on one batch of states, with ``num_probes`` probes per clip.

    L_B = mean over probes of the masked mean of (B_ρ u − g_exact)² (S47) + λ_tv TV(B_ρ); the
    λ_rank term is identically 0 for this parametrisation (module docstring). Since
    E_u ‖(B − J(z)ᵀ) u‖² = σ_u² ‖B − J(z)ᵀ‖²_F, the fit term is a Monte-Carlo estimate of the
    squared Frobenius distance between B_ρ and the decoder's Jacobian transpose at z; σ_u
    scales it but does not move its minimiser.

    Args:
        surrogate: B_ρ.
        z: (B, T_lat, V, d) states, ``requires_grad``; ``motion`` = D(z) computed from them.
        motion: the decode of z by key.
        entity_mask: (B, V).
        num_probes, sigma, lambda_tv: probes per clip, σ_u (or σ per motion key, :func:`motion_probes`), λ_tv.
        generator: for the probes (default: torch's global generator).
        apply: the module to call for B_ρ u (its DDP wrapper under torchrun, so that the
            gradients are all-reduced); default ``surrogate``. All probes go through one call.

    Returns:
        the loss and its parts: ``fit``, ``tv``, ``probe_cosine`` (mean cosine of B_ρ u and g_exact).
    """
    probes = [motion_probes(motion, entity_mask, surrogate.max_humans, sigma, generator) for _ in range(num_probes)]
    g = torch.cat([exact_jacobian_transpose(z, motion, u).detach() for u in probes])  # g_exact (S47), (P·B, T, V, d)
    stacked = {k: torch.cat([u[k] for u in probes]) for k in probes[0]}  # (P·B, ...) per key
    mask = entity_mask.repeat(num_probes, 1)  # (P·B, V)
    pred = (apply or surrogate)(z.detach().repeat(num_probes, 1, 1, 1), None, stacked, mask)
    fit = masked_mse(pred, g, mask)
    tv = surrogate.total_variation()
    cosine = float(batch_cosine(pred.detach(), g).mean())
    return fit + lambda_tv * tv, {"fit": float(fit.detach()), "tv": float(tv.detach()),
                                     "probe_cosine": cosine}
