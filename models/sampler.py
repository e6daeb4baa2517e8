"""The guided Heun sampler of the flow student: Algorithm S1 (Supp. S4.4; Eqs. S36–S38, S43–S45, S50–S52).

Sign convention (written once here, tested in ``tests/models/test_sampler.py``). The flow
velocity v = dz/dt points from data (t = 0) to noise (t = 1), and the sampler integrates
from t = 1 down to t = 0 with

    z ← z − Δ · drift,   Δ = 1 / Q.

Eq. (S38) writes ż = v + η_raw u_raw + η_lat u_lat with u_raw = −B ∇_M E (S36) and
u_lat = −∇_z E_lat (S37), i.e. the guidance fields are descent directions of the energies in
latent space. Taken literally with lines 13–14 of Algorithm S1 (z̃ ← z − Δ (v + η u)), the
step would move z along −u, *up* the energies. Moving down them along the direction the
sampler actually moves requires the guidance to enter the drift with the opposite sign:

    drift = v_mix − η_raw u_raw − η_lat u_lat,   so   z ← z − Δ v_mix + Δ η_raw u_raw + Δ η_lat u_lat,

which lowers Σ λ_r(t) E_r and E_lat to first order (the test checks one guided step against
the same step unguided). Only the sign of the guidance inside the drift differs from the
printed lines; u_raw, u_lat, the clip ‖u_raw‖ <= 5 and the Heun average are as printed.

Algorithm S1, line by line (``sample``):
    2      z^(Q) ~ N(0, I) (seeded per clip), π^(Q) = Uniform(S)
    3–4    q = Q … 1, t_q = q / Q
    10     v_mix = Σ_s π^(q)(s) v^(s)(z^(q), t_q | C) (S44), with classifier-free guidance ω
    11–13  M = D(z^(q)); Σ_r λ_r(t_q) E_r(M) with the S45 gate; u_raw, u_lat
    5–9    every ``ctmc_stride`` steps π^(q−1) = Proj_Δ(π^(q) − Δ π^(q) Q_η(h_{t_q})) (S43), else π^(q−1) = π^(q);
           taken after lines 10–13 (they read π^(q), not π^(q−1)) so the CTMC's features reuse line 11's
           M = D(z^(q)) instead of decoding the state a second time
    14     z̃ = z^(q) − Δ drift(z^(q), t_q, π^(q))
    15     z^(q−1) = z^(q) − Δ ½ (drift(z^(q), t_q, π^(q)) + drift(z̃, t_{q−1}, π^(q−1)))
    17     M = D(z^(0))

Where the raw energies are evaluated (``GuidanceConfig.raw_energy_at``). Algorithm S1 decodes the
current state, M = D(z^(q)) (``"state"``, the default: the paper). ``"estimate"`` decodes the
flow's clean estimate instead, M = D(ẑ_0) with ẑ_0 = z − t v_mix clamped to ±5 (standardised
units) — exactly the estimate the S12 distance cache decodes, so that cache takes its D_q from
this decode (``SamplerParts.estimate_distances``) and a stage makes one decode instead of two —
and applies u_raw = −(∂D/∂z)ᵀ ∇_M E at ẑ_0 to z, taking ∂ẑ_0/∂z ≈ I (no
backpropagation through the network), as training-free guidance of diffusion models does
(Chung et al. 2023, "DPS", with that Jacobian dropped). Why offer it: D of a half-noise state is not
the motion the sampler will end at, so early in the solve the state's energies steer towards
storyboard agreement of a motion nobody will see; the estimate's energies measure the motion
the flow is heading to. A deviation from the paper, off by default; ``benchmarks/guidance_sweep.py``
compares the two.

Optional micro-Langevin refinement (S4.4, "3 steps, step size 10⁻³, using the teacher score";
off by default, as for every reported number): :func:`micro_langevin` after line 16,
z ← z + (s/2) ∇log p(z) + √s ξ with the teacher's score at the first step of its grid,
∇log p_τ₁(z) ≈ −ε̂_θ(z, τ₁ | C) / √(1 − ᾱ_τ₁) (our choice of τ: the supplement names no
time; τ₁ = 1/T is the closest to data at which the teacher was trained).

The sampler is written against small callables (:class:`SamplerParts`) so the student, the
CTMC, the energies and the surrogate plug in without this file knowing their classes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.models.denoiser.distances import ESTIMATE_CLAMP
from sketch2colab.models.energies import clip_per_clip_norm
from sketch2colab.models.flow import clean_estimate

# velocity(z, t, pi, distances) -> v_mix (B, T, V, d), CFG already applied
Velocity = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None], torch.Tensor]
# decode(z, entity_mask) -> motion dict (differentiable)
Decode = Callable[[torch.Tensor, torch.Tensor], dict]
# raw_energy(motion, t, pi) -> (B,) Σ_r λ_r(t) E_r with the S45 gate from π
RawEnergy = Callable[[dict, torch.Tensor, torch.Tensor | None], torch.Tensor]
# latent_energy(z) -> (B,) E_lat (S35)
LatentEnergy = Callable[[torch.Tensor], torch.Tensor]
# jacobian_transpose(z, motion, grads_by_key) -> (B, T, V, d): B ∇_M E (exact VJP or B_ρ)
JacobianTranspose = Callable[[torch.Tensor, dict, dict], torch.Tensor]
# ctmc_step(pi, z, motion, t, delta) -> next pi (S43)
CTMCStep = Callable[[torch.Tensor, torch.Tensor, dict, torch.Tensor, float], torch.Tensor]
# distances(z, v, t) -> D_q for S12 from the clean estimate (or None)
Distances = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor | None]
# estimate_distances(motion) -> the D_q ``distances`` gives, from the decode of its (clamped) estimate
EstimateDistances = Callable[[dict], torch.Tensor]

MOTION_KEYS = ("positions", "rotations_6d", "object_poses", "object_anchors")
RAW_ENERGY_AT = ("state", "estimate")  # where u_raw decodes (GuidanceConfig.raw_energy_at)


@dataclass(frozen=True)
class GuidanceConfig:
    """Guidance and scheduling settings of Algorithm S1 (η's are ours; the paper calls them "small").

    Attributes:
        eta_raw, eta_lat: step-size weights of u_raw and u_lat (S38); 0 turns a term off
            (η_raw = 0 is the "w/o energy" row, η_lat = 0 "w/o COLLAGE grounding").
        max_raw_norm: per-clip clip of ‖u_raw‖₂ (S36: 5).
        ctmc_stride: s, CTMC update every s solver steps (S4.4: 3).
        jacobian: "surrogate" (B_ρ, the student's ``surrogate_checkpoint`` run) or "exact"
            (autograd VJP through D).
        ctmc: use the student's CTMC run (``ctmc_checkpoint``) when it names one; False is the
            "No CTMC" row of Table S7 (π absent: sub-fields mixed uniformly, E_cnt ungated).
            S itself is the CTMC run's (Table S7's S = 2 … 5 are CTMC runs and students of
            that S), not a sampling switch.
        contact_gate: apply the S45 π-gate to E_cnt (False: the "w/o π-gate" row).
        w_cnt, w_hold: the S45 weights w_cnt, w_hold > 0 (the paper learns them in the
            student's phase 2; until a student checkpoint records learned values these are
            used). With 1, 1 the gate is the CTMC's contact probability π(contact) + π(hold).
        langevin_steps, langevin_step_size: the optional micro-Langevin refinement with the
            teacher's score after the last Heun step (:func:`micro_langevin`; S4.4: 3 steps
            of 10⁻³ when on; 0 steps, the default, turns it off).
        raw_energy_at: "state" (Algorithm S1: E_r(D(z^(q)))) or "estimate" (E_r(D(z − t v_mix)),
            the flow's clean estimate; module docstring).
    """

    eta_raw: float = 0.5
    eta_lat: float = 0.1
    max_raw_norm: float = 5.0
    ctmc_stride: int = 3
    jacobian: str = "surrogate"
    ctmc: bool = True
    contact_gate: bool = True
    w_cnt: float = 1.0
    w_hold: float = 1.0
    langevin_steps: int = 0
    langevin_step_size: float = 1e-3
    raw_energy_at: str = "state"

    def __post_init__(self) -> None:
        if self.raw_energy_at not in RAW_ENERGY_AT:
            raise ConfigError(f"guidance.raw_energy_at must be one of {RAW_ENERGY_AT}, got {self.raw_energy_at!r}")
        if self.langevin_steps < 0 or not self.langevin_step_size > 0:
            raise ConfigError(f"guidance.langevin_steps must be >= 0 and langevin_step_size > 0, got "
                              f"{self.langevin_steps}, {self.langevin_step_size}")
        if self.eta_raw < 0 or self.eta_lat < 0 or self.max_raw_norm <= 0:
            raise ConfigError(f"guidance needs eta_raw, eta_lat >= 0 and max_raw_norm > 0, got "
                              f"{self.eta_raw}, {self.eta_lat}, {self.max_raw_norm}")
        if not (self.w_cnt > 0 and self.w_hold > 0):
            raise ConfigError(f"guidance.w_cnt and guidance.w_hold must be > 0, got {self.w_cnt}, {self.w_hold}")
        if self.ctmc_stride < 1:
            raise ConfigError(f"guidance.ctmc_stride must be >= 1, got {self.ctmc_stride}")
        if self.jacobian not in ("surrogate", "exact"):
            raise ConfigError(f"guidance.jacobian must be 'surrogate' or 'exact', got {self.jacobian!r}")


@dataclass
class SamplerParts:
    """The callables Algorithm S1 combines (None disables a part: no CTMC, no energies ...).

    ``jacobian_transpose`` None means the exact VJP through the decoder's graph. A B_ρ that
    never differentiates the decode sets ``decode_without_graph``: D(z) is then evaluated
    without autograd and ∇_M E taken at detached copies (what makes the surrogate cheap).
    ``estimate_distances`` (optional, with ``distances``) lets ``raw_energy_at = "estimate"``
    reuse its decode of the clamped clean estimate for D_q: it must return what ``distances``
    would for the same estimate.
    """

    velocity: Velocity
    decode: Decode
    entity_mask: torch.Tensor
    raw_energy: RawEnergy | None = None
    latent_energy: LatentEnergy | None = None
    jacobian_transpose: JacobianTranspose | None = None
    ctmc_step: CTMCStep | None = None
    num_states: int = 1
    distances: Distances | None = None
    decode_without_graph: bool = False
    estimate_distances: EstimateDistances | None = None


@dataclass
class SamplerTrace:
    """Per solver step (Q entries, from t = 1 down): energies at the step's state, and π."""

    raw_energy: list[torch.Tensor] = field(default_factory=list)
    latent_energy: list[torch.Tensor] = field(default_factory=list)
    occupancy: list[torch.Tensor] = field(default_factory=list)


def micro_langevin(z: torch.Tensor, score: Callable[[torch.Tensor], torch.Tensor], steps: int, step_size: float,
                   noise: Callable[[], torch.Tensor], entity_mask: torch.Tensor) -> torch.Tensor:
    """Unadjusted Langevin refinement z ← z + (s/2) score(z) + √s ξ, ``steps`` times (module docstring).

    Args:
        z: (B, T, V, d) the sampler's z^(0).
        score: z -> ∇_z log p(z), (B, T, V, d).
        steps, step_size: number of steps and s.
        noise: draws ξ ~ N(0, I) of z's shape (seeded per clip by the caller).
        entity_mask: (B, V) present slots; absent slots stay exactly 0.
    """
    keep = entity_mask[:, None, :, None].to(z.dtype)
    for _ in range(steps):
        z = (z + 0.5 * step_size * score(z) + step_size ** 0.5 * noise().to(z)) * keep
    return z


def exact_jacobian_transpose(z: torch.Tensor, motion: dict, grads: dict) -> torch.Tensor:
    """(∂D/∂z)ᵀ applied to the motion cotangents by autograd (``motion`` computed from ``z``)."""
    keys = [k for k in MOTION_KEYS if k in grads]
    out = torch.autograd.grad([motion[k] for k in keys], z, [grads[k] for k in keys], retain_graph=True,
                              allow_unused=True)[0]
    return torch.zeros_like(z) if out is None else out


def _detached_decode(parts: SamplerParts, z: torch.Tensor, leaves: bool) -> dict:
    """D(z) without the decoder's graph; the motion tensors as leaves that take ∇_M E when ``leaves``."""
    with torch.no_grad():
        motion = parts.decode(z.detach(), parts.entity_mask)
    return {k: v.detach().requires_grad_(leaves and k in MOTION_KEYS and v.is_floating_point())
            for k, v in motion.items()}


class GuidedHeunSampler:
    """Algorithm S1 (see the module docstring)."""

    def __init__(self, parts: SamplerParts, config: GuidanceConfig = GuidanceConfig()) -> None:
        self.parts, self.config = parts, config

    def guidance(self, z: torch.Tensor, t: torch.Tensor, pi: torch.Tensor | None,
                 trace: SamplerTrace | None = None, v: torch.Tensor | None = None) -> torch.Tensor:
        """η_raw u_raw + η_lat u_lat at z (lines 11–13), a descent direction of the energies.

        ``v``: v_mix at (z, t), needed when ``raw_energy_at = "estimate"`` (u_raw is then taken
        at z − t v; the trace records the energy there).
        """
        return self._guidance(z, t, pi, trace, v)[0]

    def _guidance(self, z: torch.Tensor, t: torch.Tensor, pi: torch.Tensor | None, trace: SamplerTrace | None,
                  v: torch.Tensor | None) -> tuple[torch.Tensor, dict | None]:
        """(:meth:`guidance`, the raw energies' decode detached — of the state z or of the clamped
        estimate, as ``raw_energy_at`` says — or None when they decoded nothing)."""
        p, c = self.parts, self.config
        total, decoded = torch.zeros_like(z), None
        need_raw = p.raw_energy is not None and c.eta_raw > 0
        need_lat = p.latent_energy is not None and c.eta_lat > 0
        if not (need_raw or need_lat or trace is not None):
            return total, None
        if p.raw_energy is not None and (need_raw or trace is not None):
            at = z
            if c.raw_energy_at == "estimate":
                if v is None:
                    raise ValueError('raw_energy_at = "estimate" needs v_mix at z')
                at = clean_estimate(z, t, v).clamp(-ESTIMATE_CLAMP, ESTIMATE_CLAMP)  # ∂ẑ_0/∂z taken as I
            field_raw, motion = self._raw_field(at, t, pi, need_raw, trace)
            total = total + field_raw
            decoded = {k: m.detach() for k, m in motion.items()}
        if p.latent_energy is not None and (need_lat or trace is not None):
            with torch.enable_grad():
                zg = z.detach().requires_grad_(need_lat)
                lat = p.latent_energy(zg)
                if trace is not None:
                    trace.latent_energy.append(lat.detach())
                if need_lat:
                    u_lat = -torch.autograd.grad(lat.sum(), zg)[0]  # Eq. (S37)
                    total = total + c.eta_lat * u_lat.detach()
        return total * p.entity_mask[:, None, :, None].to(z.dtype), decoded

    def _raw_field(self, z: torch.Tensor, t: torch.Tensor, pi: torch.Tensor | None, need: bool,
                   trace: SamplerTrace | None) -> tuple[torch.Tensor, dict]:
        """(η_raw u_raw (S36) at z (zeros when only the trace needs the energy), D(z))."""
        p, c = self.parts, self.config
        graph = need and not p.decode_without_graph  # exact VJP: keep D's graph from z
        with torch.enable_grad():
            zg = z.detach().requires_grad_(graph)
            motion = p.decode(zg, p.entity_mask) if graph else _detached_decode(p, zg, need)
            raw = p.raw_energy(motion, t, pi if c.contact_gate else None)  # (B,)
            if trace is not None:
                trace.raw_energy.append(raw.detach())
            if not need:
                return torch.zeros_like(z), motion
            keys = [k for k in MOTION_KEYS if k in motion and motion[k].requires_grad]
            grads = torch.autograd.grad(raw.sum(), [motion[k] for k in keys], retain_graph=graph,
                                        allow_unused=True)
            grads = {k: torch.zeros_like(motion[k]) if g is None else g for k, g in zip(keys, grads)}
            jt = p.jacobian_transpose or exact_jacobian_transpose
            u_raw = clip_per_clip_norm(-jt(zg, motion, grads), c.max_raw_norm)  # Eq. (S36)
        return c.eta_raw * u_raw.detach(), motion

    def drift(self, z: torch.Tensor, t: torch.Tensor, pi: torch.Tensor | None, distances: torch.Tensor | None,
              trace: SamplerTrace | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(drift, v_mix): drift = v_mix − (η_raw u_raw + η_lat u_lat) (module docstring)."""
        return self._drift(z, t, pi, distances, trace)[:2]

    def _drift(self, z: torch.Tensor, t: torch.Tensor, pi: torch.Tensor | None, distances: torch.Tensor | None,
               trace: SamplerTrace | None) -> tuple[torch.Tensor, torch.Tensor, dict | None]:
        """(drift, v_mix, the raw energies' decode or None: see :meth:`_guidance`)."""
        v = self.parts.velocity(z, t, pi, distances)
        field, decoded = self._guidance(z, t, pi, trace, v)
        return v - field, v, decoded

    def _next_distances(self, z: torch.Tensor, v: torch.Tensor, t: torch.Tensor,
                        decoded: dict | None) -> torch.Tensor | None:
        """D_q for the next evaluation, from the clean estimate z − t v (S12; models/denoiser/distances.py):
        taken from the raw energies' decode when they decoded that estimate, else decoded here."""
        p = self.parts
        if p.distances is None:
            return None
        if decoded is not None and self.config.raw_energy_at == "estimate" and p.estimate_distances is not None:
            return p.estimate_distances(decoded)
        return p.distances(z, v, t)

    @torch.no_grad()
    def sample(self, z: torch.Tensor, steps: int,
               trace_energies: bool = False) -> tuple[torch.Tensor, torch.Tensor | None, SamplerTrace]:
        """Integrate from z = z^(Q) ~ N(0, I) at t = 1 to t = 0 in ``steps`` Heun steps.

        Args:
            z: (B, T, V, d) z^(Q).
            steps: Q.
            trace_energies: also record Σ λ_r E_r and E_lat at each step's state (costs an
                energy evaluation per step even where a term's η is 0); π is always recorded.

        Returns:
            z^(0) (B, T, V, d), the final occupancy π^(0) (B, T, S) or None, and the trace.
        """
        p, c = self.parts, self.config
        b, t_lat = z.shape[:2]
        delta = 1.0 / steps
        pi = None
        if p.ctmc_step is not None:
            pi = torch.full((b, t_lat, p.num_states), 1.0 / p.num_states, device=z.device, dtype=z.dtype)
        distances, trace = None, SamplerTrace()
        for q in range(steps, 0, -1):
            t_q = torch.full((b,), q * delta, device=z.device, dtype=z.dtype)
            t_prev = torch.full((b,), (q - 1) * delta, device=z.device, dtype=z.dtype)
            d1, v1, decoded = self._drift(z, t_q, pi, distances, trace if trace_energies else None)
            pi_next = pi
            if pi is not None and q % c.ctmc_stride == 0:  # after line 10's v_mix, which reads π^(q)
                motion = decoded if c.raw_energy_at == "state" else None
                if motion is None:  # the raw energies did not decode the state: decode it here
                    motion = _detached_decode(p, z, False)
                pi_next = p.ctmc_step(pi, z, motion, t_q, delta)  # Eq. (S43)
            distances = self._next_distances(z, v1, t_q, decoded)
            z_pred = z - delta * d1  # line 14
            d2, v2, decoded = self._drift(z_pred, t_prev, pi_next, distances, None)
            z = z - delta * 0.5 * (d1 + d2)  # line 15
            distances = self._next_distances(z_pred, v2, t_prev, decoded)
            pi = pi_next
            if pi is not None:
                trace.occupancy.append(pi.detach())
        return z * p.entity_mask[:, None, :, None].to(z.dtype), pi, trace
