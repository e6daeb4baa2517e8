"""Keyframe locations T_key from the clip's events (Supp. S4.1 step 2; Eq. S1).

"We then select K storyboard locations per clip to cover these events, typically K ∈ [2, 5]".
:func:`select_keyframes` picks them the way a storyboard artist would:

1. Rank events by what a storyboard needs (``tiers``): tier 1 — contact onsets/offsets and
   hand-offs; tier 2 — travel starts, stops, reversals and turns; tier 3 — end-effector speed
   peaks; tier 0 — stored but never a keyframe (foot stance changes: while walking every step
   is one). Within a tier, by score.
2. Take events in rank order. One within ``merge_frames`` of a chosen keyframe is already
   covered. Suppression depends on the type: a tier-1 event is never suppressed by distance
   (a grasp and the release 13 frames later both get a keyframe); a lower-tier event is
   suppressed within ``spacing_fraction · N`` of any chosen keyframe. Every contact beat is
   taken; lower-tier beats only while the clip's beat budget, drawn uniformly from
   ``budget`` (seeded), is not spent — as people draw 2-, 3- or 5-panel storyboards of the
   same action, while a clip with few events never gets filler panels to reach it.
3. Coverage: no keyframe-free run of frames longer than ``max_gap_fraction · N``, and none
   longer than ``edge_fraction · N`` before the first or after the last keyframe. The fewest
   keyframes that achieve it are added (lowest-ranked beats are dropped first when they would
   not fit in ``num_keyframes``), each on the best-ranked unchosen event near its evenly
   spaced position or, without one, there with a seeded jitter.
4. K then lies in ``num_keyframes`` (k_min, k_max), from the events the clip has.

Deviation from the paper: it says K depends on clip length; here K follows the clip's
events (the length enters through the coverage rule), as the hand-drawn set has both 2- and
3-keyframe storyboards of clips of one length.

Notation: frames n are 0-based here (the paper's n − 1); locations k ∈ [0, N];
``nu`` -> ν(k) of Eq. (S1), 1-based.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.events import EVENT_KINDS
from sketch2colab.storyboard.types import Event


def _default_tiers() -> dict[str, int]:
    return {"contact_onset": 1, "contact_offset": 1, "handoff": 1, "root_start": 2, "root_stop": 2,
            "root_reversal": 2, "root_turn": 2, "speed_peak": 3, "stance_onset": 0,
            "stance_offset": 0}


@dataclass(frozen=True)
class KeyframeConfig:
    """Keyframe selection parameters (module docstring, steps 1–4).

    Attributes:
        num_keyframes: (k_min, k_max), K's bounds (the paper: [2, 5]).
        tiers: rank of each event kind (all of ``events.EVENT_KINDS``): 1 first, 0 never.
        merge_frames: an event this close to a chosen keyframe is covered by it, frames.
        spacing_fraction: tier >= 2 events closer than this fraction of N to a chosen
            keyframe are suppressed.
        budget: (min, max) beats a clip's storyboard aims at, drawn uniformly per clip
            (default: (1, k_max)); tier-1 beats are taken beyond it, up to k_max.
        max_gap_fraction: longest keyframe-free run between keyframes, fraction of N.
        edge_fraction: longest keyframe-free run before the first / after the last
            keyframe, fraction of N.
        fill_jitter: a coverage keyframe without an event nearby moves by up to this
            fraction of its spacing.
    """

    num_keyframes: tuple[int, int] = (2, 5)
    tiers: Mapping[str, int] = field(default_factory=_default_tiers)
    merge_frames: int = 2
    spacing_fraction: float = 0.1
    budget: tuple[int, int] | None = None
    max_gap_fraction: float = 0.5
    edge_fraction: float = 0.3
    fill_jitter: float = 0.2

    def __post_init__(self) -> None:
        k_min, k_max = self.num_keyframes
        if not (isinstance(k_min, int) and isinstance(k_max, int) and 1 <= k_min <= k_max):
            raise ConfigError(f"keyframes.num_keyframes must be ints 1 <= min <= max, "
                              f"got {self.num_keyframes!r}")
        object.__setattr__(self, "num_keyframes", (k_min, k_max))
        if set(self.tiers) != set(EVENT_KINDS) or not all(
                isinstance(t, int) and t >= 0 for t in self.tiers.values()):
            raise ConfigError(f"keyframes.tiers must map exactly the kinds {EVENT_KINDS} to ints "
                              f">= 0, got {dict(self.tiers)!r}")
        object.__setattr__(self, "tiers", {k: int(self.tiers[k]) for k in EVENT_KINDS})
        if not (isinstance(self.merge_frames, int) and self.merge_frames >= 0):
            raise ConfigError(f"keyframes.merge_frames must be an int >= 0, got {self.merge_frames!r}")
        for name in ("spacing_fraction", "fill_jitter"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"keyframes.{name} must be in [0, 1], got {getattr(self, name)}")
        budget = (1, k_max) if self.budget is None else tuple(self.budget)
        if not (len(budget) == 2 and all(isinstance(b, int) for b in budget)
                and 0 <= budget[0] <= budget[1] <= k_max):
            raise ConfigError(f"keyframes.budget must be ints 0 <= min <= max <= "
                              f"num_keyframes max ({k_max}), got {self.budget!r}")
        object.__setattr__(self, "budget", budget)
        if not 0.0 < self.edge_fraction <= self.max_gap_fraction <= 1.0:
            raise ConfigError(f"keyframes needs 0 < edge_fraction <= max_gap_fraction <= 1, got "
                              f"{self.edge_fraction} / {self.max_gap_fraction}")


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


def rank_events(events: tuple[Event, ...], config: KeyframeConfig) -> list[Event]:
    """Events that may become keyframes (tier >= 1), best first: tier, then score."""
    return sorted((e for e in events if config.tiers[e.kind] > 0),
                  key=lambda e: (config.tiers[e.kind], -e.score, e.frame, e.kind, e.human, e.joint))


def pick_beats(ranked: list[Event], num_frames: int, config: KeyframeConfig,
               budget: int) -> list[int]:
    """Step 2: the frames of the ranked events that become beats, in rank order.

    Args:
        ranked: from :func:`rank_events`.
        num_frames: N.
        config: tiers, ``merge_frames``, ``spacing_fraction``.
        budget: beats after which lower-tier (>= 2) events are no longer taken.
    """
    spacing = config.spacing_fraction * num_frames
    beats: list[int] = []
    for event in ranked:
        near = [abs(event.frame - b) for b in beats]
        if any(d <= config.merge_frames for d in near):
            continue
        if config.tiers[event.kind] >= 2 and (len(beats) >= budget or any(d < spacing for d in near)):
            continue
        beats.append(event.frame)
    return beats


def _limits(num_frames: int, config: KeyframeConfig) -> tuple[int, int]:
    """(G, E): the longest keyframe-free run allowed between keyframes and at the edges."""
    gap = max(0, int(math.floor(config.max_gap_fraction * num_frames)))
    return gap, max(0, min(gap, int(math.floor(config.edge_fraction * num_frames))))


def _anchors(frames: list[int], num_frames: int, gap: int, edge: int) -> list[int]:
    """Sorted frames between two virtual keyframes placed so that the edge rule (runs <= E)
    reads as the interior rule (runs <= G): at E − G − 1 and N + G − E."""
    return [edge - gap - 1, *sorted(frames), num_frames + gap - edge]


def fills_needed(frames: list[int], num_frames: int, config: KeyframeConfig) -> int:
    """How many keyframes must be added to ``frames`` for the coverage rule (step 3)."""
    gap, edge = _limits(num_frames, config)
    anchors = _anchors(frames, num_frames, gap, edge)
    return sum(max(0, -(-(b - a - 1 - gap) // (gap + 1))) for a, b in zip(anchors[:-1], anchors[1:]))


def _place(lo: int, hi: int, target: float, reach: float, candidates: list[Event],
           taken: set[int], rng: np.random.Generator) -> int:
    """A frame in [lo, hi] near ``target``: the best-ranked candidate event within ``reach``
    frames of it, else ``target`` moved by a uniform draw in [−reach, reach]."""
    jitter = reach * rng.uniform(-1.0, 1.0)
    for event in candidates:
        if lo <= event.frame <= hi and abs(event.frame - target) <= reach and event.frame not in taken:
            return event.frame
    return int(np.clip(round(target + jitter), lo, hi))


def fill_coverage(frames: list[int], num_frames: int, config: KeyframeConfig,
                  candidates: list[Event], rng: np.random.Generator) -> list[int]:
    """Step 3: add keyframes into every run longer than the coverage rule allows."""
    gap, edge = _limits(num_frames, config)
    chosen = list(frames)
    anchors = _anchors(frames, num_frames, gap, edge)
    for a, b in zip(anchors[:-1], anchors[1:]):
        count = max(0, -(-(b - a - 1 - gap) // (gap + 1)))
        current = a
        for i in range(count):
            left = count - i                                   # fills still to place here
            target = current + (b - current) / (left + 1)
            lo = max(current + 1, b - left * (gap + 1), 0)
            hi = min(current + gap + 1, b - 1, num_frames - 1)
            reach = config.fill_jitter * (b - current) / (left + 1)
            current = _place(lo, hi, target, reach, candidates, set(chosen), rng)
            chosen.append(current)
    return chosen


def _fill_to_minimum(frames: list[int], num_frames: int, k_min: int, candidates: list[Event],
                     rng: np.random.Generator, config: KeyframeConfig) -> list[int]:
    """Step 4: add keyframes in the middle of the longest keyframe-free runs up to k_min."""
    chosen = sorted(frames)
    while len(chosen) < min(k_min, num_frames):
        bounds = [-1, *chosen, num_frames]
        runs = [(b - a - 1, a, b) for a, b in zip(bounds[:-1], bounds[1:])]
        length, a, b = max(runs)
        reach = config.fill_jitter * length / 2
        chosen = sorted(set(chosen) | {_place(a + 1, b - 1, (a + b) / 2, reach, candidates, set(chosen), rng)})
    return chosen


def select_keyframes(events: tuple[Event, ...], num_frames: int, config: KeyframeConfig,
                     rng: np.random.Generator) -> np.ndarray:
    """Pick K keyframes that cover the clip's events and the clip (module docstring).

    Args:
        events: the clip's events (``events.detect_events``).
        num_frames: N.
        config: selection parameters.
        rng: draws the beat budget, then one number per added keyframe.

    Returns:
        (K,) int64 sorted, distinct 0-based frames, k_min <= K <= k_max (K <= N).
    """
    k_min, k_max = config.num_keyframes
    ranked = rank_events(events, config)
    beats = pick_beats(ranked, num_frames, config, int(rng.integers(config.budget[0], config.budget[1] + 1)))[:k_max]
    while beats and len(beats) + fills_needed(beats, num_frames, config) > k_max:
        beats.pop()                                            # the lowest-ranked beat
    unchosen = [e for e in ranked if e.frame not in beats]
    chosen = list(dict.fromkeys(fill_coverage(beats, num_frames, config, unchosen, rng)))[:k_max]
    chosen = _fill_to_minimum(chosen, num_frames, k_min, unchosen, rng, config)
    return np.asarray(sorted(chosen), np.int64)
