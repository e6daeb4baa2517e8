"""Per-sequence reference scales s_2D and s_3D (Supp. S2.5.1; S4.1 step 7).

- s_2D: diagonal of the tight axis-aligned box over all annotated 2D joints (the visible
  keypose joints) and all stroke vertices of the storyboard, pixels, at least
  :data:`MIN_S_2D`. This is the one implementation: the storyboard stores the value and the
  guidance energies read it from there.
- s_3D: mean bone length over the fixed subset ``skeleton.SCALE_BONES``, metres, averaged
  over humans and frames (``models.energies.scale_3d`` is its batched torch form).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from sketch2colab.datasets.skeleton import SCALE_BONES, bone_lengths

# Smallest s_2D (pixels), ours: a storyboard with no annotated point, or whose points span
# less than a pixel, gets 1 px, so every normalised 2D distance stays finite.
MIN_S_2D = 1.0


def s_2d(keyposes_2d: np.ndarray, visibility: np.ndarray, strokes: Sequence[np.ndarray]) -> float:
    """Diagonal of the tight box over annotated joints and stroke vertices, pixels.

    Only visible joints are annotated: an invisible joint (off the canvas, behind the camera,
    or not drawn in a hand-drawn frame, where it is stored as (0, 0)) never widens the box.

    Args:
        keyposes_2d: (K, H, J, 2) pixels.
        visibility: (K, H, J) bool.
        strokes: stroke polylines, each (L_s, 2) pixels.

    Returns:
        the diagonal, at least :data:`MIN_S_2D`.
    """
    joints = np.asarray(keyposes_2d)[np.asarray(visibility, bool)].reshape(-1, 2)
    points = np.concatenate([joints] + [np.asarray(s).reshape(-1, 2) for s in strokes])
    if len(points) == 0:
        return MIN_S_2D
    coords = np.ascontiguousarray(points.T)          # (2, P): numpy reduces rows much faster
    return max(float(np.linalg.norm(coords.max(1) - coords.min(1))), MIN_S_2D)


def s_3d(positions: np.ndarray) -> float:
    """Mean length of ``SCALE_BONES`` over (..., 22, 3) joint positions, metres."""
    return float(bone_lengths(np.asarray(positions, np.float64), SCALE_BONES).mean())
