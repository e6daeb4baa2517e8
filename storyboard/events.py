"""Motion-salient events of a clip, the beats keyframes cover (Supp. S4.1 step 2).

The paper detects "(i) peaks in joint velocities, (ii) contact onset and offset events (hands
touching or releasing objects, feet entering or exiting stance), and (iii) direction reversal
for root translation". Here, all vectorised over humans, joints and frames:

(ii)  ``contact_onset`` / ``contact_offset``: a wrist comes within ``contact_enter`` of an
      object (its anchors, or its surface approximated by the mesh's canonical bounding box)
      or, in a clip without objects, of the other person's body (the surface of its capsule
      body, ``skeleton.BONE_RADII``: a hand on the other's hand, arm, shoulder or back; with an
      object a hand near the other person is on the object, and a person contact there would
      read as a hand–object window in the guidance targets), and leaves beyond
      ``contact_leave`` (hysteresis); runs
      and gaps shorter than ``min_contact_seconds`` are flicker and removed.
      ``handoff``: an object changes hands — the giver held it alone, the receiver took hold,
      the giver let go (the event's frame and human), the receiver then held it alone.
      ``stance_onset`` / ``stance_offset``: a foot enters stance (low and slow) or leaves it.
(iii) ``root_start`` / ``root_stop``: the pelvis' horizontal speed rises above / falls below
      ``move_speed`` (hysteresis; runs and pauses shorter than ``min_pause_seconds`` merged).
      ``root_reversal`` / ``root_turn``: the heading of travel turns by more than the
      reversal / turn angle, either within a moving run (velocities ``heading_seconds``
      before and after a frame) or across a stop (the heading before the stop against the
      heading after the restart; the event is at the restart) — a walk, a stop and a walk
      back is a reversal.
(i)   ``speed_peak``: peaks of an end-effector's speed relative to the pelvis, while its
      person is not travelling: during locomotion every step and arm swing is such a peak
      and none is a storyboard beat (the travel's beats are its starts, stops and turns).

Event fields: ``human`` and ``joint`` are the person and wrist (contacts; a hand-to-hand
contact is one for each hand, each on the other's body), the person and foot (stance), the person and
``PELVIS`` (root events), the person and end-effector (speed peaks); a handoff's ``human``
is the giver and its ``joint`` is -1. Scores: 1 for contacts, hand-offs and stance changes;
the run's peak speed (m/s) for starts and stops; (1 − cos θ) / 2 for a heading change θ;
the prominence (m/s) for speed peaks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import (BONE_RADII, BONES, END_EFFECTORS, FEET, JOINT_NAMES,
                                             PELVIS, WRISTS)
from sketch2colab.storyboard.camera import float_range
from sketch2colab.storyboard.trajectories import savgol_smooth
from sketch2colab.storyboard.types import Event

EVENT_KINDS: tuple[str, ...] = (
    "contact_onset", "contact_offset", "handoff", "root_start", "root_stop", "root_reversal",
    "root_turn", "speed_peak", "stance_onset", "stance_offset")


@dataclass(frozen=True)
class EventConfig:
    """Event detection parameters (units in each name's doc).

    Attributes:
        smooth_seconds: Savitzky–Golay window for speeds and root velocity, seconds.
        contact_enter, contact_leave: hand contact hysteresis distances, metres.
        min_contact_seconds: contact runs and gaps shorter than this are flicker, seconds.
        handoff_seconds: a hand-off needs the giver to hold alone and the receiver to hold
            alone for at least this long (or up to the clip's edge), seconds.
        stance_height: (enter, leave) foot height above its clip minimum, metres.
        stance_speed: (enter, leave) foot speed, m/s.
        move_speed: (stop, start) horizontal pelvis speed, m/s: travel starts above
            ``start`` and stops below ``stop``.
        min_pause_seconds: moving runs and pauses shorter than this are merged, seconds.
        heading_seconds: time over which a heading is taken, before and after, seconds.
        reversal_cosine: a heading change with cosine below this is a reversal.
        turn_cosine: one with cosine below this (and not a reversal) is a turn.
        speed_prominence: minimum prominence of an end-effector speed peak, m/s.
    """

    smooth_seconds: float = 0.25
    contact_enter: float = 0.10
    contact_leave: float = 0.15
    min_contact_seconds: float = 0.2
    handoff_seconds: float = 0.3
    stance_height: tuple[float, float] = (0.05, 0.08)
    stance_speed: tuple[float, float] = (0.3, 0.5)
    move_speed: tuple[float, float] = (0.15, 0.3)
    min_pause_seconds: float = 0.3
    heading_seconds: float = 0.4
    reversal_cosine: float = -0.5
    turn_cosine: float = 0.5
    speed_prominence: float = 0.4

    def __post_init__(self) -> None:
        for name in ("smooth_seconds", "heading_seconds"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"events.{name} must be > 0, got {getattr(self, name)}")
        for name in ("min_contact_seconds", "handoff_seconds", "min_pause_seconds", "speed_prominence"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"events.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.contact_enter < self.contact_leave:
            raise ConfigError(f"events.contact_enter must be in (0, contact_leave), got "
                              f"{self.contact_enter} / {self.contact_leave}")
        for name in ("stance_height", "stance_speed", "move_speed"):
            lo, hi = float_range(self, name)
            if not 0.0 < lo < hi:
                raise ConfigError(f"events.{name} must be a pair 0 < low < high, got {(lo, hi)}")
        if not -1.0 <= self.reversal_cosine < self.turn_cosine < 1.0:
            raise ConfigError(f"events.reversal_cosine < turn_cosine must lie in [-1, 1), got "
                              f"{self.reversal_cosine} / {self.turn_cosine}")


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


def _previous_next(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the last true frame at or before each frame (-1 if none) and of the first
    at or after it (N if none), along the last axis."""
    n = mask.shape[-1]
    index = np.arange(n)
    before = np.maximum.accumulate(np.where(mask, index, -1), axis=-1)
    after = np.minimum.accumulate(np.where(mask, index, n)[..., ::-1], axis=-1)[..., ::-1]
    return before, after


def debounce(state: np.ndarray, min_frames: int) -> np.ndarray:
    """Fill off-gaps shorter than ``min_frames`` between two on-runs, then drop on-runs
    shorter than that between two off-runs (runs touching the clip's edges are kept: they
    continue outside it).

    Args:
        state: (..., N) bool.
        min_frames: shortest run kept, frames.
    """
    n = state.shape[-1]
    if min_frames <= 1:
        return state
    on_before, on_after = _previous_next(state)
    gap = ~state & (on_before >= 0) & (on_after < n) & (on_after - on_before - 1 < min_frames)
    state = state | gap
    off_before, off_after = _previous_next(~state)
    short = state & (off_before >= 0) & (off_after < n) & (off_after - off_before - 1 < min_frames)
    return state & ~short


def edges(state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Onsets and offsets of a (..., N) bool state: index arrays (..., frame) of the first
    frame on / the first frame off (none at frame 0)."""
    padded = np.concatenate([state[..., :1], state], axis=-1).astype(np.int8)
    change = np.diff(padded, axis=-1)
    return np.argwhere(change > 0), np.argwhere(change < 0)


def _norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (``np.linalg.norm``'s overhead is ~10x the work on
    a clip's arrays)."""
    return np.sqrt((x * x).sum(-1))


def _smooth(signal: np.ndarray, window: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky–Golay (order 2, odd window) along axis 1 (frames)."""
    return savgol_smooth(signal, window | 1, 2, axis=1, deriv=deriv, delta=delta)


def _frames(seconds: float, fps: float) -> int:
    return max(1, int(round(seconds * fps)))


def _window(config: EventConfig, fps: float) -> int:
    return max(3, _frames(config.smooth_seconds, fps))


def root_motion(positions: np.ndarray, fps: float, config: EventConfig) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed horizontal pelvis velocity (H, N, 2) in m/s ((x, z)) and the debounced
    travelling state (H, N) bool."""
    vel = _smooth(positions[:, :, PELVIS][..., [0, 2]], _window(config, fps), 1, 1.0 / fps)
    speed = _norm(vel)                                                         # (H, N)
    stop, start = config.move_speed
    moving = hysteresis(speed > start, speed < stop)
    return vel, debounce(moving, _frames(config.min_pause_seconds, fps))


def _heading_events(cosine: float, frame: int, human: int, config: EventConfig) -> list[Event]:
    if cosine < config.reversal_cosine:
        return [Event(int(frame), "root_reversal", human, PELVIS, (1.0 - cosine) / 2.0)]
    if cosine < config.turn_cosine:
        return [Event(int(frame), "root_turn", human, PELVIS, (1.0 - cosine) / 2.0)]
    return []


def _cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(-1) / np.maximum(_norm(a) * _norm(b), 1e-9)


def find_row_peaks(rows: np.ndarray, prominence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """scipy's ``find_peaks(row, prominence=...)`` on every row of (R, M) at once: the row,
    column and prominence of each peak (each (P,)).

    The rows are laid end to end with a one-sample wall far above any value before, between
    and after them: peak bases never reach across a wall (so prominences are each row's own),
    a row's first and last samples are never peaks (as at a signal's ends), and the walls'
    own peaks are dropped. One call instead of R: scipy's per-call overhead exceeds the work
    on a 120-frame row.
    """
    num_rows, width = rows.shape
    wall = float(np.abs(rows).max(initial=0.0)) * 4.0 + 1.0
    signal = np.append(np.concatenate([np.full((num_rows, 1), wall), rows], axis=1).ravel(), wall)
    peaks, props = find_peaks(signal, prominence=prominence)
    real = signal[peaks] < wall
    peaks = peaks[real]
    return peaks // (width + 1), peaks % (width + 1) - 1, props["prominences"][real]


def detect_root_events(positions: np.ndarray, fps: float, config: EventConfig,
                       motion: tuple[np.ndarray, np.ndarray] | None = None) -> list[Event]:
    """Starts, stops, reversals and turns of each person's travel (module docstring, (iii)).

    Args:
        positions: (H, N, 22, 3) metres.
        fps: frames per second.
        config: detection parameters.
        motion: :func:`root_motion`'s (velocity, travelling), if already computed.
    """
    num_frames = positions.shape[1]
    if num_frames < 3:
        return []
    vel, moving = motion if motion is not None else root_motion(positions, fps, config)
    speed = _norm(vel)
    lag = _frames(config.heading_seconds, fps)
    onsets, offsets = edges(moving)
    events = []
    for h in range(len(moving)):
        starts = onsets[onsets[:, 0] == h, 1].tolist()
        stops = offsets[offsets[:, 0] == h, 1].tolist()
        bounds = [0, *sorted(starts + stops), num_frames]
        peak = {b: float(speed[h, b:e].max()) for b, e in zip(bounds[:-1], bounds[1:]) if e > b}
        events += [Event(n, "root_start", h, PELVIS, peak[n]) for n in starts]
        events += [Event(n, "root_stop", h, PELVIS, peak[max(b for b in bounds if b < n)])
                   for n in stops]
        for n in starts:  # across a stop: heading before it against heading after the restart
            before = [s for s in stops if s < n]
            if before:
                prev = before[-1]
                cos = float(_cosine(vel[h, max(prev - lag, 0):prev].mean(0), vel[h, n:n + lag].mean(0)))
                events += _heading_events(cos, n, h, config)
    if num_frames > 2 * lag and moving.any():  # within a run: velocities lag frames apart
        run = np.cumsum(np.concatenate([np.zeros((len(moving), 1), int),
                                        moving[:, 1:] != moving[:, :-1]], 1), 1)   # (H, N)
        same = moving[:, :-2 * lag] & moving[:, 2 * lag:] & (run[:, :-2 * lag] == run[:, 2 * lag:])
        score = np.where(same, (1.0 - _cosine(vel[:, :-2 * lag], vel[:, 2 * lag:])) / 2.0, 0.0)
        height = (1.0 - config.turn_cosine) / 2.0
        for h in np.flatnonzero(score.max(1) >= height):
            for p in find_peaks(score[h], height=height, distance=lag)[0]:
                events += _heading_events(1.0 - 2.0 * float(score[h, p]), p + lag, int(h), config)
    return events


def detect_speed_peaks(positions: np.ndarray, fps: float, config: EventConfig,
                       travelling: np.ndarray) -> list[Event]:
    """Peaks of each end-effector's speed relative to the pelvis (m/s), at frames where its
    person is not travelling, scored by prominence.

    Args:
        positions: (H, N, 22, 3) metres.
        fps: frames per second.
        config: ``speed_prominence`` and the smoothing window.
        travelling: (H, N) bool, from :func:`root_motion`.
    """
    if positions.shape[1] < 3 or travelling.all():
        return []
    relative = positions[:, :, list(END_EFFECTORS)] - positions[:, :, PELVIS:PELVIS + 1]
    vel = _smooth(relative, _window(config, fps), 1, 1.0 / fps)                  # (H, N, 5, 3)
    speed = np.sqrt(np.einsum("hnjc,hnjc->hjn", vel, vel))                        # (H, 5, N)
    rows, frames, prominences = find_row_peaks(speed.reshape(-1, speed.shape[-1]),
                                               config.speed_prominence)
    humans, joints = rows // len(END_EFFECTORS), rows % len(END_EFFECTORS)
    return [Event(int(n), "speed_peak", int(h), END_EFFECTORS[j], float(p))
            for h, j, n, p in zip(humans, joints, frames, prominences) if not travelling[h, n]]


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
    sdf = _norm(np.maximum(q, 0.0)) + np.minimum(q.max(-1), 0.0)
    gap = wrists[..., None, :] - object_anchors                               # (H, 2, O, N, K_o, 3)
    to_anchor = np.sqrt(np.einsum("hwonkc,hwonkc->hwonk", gap, gap).min(-1))
    return np.minimum(sdf, to_anchor)


def hand_body_distances(positions: np.ndarray) -> np.ndarray:
    """Distance of each wrist of persons 0 and 1 to the other one's capsule-body surface.

    Args:
        positions: (H >= 2, N, 22, 3) metres.

    Returns:
        (2, 2, N) metres, [toucher, wrist (``WRISTS`` order), frame]: the wrist centre's
        distance to the nearest bone capsule (axis segment, radius ``BONE_RADII``) of the
        other person (its hands are its forearm capsules' wrist ends); negative inside it.
    """
    parent, child = (np.array(i) for i in zip(*BONES))
    radius = np.array([BONE_RADII[JOINT_NAMES[c]] for c in child])                 # (21,)
    out = []
    for toucher in (0, 1):
        body = positions[1 - toucher]                                               # (N, 22, 3)
        start, axis = body[:, parent], body[:, child] - body[:, parent]            # (N, 21, 3)
        wrists = positions[toucher][:, list(WRISTS), None]                          # (N, 2, 1, 3)
        along = np.einsum("nwbc,nbc->nwb", wrists - start[:, None], axis)
        t = np.clip(along / np.maximum(np.einsum("nbc,nbc->nb", axis, axis), 1e-12)[:, None],
                    0.0, 1.0)                                                       # (N, 2, 21)
        nearest = start[:, None] + t[..., None] * axis[:, None]                    # (N, 2, 21, 3)
        out.append((_norm(wrists - nearest) - radius).min(-1).T)                   # (2, N)
    return np.stack(out)


def contact_states(distances: np.ndarray, fps: float, config: EventConfig) -> np.ndarray:
    """(..., N) bool contact state of (..., N) distances: hysteresis, then flicker removed."""
    state = hysteresis(distances < config.contact_enter, distances > config.contact_leave)
    return debounce(state, _frames(config.min_contact_seconds, fps))


def contact_events(state: np.ndarray, joints: np.ndarray, humans: np.ndarray) -> list[Event]:
    """Contact onsets/offsets of a (C, N) contact state; ``joints``/``humans`` (C,) per row."""
    onsets, offsets = edges(state)
    return ([Event(int(n), "contact_onset", int(humans[c]), int(joints[c]), 1.0) for c, n in onsets]
            + [Event(int(n), "contact_offset", int(humans[c]), int(joints[c]), 1.0)
               for c, n in offsets])


def detect_handoffs(holding: np.ndarray, fps: float, config: EventConfig) -> list[Event]:
    """Frames where an object changes hands (module docstring), at the giver's release.

    Args:
        holding: (H, O, N) bool, person h holds object o (either wrist in contact).
        fps: frames per second.
        config: ``handoff_seconds``.
    """
    alone = _frames(config.handoff_seconds, fps)
    _, releases = edges(holding)
    events = []
    for giver, obj, n in releases:
        for receiver in range(len(holding)):
            track = holding[receiver, obj]
            if receiver == giver or not track[n]:
                continue
            free = np.flatnonzero(~track[:n + 1])
            took = int(free[-1]) + 1 if len(free) else 0     # start of the receiver's hold
            giver_alone = took > 0 and holding[giver, obj, max(took - alone, 0):took].all()
            if giver_alone and track[n:n + alone].all():
                events.append(Event(int(n), "handoff", int(giver), -1, 1.0))
                break
    return events


def detect_stance_events(positions: np.ndarray, fps: float, config: EventConfig) -> list[Event]:
    """Feet entering/leaving stance: low (height above the clip's lowest foot point) and slow."""
    feet = positions[:, :, list(FEET)]                                       # (H, N, 2, 3)
    height = feet[..., 1] - feet[..., 1].min(axis=(1, 2), keepdims=True)     # (H, N, 2)
    speed = _norm(_smooth(feet, _window(config, fps), 1, 1.0 / fps))
    (h_in, h_out), (v_in, v_out) = config.stance_height, config.stance_speed
    state = hysteresis(((height < h_in) & (speed < v_in)).transpose(0, 2, 1),
                       ((height > h_out) | (speed > v_out)).transpose(0, 2, 1))  # (H, 2, N)
    onsets, offsets = edges(state)
    return ([Event(int(n), "stance_onset", int(h), FEET[f], 1.0) for h, f, n in onsets]
            + [Event(int(n), "stance_offset", int(h), FEET[f], 1.0) for h, f, n in offsets])


def _hand_contacts(positions: np.ndarray, fps: float, config: EventConfig, rotations: np.ndarray,
                   translations: np.ndarray, object_anchors: np.ndarray,
                   boxes: np.ndarray) -> list[Event]:
    """Hand–object contacts and hand-offs, and (clips without objects) the hand-to-body
    contacts of persons 0 and 1 (one contact-state pass over all the rows)."""
    num_humans, num_frames = positions.shape[:2]
    num_objects = len(rotations)
    rows, joints, humans = [], [], []
    if num_objects:
        dist = hand_object_distances(positions, rotations, translations, object_anchors, boxes)
        index = np.arange(num_humans * 2 * num_objects)                          # (H · 2 · O,)
        rows.append(dist.reshape(-1, num_frames))
        joints.append(np.asarray(WRISTS)[index // num_objects % 2])
        humans.append(index // (2 * num_objects))
    if num_humans >= 2 and num_objects == 0:  # with an object, a hand near the other is on it
        rows.append(hand_body_distances(positions).reshape(4, num_frames))    # (toucher, wrist)
        joints.append(np.tile(np.asarray(WRISTS), 2))
        humans.append(np.repeat(np.arange(2), 2))
    if not rows:
        return []
    state = contact_states(np.concatenate(rows), fps, config)                    # (C, N)
    events = contact_events(state, np.concatenate(joints), np.concatenate(humans))
    if num_objects and num_humans >= 2:
        holding = state[:num_humans * 2 * num_objects].reshape(num_humans, 2, num_objects, num_frames)
        events += detect_handoffs(holding.any(1), fps, config)
    return events


def detect_events(positions: np.ndarray, fps: float, config: EventConfig,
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
    motion = root_motion(positions, fps, config)
    events = (_hand_contacts(positions, fps, config, rotations, translations, object_anchors, boxes)
              + detect_root_events(positions, fps, config, motion)
              + detect_speed_peaks(positions, fps, config, motion[1])
              + detect_stance_events(positions, fps, config))
    return tuple(sorted(events, key=lambda e: (e.frame, e.kind, e.human, e.joint)))
