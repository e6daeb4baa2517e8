"""Perturbations that make clean projections look hand-drawn (Supp. S4.1 step 5).

Per clean trajectory polyline (vertices equally spaced in arc length, :mod:`.trajectories`),
in this order of draws: (ii) a low-frequency Perlin-noise displacement along the polyline
normal (the ``noise`` package's ``pnoise1``, sampled once on a lattice, scaled to unit RMS
and interpolated, so it is vectorised; ``perlin_amplitude_px`` is its RMS), (i) i.i.d.
Gaussian vertex jitter with a per-stroke std drawn from ``jitter_px``, (iii) slight random
thinning of interior vertices, then minor breakages (short gaps that split the polyline into
separate strokes). No vertex moves further than ``max_offset_ratio`` × its local clean
segment spacing (the sum of (i) and (ii) is shortened radially where it would): jitter
must read as a hand's wobble, not a scribble, and a joint that barely moves stays a short
stroke. Deviation from the paper's "i.i.d. Gaussian jitter": it is truncated by that cap.

A direction-of-motion arrow lies on a drawn stroke, never over a break: its tail at a random
fraction within ``arrow_range`` (the middle 70% by default) of the trajectory's drawn arc
length, its head ``arrow_length_px`` further along the same stroke. Keypose joints are
dislocated uniformly within a disc whose radius is drawn from ``dislocation`` × the drawn
figure's height (the paper's "vertical sketch size").

Every function takes an explicit ``numpy.random.Generator``; the draw order is fixed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import noise
import numpy as np

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.storyboard.camera import float_range

_PERLIN_PERIOD = 256
_PERLIN_SAMPLES_PER_UNIT = 16


@dataclass(frozen=True)
class PerturbConfig:
    """Perturbation parameters (pixels unless noted).

    Attributes:
        jitter_px: (min, max) std of the Gaussian vertex jitter per axis; one std per stroke.
        perlin_amplitude_px: RMS of the normal displacement.
        perlin_wavelength_px: arc length per Perlin lattice unit.
        perlin_octaves: octaves of ``pnoise1``.
        max_offset_ratio: a vertex moves at most this fraction of its local clean segment
            spacing (the mean length of the clean segments that meet at it).
        thinning: probability of dropping each interior vertex.
        arrow_range: (min, max) fraction of the drawn arc length at the arrow's tail.
        arrow_length_px: arrow length along the stroke (tail to head); a trajectory drawn
            shorter than twice this gets no arrow (tail = head).
        break_probability: probability that a trajectory has breakages.
        max_breaks: at most this many gaps (1..max_breaks drawn uniformly).
        break_gap: (min, max) gap length as a fraction of the polyline's vertices.
        dislocation: (min, max) dislocation radius as a fraction of the drawn figure's height.
    """

    jitter_px: tuple[float, float] = (1.0, 3.0)
    perlin_amplitude_px: float = 1.5
    perlin_wavelength_px: float = 150.0
    perlin_octaves: int = 1
    max_offset_ratio: float = 0.75
    thinning: float = 0.1
    arrow_range: tuple[float, float] = (0.15, 0.85)
    arrow_length_px: float = 12.0
    break_probability: float = 0.3
    max_breaks: int = 2
    break_gap: tuple[float, float] = (0.03, 0.08)
    dislocation: tuple[float, float] = (0.01, 0.02)

    def __post_init__(self) -> None:
        checks = {"jitter_px": (0.0, np.inf), "arrow_range": (0.0, 1.0), "break_gap": (0.0, 0.5),
                  "dislocation": (0.0, 0.5)}
        for name, (low, high) in checks.items():
            lo, hi = float_range(self, name)
            if not low <= lo <= hi <= high:
                raise ConfigError(f"perturb.{name} must lie in [{low}, {high}], got {(lo, hi)}")
        for name in ("perlin_amplitude_px", "arrow_length_px", "max_offset_ratio"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"perturb.{name} must be >= 0, got {getattr(self, name)}")
        if not self.perlin_wavelength_px > 0:
            raise ConfigError(f"perturb.perlin_wavelength_px must be > 0, got {self.perlin_wavelength_px}")
        if not (isinstance(self.perlin_octaves, int) and 1 <= self.perlin_octaves <= 8):
            raise ConfigError(f"perturb.perlin_octaves must be an int in [1, 8], got {self.perlin_octaves!r}")
        for name in ("thinning", "break_probability"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ConfigError(f"perturb.{name} must be in [0, 1), got {getattr(self, name)}")
        if not (isinstance(self.max_breaks, int) and self.max_breaks >= 1):
            raise ConfigError(f"perturb.max_breaks must be an int >= 1, got {self.max_breaks!r}")


@functools.lru_cache(maxsize=8)
def _perlin_table(octaves: int) -> tuple[np.ndarray, np.ndarray]:
    """pnoise1 sampled on [0, period] (periodic) and scaled to unit RMS, for np.interp lookups
    (pnoise1's own values have an RMS near 0.2 and depend on the octaves)."""
    grid = np.arange(_PERLIN_PERIOD * _PERLIN_SAMPLES_PER_UNIT + 1) / _PERLIN_SAMPLES_PER_UNIT
    values = np.array([noise.pnoise1(float(x), octaves=octaves, repeat=_PERLIN_PERIOD) for x in grid])
    return grid, values / np.sqrt(np.mean(values ** 2))


def _segments(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polyline id (P,) of every vertex and its index within its polyline (P,)."""
    lengths = np.diff(offsets)
    ids = np.repeat(np.arange(len(lengths)), lengths)
    return ids, np.arange(offsets[-1]) - offsets[ids]


def arc_length(points: np.ndarray, offsets: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
    """Cumulative arc length (P,) of each polyline, 0 at its first vertex.

    Args:
        points: (P, 2) vertices of T polylines, concatenated.
        offsets: (T + 1,) int start of each polyline in ``points`` (CSR style), last = P.
        ids: (P,) polyline of each vertex, if already computed (:func:`_segments`).
    """
    ids = _segments(offsets)[0] if ids is None else ids
    step = np.zeros(len(points))
    step[1:] = np.sqrt(((points[1:] - points[:-1]) ** 2).sum(-1))
    step[offsets[:-1]] = 0.0                                 # no step across polylines
    total = np.cumsum(step)
    return total - total[offsets[:-1]][ids]


def polyline_normals(points: np.ndarray, offsets: np.ndarray, ids: np.ndarray | None = None) -> np.ndarray:
    """Unit normals (P, 2): each polyline's central-difference tangent turned +90°; 0 where
    degenerate (one-sided differences at the ends)."""
    ids = _segments(offsets)[0] if ids is None else ids
    index = np.arange(len(points))
    nxt = np.minimum(index + 1, offsets[ids + 1] - 1)
    prv = np.maximum(index - 1, offsets[ids])
    tangent = points[nxt] - points[prv]                                          # (P, 2)
    norm = np.sqrt((tangent ** 2).sum(-1, keepdims=True))
    unit = np.divide(tangent, norm, out=np.zeros_like(tangent, dtype=np.float64), where=norm > 1e-9)
    return np.stack([-unit[:, 1], unit[:, 0]], 1)


def perlin_normal_offsets(points: np.ndarray, offsets: np.ndarray, amplitude: float,
                          wavelength: float, phases: np.ndarray, octaves: int) -> np.ndarray:
    """Perlin displacement along the normal, (P, 2): amplitude · p(phase_t + s / λ) · n, with
    p the unit-RMS ``pnoise1`` (so ``amplitude`` is the displacement's RMS, pixels)."""
    grid, values = _perlin_table(octaves)
    ids, _ = _segments(offsets)
    coord = (phases[ids] + arc_length(points, offsets, ids) / wavelength) % _PERLIN_PERIOD
    return amplitude * np.interp(coord, grid, values)[:, None] * polyline_normals(points, offsets, ids)


def thinning_mask(offsets: np.ndarray, probability: float, rng: np.random.Generator) -> np.ndarray:
    """(P,) bool keep-mask: each interior vertex dropped with ``probability``; ends kept."""
    keep = rng.random(offsets[-1]) >= probability
    keep[offsets[:-1]] = True
    keep[offsets[1:] - 1] = True
    return keep


def local_spacing(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(P,) mean length of the (one or two) segments meeting at each vertex; 0 for a
    single-vertex polyline."""
    step = np.zeros(len(points) + 1)
    step[1:-1] = np.sqrt(((points[1:] - points[:-1]) ** 2).sum(-1))
    first = np.zeros(len(points), bool)
    last = np.zeros(len(points), bool)
    first[offsets[:-1]], last[offsets[1:] - 1] = True, True
    before = np.where(first, 0.0, step[:-1])                      # segment ending at the vertex
    after = np.where(last, 0.0, step[1:])                         # segment starting at it
    count = (~first).astype(float) + (~last).astype(float)
    return np.divide(before + after, count, out=np.zeros(len(points)), where=count > 0)


def points_at(points: np.ndarray, offsets: np.ndarray, polyline: np.ndarray,
              distance: np.ndarray) -> np.ndarray:
    """The points (Q, 2) at arc length ``distance`` (Q,) along polylines ``polyline`` (Q,)
    (clamped to each polyline's ends)."""
    arc = arc_length(points, offsets)
    first, last = offsets[:-1], offsets[1:] - 1
    base = np.cumsum(np.concatenate([[0.0], arc[last][:-1] + 1.0]))            # global order
    glob = arc + base[_segments(offsets)[0]]
    d = np.minimum(np.maximum(distance, 0.0), arc[last][polyline])
    seg = np.searchsorted(glob, d + base[polyline], side="right") - 1
    seg = np.minimum(np.maximum(seg, first[polyline]), np.maximum(last[polyline] - 1, first[polyline]))
    nxt = np.minimum(seg + 1, last[polyline])
    seg_len = arc[nxt] - arc[seg]
    t = np.divide(d - arc[seg], seg_len, out=np.zeros_like(seg_len), where=seg_len > 1e-9)
    return points[seg] + (points[nxt] - points[seg]) * np.minimum(np.maximum(t, 0.0), 1.0)[:, None]


def place_arrows(points: np.ndarray, offsets: np.ndarray, owner: np.ndarray, num: int,
                 fractions: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Arrows [tail, head] (T, 2, 2) on the strokes of T trajectories.

    The tail sits at arc-length fraction ``fractions[t]`` of trajectory t's drawn length (the
    strokes' lengths summed, gaps skipped), the head ``length`` further along the same stroke;
    where that stroke is too short to hold the arrow, the trajectory's longest stroke holds
    it, in its middle; an arrow running past its stroke's end is shifted back to fit. A
    trajectory drawn shorter than ``2 · length`` (a joint that barely moves) gets tail = head.

    Args:
        points: (P, 2) stroke vertices, concatenated; ``offsets`` (S + 1,) CSR starts.
        owner: (S,) trajectory index of each stroke, non-decreasing.
        num: T.
        fractions: (T,) in [0, 1].
        length: arrow length, pixels.

    Returns:
        arrows (T, 2, 2) float32 and (T,) bool "has a stroke" (rows without one are zeros).
    """
    arrows = np.zeros((num, 2, 2), np.float32)
    if len(owner) == 0:
        return arrows, np.zeros(num, bool)
    stroke_len = arc_length(points, offsets)[offsets[1:] - 1]                  # (S,)
    total = np.bincount(owner, stroke_len, num)                               # (T,)
    first = np.minimum(np.searchsorted(owner, np.arange(num)), len(owner) - 1)  # first stroke of t
    before = np.cumsum(stroke_len) - stroke_len                               # drawn length before
    before -= before[first][owner]                                            # ... within its t
    has = np.bincount(owner, minlength=num) > 0
    target = fractions * total
    key = total.max() + 1.0                                                   # orders (t, length)
    pick = np.searchsorted(owner * key + before, np.arange(num) * key + target, side="right") - 1
    pick = np.minimum(np.maximum(pick, 0), len(owner) - 1)
    longest = np.lexsort((-stroke_len, owner))[first]                         # per t
    fits = stroke_len[pick] >= length
    pick = np.where(fits, pick, longest)
    room = np.maximum(stroke_len[pick] - length, 0.0)
    inner = np.minimum(np.maximum(np.where(fits, target - before[pick], room / 2.0), 0.0), room)
    ends = points_at(points, offsets, np.concatenate([pick, pick]),
                     np.concatenate([inner, inner + length]))                 # (2T, 2)
    drawn = has & (total >= 2.0 * length)
    arrows[:, 0] = ends[:num]
    arrows[:, 1] = np.where(drawn[:, None], ends[num:], ends[:num])
    arrows[~has] = 0.0
    return arrows, has


def break_mask(offsets: np.ndarray, config: PerturbConfig, rng: np.random.Generator) -> np.ndarray:
    """(P,) bool removal mask of 0..max_breaks short gaps per polyline (polylines of fewer
    than 8 vertices are never broken). Gaps start at least 2 vertices from either end."""
    num, lengths = len(offsets) - 1, np.diff(offsets)
    has = (rng.random(num) < config.break_probability) & (lengths >= 8)
    count = np.where(has, rng.integers(1, config.max_breaks + 1, num), 0)          # (T,)
    starts = rng.random((num, config.max_breaks))
    gaps = np.maximum(1, np.round(rng.uniform(*config.break_gap, (num, config.max_breaks))
                                  * lengths[:, None])).astype(np.int64)          # (T, B)
    first = 2 + np.floor(starts * np.maximum(lengths[:, None] - 4 - gaps, 1)).astype(np.int64)
    active = np.arange(config.max_breaks)[None] < count[:, None]                 # (T, B)
    removed = np.zeros(offsets[-1] + 1, np.int64)            # +1 at a gap's start, -1 past its end
    starts_at, ends_at = (offsets[:-1, None] + first)[active], (offsets[:-1, None] + first + gaps)[active]
    np.add.at(removed, starts_at, 1)
    np.add.at(removed, np.minimum(ends_at, offsets[-1]), -1)
    return np.cumsum(removed)[:-1] > 0


def _strokes(drawn: np.ndarray, offsets: np.ndarray, ids: np.ndarray, keep: np.ndarray,
             broken: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Runs of >= 2 kept, unbroken vertices of each polyline: the strokes (views of the kept
    vertices, each (L_s, 2)), their clean-vertex indices (each (L_s,) int32), their
    polyline (S,), in polyline order."""
    starts = np.zeros(len(keep), bool)
    starts[offsets[:-1]] = True
    run_label = np.cumsum(broken | starts)                    # constant along an unbroken run
    kept = np.flatnonzero(keep & ~broken)
    bounds = np.flatnonzero(np.diff(run_label[kept], prepend=-1, append=-1) != 0)  # run starts + end
    lo, hi = bounds[:-1], bounds[1:]
    valid = hi - lo >= 2
    lo, hi = lo[valid], hi[valid]
    points = drawn[kept]
    sources = (kept - offsets[ids[kept]]).astype(np.int32)
    return ([points[a:b] for a, b in zip(lo.tolist(), hi.tolist())],
            [sources[a:b] for a, b in zip(lo.tolist(), hi.tolist())], ids[kept[lo]])


def perturb_polylines(polylines: list[np.ndarray], config: PerturbConfig, rng: np.random.Generator
                      ) -> list[tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...], np.ndarray]]:
    """Hand-drawn-looking strokes and the arrow of each clean (L_t, 2) polyline, batched.

    Returns:
        per polyline (strokes, sources, arrow): strokes are float32 (L_s, 2) segments of >= 2
        vertices (breaks split the polyline); sources the int32 (L_s,) index of the clean
        vertex each stroke vertex was drawn from; arrow (2, 2) float32 [tail, head] on one of
        its strokes (a polyline left with no stroke gets tail = head at its middle vertex).
    """
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in polylines])]).astype(np.int64)
    clean = np.concatenate(polylines).astype(np.float64)                         # (P, 2)
    num = len(polylines)
    ids, _ = _segments(offsets)
    phases = rng.uniform(0.0, _PERLIN_PERIOD, num)
    std = rng.uniform(*config.jitter_px, num)
    jitter = rng.normal(0.0, 1.0, clean.shape) * std[ids, None]
    thinned = thinning_mask(offsets, config.thinning, rng)
    broken = break_mask(offsets, config, rng)
    fractions = rng.uniform(*config.arrow_range, num)
    offset = jitter + perlin_normal_offsets(clean, offsets, config.perlin_amplitude_px,
                                            config.perlin_wavelength_px, phases, config.perlin_octaves)
    cap = config.max_offset_ratio * local_spacing(clean, offsets)                # (P,)
    size = np.sqrt((offset ** 2).sum(-1))
    offset *= np.divide(cap, size, out=np.ones_like(size), where=size > cap)[:, None]
    strokes, sources, owner = _strokes((clean + offset).astype(np.float32), offsets, ids, thinned, broken)
    stroke_offsets = np.concatenate([[0], np.cumsum([len(s) for s in strokes])]).astype(np.int64)
    points = np.concatenate(strokes).astype(np.float64) if strokes else np.zeros((0, 2))
    arrows, has = place_arrows(points, stroke_offsets, owner, num, fractions, config.arrow_length_px)
    middle = clean[offsets[:-1] + np.diff(offsets) // 2]                          # (T, 2)
    arrows[~has] = middle[~has, None]
    split = np.searchsorted(owner, np.arange(num + 1)).tolist()                  # strokes of t
    return [(tuple(strokes[a:b]), tuple(sources[a:b]), arrows[t])
            for t, (a, b) in enumerate(zip(split[:-1], split[1:]))]


def figure_heights(keyposes: np.ndarray) -> np.ndarray:
    """(K, H) vertical extent of each drawn figure, pixels, from (K, H, J, 2) keyposes."""
    y = keyposes[..., 1]
    return y.max(-1) - y.min(-1)


def dislocate_keyposes(keyposes: np.ndarray, config: PerturbConfig,
                       rng: np.random.Generator) -> np.ndarray:
    """Move each keypose joint uniformly within a disc of radius r_k · (figure height).

    Args:
        keyposes: (K, H, J, 2) clean pixels.
        config: ``dislocation`` (min, max) fraction; r_k is drawn once per keyframe and
            scaled by each figure's own height (:func:`figure_heights`).
        rng: generator.

    Returns:
        (K, H, J, 2) float32 dislocated pixels.
    """
    num_k = keyposes.shape[0]
    radius = rng.uniform(*config.dislocation, num_k)[:, None] * figure_heights(keyposes)  # (K, H)
    angle = rng.uniform(0.0, 2.0 * np.pi, keyposes.shape[:-1])                      # (K, H, J)
    dist = radius[..., None] * np.sqrt(rng.random(keyposes.shape[:-1]))             # uniform in disc
    offset = np.stack([np.cos(angle), np.sin(angle)], -1) * dist[..., None]
    return (keyposes + offset).astype(np.float32)
