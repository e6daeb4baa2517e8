"""Per-sequence reference scales s_2D and s_3D (Supp. S2.5.1; S4.1 step 7).

- s_2D: diagonal of the tight axis-aligned box over all annotated 2D joints (the visible
  keypose joints) and all stroke vertices of the storyboard, pixels.
- s_3D: mean bone length over the fixed subset ``skeleton.SCALE_BONES``, metres, averaged
  over humans and frames.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sketch2colab.datasets.skeleton import SCALE_BONES, bone_lengths


def s_2d(keyposes_2d: np.ndarray, visibility: np.ndarray, strokes: Sequence[np.ndarray]) -> float:
    """Diagonal of the tight box over annotated joints and stroke vertices, pixels.

    Args:
        keyposes_2d: (K, H, J, 2) pixels.
        visibility: (K, H, J) bool; only visible joints are annotated (all, if none is).
        strokes: stroke polylines, each (L_s, 2) pixels.
    """
    joints = keyposes_2d[visibility] if visibility.any() else keyposes_2d.reshape(-1, 2)
    points = np.concatenate([joints.reshape(-1, 2)] + [np.asarray(s).reshape(-1, 2) for s in strokes])
    if len(points) == 0:
        return 0.0
    coords = np.ascontiguousarray(points.T)          # (2, P): numpy reduces rows much faster
    return float(np.linalg.norm(coords.max(1) - coords.min(1)))


def s_3d(positions: np.ndarray) -> float:
    """Mean length of ``SCALE_BONES`` over (..., 22, 3) joint positions, metres."""
    return float(bone_lengths(np.asarray(positions, np.float64), SCALE_BONES).mean())
