"""The VP diffusion process of the teacher (Supp. S2.2, S4.2): schedule, samplers, PF-ODE velocity.

Notation (code -> paper):
    tau               -> τ ∈ [0, 1], diffusion time (τ = 1 noise, τ = 0 data; Supp. S1)
    beta(tau)         -> β(τ), per unit of τ
    alpha_bar(tau)    -> ᾱ_τ = exp(−∫₀^τ β(s) ds)
    eps_hat           -> ε̂_θ(z_τ, τ | C), the teacher's noise prediction
    pf_velocity       -> v_θ^PF of Eq. (S7)
    betas[i], i=1..T  -> the discrete schedule of the T = 1000 DDPM steps

The schedule is the paper's discrete one — β_i linear from 1e-4 to 2e-2 over T = 1000 steps,
ᾱ_i = Π_{j<=i} (1 − β_j) — and its continuous-time form is the exact interpolation of it:
log ᾱ_τ is piecewise linear between the grid points τ_i = i / T, so β(τ) = −d log ᾱ_τ / dτ =
−T log(1 − β_i) on (τ_{i−1}, τ_i] and ᾱ_τ = exp(−∫₀^τ β) holds exactly. The teacher trained on
continuous τ, its DDPM/DDIM samplers on the grid and the PF velocity used for distillation
therefore share one ᾱ, equal to the paper's at every grid point.

Samplers take the model as ``eps_fn(z, tau) -> eps_hat`` (tau a (B,) tensor), so CFG, the
distance-bias cache and masking stay with the caller; randomness comes from ``noise_fn()``,
which the caller seeds per clip.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from sketch2colab.datasets.errors import ConfigError

PREDICTIONS = ("eps", "v")  # VPConfig.prediction
EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
NoiseFn = Callable[[], torch.Tensor]
StepCallback = Callable[[int, torch.Tensor], None]


@dataclass(frozen=True)
class VPConfig:
    """The VP schedule of Supp. S4.2: β linear from ``beta_start`` to ``beta_end`` over ``num_steps``.

    ``clip_z0`` (sampling only, not in the paper; 0 = off): DDPM / DDIM clamp the predicted clean
    latent ẑ_0 to [−clip_z0, clip_z0] before each update and use the ε consistent with it
    (guided-diffusion's ``clip_denoised``). The latents are standardised (``models/latents.py``),
    so a bound just above the data's largest |z̃| (about 4.9 on the built-in data) only removes
    predictions no clip has: at large τ, ẑ_0 = (z − √(1 − ᾱ) ε̂) / √ᾱ multiplies the error of ε̂
    by up to 1 / √ᾱ_T ≈ 160, and an under-trained teacher's DDIM samples otherwise leave the data's
    range (std 12 instead of 1 measured on a tiny run).

    ``prediction`` (not in the paper): what the network outputs. ``"eps"``: ε̂ itself. ``"v"``:
    v̂ ≈ v = √ᾱ ε − √(1 − ᾱ) z_0 (Salimans & Ho 2022), with ε̂ = √(1 − ᾱ) z_τ + √ᾱ v̂ (an identity,
    so every sampler, CFG and the PF velocity of S7 still see ε̂). It removes the error
    amplification above at its source: near τ = 1 an ε-network must copy z_τ into ε̂ to within
    1 % (a tiny run's ε-MSE stays 0.011 there, ẑ_0 off by 16 RMS), while ε̂ − ε = √ᾱ (v̂ − v) and
    ẑ_0 − z_0 = −√(1 − ᾱ) (v̂ − v) keep a v-network's errors at their own size.

    ``loss``: ``"eps"`` trains on ‖ε̂ − ε‖² (the paper's loss, for either ``prediction``: with
    "v" it is ᾱ ‖v̂ − v‖²), ``"v"`` on ‖v̂ − v‖² (= ‖ε̂ − ε‖² / ᾱ, which moves weight to
    large τ). ``benchmarks/teacher_noise_levels.py`` prints the errors per τ and the DDIM samples.
    """

    beta_start: float = 1e-4
    beta_end: float = 2e-2
    num_steps: int = 1000
    clip_z0: float = 0.0
    prediction: str = "eps"
    loss: str = "eps"

    def __post_init__(self) -> None:
        if self.prediction not in PREDICTIONS:
            raise ConfigError(f"prediction must be one of {PREDICTIONS}, got {self.prediction!r}")
        if self.loss not in PREDICTIONS:
            raise ConfigError(f"loss must be one of {PREDICTIONS}, got {self.loss!r}")
        if self.clip_z0 < 0:
            raise ConfigError(f"clip_z0 must be >= 0 (0 = off), got {self.clip_z0}")
        if not 0.0 < self.beta_start < self.beta_end < 1.0:
            raise ConfigError(f"need 0 < beta_start < beta_end < 1, got {self.beta_start}, {self.beta_end}")
        if self.num_steps < 2:
            raise ConfigError(f"num_steps must be >= 2, got {self.num_steps}")


class VPSchedule:
    """β(τ), ᾱ_τ and the discrete grid (see the module docstring)."""

    def __init__(self, config: VPConfig = VPConfig()) -> None:
        self.config = config
        self.num_steps = t = config.num_steps
        self.betas = torch.linspace(config.beta_start, config.beta_end, t, dtype=torch.float64)  # β_1..β_T
        self.log_alpha_bar_grid = torch.cat([torch.zeros(1, dtype=torch.float64),
                                             torch.log1p(-self.betas).cumsum(0)])  # (T + 1,)
        self.alpha_bar_grid = self.log_alpha_bar_grid.exp()  # ᾱ_0 = 1 .. ᾱ_T

    def _interval(self, tau: torch.Tensor) -> torch.Tensor:
        """0-based index i − 1 of the grid interval (τ_{i−1}, τ_i] holding τ (τ = 0 -> the first)."""
        return (tau.double() * self.num_steps).ceil().long().clamp(1, self.num_steps) - 1

    def beta(self, tau: torch.Tensor) -> torch.Tensor:
        """β(τ) per unit τ: −T log(1 − β_i) on (τ_{i−1}, τ_i]."""
        return -self.num_steps * torch.log1p(-self.betas.to(tau.device)[self._interval(tau)])

    def log_alpha_bar(self, tau: torch.Tensor) -> torch.Tensor:
        """log ᾱ_τ, linear between grid points (float64)."""
        tau = tau.double()
        lower = self._interval(tau)
        frac = tau * self.num_steps - lower
        grid = self.log_alpha_bar_grid.to(tau.device)
        return grid[lower] + frac * (grid[lower + 1] - grid[lower])

    def alpha_bar(self, tau: torch.Tensor) -> torch.Tensor:
        """ᾱ_τ = exp(−∫₀^τ β) (float64)."""
        return torch.exp(self.log_alpha_bar(tau))

    @staticmethod
    def _expand(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return x.to(like.dtype).reshape(-1, *([1] * (like.dim() - 1)))

    def add_noise(self, z0: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """z_τ = √ᾱ_τ z_0 + √(1 − ᾱ_τ) ε.  z0, noise (B, ...), tau (B,)."""
        ab = self._expand(self.alpha_bar(tau), z0)
        return ab.sqrt() * z0 + (1.0 - ab).sqrt() * noise

    def predict_z0(self, z: torch.Tensor, eps_hat: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """ẑ_0 = (z_τ − √(1 − ᾱ_τ) ε̂) / √ᾱ_τ."""
        ab = self._expand(self.alpha_bar(tau), z)
        return (z - (1.0 - ab).sqrt() * eps_hat) / ab.sqrt()

    def eps_from_prediction(self, z: torch.Tensor, out: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """ε̂ from the network's output ``out`` (``config.prediction``): out itself, or
        √(1 − ᾱ_τ) z_τ + √ᾱ_τ v̂.  z, out (B, ...), tau (B,)."""
        if self.config.prediction == "eps":
            return out
        ab = self._expand(self.alpha_bar(tau), z)
        return (1.0 - ab).sqrt() * z + ab.sqrt() * out

    def prediction_loss(self, z: torch.Tensor, out: torch.Tensor, z0: torch.Tensor, noise: torch.Tensor,
                        tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(prediction, target) whose MSE is ``config.loss`` for the network output ``out`` at
        z = z_τ = √ᾱ z_0 + √(1 − ᾱ) ε: (ε̂, ε), or (v̂, v = √ᾱ_τ ε − √(1 − ᾱ_τ) z_0), v̂ being ``out``
        itself or, for an ε-network, (ε̂ − √(1 − ᾱ) z_τ) / √ᾱ.  All (B, ...), tau (B,)."""
        if self.config.loss == "eps":
            return self.eps_from_prediction(z, out, tau), noise
        ab = self._expand(self.alpha_bar(tau), z0)
        v = (ab.sqrt() * noise - (1.0 - ab).sqrt() * z0).to(noise.dtype)
        return (out if self.config.prediction == "v" else (out - (1.0 - ab).sqrt() * z) / ab.sqrt()), v

    def clip_eps(self, z: torch.Tensor, eps_hat: torch.Tensor, tau: torch.Tensor, bound: float) -> torch.Tensor:
        """The ε whose ẑ_0 is ``predict_z0(z, eps_hat, tau)`` clamped to [−bound, bound] (see VPConfig)."""
        ab = self._expand(self.alpha_bar(tau), z)
        z0 = self.predict_z0(z, eps_hat, tau).clamp(-bound, bound)
        return (z - ab.sqrt() * z0) / (1.0 - ab).sqrt()

    def pf_velocity(self, z: torch.Tensor, tau: torch.Tensor, eps_hat: torch.Tensor) -> torch.Tensor:
        """Eq. (S7): v^PF = −½ β(τ) (z_τ − ε̂ / √(1 − ᾱ_τ)) = dz/dτ of the probability-flow ODE.

        Args:
            z: (B, ...) z_τ.
            tau: (B,) diffusion time, > 0.
            eps_hat: (B, ...) ε̂_θ(z_τ, τ | C).
        """
        beta = self._expand(self.beta(tau), z)
        sigma = self._expand((1.0 - self.alpha_bar(tau)).sqrt(), z)
        return -0.5 * beta * (z - eps_hat / sigma)

    def grid_tau(self, index: torch.Tensor | int) -> torch.Tensor:
        """τ_i = i / T for grid indices i."""
        return torch.as_tensor(index, dtype=torch.float64) / self.num_steps


def _tau_batch(value: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    return value.to(z.dtype).expand(z.shape[0])


@torch.no_grad()
def ddpm_sample(eps_fn: EpsFn, z: torch.Tensor, schedule: VPSchedule, noise_fn: NoiseFn,
                callback: StepCallback | None = None) -> torch.Tensor:
    """Ancestral DDPM over all T grid steps (Ho et al. 2020, Alg. 2), from z = z_T ~ N(0, I).

    z_{i−1} = (z_i − β_i / √(1 − ᾱ_i) ε̂) / √(1 − β_i) + σ_i ξ with σ_i² = β̃_i =
    (1 − ᾱ_{i−1}) / (1 − ᾱ_i) β_i, and no noise at the last step.

    Args:
        eps_fn: the model, ``eps_fn(z, tau) -> eps_hat``.
        z: (B, ...) initial noise.
        schedule: the VP schedule.
        noise_fn: draws ξ shaped like z (seeded per clip by the caller).
        callback: called as ``callback(i, z_{i−1})`` after each step.
    """
    ab = schedule.alpha_bar_grid
    for i in range(schedule.num_steps, 0, -1):
        tau = _tau_batch(schedule.grid_tau(i), z)
        eps = eps_fn(z, tau)
        beta = float(schedule.betas[i - 1])
        mean = (z - beta / float((1.0 - ab[i]).sqrt()) * eps) / (1.0 - beta) ** 0.5
        if i > 1:
            var = float((1.0 - ab[i - 1]) / (1.0 - ab[i])) * beta
            mean = mean + var ** 0.5 * noise_fn().to(z)
        z = mean
        if callback is not None:
            callback(i, z)
    return z


@torch.no_grad()
def ddim_sample(eps_fn: EpsFn, z: torch.Tensor, schedule: VPSchedule, steps: int,
                callback: StepCallback | None = None, start: int | None = None) -> torch.Tensor:
    """Deterministic DDIM (η = 0; Song et al. 2021) on ``steps`` evenly spaced grid points.

    z_prev = √ᾱ_prev ẑ_0 + √(1 − ᾱ_prev) ε̂, with ẑ_0 = (z − √(1 − ᾱ) ε̂) / √ᾱ.

    ``start`` (default T): the grid index z is at, for partial denoising from z_{start}
    (SDEdit-style refinement of a noised clip: RetrievAdapt's tuner); ``steps`` <= ``start``.
    """
    start = schedule.num_steps if start is None else start
    if not 1 <= start <= schedule.num_steps:
        raise ConfigError(f"DDIM start must be in [1, {schedule.num_steps}], got {start}")
    if not 1 <= steps <= start:
        raise ConfigError(f"DDIM steps must be in [1, {start}], got {steps}")
    grid = torch.linspace(start, 0, steps + 1).round().long()
    ab = schedule.alpha_bar_grid
    for i, j in zip(grid[:-1].tolist(), grid[1:].tolist()):
        tau = _tau_batch(schedule.grid_tau(i), z)
        eps = eps_fn(z, tau)
        z0 = (z - float((1.0 - ab[i]).sqrt()) * eps) / float(ab[i].sqrt())
        z = float(ab[j].sqrt()) * z0 + float((1.0 - ab[j]).sqrt()) * eps
        if callback is not None:
            callback(i, z)
    return z
