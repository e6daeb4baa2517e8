"""Configuration of the shared latent denoiser (Supp. S2.3, S2.4; ablation switches of Table S5)."""

from __future__ import annotations

from dataclasses import dataclass

from sketch2colab.datasets.errors import ConfigError

ROUTES = ("unified", "parallel_controlnets", "trajectory_only")


@dataclass(frozen=True)
class DenoiserConfig:
    """Sizes and switches of :class:`~.unet.LatentUNet` (tiny defaults; ``paper.toml`` scales up).

    Attributes:
        widths: channels of each U-Net resolution level; level ℓ runs at T_lat / 2^ℓ steps.
        res_blocks: residual blocks per level (each followed by local temporal and entity
            attention).
        heads: attention heads (temporal and entity attention).
        temporal_window: local temporal self-attention sees latent steps |q − q'| <= window.
        time_dim: width of the sinusoidal + MLP time embedding (τ or t).
        route_dim: width of the conditioning routes' features before the per-level projections.
        routes: "unified" (shared adapters, Supp. S2.4), "parallel_controlnets" (one
            ControlNet-style encoder copy per condition) or "trajectory_only" (keyframes enter
            only as trajectory points) — Table S5.
        temporal_bias: the trajectory route's temporal bias b_tr from the path phase φ_q (S2.4).
        distance_bias: learnable λ >= 0 of Eq. (S12); False is the λ = 0 ablation.
        keyframe_sigma: width σ of the S13 gate δ_σ in normalised clip time (ours: the S14
            value 3 / N at N = 120).
        cond_dropout: share of training clips whose conditions are dropped (CFG, Supp. S4.4).
        self_condition: share of training steps whose distances D_q come from a no-grad first
            pass's clean estimate (the rest use D = 0, as the first sampling step does).
        text_route: the optional text route (Supp. S2.4: "text when a clip has it"): the clip's
            frozen sentence embedding (InterHuman annots, CORE4D action labels;
            ``models/evaluator_text.py``) added to the time embedding through a zero-initialised
            MLP. Off by default, as in the paper's storyboard-only setting.
        num_phases: S sub-fields of Eq. (S44) sharing the backbone (1 for the teacher).
        phase_adapter_dim: hidden width of each sub-field's output adapter.
    """

    widths: tuple[int, ...] = (64, 96)
    res_blocks: int = 1
    heads: int = 4
    temporal_window: int = 4
    time_dim: int = 128
    route_dim: int = 128
    routes: str = "unified"
    temporal_bias: bool = True
    distance_bias: bool = True
    keyframe_sigma: float = 0.025
    cond_dropout: float = 0.1
    self_condition: float = 0.5
    text_route: bool = False
    num_phases: int = 1
    phase_adapter_dim: int = 32

    def __post_init__(self) -> None:
        object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
        if not self.widths or min(self.widths) < 1:
            raise ConfigError(f"denoiser widths must be a non-empty list of positive ints, got {self.widths}")
        for w in self.widths:
            if w % self.heads or w % 8:
                raise ConfigError(f"every entry of denoiser.widths must divide by heads ({self.heads}) and "
                                  f"by 8 (GroupNorm), got {self.widths}")
        for name in ("res_blocks", "heads", "temporal_window", "time_dim", "route_dim", "num_phases",
                     "phase_adapter_dim"):
            if getattr(self, name) < 1:
                raise ConfigError(f"denoiser.{name} must be >= 1, got {getattr(self, name)}")
        if self.routes not in ROUTES:
            raise ConfigError(f"denoiser.routes must be one of {ROUTES}, got {self.routes!r}")
        if self.keyframe_sigma <= 0:
            raise ConfigError(f"denoiser.keyframe_sigma must be > 0, got {self.keyframe_sigma}")
        for name in ("cond_dropout", "self_condition"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"denoiser.{name} must be in [0, 1], got {getattr(self, name)}")
