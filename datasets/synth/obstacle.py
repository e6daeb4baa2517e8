"""The scene's object as an obstacle for the generator's body (``body.py``, step 2).

A stooping person reaching for an object must not put the chest or head inside it. The body
asks :meth:`Obstacle.clearance`: the signed distance of world points from the object's surface
(positive outside) at given frames, exact (``trimesh.proximity.signed_distance``) within
``RANGE`` of the object's bounding box and the (smaller, still larger than any clearance asked
for) distance to the box beyond it, so the exact query runs only for the few points near it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from sketch2colab.datasets.motion import ObjectAsset

RANGE = 0.25  # m around the bounding box where distances are exact


@dataclass(frozen=True)
class Obstacle:
    """An object mesh (object frame) and its world-from-object transforms (N, 4, 4)."""

    mesh: trimesh.Trimesh
    transforms: np.ndarray

    @classmethod
    def from_asset(cls, asset: ObjectAsset, transforms: np.ndarray) -> "Obstacle":
        return cls(trimesh.Trimesh(asset.vertices, asset.faces, process=False), np.asarray(transforms))

    def clearance(self, points: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Signed distance (m; + outside, - inside) of world ``points`` (..., 3) from the surface at
        ``frames`` (..., integer, broadcastable to ``points.shape[:-1]``): exact within ``RANGE`` of
        the bounding box, the distance to the box beyond it."""
        frames = np.broadcast_to(frames, points.shape[:-1])
        tf = self.transforms[frames]                                    # (..., 4, 4)
        local = np.einsum("...ji,...j->...i", tf[..., :3, :3], points - tf[..., :3, 3])  # Rᵀ (p − t)
        lo, hi = self.mesh.bounds
        outside = np.maximum(np.maximum(lo - local, local - hi), 0.0)
        gap = np.linalg.norm(outside, axis=-1)
        near = gap < RANGE
        if near.any():
            gap[near] = -trimesh.proximity.signed_distance(self.mesh, local[near])  # trimesh: + inside
        return gap
