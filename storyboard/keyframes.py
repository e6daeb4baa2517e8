"""Keyframe locations T_key from motion-salient events (Supp. S4.1 step 2; Eq. S1).

Events, all vectorised over humans, joints and frames:

(i)   ``speed_peak``: peaks of the Savitzky–Golay-smoothed mean joint speed of each human;
(ii)  ``contact_onset`` / ``contact_offset``: a wrist comes within ``contact_enter`` of an
      object (its anchors, or its surface approximated by the mesh's canonical bounding box)
      or of the other person's wrist, and leaves beyond ``contact_leave`` (hysteresis);
      ``stance_onset`` / ``stance_offset``: a foot enters stance (low and slow) or leaves it
      (high or fast), again with two thresholds;
(iii) ``root_reversal``: the pelvis' horizontal velocity ``lag`` seconds before and after a
      frame point in opposite directions (cosine below ``reversal_cosine``).

:func:`select_keyframes` then picks K ∈ [k_min, k_max] frames by clip length: events by
score with temporal non-maximum suppression, then the frames farthest from those picked.

Notation: frames n are 0-based here (the paper's n − 1); locations k ∈ [0, N];
``nu`` -> ν(k) of Eq. (S1), 1-based.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.signal import find_peaks

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import FEET, PELVIS, WRISTS
from sketch2colab.storyboard.camera import float_range
from sketch2colab.storyboard.trajectories import savgol_smooth
from sketch2colab.storyboard.types import Event

EVENT_KINDS: tuple[str, ...] = ("speed_peak", "contact_onset", "contact_offset", "stance_onset",
                                "stance_offset", "root_reversal")


def _default_weights() -> dict[str, float]:
    return {"speed_peak": 0.6, "contact_onset": 1.0, "contact_offset": 0.9, "stance_onset": 0.4,
            "stance_offset": 0.4, "root_reversal": 0.8}


@dataclass(frozen=True)
class KeyframeConfig:
    """Event detection and keyframe selection parameters (units in each name's doc).

    Attributes:
        num_keyframes: (k_min, k_max), K's bounds (the paper: [2, 5]).
        frames_per_keyframe: K = clip(round(N / frames_per_keyframe), k_min, k_max).
        nms_fraction: events closer than ``nms_fraction * N / K`` frames to a picked one are
            suppressed.
        smooth_seconds: Savitzky–Golay window for speeds and root velocity, seconds.
        speed_prominence: minimum prominence of a speed peak, m/s.
        contact_enter, contact_leave: hand contact hysteresis distances, metres.
        stance_height: (enter, leave) foot height above its clip minimum, metres.
        stance_speed: (enter, leave) foot speed, m/s.
        reversal_lag: seconds between the two velocities compared for a root reversal.
        reversal_speed: minimum horizontal root speed for a reversal, m/s.
        reversal_cosine: a reversal needs cos(v(n − lag), v(n + lag)) below this.
        weights: score multiplier per event kind (all of :data:`EVENT_KINDS`).
    """

    num_keyframes: tuple[int, int] = (2, 5)
    frames_per_keyframe: float = 30.0
    nms_fraction: float = 0.5
    smooth_seconds: float = 0.25
    speed_prominence: float = 0.1
    contact_enter: float = 0.10
    contact_leave: float = 0.15
    stance_height: tuple[float, float] = (0.05, 0.08)
    stance_speed: tuple[float, float] = (0.3, 0.5)
    reversal_lag: float = 0.25
    reversal_speed: float = 0.2
    reversal_cosine: float = -0.5
    weights: Mapping[str, float] = field(default_factory=_default_weights)

    def __post_init__(self) -> None:
        k_min, k_max = self.num_keyframes
        if not (isinstance(k_min, int) and isinstance(k_max, int) and 1 <= k_min <= k_max):
            raise ConfigError(f"keyframes.num_keyframes must be ints 1 <= min <= max, "
                              f"got {self.num_keyframes!r}")
        object.__setattr__(self, "num_keyframes", (k_min, k_max))
        for name in ("frames_per_keyframe", "smooth_seconds", "reversal_lag"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"keyframes.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.nms_fraction <= 1.0:
            raise ConfigError(f"keyframes.nms_fraction must be in [0, 1], got {self.nms_fraction}")
        if not 0.0 < self.contact_enter < self.contact_leave:
            raise ConfigError(f"keyframes.contact_enter must be in (0, contact_leave), got "
                              f"{self.contact_enter} / {self.contact_leave}")
        for name in ("stance_height", "stance_speed"):
            lo, hi = float_range(self, name)
            if not 0.0 < lo < hi:
                raise ConfigError(f"keyframes.{name} must be (enter, leave) with 0 < enter < leave, "
                                  f"got {(lo, hi)}")
        if not -1.0 <= self.reversal_cosine < 1.0:
            raise ConfigError(f"keyframes.reversal_cosine must be in [-1, 1), got {self.reversal_cosine}")
        if set(self.weights) != set(EVENT_KINDS):
            raise ConfigError(f"keyframes.weights must have exactly the keys {EVENT_KINDS}, "
                              f"got {sorted(self.weights)}")
        object.__setattr__(self, "weights", {k: float(self.weights[k]) for k in EVENT_KINDS})


def nu(locations: np.ndarray, num_frames: int) -> np.ndarray:
    """ν(k) = 1 + round(k (N − 1) / N) ∈ {1, …, N}, Eq. (S1); rounds halves up.

    Args:
        locations: (K,) keyframe locations k ∈ [0, N].
        num_frames: N.

    Returns:
        (K,) int64 1-based frames.
    """
    k = np.asarray(locations, np.float64)
    return (1 + np.floor(k * (num_frames - 1) / num_frames + 0.5)).astype(np.int64)


def frames_to_locations(frames: np.ndarray, num_frames: int) -> np.ndarray:
    """Locations k with ν(k) − 1 = frame: k = frame · N / (N − 1) (k = 0 when N = 1), float32."""
    frames = np.asarray(frames, np.float64)
    scale = num_frames / (num_frames - 1) if num_frames > 1 else 0.0
    return (frames * scale).astype(np.float32)


def hysteresis(enter: np.ndarray, leave: np.ndarray) -> np.ndarray:
    """Two-threshold state along the last axis: on after an ``enter`` frame, off after ``leave``.

    Args:
        enter, leave: (..., N) bool, never both true at one frame; starts off.

    Returns:
        (..., N) bool state.
    """
    index = np.arange(enter.shape[-1])
    last_enter = np.maximum.accumulate(np.where(enter, index, -1), axis=-1)
    last_leave = np.maximum.accumulate(np.where(leave, index, -1), axis=-1)
    return last_enter > last_leave


def _edges(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Onsets and offsets of a (..., N) bool state: index arrays (..., frame) of rising/falling."""
    padded = np.concatenate([state[..., :1], state], axis=-1).astype(np.int8)
    change = np.diff(padded, axis=-1)
    return np.argwhere(change > 0), np.argwhere(change < 0)


def _smooth(signal: np.ndarray, window: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky–Golay (order 2, odd window) along axis 1 (frames)."""
    return savgol_smooth(signal, window | 1, 2, axis=1, deriv=deriv, delta=delta)


def _window(config: KeyframeConfig, fps: float) -> int:
    return max(3, int(round(config.smooth_seconds * fps)))


def detect_speed_peaks(positions: np.ndarray, fps: float, config: KeyframeConfig) -> list[Event]:
    """Peaks of each human's smoothed mean joint speed (m/s), scored by prominence."""
    if positions.shape[1] < 3:
        return []
    vel = np.gradient(positions, 1.0 / fps, axis=1)                          # (H, N, 22, 3)
    speed = np.sqrt(np.einsum("hnjc,hnjc->hnj", vel, vel)).mean(-1)          # (H, N)
    speed = _smooth(speed, _window(config, fps))
    events = []
    for h, curve in enumerate(speed):
        peaks, props = find_peaks(curve, prominence=config.speed_prominence)
        events += [Event(int(n), "speed_peak", h, -1, float(p))
                   for n, p in zip(peaks, props["prominences"])]
    return events


def hand_object_distances(positions: np.ndarray, rotations: np.ndarray, translations: np.ndarray,
                          object_anchors: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance of each wrist to each object, metres: min(anchor distance, box surface SDF).

    Args:
        positions: (H, N, 22, 3).
        rotations: (O, N, 3, 3) and translations (O, N, 3): world-from-object poses.
        object_anchors: (O, N, K_o, 3) world anchors.
        boxes: (O, 2, 3) canonical-frame [min, max] corners of each mesh.

    Returns:
        (H, 2, O, N) distances (negative inside the box).
    """
    wrists = positions[:, :, list(WRISTS)].transpose(0, 2, 1, 3)[:, :, None]  # (H, 2, 1, N, 3)
    local = ((wrists - translations)[..., None, :] @ rotations)[..., 0, :]       # R^T (p - t)
    centre, half = boxes.mean(1), (boxes[:, 1] - boxes[:, 0]) / 2.0             # (O, 3)
    q = np.abs(local - centre[:, None]) - half[:, None]                         # (H, 2, O, N, 3)
    sdf = np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
    gap = wrists[..., None, :] - object_anchors                               # (H, 2, O, N, K_o, 3)
    to_anchor = np.sqrt(np.einsum("hwonkc,hwonkc->hwonk", gap, gap).min(-1))
    return np.minimum(sdf, to_anchor)


def detect_contact_events(distances: np.ndarray, config: KeyframeConfig,
                          joints: np.ndarray, humans: np.ndarray) -> list[Event]:
    """Contact onsets/offsets from (C, N) distances with enter/leave hysteresis.

    Args:
        distances: (C, N) metres, one row per contact pair.
        config: thresholds ``contact_enter`` < ``contact_leave``.
        joints, humans: (C,) the joint and human each row belongs to.
    """
    state = hysteresis(distances < config.contact_enter, distances > config.contact_leave)
    onsets, offsets = _edges(state)
    return ([Event(int(n), "contact_onset", int(humans[c]), int(joints[c]), 1.0) for c, n in onsets]
            + [Event(int(n), "contact_offset", int(humans[c]), int(joints[c]), 1.0)
               for c, n in offsets])


def detect_stance_events(positions: np.ndarray, fps: float, config: KeyframeConfig) -> list[Event]:
    """Feet entering/leaving stance: low (height above the clip's lowest foot point) and slow."""
    feet = positions[:, :, list(FEET)]                                       # (H, N, 2, 3)
    height = feet[..., 1] - feet[..., 1].min(axis=(1, 2), keepdims=True)     # (H, N, 2)
    speed = np.linalg.norm(_smooth(feet, _window(config, fps), 1, 1.0 / fps), axis=-1)
    (h_in, h_out), (v_in, v_out) = config.stance_height, config.stance_speed
    state = hysteresis(((height < h_in) & (speed < v_in)).transpose(0, 2, 1),
                       ((height > h_out) | (speed > v_out)).transpose(0, 2, 1))  # (H, 2, N)
    onsets, offsets = _edges(state)
    return ([Event(int(n), "stance_onset", int(h), FEET[f], 1.0) for h, f, n in onsets]
            + [Event(int(n), "stance_offset", int(h), FEET[f], 1.0) for h, f, n in offsets])


def detect_root_reversals(positions: np.ndarray, fps: float, config: KeyframeConfig) -> list[Event]:
    """Frames where the pelvis' horizontal velocity turns around, scored by −cos."""
    num_frames = positions.shape[1]
    lag = max(1, int(round(config.reversal_lag * fps)))
    if num_frames <= 2 * lag:
        return []
    vel = _smooth(positions[:, :, PELVIS][..., [0, 2]], _window(config, fps), 1, 1.0 / fps)
    before, after = vel[:, :-2 * lag], vel[:, 2 * lag:]                      # (H, N - 2 lag, 2)
    speed_b, speed_a = np.linalg.norm(before, axis=-1), np.linalg.norm(after, axis=-1)
    cosine = (before * after).sum(-1) / np.maximum(speed_b * speed_a, 1e-9)
    moving = np.minimum(speed_b, speed_a) > config.reversal_speed
    score = np.where(moving, -cosine, -1.0)
    events = []
    for h, curve in enumerate(score):
        peaks, props = find_peaks(curve, height=-config.reversal_cosine, distance=lag)
        events += [Event(int(n + lag), "root_reversal", h, PELVIS, float(s))
                   for n, s in zip(peaks, props["peak_heights"])]
    return events


def detect_events(positions: np.ndarray, fps: float, config: KeyframeConfig,
                  rotations: np.ndarray, translations: np.ndarray, object_anchors: np.ndarray,
                  boxes: np.ndarray) -> tuple[Event, ...]:
    """All events of a clip, sorted by (frame, kind, human, joint).

    Args:
        positions: (H, N, 22, 3) metres.
        fps: frames per second.
        config: detection parameters.
        rotations, translations, object_anchors, boxes: see :func:`hand_object_distances`
            (O may be 0).
    """
    num_humans = positions.shape[0]
    events = (detect_speed_peaks(positions, fps, config)
              + detect_stance_events(positions, fps, config)
              + detect_root_reversals(positions, fps, config))
    if len(rotations):
        dist = hand_object_distances(positions, rotations, translations, object_anchors, boxes)
        rows = np.arange(dist.shape[0] * 2 * len(rotations))                    # (H · 2 · O,)
        events += detect_contact_events(dist.reshape(-1, dist.shape[-1]), config,
                                        np.asarray(WRISTS)[rows // len(rotations) % 2],
                                        rows // (2 * len(rotations)))
    if num_humans >= 2:
        wrists = positions[:2, :, list(WRISTS)]                                  # (2, N, 2, 3)
        dist = np.linalg.norm(wrists[0][:, :, None] - wrists[1][:, None], axis=-1)  # (N, 2, 2)
        events += detect_contact_events(dist.reshape(len(dist), 4).T, config,
                                        np.repeat(np.asarray(WRISTS), 2), np.zeros(4, int))
    return tuple(sorted(events, key=lambda e: (e.frame, e.kind, e.human, e.joint)))


def num_keyframes(num_frames: int, config: KeyframeConfig) -> int:
    """K = clip(round(N / frames_per_keyframe), k_min, k_max), never more than N."""
    k_min, k_max = config.num_keyframes
    return int(min(num_frames, np.clip(round(num_frames / config.frames_per_keyframe), k_min, k_max)))


def select_keyframes(events: tuple[Event, ...], num_frames: int, config: KeyframeConfig) -> np.ndarray:
    """Pick K keyframes covering the events: score-ordered NMS, then farthest-frame filling.

    Scores are ``weights[kind] * (1 + score)`` for speed peaks and reversals, ``weights[kind]``
    otherwise. The filling step picks the frame maximising min(distance to picked frames,
    2 · distance to the clip's ends + 1), so with no events the picks spread evenly.

    Returns:
        (K,) int64 sorted 0-based frames, distinct.
    """
    k = num_keyframes(num_frames, config)
    gap = config.nms_fraction * num_frames / k
    ranked = sorted(events, key=lambda e: (-config.weights[e.kind] * (1.0 + (e.score if e.kind in (
        "speed_peak", "root_reversal") else 0.0)), e.frame, e.kind))
    chosen: list[int] = []
    for event in ranked:
        if len(chosen) == k:
            break
        if all(abs(event.frame - c) >= max(gap, 1.0) for c in chosen):
            chosen.append(event.frame)
    frames = np.arange(num_frames)
    edge = 2 * np.minimum(frames, num_frames - 1 - frames) + 1
    while len(chosen) < k:
        far = np.abs(frames[:, None] - np.asarray(chosen)[None]).min(1) if chosen else edge
        chosen.append(int(np.argmax(np.minimum(far, edge))))
    return np.sort(np.asarray(chosen, np.int64))
