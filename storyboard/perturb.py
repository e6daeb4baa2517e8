"""Perturbations that make clean projections look hand-drawn (Supp. S4.1 step 5).

Per trajectory polyline, in this order: (ii) Perlin-noise displacement along the polyline
normal (the ``noise`` package's ``pnoise1``, sampled once on a lattice and interpolated so
it is vectorised), (i) i.i.d. Gaussian vertex jitter with a per-stroke std drawn from
``jitter_px``, (iii) slight random thinning of interior vertices, then minor breakages
(short gaps that split the polyline into separate strokes). A direction-of-motion arrow is
placed on the clean polyline at a random arc-length fraction within ``arrow_range`` (the
middle 70% by default). Keypose joints are dislocated uniformly within a disc whose radius
is drawn from ``dislocation`` × the canvas height (the vertical sketch size).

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
        jitter_px: (min, max) std of the Gaussian vertex jitter; one std per stroke.
        perlin_amplitude_px: amplitude of the normal displacement.
        perlin_wavelength_px: arc length per Perlin lattice unit.
        perlin_octaves: octaves of ``pnoise1``.
        thinning: probability of dropping each interior vertex.
        arrow_range: (min, max) arc-length fraction of the arrow's tail.
        arrow_length_px: arrow length (tail to head).
        break_probability: probability that a trajectory has breakages.
        max_breaks: at most this many gaps (1..max_breaks drawn uniformly).
        break_gap: (min, max) gap length as a fraction of the polyline's vertices.
        dislocation: (min, max) dislocation radius as a fraction of the canvas height.
    """

    jitter_px: tuple[float, float] = (1.0, 3.0)
    perlin_amplitude_px: float = 2.0
    perlin_wavelength_px: float = 60.0
    perlin_octaves: int = 2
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
        for name in ("perlin_amplitude_px", "arrow_length_px"):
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
    """pnoise1 sampled on [0, period] (periodic), for np.interp lookups."""
    grid = np.arange(_PERLIN_PERIOD * _PERLIN_SAMPLES_PER_UNIT + 1) / _PERLIN_SAMPLES_PER_UNIT
    values = np.array([noise.pnoise1(float(x), octaves=octaves, repeat=_PERLIN_PERIOD) for x in grid])
    return grid, values


def _segments(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polyline id (P,) of every vertex and its index within its polyline (P,)."""
    lengths = np.diff(offsets)
    ids = np.repeat(np.arange(len(lengths)), lengths)
    return ids, np.arange(offsets[-1]) - offsets[ids]


def arc_length(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Cumulative arc length (P,) of each polyline, 0 at its first vertex.

    Args:
        points: (P, 2) vertices of T polylines, concatenated.
        offsets: (T + 1,) int start of each polyline in ``points`` (CSR style), last = P.
    """
    step = np.zeros(len(points))
    step[1:] = np.sqrt(((points[1:] - points[:-1]) ** 2).sum(-1))
    step[offsets[:-1]] = 0.0                                 # no step across polylines
    total = np.cumsum(step)
    ids, _ = _segments(offsets)
    return total - total[offsets[:-1]][ids]


def polyline_normals(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Unit normals (P, 2): each polyline's central-difference tangent turned +90°; 0 where
    degenerate (one-sided differences at the ends)."""
    ids, local = _segments(offsets)
    index = np.arange(len(points))
    nxt = np.minimum(index + 1, offsets[ids + 1] - 1)
    prv = np.maximum(index - 1, offsets[ids])
    tangent = points[nxt] - points[prv]                                          # (P, 2)
    norm = np.sqrt((tangent ** 2).sum(-1, keepdims=True))
    unit = np.divide(tangent, norm, out=np.zeros_like(tangent, dtype=np.float64), where=norm > 1e-9)
    return np.stack([-unit[:, 1], unit[:, 0]], 1)


def perlin_normal_offsets(points: np.ndarray, offsets: np.ndarray, amplitude: float,
                          wavelength: float, phases: np.ndarray, octaves: int) -> np.ndarray:
    """Perlin displacement along the normal, (P, 2): amplitude · pnoise1(phase_t + s / λ) · n."""
    grid, values = _perlin_table(octaves)
    ids, _ = _segments(offsets)
    coord = (phases[ids] + arc_length(points, offsets) / wavelength) % _PERLIN_PERIOD
    return amplitude * np.interp(coord, grid, values)[:, None] * polyline_normals(points, offsets)


def thinning_mask(offsets: np.ndarray, probability: float, rng: np.random.Generator) -> np.ndarray:
    """(P,) bool keep-mask: each interior vertex dropped with ``probability``; ends kept."""
    keep = rng.random(offsets[-1]) >= probability
    keep[offsets[:-1]] = True
    keep[offsets[1:] - 1] = True
    return keep


def place_arrows(points: np.ndarray, offsets: np.ndarray, fractions: np.ndarray,
                 length: float) -> np.ndarray:
    """Arrows [tail, head] (T, 2, 2): the tail at arc-length fraction ``fractions[t]`` of
    polyline t, the head ``length`` px ahead along that segment (along the polyline's
    chord where the segment is degenerate; tail = head for a static polyline)."""
    arc = arc_length(points, offsets)
    first, last = offsets[:-1], offsets[1:] - 1
    target = fractions * arc[last]                                               # (T,)
    base = np.cumsum(np.concatenate([[0.0], arc[last][:-1] + 1.0]))              # global order
    glob = arc + base[_segments(offsets)[0]]
    seg = np.searchsorted(glob, target + base, side="right") - 1
    seg = np.clip(seg, first, np.maximum(last - 1, first))
    nxt = np.minimum(seg + 1, last)
    a, b = points[seg], points[nxt]
    seg_len = arc[nxt] - arc[seg]
    t = np.divide(target - arc[seg], seg_len, out=np.zeros_like(seg_len), where=seg_len > 1e-9)
    tail = a + (b - a) * t[:, None]
    direction = np.where((seg_len > 1e-9)[:, None], b - a, points[last] - points[first])
    norm = np.sqrt((direction ** 2).sum(-1, keepdims=True))
    ahead = np.divide(direction, norm, out=np.zeros_like(direction), where=norm > 1e-9) * length
    return np.stack([tail, tail + ahead], 1).astype(np.float32)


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
    ids, local = _segments(offsets)
    inside = (local[:, None] >= first[ids]) & (local[:, None] < (first + gaps)[ids])
    return (inside & active[ids]).any(1)


def perturb_polylines(polylines: list[np.ndarray], config: PerturbConfig,
                      rng: np.random.Generator) -> list[tuple[tuple[np.ndarray, ...], np.ndarray]]:
    """Hand-drawn-looking strokes and the arrow of each clean (L_t, 2) polyline, batched.

    Returns:
        per polyline (strokes, arrow): strokes are float32 (L_s, 2) segments of ≥ 2 vertices
        (breaks split the polyline), arrow (2, 2) float32 [tail, head] on the clean polyline.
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
    arrows = place_arrows(clean, offsets, rng.uniform(*config.arrow_range, num), config.arrow_length_px)
    drawn = (clean + jitter + perlin_normal_offsets(
        clean, offsets, config.perlin_amplitude_px, config.perlin_wavelength_px, phases,
        config.perlin_octaves)).astype(np.float32)
    starts = np.zeros(len(clean), bool)
    starts[offsets[:-1]] = True
    run_label = np.cumsum(broken | starts)                    # constant along an unbroken run
    kept = np.flatnonzero(thinned & ~broken)
    cuts = np.flatnonzero(np.diff(run_label[kept]) != 0) + 1
    strokes: list[list[np.ndarray]] = [[] for _ in range(num)]
    for run in np.split(kept, cuts):
        if len(run) >= 2:
            strokes[ids[run[0]]].append(drawn[run])
    return [(tuple(s), a) for s, a in zip(strokes, arrows)]


def dislocate_keyposes(keyposes: np.ndarray, canvas_height: int, config: PerturbConfig,
                       rng: np.random.Generator) -> np.ndarray:
    """Move each keypose joint uniformly within a disc of radius r_k · canvas height.

    Args:
        keyposes: (K, H, J, 2) clean pixels.
        canvas_height: the vertical sketch size, pixels.
        config: ``dislocation`` (min, max) fraction; r_k is drawn once per keyframe.
        rng: generator.

    Returns:
        (K, H, J, 2) float32 dislocated pixels.
    """
    num_k = keyposes.shape[0]
    radius = rng.uniform(*config.dislocation, num_k) * canvas_height                # (K,)
    angle = rng.uniform(0.0, 2.0 * np.pi, keyposes.shape[:-1])                      # (K, H, J)
    dist = radius[:, None, None] * np.sqrt(rng.random(keyposes.shape[:-1]))         # uniform in disc
    offset = np.stack([np.cos(angle), np.sin(angle)], -1) * dist[..., None]
    return (keyposes + offset).astype(np.float32)
