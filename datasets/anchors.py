"""Object anchors (Supp. S1): K_o designated points per object, derived from its mesh.

The rule (deterministic, documented once here):

1. The 8 corners of the mesh's minimum-volume oriented bounding box (trimesh's
   ``oriented_bounds``), in the canonical frame, sorted lexicographically by (x, y, z).
2. Two handle candidates: the points of the mesh surface closest to the centres of the two
   OBB faces perpendicular to the box's longest axis — where two people carrying the object
   together grip it — ordered by their coordinate along that axis, the axis' sign chosen so its
   largest canonical-frame component is positive (negative end first).

So K_o = 10 for every object. Anchors move rigidly with the object's pose.
"""

from __future__ import annotations

import numpy as np
import trimesh

from sketch2colab.datasets.rotations import Q2R, R2Q

NUM_ANCHORS = 10


def mesh_anchors(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Canonical-frame anchors of a mesh, (NUM_ANCHORS, 3) float32, by the module's rule."""
    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces),
                           process=False)
    to_origin, extents = trimesh.bounds.oriented_bounds(mesh)
    from_origin = np.linalg.inv(to_origin)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners_box = signs * (np.asarray(extents) / 2.0)  # (8, 3) in the box frame
    corners = corners_box @ from_origin[:3, :3].T + from_origin[:3, 3]
    corners = corners[np.lexsort(np.round(corners, 6).T[::-1])]
    axis = int(np.argmax(extents))
    face_centres_box = np.zeros((2, 3))
    face_centres_box[:, axis] = [-extents[axis] / 2.0, extents[axis] / 2.0]
    face_centres = face_centres_box @ from_origin[:3, :3].T + from_origin[:3, 3]
    handles, _, _ = trimesh.proximity.closest_point(mesh, face_centres)
    direction = from_origin[:3, axis]
    direction = direction * np.sign(direction[np.argmax(np.abs(direction))])  # sign-canonical
    handles = handles[np.argsort(handles @ direction)]
    return np.concatenate([corners, handles], axis=0).astype(np.float32)


def matrix_to_pose7(transforms: np.ndarray) -> np.ndarray:
    """World-from-object 4x4 transforms (..., 4, 4) -> poses (..., 7) = t (3) + q (4, w first)."""
    transforms = np.asarray(transforms, np.float64)
    return np.concatenate([transforms[..., :3, 3], R2Q(transforms[..., :3, :3])], axis=-1)


def transform_points(poses: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply world-from-object poses to canonical-frame points.

    Args:
        poses: (O, N, 7) translation + quaternion.
        points: (O, K, 3) canonical-frame points per object.

    Returns:
        (O, N, K, 3) world-space points: v_world = R(q) v + t.
    """
    poses = np.asarray(poses, np.float64)
    rot = Q2R(poses[..., 3:])  # (O, N, 3, 3)
    pts = np.asarray(points, np.float64)
    world = np.einsum("onij,okj->onki", rot, pts) + poses[:, :, None, :3]
    return world.astype(np.float32)
