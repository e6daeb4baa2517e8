"""How much a storyboard reads like an animator's: per-storyboard measurements (issue 13).

Pure functions of a stored :class:`~.types.Storyboard` (and, for the event measures, the
events of its motion clip), so any folder — synthesized, hand-drawn, or written by an older
version — can be measured the same way. ``benchmarks/storyboard_quality.py`` aggregates them
over whole folders and prints them against the goals.

- keyframe coverage: :func:`keyframe_free_runs`, :func:`covered`;
- strokes: :func:`stroke_sources` (which clean vertex each drawn vertex was drawn from: stored
  since format 2.0, estimated by :func:`stroke_vertex_map` for older folders),
  :func:`stroke_offsets`, :func:`arrow_placement`;
- keyposes and framing: :func:`dislocation_fractions`, ``perturb.figure_heights``;
- targets: :func:`projection_mismatch` (Π_cam(T_3D) against T_2D, pixels).
"""

from __future__ import annotations

import numpy as np

from sketch2colab.storyboard.types import Camera, Trajectory


def keyframe_free_runs(frames: np.ndarray, num_frames: int) -> np.ndarray:
    """Lengths of the runs of frames without a keyframe: before the first, between each two,
    after the last, (K + 1,) int64 (a run of 0 where keyframes are adjacent).

    Example: frames [10, 50] of N = 120 -> [10, 39, 69].
    """
    bounds = np.concatenate([[-1], np.sort(np.asarray(frames, np.int64)), [num_frames]])
    return np.diff(bounds) - 1


def covered(event_frames: np.ndarray, keyframe_frames: np.ndarray, tolerance: int = 2) -> np.ndarray:
    """(E,) bool: a keyframe lies within ``tolerance`` frames of each event frame."""
    events = np.asarray(event_frames, np.int64)[:, None]
    keys = np.asarray(keyframe_frames, np.int64)[None]
    if keys.size == 0:
        return np.zeros(len(events), bool)
    return (np.abs(events - keys) <= tolerance).any(1)


def stroke_vertex_map(stroke: np.ndarray, clean: np.ndarray, sigma: float = 3.0,
                      skip_cost: float = 2.2) -> np.ndarray:
    """The clean vertex each stroke vertex was drawn from, (L_s,) int64 strictly increasing.

    A stroke is a run of a clean polyline's vertices, each displaced a little, with a few
    dropped by thinning; the shards do not store which. This is the most likely alignment
    under that model (dynamic programming over stroke vertices): a displacement d costs
    |d|² / (2 sigma²) (Gaussian, sigma pixels) and each clean vertex skipped inside the
    stroke ``skip_cost`` (−log of the odds of thinning, log(0.9 / 0.1) ≈ 2.2 by default).

    Args:
        stroke: (L_s, 2) drawn vertices; clean: (L, 2) clean polyline, L >= L_s.
        sigma: displacement scale, pixels; skip_cost: cost of one skipped clean vertex.
    """
    cost = ((stroke[:, None] - clean[None]) ** 2).sum(-1) / (2.0 * sigma ** 2)   # (L_s, L)
    ramp = skip_cost * np.arange(clean.shape[0])
    total = np.empty_like(cost)
    total[0] = cost[0]
    for i in range(1, len(stroke)):
        # min over j' < j of total[i-1, j'] + skip_cost (j - j' - 1)
        best = np.minimum.accumulate(total[i - 1] - ramp)
        total[i] = cost[i] + np.concatenate([[np.inf], best[:-1]]) + ramp - skip_cost
    index = np.empty(len(stroke), np.int64)
    index[-1] = int(np.argmin(total[-1]))
    for i in range(len(stroke) - 1, 0, -1):
        j = index[i]
        index[i - 1] = int(np.argmin(total[i - 1, :j] - ramp[:j]))
    return index


def _local_spacing(clean: np.ndarray) -> np.ndarray:
    """(L,) mean length of the clean segments meeting at each vertex."""
    step = np.linalg.norm(np.diff(clean, axis=0), axis=-1)
    if len(step) == 0:
        return np.zeros(len(clean))
    padded = np.concatenate([[np.nan], step, [np.nan]])
    return np.nanmean(np.stack([padded[:-1], padded[1:]]), axis=0)


def stroke_sources(traj: Trajectory) -> list[np.ndarray]:
    """Per stroke, the clean vertex each stroke vertex was drawn from: the stored
    ``stroke_sources``, or (older folders) :func:`stroke_vertex_map`'s estimate."""
    if len(traj.stroke_sources) == len(traj.strokes):
        return [np.asarray(s, np.int64) for s in traj.stroke_sources]
    clean = np.asarray(traj.clean, np.float64)
    return [stroke_vertex_map(np.asarray(s, np.float64), clean) for s in traj.strokes]


def stroke_offsets(traj: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Each drawn vertex's displacement from its clean vertex and that vertex's local clean
    segment spacing, both (P_t,) pixels, over all strokes of ``traj``."""
    clean = np.asarray(traj.clean, np.float64)
    spacing = _local_spacing(clean)
    moved, local = [], []
    for stroke, index in zip(traj.strokes, stroke_sources(traj)):
        stroke = np.asarray(stroke, np.float64)
        moved.append(np.linalg.norm(stroke - clean[index], axis=-1))
        local.append(spacing[index])
    if not moved:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(moved), np.concatenate(local)


def _distance_to_polyline(point: np.ndarray, line: np.ndarray) -> tuple[float, float]:
    """(distance, position along ``line`` in vertex units) of the closest point of a polyline."""
    if len(line) == 1:
        return float(np.linalg.norm(point - line[0])), 0.0
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((point - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    dist = np.linalg.norm(a + ab * t[:, None] - point, axis=-1)
    seg = int(np.argmin(dist))
    return float(dist[seg]), seg + float(t[seg])


def arrow_placement(traj: Trajectory, tolerance: float = 0.5) -> tuple[bool, bool] | None:
    """Where the arrow of ``traj`` sits: (on a drawn stroke, over a break), or None when the
    trajectory has no arrow (tail = head) or no stroke.

    "On a drawn stroke": tail and head both within ``tolerance`` px of one stroke. "Over a
    break": not on a drawn stroke, and the clean-polyline position closest to the tail lies
    more than half a vertex outside the clean vertices every stroke was drawn from (in a gap
    the hand left).
    """
    arrow = np.asarray(traj.arrow, np.float64)
    if not traj.strokes or np.linalg.norm(arrow[1] - arrow[0]) < 1e-6:
        return None
    clean = np.asarray(traj.clean, np.float64)
    on = any(max(_distance_to_polyline(arrow[0], np.asarray(s, np.float64))[0],
                 _distance_to_polyline(arrow[1], np.asarray(s, np.float64))[0]) <= tolerance
             for s in traj.strokes)
    _, position = _distance_to_polyline(arrow[0], clean)
    spans = [index[[0, -1]] for index in stroke_sources(traj)]
    inside = any(lo - 0.5 <= position <= hi + 0.5 for lo, hi in spans)
    return on, not on and not inside


def dislocation_fractions(drawn: np.ndarray, clean: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """(K, H) largest joint dislocation of each figure as a fraction of its height.

    Joints are moved uniformly within a disc, so over 22 joints the largest displacement
    estimates the disc's radius (it reaches 90% of it with probability 1 − 0.81^22 ≈ 0.99).

    Args:
        drawn, clean: (K, H, J, 2) keyposes, pixels; heights: (K, H) figure heights, pixels.
    """
    moved = np.linalg.norm(np.asarray(drawn, np.float64) - clean, axis=-1).max(-1)
    return moved / np.maximum(heights, 1e-9)


def projection_mismatch(traj: Trajectory, camera: Camera) -> np.ndarray:
    """(L,) pixels between Π_cam(points_3d) and the clean polyline, vertex by vertex."""
    return np.linalg.norm(camera.project(traj.points_3d) - np.asarray(traj.clean, np.float64), axis=-1)
