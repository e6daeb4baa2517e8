"""Interaction phases of the CTMC (Supp. S2.6, Table S7): state sets, contact probability and
the pseudo-labels π̃ of Eq. (S46) from contact distances and relative velocities.

States per S (index order; S = 3 is the deployed composite model of S2.6):

    S = 1  interaction                                    no CTMC (π ≡ 1)
    S = 2  approach_withdraw, contact                     "A/C": contact/release and hold/carry merged
    S = 3  approach_withdraw, contact_release, hold_carry "A/C/H" (``energies.CTMC_STATES``)
    S = 4  approach_withdraw, contact, hold_carry, release  "A/C/H/R": release split from the middle state
    S = 5  approach, contact, hold_carry, release, withdraw "finer" (our reading): approach/withdraw split too

Every state belongs to one of three *levels* of engagement (0 approach-like, 1 contact-like,
2 hold-like; :data:`STATE_LEVELS`). The contact probability used for ECE/Brier is the mass of
levels 1 and 2: π(contact) + π(hold) for S = 3; π(contact) for S = 2; π(contact) + π(hold) +
π(release) for S = 4, 5. S = 2's contact state has level 1 and stands for "engaged" (levels 1–2).

Pseudo-labels (what real CORE4D / InterHuman allow: motion only). Per hand channel c (human
h, left/right wrist) and frame n, with the distance d to the hand's target — the nearest object
(min of the box-surface SDF and the anchors, ``storyboard.events.hand_object_distances``) in
clips with objects, else the other person's nearest wrist — and the relative speed v of the
wrist with respect to that target (in the object's frame; wrist minus wrist for two people):

    hold_c   = σ((d_hold − d)/s_d) · σ((v_hold − v)/s_v)                    near and moving with it
    trans_c  = max(κ-proximity of hold_c before or after n) · σ((d_reach − d)/s_r)
    P≥1_c    = hold_c + (1 − hold_c) trans_c,   P≥2_c = hold_c

where the κ-proximity is max_m hold_c[m] κ(|n − m| / fps), κ(Δ) = σ((τ − Δ)/0.1 s): contact and
release are the τ seconds around a hold (reaching, letting go). Channels combine by noisy-OR
(P≥k = 1 − Π_c (1 − P≥k_c), the clip is as engaged as its most engaged hand), giving per frame

    A = 1 − P≥1 (approach/withdraw),  M = P≥1 − P≥2 (contact/release),  H = P≥2 (hold/carry).

For S = 4 the middle mass splits into contact M (1 − r) and release M r, r = share of the
clip-level hold proximity that lies in the past; for S = 5 A splits into approach A (1 − w) and
withdraw A w, w = max_{m <= n} H_m (a hold has already happened).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from sketch2colab.datasets.core4d import MOTIONS_DIR
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.rotations import Q2R
from sketch2colab.datasets.skeleton import WRISTS
from sketch2colab.datasets.synth.phase_labels import CORE4D_PHASE_FILE, INTERHUMAN_PHASE_DIR, read_phase_labels
from sketch2colab.models.energies.interaction import CTMC_STATES, ctmc_contact_gate, gate_parameter
from sketch2colab.storyboard.events import hand_object_distances

STATE_NAMES: dict[int, tuple[str, ...]] = {
    1: ("interaction",),
    2: ("approach_withdraw", "contact"),
    3: CTMC_STATES,
    4: ("approach_withdraw", "contact", "hold_carry", "release"),
    5: ("approach", "contact", "hold_carry", "release", "withdraw"),
}
# Engagement level of each state: 0 approach-like, 1 contact-like, 2 hold-like (module docstring).
STATE_LEVELS: dict[int, tuple[int, ...]] = {1: (1,), 2: (0, 1), 3: (0, 1, 2), 4: (0, 1, 2, 1), 5: (0, 1, 2, 1, 0)}
NUM_LEVELS = 3


def check_num_states(num_states: int) -> None:
    """Raise ConfigError unless S ∈ {1, ..., 5}."""
    if num_states not in STATE_NAMES:
        raise ConfigError(f"ctmc num_states must be one of {sorted(STATE_NAMES)}, got {num_states!r}")


def state_groups(num_states: int) -> dict[str, tuple[int, ...]]:
    """Indices of the states at each level: {"approach": ..., "contact": ..., "hold": ...}.

    These are the indices the S45 gate reads (w_cnt Σ π(contact group) + w_hold Σ π(hold group));
    for S = 2 the hold group is empty (its contact state merges hold).
    """
    check_num_states(num_states)
    levels = STATE_LEVELS[num_states]
    return {name: tuple(i for i, lv in enumerate(levels) if lv == k)
            for k, name in enumerate(("approach", "contact", "hold"))}


def contact_probability(occupancy: torch.Tensor) -> torch.Tensor:
    """Occupancy (..., S) -> (...,) probability of being in contact (levels 1 and 2).

    S = 1 (no CTMC) has no contact probability and raises ValueError.
    """
    s = occupancy.shape[-1]
    if s < 2:
        raise ValueError("S = 1 (no CTMC) has no contact probability")
    check_num_states(s)
    engaged = torch.tensor([lv >= 1 for lv in STATE_LEVELS[s]], device=occupancy.device)
    return (occupancy * engaged.to(occupancy.dtype)).sum(-1)


def level_occupancy(occupancy: torch.Tensor) -> torch.Tensor:
    """Occupancy (..., S) -> (..., 3) mass per engagement level (S = 2's contact counts as level 1)."""
    s = occupancy.shape[-1]
    check_num_states(s)
    onehot = torch.zeros(s, NUM_LEVELS, dtype=occupancy.dtype, device=occupancy.device)
    onehot[torch.arange(s), torch.tensor(STATE_LEVELS[s])] = 1.0
    return occupancy @ onehot


@dataclass(frozen=True)
class PhaseLabelConfig:
    """Thresholds of the pseudo-labels (module docstring); ours, the paper gives none.

    Chosen on one built-in dataset (``s2c synth --seed 0``, 12 sequences); ``benchmarks/ctmc_phases.py``
    measures them on another seed. The built-in motion is noise-free (a holding hand moves with
    its target at ~0 m/s); captured motion is not, so real data may need a larger ``hold_speed``.

    Attributes:
        hold_distance, distance_softness: d_hold and s_d, metres (d_hold = the storyboard's
            contact_enter).
        hold_speed, speed_softness: v_hold and s_v, relative speed, m/s.
        transition_seconds: τ, how long before/after a hold reaching / letting go lasts, s.
        reach_distance, reach_softness: d_reach and s_r, metres: no contact/release farther.
    """

    hold_distance: float = 0.10
    distance_softness: float = 0.02
    hold_speed: float = 0.05
    speed_softness: float = 0.02
    transition_seconds: float = 0.8
    reach_distance: float = 1.0
    reach_softness: float = 0.1

    def __post_init__(self) -> None:
        for name in ("hold_distance", "distance_softness", "hold_speed", "speed_softness",
                     "transition_seconds", "reach_distance", "reach_softness"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ctmc.labels.{name} must be > 0, got {getattr(self, name)!r}")


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def hand_target_kinematics(positions: np.ndarray, fps: float, object_poses: np.ndarray,
                           object_anchors: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each wrist to its target and the wrist's speed relative to it.

    Args:
        positions: (H, N, 22, 3) metres.
        fps: frames per second.
        object_poses: (O, N, 7) world-from-object poses; O = 0 for two-person clips.
        object_anchors: (O, N, K_o, 3) world anchors.
        boxes: (O, 2, 3) canonical-frame [min, max] corners of each mesh.

    Returns:
        distance (H·2, N) metres and relative speed (H·2, N) m/s, channel c = 2 h + hand.
        With objects the target is the nearest object; without, the other person's nearest
        wrist (a person alone has no target: +inf distance).
    """
    h, n = positions.shape[:2]
    wrists = positions[:, :, list(WRISTS)].astype(np.float64)                 # (H, N, 2, 3)
    if len(object_poses):
        rot = Q2R(torch.from_numpy(object_poses[..., 3:].astype(np.float64))).numpy()  # (O, N, 3, 3)
        trans = object_poses[..., :3].astype(np.float64)
        dist = hand_object_distances(positions.astype(np.float64), rot, trans,
                                     object_anchors.astype(np.float64), boxes)  # (H, 2, O, N)
        local = ((wrists.transpose(0, 2, 1, 3)[:, :, None] - trans)[..., None, :] @ rot)[..., 0, :]  # (H, 2, O, N, 3)
        speed = np.linalg.norm(np.gradient(local, axis=3), axis=-1) * fps if n > 1 else np.zeros(local.shape[:-1])
        nearest = dist.argmin(2)[:, :, None]                                  # (H, 2, 1, N)
        out_d = np.take_along_axis(dist, nearest, 2)[:, :, 0]
        out_v = np.take_along_axis(speed, nearest, 2)[:, :, 0]
        return out_d.reshape(h * 2, n), out_v.reshape(h * 2, n)
    out_d, out_v = np.full((h, 2, n), np.inf), np.zeros((h, 2, n))
    for a in range(h):
        others = [b for b in range(h) if b != a]
        if not others:
            continue
        targets = wrists[others].transpose(1, 0, 2, 3).reshape(n, -1, 3)        # (N, H'·2, 3)
        gap = wrists[a][:, :, None] - targets[:, None]                        # (N, 2, H'·2, 3)
        dist = np.linalg.norm(gap, axis=-1)
        nearest = dist.argmin(-1)[..., None]                                  # (N, 2, 1)
        rel = np.gradient(gap, axis=0) * fps if n > 1 else np.zeros_like(gap)
        out_d[a] = np.take_along_axis(dist, nearest, -1)[..., 0].T
        out_v[a] = np.take_along_axis(np.linalg.norm(rel, axis=-1), nearest, -1)[..., 0].T
    return out_d.reshape(h * 2, n), out_v.reshape(h * 2, n)


def _proximity(signal: np.ndarray, fps: float, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """κ-weighted max of ``signal`` (C, N) over frames at or after / at or before each frame."""
    n = signal.shape[-1]
    lag = np.arange(n)[None, :] - np.arange(n)[:, None]                       # (N, N): m − n
    kappa = _sigmoid((seconds - np.abs(lag) / fps) / 0.1)
    weighted = signal[:, None, :] * kappa[None]                               # (C, N, N) [c, n, m]
    future = np.where(lag[None] >= 0, weighted, 0.0).max(-1)
    past = np.where(lag[None] <= 0, weighted, 0.0).max(-1)
    return future, past


def engagement_levels(distance: np.ndarray, speed: np.ndarray, fps: float,
                      cfg: PhaseLabelConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clip-level P≥1 and P≥2 per frame (N,) each, and the release share r (N,) (module docstring)."""
    c = cfg
    hold = (_sigmoid((c.hold_distance - distance) / c.distance_softness)
            * _sigmoid((c.hold_speed - speed) / c.speed_softness))             # (C, N)
    future, past = _proximity(hold, fps, c.transition_seconds)
    trans = np.maximum(future, past) * _sigmoid((c.reach_distance - distance) / c.reach_softness)
    p1_c, p2_c = hold + (1.0 - hold) * trans, hold
    p1, p2 = 1.0 - np.prod(1.0 - p1_c, 0), 1.0 - np.prod(1.0 - p2_c, 0)       # noisy-OR over channels
    f, p = _proximity(p2[None], fps, c.transition_seconds)
    release = p[0] / np.maximum(f[0] + p[0], 1e-9) * ((f[0] + p[0]) > 1e-9)
    return p1, np.minimum(p2, p1), release


def pseudo_labels_from_levels(p1: np.ndarray, p2: np.ndarray, release: np.ndarray,
                              num_states: int) -> np.ndarray:
    """Per-frame π̃ (N, S) from the clip-level levels (module docstring); rows sum to 1."""
    check_num_states(num_states)
    a, m, h = 1.0 - p1, p1 - p2, p2
    withdraw = np.maximum.accumulate(h)
    columns = {1: [np.ones_like(a)], 2: [a, m + h], 3: [a, m, h],
               4: [a, m * (1.0 - release), h, m * release],
               5: [a * (1.0 - withdraw), m * (1.0 - release), h, m * release, a * withdraw]}[num_states]
    return np.stack(columns, -1).astype(np.float32)


def clip_pseudo_labels(clip: MotionClip, boxes: np.ndarray, num_states: int,
                       cfg: PhaseLabelConfig = PhaseLabelConfig()) -> np.ndarray:
    """π̃ of one clip per frame, (N, S) float32.

    Args:
        clip: the ground-truth motion.
        boxes: (O, 2, 3) canonical [min, max] corners of the clip's objects (O = 0: none).
        num_states: S.
        cfg: thresholds.
    """
    distance, speed = hand_target_kinematics(clip.positions, clip.fps, clip.object_poses,
                                             clip.object_anchors, boxes)
    return pseudo_labels_from_levels(*engagement_levels(distance, speed, clip.fps, cfg), num_states)


def pool_to_latent(per_frame: torch.Tensor, num_latent: int) -> torch.Tensor:
    """Mean over the frames of each latent step: (..., N, C) -> (..., T_lat, C), N = T_lat · r."""
    n = per_frame.shape[-2]
    if n % num_latent:
        raise ValueError(f"{n} frames do not split into {num_latent} latent steps")
    return per_frame.reshape(*per_frame.shape[:-2], num_latent, n // num_latent,
                             per_frame.shape[-1]).mean(-2)  # (..., T_lat, r, C) -> (..., T_lat, C)


def frames_from_latent(per_step: torch.Tensor, num_frames: int) -> torch.Tensor:
    """Repeat each latent step over its frames: (..., T_lat, C) -> (..., N, C)."""
    t = per_step.shape[-2]
    if num_frames % t:
        raise ValueError(f"{num_frames} frames do not split into {t} latent steps")
    return per_step.repeat_interleave(num_frames // t, dim=-2)


def frame_contact_gate(occupancy: torch.Tensor, num_frames: int, w_cnt: float, w_hold: float,
                       iteration: int | None = None) -> torch.Tensor:
    """The per-frame S45 gate g_n = w_cnt π_n(contact) + w_hold π_n(hold) from π per latent step.

    π(contact) and π(hold) are the masses of the contact-like and hold-like states
    (:func:`state_groups`, via :func:`level_occupancy`: S = 2's hold group is empty; S = 4, 5
    count release with contact), spread over each latent step's frames (:func:`frames_from_latent`)
    and passed to ``energies.ctmc_contact_gate`` (its softplus parameters from w by
    ``energies.gate_parameter``; its stop-gradient schedule by ``iteration``).

    Args:
        occupancy: (B, T_lat, S) π, S >= 2.
        num_frames: N (a multiple of T_lat).
        w_cnt, w_hold: the weights, > 0.
        iteration: the student's training iteration, None when sampling.

    Returns:
        (B, N) gate, for ``energies.energy_terms(..., contact_frame_gate=...)``.
    """
    frames = frames_from_latent(level_occupancy(occupancy), num_frames)        # (B, N, 3)
    return ctmc_contact_gate(frames, gate_parameter(w_cnt), gate_parameter(w_hold), iteration,
                             contact_state=1, hold_state=2)


def ground_truth_phase_file(raw_root: str | Path, clip: MotionClip) -> Path:
    """Where the built-in generator wrote the phases of ``clip``'s source sequence."""
    root = Path(raw_root)
    if clip.dataset == "interhuman":
        return root / INTERHUMAN_PHASE_DIR / f"{clip.source_id}.json"
    return root / MOTIONS_DIR / clip.source_id / CORE4D_PHASE_FILE


def ground_truth_clip_phases(raw_root: str | Path, clip: MotionClip) -> np.ndarray | None:
    """The generator's phases over the clip's frames, one clip-level level per frame (N,) int8.

    The clip is mapped back to its raw sequence window by ``source_id`` / ``start_frame``; the
    clip-level phase is the more engaged person's (approach 0 < contact 1 < hold 2). None when
    the clip's sequence has no phase file (real data, or ``raw_root`` of another dataset).
    """
    path = ground_truth_phase_file(raw_root, clip)
    if not path.is_file():
        return None
    fps = json.loads(path.read_text()).get("fps")
    phases = read_phase_labels(path)                                          # (2, N_seq)
    window = phases[:, clip.start_frame:clip.start_frame + clip.num_frames]
    if fps != clip.fps or window.shape[1] != clip.num_frames:
        raise InputFormatError(f"{path}: {window.shape[1]} frames at {fps} fps from frame {clip.start_frame}, but "
                               f"clip {clip.clip_id!r} has {clip.num_frames} at {clip.fps}; point the phase "
                               f"labels at the raw folder this motion folder was ingested from")
    return window.max(0).astype(np.int8)
