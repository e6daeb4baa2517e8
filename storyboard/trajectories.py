"""Clean 2D joint trajectories T_2D^(h,j) (Supp. S4.1 step 4).

Each trajectory joint's projected track is smoothed over the whole clip with scipy's
Savitzky–Golay filter (one batched call for every human and joint, so interval ends see no
filter edge effects), its active interval [n_beg, n_end] is where the joint actually moves
(the static head and tail of the track, by 2D arc length, are trimmed), and the polyline is
the smoothed track subsampled every ``stride`` frames over that interval (last frame kept).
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
        joints: joints whose trajectories are drawn (default: end-effectors + pelvis).
        stride: subsampling step, frames.
        savgol_window: Savitzky–Golay window, frames (odd; clipped to short clips).
        savgol_order: its polynomial order.
        trim_fraction: the active interval drops the first and last ``trim_fraction`` of the
            track's 2D arc length (where the joint barely moves).
        min_active_frames: the active interval is widened to at least this many frames.
    """

    joints: tuple[int, ...] = TRAJECTORY_JOINTS
    stride: int = 2
    savgol_window: int = 9
    savgol_order: int = 2
    trim_fraction: float = 0.02
    min_active_frames: int = 8

    def __post_init__(self) -> None:
        joints = tuple(int(j) for j in self.joints)
        if not joints or len(set(joints)) != len(joints) or not all(0 <= j < NUM_JOINTS for j in joints):
            raise ConfigError(f"trajectories.joints must be distinct joint indices in [0, "
                              f"{NUM_JOINTS}), got {self.joints!r}")
        object.__setattr__(self, "joints", joints)
        if not self.stride >= 1:
            raise ConfigError(f"trajectories.stride must be >= 1, got {self.stride}")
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
    """Savitzky–Golay smoothing along frames of (..., N, 2) tracks (window clipped to N)."""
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


def subsample_frames(interval: tuple[int, int], stride: int) -> np.ndarray:
    """Frames n_beg, n_beg + stride, … of an inclusive interval, n_end always included."""
    beg, end = int(interval[0]), int(interval[1])
    frames = np.arange(beg, end + 1, stride)
    return frames if frames[-1] == end else np.append(frames, end)
