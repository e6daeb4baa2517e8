"""Clean 2D joint trajectories T_2D^(h,j) and their 3D targets T_3D (Supp. S4.1 step 4).

"We connect projected joint locations over the clip with 2D polylines, subsampled and
smoothed". Here the 3D track of each trajectory joint is smoothed over the whole clip with
scipy's Savitzky–Golay filter (one batched call for every human and joint, so interval ends
see no filter edge effects) and projected; the active interval [n_beg, n_end] is where the
projected joint actually moves (the static head and tail of the track, by 2D arc length, are
trimmed); the polyline's vertices are placed along that interval by 2D arc length, at most
``spacing_fraction`` × canvas size apart and closer where the track bends (sharp corners get
a vertex of their own), so that no segment strays more than about ``chord_error_fraction`` ×
canvas size from the track (both ends kept), at fractional frames. Without that bound a 15 px chord cuts the bends of swinging
wrists and walking feet by several pixels and the ground truth lies off its own clean stroke
(E_tr^2D / E_tr^3D of the truth were 0.75–0.8 of a 1 cm-noisy copy's on CORE4D-format clips).

Both targets come from one smoothed 3D curve: ``points_3d`` is that curve at the vertices'
fractional frames (linear in time between frames) and the clean polyline is its projection,
so Π_cam(T_3D) = T_2D vertex by vertex. Resampling by arc length rather than every few frames
keeps slow joints from becoming knots of sub-pixel segments that jitter turns into scribbles.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import convolve1d
from scipy.signal import savgol_coeffs

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import NUM_JOINTS, TRAJECTORY_JOINTS


@dataclass(frozen=True)
class TrajectoryConfig:
    """Trajectory extraction parameters.

    Attributes:
        joints: joints whose trajectories are drawn, a subset of
            ``skeleton.TRAJECTORY_JOINTS`` (default: all of them).
        spacing_fraction: largest 2D arc length between polyline vertices, fraction of the
            canvas size (0.03 -> about 15 px on a 512 px canvas: several times the 1–3 px
            jitter, so a stroke wobbles instead of zig-zagging).
        chord_error_fraction: largest distance of the smoothed track from a polyline
            segment, fraction of the canvas size: where the track bends, vertices come closer
            than ``spacing_fraction`` (down to ``MIN_SPACING_RATIO`` of it) and sharp corners
            get a vertex (0.001 -> 0.5 px on 512 px, where 1 cm is about 1 px on CORE4D's
            far camera; 0 -> equal arc-length spacing), so the truth lies on its clean stroke
            (the energies' E_tr^2D / E_tr^3D compare every frame with it).
        savgol_window: Savitzky–Golay window, frames (odd; clipped to short clips). 5: a
            third of a second at CORE4D's 15 fps (9 flattened the arm swing, so the truth
            lay off its own clean stroke).
        savgol_order: its polynomial order.
        trim_fraction: the active interval drops the first and last ``trim_fraction`` of the
            track's 2D arc length (where the joint barely moves).
        min_active_frames: the active interval is widened to at least this many frames.
    """

    joints: tuple[int, ...] = TRAJECTORY_JOINTS
    spacing_fraction: float = 0.03
    chord_error_fraction: float = 0.001
    savgol_window: int = 5
    savgol_order: int = 2
    trim_fraction: float = 0.02
    min_active_frames: int = 8

    def __post_init__(self) -> None:
        joints = tuple(int(j) for j in self.joints)
        if not joints or len(set(joints)) != len(joints) or not set(joints) <= set(TRAJECTORY_JOINTS):
            raise ConfigError(f"trajectories.joints must be distinct joints of "
                              f"skeleton.TRAJECTORY_JOINTS {TRAJECTORY_JOINTS}, got {self.joints!r}")
        object.__setattr__(self, "joints", joints)
        if not 0.0 < self.spacing_fraction <= 0.5:
            raise ConfigError(f"trajectories.spacing_fraction must be in (0, 0.5], got "
                              f"{self.spacing_fraction}")
        if not 0.0 <= self.chord_error_fraction <= self.spacing_fraction:
            raise ConfigError(f"trajectories.chord_error_fraction must be in [0, spacing_fraction "
                              f"= {self.spacing_fraction}], got {self.chord_error_fraction}")
        if not (self.savgol_window % 2 == 1 and self.savgol_window > self.savgol_order >= 1):
            raise ConfigError(f"trajectories.savgol_window must be odd and > savgol_order >= 1, "
                              f"got window {self.savgol_window}, order {self.savgol_order}")
        if not 0.0 <= self.trim_fraction < 0.5:
            raise ConfigError(f"trajectories.trim_fraction must be in [0, 0.5), got {self.trim_fraction}")
        if not self.min_active_frames >= 2:
            raise ConfigError(f"trajectories.min_active_frames must be >= 2, got {self.min_active_frames}")


@functools.lru_cache(maxsize=64)
def _savgol_kernel(window: int, order: int, deriv: int, delta: float) -> np.ndarray:
    return savgol_coeffs(window, order, deriv=deriv, delta=delta)


def savgol_smooth(signal: np.ndarray, window: int, order: int, axis: int, deriv: int = 0,
                  delta: float = 1.0) -> np.ndarray:
    """scipy's Savitzky–Golay filter, ``savgol_filter(..., mode="nearest")``, with the kernel
    cached (computing it costs more than filtering a clip). The window is clipped to the
    signal's length (kept odd); with fewer samples than order + 2 the signal is returned as
    is (deriv = 0) or differentiated with ``np.gradient``.
    """
    length = signal.shape[axis]
    window = min(window, length if length % 2 else length - 1)
    if window <= order:
        return np.gradient(signal, delta, axis=axis) if deriv else np.array(signal, np.float64)
    kernel = _savgol_kernel(window, order, deriv, float(delta))
    return convolve1d(np.asarray(signal, np.float64), kernel, axis=axis, mode="nearest")


def smooth_tracks(tracks: np.ndarray, config: TrajectoryConfig) -> np.ndarray:
    """Savitzky–Golay smoothing along frames of (..., N, C) tracks (window clipped to N)."""
    return savgol_smooth(tracks, config.savgol_window, config.savgol_order, axis=-2)


def active_intervals(tracks: np.ndarray, config: TrajectoryConfig) -> np.ndarray:
    """[n_beg, n_end] (inclusive, 0-based) of each track where the joint moves.

    The interval spans the ``trim_fraction``..``1 - trim_fraction`` quantiles of the track's
    2D arc length, widened (centred, then shifted back onto the clip) to
    ``min_active_frames``; a track that never moves is active over the whole clip.

    Args:
        tracks: (T, N, 2) pixels.
        config: ``trim_fraction`` and ``min_active_frames``.

    Returns:
        (T, 2) int64.
    """
    num_frames = tracks.shape[1]
    diff = np.diff(tracks, axis=1)
    step = np.sqrt(np.einsum("tnc,tnc->tn", diff, diff))                    # (T, N - 1)
    arc = np.concatenate([np.zeros((len(tracks), 1)), np.cumsum(step, 1)], 1)  # (T, N)
    total = arc[:, -1:]
    beg = np.argmax(arc >= config.trim_fraction * total, axis=1)
    end = num_frames - 1 - np.argmax((arc <= (1.0 - config.trim_fraction) * total)[:, ::-1], axis=1)
    end = np.maximum(end, beg)
    short = np.maximum(min(config.min_active_frames, num_frames) - (end - beg + 1), 0)
    beg, end = beg - short // 2, end + (short - short // 2)                 # widen, centred
    shift = np.maximum(-beg, 0) - np.maximum(end - (num_frames - 1), 0)     # back on the clip
    beg, end = beg + shift, end + shift
    return np.stack([beg, end], 1).astype(np.int64)


MIN_SPACING_RATIO = 0.15  # shortest chord limit, fraction of the spacing: 2.3 px, no knots


def local_spacings(tracks: np.ndarray, spacing: float, chord_error: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The longest chord allowed along each step of each track, and the corners that need a
    vertex of their own.

    The track is linear between frames and turns by θ at each frame. A chord of length c
    centred on one such corner passes (c/2) tan(θ/2) from it, so c = 2 ε / tan(θ/2) keeps it
    within ``chord_error`` ε; where many short steps bend like an arc of curvature κ = θ /
    (mean length of the two steps), the sagitta κ c²/8 gives c = sqrt(8 ε / κ). A step takes
    the smaller limit of its two end frames, between ``MIN_SPACING_RATIO`` × ``spacing`` and
    ``spacing`` (a frame that does not move or does not turn sets no limit). A corner whose
    limit would be shorter than that and whose two steps are each at least half of it long
    is too sharp to cut: it gets a vertex (a *knot*) and sets no limit itself.

    Args:
        tracks: (T, N, 2) pixels.
        spacing: the largest chord, pixels.
        chord_error: ε, pixels (0: ``spacing`` everywhere, no knots).

    Returns:
        limits (T, N − 1) pixels and knots (T, N) bool (never the first or last frame).
    """
    diff = tracks[:, 1:] - tracks[:, :-1]                                        # (T, N − 1, 2)
    step = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)                         # (T, N − 1)
    limit = np.full(step.shape, float(spacing))
    knots = np.zeros(tracks.shape[:2], bool)
    if chord_error <= 0.0 or tracks.shape[1] < 3:
        return limit, knots
    shortest = MIN_SPACING_RATIO * spacing
    cross = diff[:, :-1, 0] * diff[:, 1:, 1] - diff[:, :-1, 1] * diff[:, 1:, 0]
    dot = (diff[:, :-1] * diff[:, 1:]).sum(-1)
    turn = np.abs(np.arctan2(cross, dot))                                        # (T, N − 2)
    bends = turn > 1e-9
    safe = np.where(bends, turn, 1.0)
    corner = np.where(bends, 2.0 * chord_error / np.tan(np.minimum(safe, 3.0) / 2.0), np.inf)
    knots[:, 1:-1] = (corner < shortest) & (np.minimum(step[:, :-1], step[:, 1:]) >= shortest / 2)
    arc = np.sqrt(8.0 * chord_error * 0.5 * (step[:, :-1] + step[:, 1:]) / safe)
    at_frame = np.where(bends, np.minimum(np.where(knots[:, 1:-1], np.inf, corner), arc), np.inf)
    at_frame = np.minimum(at_frame, spacing)                                     # (T, N − 2)
    limit[:, 1:] = np.minimum(limit[:, 1:], at_frame)
    limit[:, :-1] = np.minimum(limit[:, :-1], at_frame)
    return np.maximum(limit, shortest), knots


def _equal_pieces(arc: np.ndarray, intervals: np.ndarray, spacing: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Frames cutting each row's ``arc`` (T, N) over its interval into ceil(L / spacing) equal
    pieces (at least one); both ends kept. Returns frames (L,) and counts (T,) >= 2."""
    num, num_frames = arc.shape
    rows = np.arange(num)
    beg, end = np.asarray(intervals, np.int64).T
    base, total = arc[rows, beg], arc[rows, end] - arc[rows, beg]
    pieces = np.maximum(1, np.ceil(total / spacing - 1e-9)).astype(np.int64)     # (T,)
    counts = pieces + 1
    first = np.cumsum(counts) - counts
    owner = np.repeat(rows, counts)                                              # (L,)
    target = base[owner] + (total / pieces)[owner] * (np.arange(counts.sum()) - first[owner])
    # Invert each row's arc length (linear between frames) with one np.interp: row t's arc is
    # shifted by t · (longest arc + 1), so the keys increase from row to row. A zero-length
    # step repeats a key; no target falls strictly inside one.
    shift = (arc[:, -1].max(initial=0.0) + 1.0) * rows
    frames = np.interp(target + shift[owner], (arc + shift[:, None]).ravel(),
                       np.tile(np.arange(num_frames, dtype=np.float64), num))
    frames[first], frames[first + counts - 1] = beg, end
    return frames, counts


def arc_length_frames(tracks: np.ndarray, intervals: np.ndarray, spacing: float,
                      chord_error: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Fractional frames of vertices spaced by 2D arc length along each track.

    With ``chord_error`` 0, track t's arc length L_t over its interval (the track linear
    between frames) is cut into ceil(L_t / spacing) equal pieces (at least one); the vertices
    are the pieces' ends, so a track's first vertex is at n_beg and its last at n_end.
    Otherwise (:func:`local_spacings`) the interval is first split at its knots (sharp
    corners, each a vertex) and the arc length is measured in units of the local chord limit,
    so vertices come closer where the track bends and no chord strays more than about
    ``chord_error`` from it. Batched over tracks.

    Args:
        tracks: (T, N, 2) pixels.
        intervals: (T, 2) inclusive (n_beg, n_end).
        spacing: the largest arc length between vertices, pixels.
        chord_error: the largest distance of the track from a chord, pixels (0: no limit).

    Returns:
        frames (L,) float64, increasing within each track, and counts (T,) int64 (>= 2) of
        each track's vertices, which come in track order.
    """
    num, num_frames = tracks.shape[:2]
    intervals = np.asarray(intervals, np.int64)
    diff = tracks[:, 1:] - tracks[:, :-1]
    step = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)                         # (T, N − 1)
    limit, knots = local_spacings(tracks, spacing, chord_error)
    arc = np.zeros((num, num_frames))                                            # (T, N)
    np.cumsum(step * (spacing / limit), axis=1, out=arc[:, 1:])  # in units of spacing / limit
    frame = np.arange(num_frames)
    knots &= (frame > intervals[:, :1]) & (frame < intervals[:, 1:])
    track, at = np.nonzero(knots)                                                # sorted by track
    # pieces between consecutive cuts [n_beg, knots..., n_end] of each track, in track order
    cuts_track = np.concatenate([np.arange(num), track, np.arange(num)])
    cuts = np.concatenate([intervals[:, 0], at, intervals[:, 1]])
    order = np.lexsort((cuts, cuts_track))
    cuts_track, cuts = cuts_track[order], cuts[order]
    piece = cuts_track[1:] == cuts_track[:-1]                                    # (C − 1,)
    owner = cuts_track[:-1][piece]
    frames, counts = _equal_pieces(arc[owner], np.stack([cuts[:-1][piece], cuts[1:][piece]], 1),
                                   spacing)
    first = np.cumsum(counts) - counts
    later = np.r_[False, owner[1:] == owner[:-1]]  # a piece after a knot repeats its vertex
    keep = np.ones(len(frames), bool)
    keep[first[later]] = False
    vertex_owner = np.repeat(owner, counts)[keep]
    return frames[keep], np.bincount(vertex_owner, minlength=num).astype(np.int64)


def sample_tracks(tracks: np.ndarray, owner: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Tracks (T, N, C) at fractional ``frames`` (L,) of tracks ``owner`` (L,), linear
    between frames -> (L, C)."""
    last = tracks.shape[1] - 1
    low = np.minimum(np.maximum(np.floor(frames).astype(np.int64), 0), last)
    high = np.minimum(low + 1, last)
    t = (frames - low)[:, None]
    return tracks[owner, low] * (1.0 - t) + tracks[owner, high] * t
