"""The motion data model: :class:`MotionClip` and :class:`ObjectAsset`.

A clip holds H humans and O objects over N frames, in the world frame of DESIGN.md
(Y up, metres). It validates shapes, dtypes and finiteness when constructed, so every
stage downstream can trust what it is handed.

Fields and shapes:
    positions       (H, N, 22, 3) float32, joint positions, metres
    rotations_6d    (H, N, 22, 6) float32, **global** joint rotations, 6D convention of
                    :mod:`sketch2colab.datasets.rotations`
    object_poses    (O, N, 7) float32, translation (3) + unit quaternion (4, w first, w >= 0);
                    world-from-object: v_world = R(q) v_obj + t
    object_anchors  (O, N, K_o, 3) float32, anchors in world space (see ``anchors.py``)
    object_names    (O,) mesh references into the object table (``ObjectAsset.name``)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.skeleton import NUM_JOINTS

SPLITS: tuple[str, ...] = ("train", "val", "test")


def _check_array(name: str, value: np.ndarray, ndim: int, last: tuple[int, ...], where: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != ndim or tuple(arr.shape[ndim - len(last):]) != last:
        want = "(" + ", ".join(["*"] * (ndim - len(last)) + [str(d) for d in last]) + ")"
        raise InputFormatError(f"{where}: {name} must have shape {want}, got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise InputFormatError(f"{where}: {name} must be floating point, got {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise InputFormatError(f"{where}: {name} contains NaN or inf")
    return np.ascontiguousarray(arr, dtype=np.float32)


@dataclass(frozen=True)
class MotionClip:
    """A window of two-person (optionally with objects) motion. See the module docstring."""

    clip_id: str
    source_id: str
    positions: np.ndarray
    rotations_6d: np.ndarray
    fps: float
    object_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 7), np.float32))
    object_anchors: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0, 3), np.float32))
    object_names: tuple[str, ...] = ()
    split: str = "train"
    action: str = ""
    text: str = ""
    dataset: str = ""
    start_frame: int = 0

    def __post_init__(self) -> None:
        where = f"clip {self.clip_id!r}"
        pos = _check_array("positions", self.positions, 4, (NUM_JOINTS, 3), where)
        rot = _check_array("rotations_6d", self.rotations_6d, 4, (NUM_JOINTS, 6), where)
        if rot.shape[:2] != pos.shape[:2]:
            raise InputFormatError(
                f"{where}: rotations_6d has (H, N) = {rot.shape[:2]}, positions {pos.shape[:2]}")
        num_frames = pos.shape[1]
        if num_frames < 1:
            raise InputFormatError(f"{where}: a clip needs at least one frame")
        obj = np.asarray(self.object_poses)
        anchors = np.asarray(self.object_anchors)
        if obj.shape[0] == 0:
            obj = np.zeros((0, num_frames, 7), np.float32)
            anchors = np.zeros((0, num_frames, anchors.shape[2] if anchors.ndim == 4 else 0, 3),
                               np.float32)
        obj = _check_array("object_poses", obj, 3, (7,), where)
        anchors = _check_array("object_anchors", anchors, 4, (3,), where)
        if obj.shape[1] != num_frames or anchors.shape[:2] != obj.shape[:2]:
            raise InputFormatError(
                f"{where}: object frames/counts {obj.shape[:2]} / {anchors.shape[:2]} do not "
                f"match {num_frames} human frames")
        if len(self.object_names) != obj.shape[0]:
            raise InputFormatError(
                f"{where}: {obj.shape[0]} objects but {len(self.object_names)} object_names")
        if obj.shape[0] and not np.allclose(np.linalg.norm(obj[..., 3:], axis=-1), 1.0, atol=1e-3):
            raise InputFormatError(f"{where}: object quaternions must be unit length")
        if self.split not in SPLITS:
            raise InputFormatError(f"{where}: split must be one of {SPLITS}, got {self.split!r}")
        if not (self.fps > 0):
            raise InputFormatError(f"{where}: fps must be > 0, got {self.fps}")
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "rotations_6d", rot)
        object.__setattr__(self, "object_poses", obj)
        object.__setattr__(self, "object_anchors", anchors)
        object.__setattr__(self, "object_names", tuple(self.object_names))

    @property
    def num_humans(self) -> int:
        return self.positions.shape[0]

    @property
    def num_frames(self) -> int:
        return self.positions.shape[1]

    @property
    def num_objects(self) -> int:
        return self.object_poses.shape[0]

    def replace(self, **changes) -> "MotionClip":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def window(self, start: int, length: int, clip_id: str) -> "MotionClip":
        """Frames ``[start, start + length)`` as a new clip with id ``clip_id``."""
        sl = slice(start, start + length)
        return self.replace(
            clip_id=clip_id, positions=self.positions[:, sl], rotations_6d=self.rotations_6d[:, sl],
            object_poses=self.object_poses[:, sl], object_anchors=self.object_anchors[:, sl],
            start_frame=self.start_frame + start,
        )


@dataclass(frozen=True)
class ObjectAsset:
    """A rigid object's mesh in its canonical frame (metres) and its designated anchors.

    Attributes:
        name: the object's name as the dataset spells it, lower-cased (e.g. ``box021``).
        category: e.g. ``box``.
        vertices: (V, 3) float32.
        faces: (F, 3) int32.
        anchors: (K_o, 3) float32 anchors in the canonical frame (see ``anchors.py``).
        source_path: where the mesh was read from ("" for generated meshes).
    """

    name: str
    category: str
    vertices: np.ndarray
    faces: np.ndarray
    anchors: np.ndarray
    source_path: str = ""

    def __post_init__(self) -> None:
        where = f"object {self.name!r}"
        verts = _check_array("vertices", self.vertices, 2, (3,), where)
        faces = np.asarray(self.faces)
        if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
            raise InputFormatError(f"{where}: faces must be an integer (F, 3) array, got "
                                   f"{faces.dtype} {faces.shape}")
        if len(verts) == 0 or len(faces) == 0:
            raise InputFormatError(f"{where}: mesh is empty")
        if faces.min() < 0 or faces.max() >= len(verts):
            raise InputFormatError(f"{where}: face indices out of range [0, {len(verts)})")
        object.__setattr__(self, "vertices", verts)
        object.__setattr__(self, "faces", np.ascontiguousarray(faces, dtype=np.int32))
        object.__setattr__(self, "anchors", _check_array("anchors", self.anchors, 2, (3,), where))
