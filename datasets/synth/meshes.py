"""Object meshes for the generator and the grip points hands are placed on.

Every mesh is built with ``trimesh.creation`` in a canonical frame (metres) whose long axis is
+X, up is +Y, centred on its bounding box, so the handle anchors of
:func:`sketch2colab.datasets.anchors.mesh_anchors` (the surface points at the two ends of the
longest axis) lie at mid-height on the two end faces — where people grip it.

Categories (CORE4D names): ``box`` (a crate), ``chair`` (a bench: seat slab, two end slab
legs and a low back), ``barrel`` (a cylinder lying on its side).

Grip points (canonical frame) for a person standing at end ``e`` (0: anchor 8, 1: anchor 9)
and facing the object: ``G(e, s) = handle_e + PALM_OFFSET * o_e + s * g * left_e`` with
``o_e`` the outward long-axis direction at that end, ``left_e`` the person's left
(``up x -o_e``), ``s`` = +1 for the left wrist, -1 for the right wrist, 0 for a one-handed
grip, and ``g`` a half-spacing fitted to the end face.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from sketch2colab.datasets.anchors import mesh_anchors
from sketch2colab.datasets.motion import ObjectAsset

CATEGORIES: tuple[str, ...] = ("box", "chair", "barrel")
PALM_OFFSET = 0.04  # m, wrist distance outside the gripped face
_UP = np.array([0.0, 1.0, 0.0])


def _box_mesh(rng: np.random.Generator) -> trimesh.Trimesh:
    extents = (rng.uniform(0.55, 0.85), rng.uniform(0.40, 0.52), rng.uniform(0.32, 0.45))
    return trimesh.creation.box(extents=extents)


def _chair_mesh(rng: np.random.Generator) -> trimesh.Trimesh:
    length, depth = rng.uniform(0.9, 1.2), rng.uniform(0.35, 0.45)
    seat_h, slab = rng.uniform(0.40, 0.48), 0.04
    seat = trimesh.creation.box(extents=(length, slab, depth))
    seat.apply_translation((0.0, seat_h - slab / 2, 0.0))
    legs = []
    for side in (-1.0, 1.0):
        leg = trimesh.creation.box(extents=(slab, seat_h - slab, depth))
        leg.apply_translation((side * (length - slab) / 2, (seat_h - slab) / 2, 0.0))
        legs.append(leg)
    back = trimesh.creation.box(extents=(length, 0.25, slab))
    back.apply_translation((0.0, seat_h + 0.125, -(depth - slab) / 2))
    mesh = trimesh.util.concatenate([seat, *legs, back])
    return mesh


def _barrel_mesh(rng: np.random.Generator) -> trimesh.Trimesh:
    radius, length = rng.uniform(0.20, 0.26), rng.uniform(0.65, 0.90)
    mesh = trimesh.creation.cylinder(radius=radius, height=length, sections=24)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0.0, 1.0, 0.0)))
    return mesh


_BUILDERS = {"box": _box_mesh, "chair": _chair_mesh, "barrel": _barrel_mesh}


def make_object(category: str, name: str, rng: np.random.Generator) -> ObjectAsset:
    """A randomised mesh of ``category``, centred on its bounding box, as an ObjectAsset.

    Args:
        category: one of :data:`CATEGORIES`.
        name: the lower-case object name (e.g. ``box021``).
        rng: source of the size parameters.

    Returns:
        The asset with anchors from :func:`mesh_anchors`; vertices in metres.
    """
    mesh = _BUILDERS[category](rng)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    vertices = np.round(mesh.vertices, 6)
    return ObjectAsset(name=name, category=category, vertices=vertices, faces=mesh.faces,
                       anchors=mesh_anchors(vertices, mesh.faces))


def obj_bytes(asset: ObjectAsset) -> bytes:
    """The asset's mesh as Wavefront OBJ text (vertices and faces only), deterministic."""
    mesh = trimesh.Trimesh(asset.vertices.astype(np.float64), asset.faces, process=False)
    text = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_color=False,
                                           include_texture=False, digits=6, header=None)
    return text.encode()


@dataclass(frozen=True)
class GripFrame:
    """Where a person stands to grip one end of an object, in the object's canonical frame.

    Attributes:
        wrists: (3, 3) wrist targets for s = +1 (left), -1 (right), 0 (one-handed), metres.
        outward: (3,) horizontal unit vector pointing away from the object at this end.
    """

    wrists: np.ndarray
    outward: np.ndarray

    def stand_pose(self, distance: float) -> np.ndarray:
        """Planar pose ``[x, z, yaw]`` (object frame) of a person ``distance`` m out, facing in."""
        handle_xz = self.wrists[2, [0, 2]]
        pos = handle_xz + distance * self.outward[[0, 2]]
        forward = -self.outward
        return np.array([pos[0], pos[1], np.arctan2(forward[0], forward[2])])


def grip_frames(asset: ObjectAsset) -> tuple[GripFrame, GripFrame]:
    """The two end grips of an object (module docstring rule), ends 0 and 1."""
    verts = asset.vertices.astype(np.float64)
    handles = asset.anchors[8:10].astype(np.float64)  # (2, 3)
    axis = handles[1] - handles[0]
    axis[1] = 0.0
    axis /= np.linalg.norm(axis)
    frames = []
    for end, sign in ((0, -1.0), (1, 1.0)):
        outward = sign * axis
        left = np.cross(_UP, -outward)
        width = np.ptp(verts @ left)
        spacing = float(np.clip(0.3 * width, 0.06, 0.14))
        base = handles[end] + PALM_OFFSET * outward
        wrists = np.stack([base + spacing * left, base - spacing * left, base])
        frames.append(GripFrame(wrists=wrists, outward=outward))
    return frames[0], frames[1]


def push_frames(asset: ObjectAsset) -> tuple[GripFrame, ...]:
    """Where hands push or pull on the four upright faces: ends 0, 1 (as :func:`grip_frames`)
    then sides 2, 3 (the other horizontal axis, one way then the other).

    Each wrist sits ``PALM_OFFSET`` outside the surface point nearest to a probe out along the
    face's outward direction at 80 % of the object's half-height above its centre, the two
    hands' probes ``0.3 x`` the face's width to either side of the middle (clipped to 6-25 cm).
    """
    verts = asset.vertices.astype(np.float64)
    mesh = trimesh.Trimesh(verts, asset.faces, process=False)
    axis = -grip_frames(asset)[0].outward
    other = np.cross(_UP, axis)
    height = 0.8 * verts[:, 1].max()
    frames = []
    for outward in (-axis, axis, -other, other):
        reach = float((verts @ outward).max())
        left = np.cross(_UP, -outward)
        spacing = float(np.clip(0.3 * np.ptp(verts @ left), 0.06, 0.25))
        probes = np.stack([(reach + 0.3) * outward + height * _UP + k * spacing * left
                           for k in (1.0, -1.0, 0.0)])
        surface = trimesh.proximity.closest_point(mesh, probes)[0]
        frames.append(GripFrame(wrists=surface + PALM_OFFSET * outward, outward=outward))
    return tuple(frames)


def floor_height(asset: ObjectAsset) -> float:
    """Translation y that puts the upright object's lowest vertex on the floor (y = 0)."""
    return float(-asset.vertices[:, 1].min())
