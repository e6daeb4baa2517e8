"""Hyper-parameters of the guidance energies (Supp. S2.5, S2.6, S4.3), defined once.

Every default is the paper's value unless the field's comment says it is ours.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

_SG_MODES = ("interp", "mirror", "nearest")


@dataclass(frozen=True)
class EnergyConfig:
    """Constants of Eqs. (S14)–(S33), (S36), (S45) and (S50)–(S52).

    Attributes:
        tau_seg: τ_seg, soft-min temperature of the polyline distance (S21).
        sigma_k_frames: σ_k · N; the time-gate width is σ_k = sigma_k_frames / N (S14).
        sigma_n: σ_n in frames, path-gate ramp width (S15).
        sigma_cyc: σ_cyc of the keyframe quality gate (S16).
        sigma_lift3d: σ_lift3D of the trajectory quality gate (S17).
        sg_window, sg_order: Savitzky–Golay filter SG_7 of (S17).
        sg_edge_mode: how SG_7 treats the first/last window//2 frames: "interp" (fit the
            edge window's polynomial, scipy's default), "mirror" or "nearest".
        lambda_key_2d_bar, lambda_tr_2d_bar: λ̄ of (S18), (S19).
        lambda_key_3d, lambda_tr_3d: λ^3D of (S23), (S25).
        m_cnt, m_sp, delta, lambda_sp: contact / spacing margins, Huber δ and λ_sp (S26)–(S29).
        lambda_hh: human–human weight λ_hh of (S30); the paper gives no value (ours: 1).
        eps_z, eps_v: stance thresholds ε_z, ε_v of (S31).
        lambda_key_max, lambda_tr_max, lambda_phys_max: maxima of (S50)–(S52).
        lambda_int: constant weight of E_int in the total; (S50)–(S52) schedule no
            interaction weight (ours: 1).
        max_guidance_norm: clip of ‖u_raw‖₂ per clip (S36).
        min_arc_length: floor on the normalised arc length L of (S20) in E_tr^2D, in s_2D
            units (ours; see :mod:`.polyline`).
        min_arc_length_3d: the same floor in E_tr^3D, in s_3D units (ours).
        capsule_samples: axis samples per bone of the capsule body (S30) (ours).
        pi_detach_iterations: student iterations during which the S45 gate stops the
            gradient through π_t (the paper's 10k).
    """

    tau_seg: float = 0.02
    sigma_k_frames: float = 3.0
    sigma_n: float = 2.0
    sigma_cyc: float = 0.02
    sigma_lift3d: float = 0.02
    sg_window: int = 7
    sg_order: int = 2
    sg_edge_mode: str = "interp"
    lambda_key_2d_bar: float = 1.0
    lambda_tr_2d_bar: float = 1.0
    lambda_key_3d: float = 1.0
    lambda_tr_3d: float = 1.0
    m_cnt: float = 0.01
    m_sp: float = 0.04
    delta: float = 0.02
    lambda_sp: float = 0.5
    lambda_hh: float = 1.0
    eps_z: float = 0.015
    eps_v: float = 0.05
    lambda_key_max: float = 1.0
    lambda_tr_max: float = 1.0
    lambda_phys_max: float = 0.1
    lambda_int: float = 1.0
    max_guidance_norm: float = 5.0
    min_arc_length: float = 0.05
    min_arc_length_3d: float = 1.0
    capsule_samples: int = 3
    pi_detach_iterations: int = 10_000

    def __post_init__(self) -> None:
        positive = ("tau_seg", "sigma_k_frames", "sigma_n", "sigma_cyc", "sigma_lift3d", "delta",
                    "eps_z", "eps_v", "max_guidance_norm", "min_arc_length", "min_arc_length_3d")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        non_negative = [f.name for f in fields(self) if f.name.startswith("lambda_")]
        non_negative += ["m_cnt", "m_sp"]
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.sg_window < 3 or self.sg_window % 2 == 0:
            raise ValueError(f"sg_window must be odd and >= 3, got {self.sg_window}")
        if not 0 <= self.sg_order < self.sg_window:
            raise ValueError(f"sg_order must be in [0, sg_window), got {self.sg_order}")
        if self.sg_edge_mode not in _SG_MODES:
            raise ValueError(f"sg_edge_mode must be one of {_SG_MODES}, got {self.sg_edge_mode!r}")
        if self.pi_detach_iterations < 0:
            raise ValueError(f"pi_detach_iterations must be >= 0, got {self.pi_detach_iterations}")
        if self.capsule_samples < 1:
            raise ValueError(f"capsule_samples must be >= 1, got {self.capsule_samples}")


DEFAULT_CONFIG = EnergyConfig()
