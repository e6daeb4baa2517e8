"""The object table of a motion shard folder, ``meta/objects.parquet``: one row per object.

Each row holds, in the object's canonical frame (metres):

- the full mesh (vertices, faces) and its anchors (``anchors.py``);
- a decimated mesh (quadric edge-collapse decimation by ``fast-simplification`` through
  trimesh's ``simplify_quadric_decimation``) of at most ``max_faces`` faces, for cheap
  surface sampling; meshes already that small are stored unchanged;
- a signed-distance grid for penetration energies (Supp. S2.5, "Penetration").

SDF grid convention (matches ``models/energies/sdf.py``'s ``SDFGrid``, which samples it):

    sdf[iz, iy, ix] = D(origin + voxel_size * (ix, iy, iz))    shape (R, R, R), float32, m

i.e. axis 0 = z, 1 = y, 2 = x — the (D, H, W) order ``torch.nn.functional.grid_sample``
expects for (x, y, z) sample coordinates, so ``sdf[None, None]`` is ready for it with
``align_corners=True`` and normalised coordinates ``2 * (p - origin) / (voxel_size * (R - 1))
- 1``. The grid is a cube with isotropic ``voxel_size`` (a scalar): centred on the mesh's
axis-aligned bounding box, side = its largest extent + 2 * ``padding``, with the first and
last samples on the cube's faces, so ``voxel_size = side / (R - 1)``. D is **negative
inside** the mesh and positive outside (trimesh's ``signed_distance`` has the opposite sign;
it is negated here). The grid is computed from the decimated mesh (its cost grows with the
face count; at the default 2000 faces the geometric error is far below a voxel).
Inside/outside uses trimesh's ray tests, so meshes should be watertight for a reliable sign.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import trimesh

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.shard_folder import (atomic_write_table, column_arrays, read_parquet,
                                                tensor_column, tensor_field)

DEFAULT_SDF_RESOLUTION = 32
DEFAULT_SDF_PADDING = 0.05
DEFAULT_MAX_FACES = 2000

OBJECT_SCHEMA = pa.schema(
    [
        pa.field("name", pa.string(), nullable=False, metadata={"doc": "lower-case mesh name"}),
        pa.field("category", pa.string(), nullable=False),
        pa.field("source_path", pa.string(), nullable=False),
        pa.field("num_vertices", pa.int32(), nullable=False),
        pa.field("num_faces", pa.int32(), nullable=False),
        pa.field("num_anchors", pa.int32(), nullable=False),
        pa.field("num_decimated_vertices", pa.int32(), nullable=False),
        pa.field("num_decimated_faces", pa.int32(), nullable=False),
        pa.field("sdf_resolution", pa.int32(), nullable=False, metadata={"doc": "R"}),
        tensor_field("vertices", "(num_vertices, 3)", unit="m", frame="object canonical"),
        tensor_field("faces", "(num_faces, 3)", doc="vertex indices", dtype=pa.int32()),
        tensor_field("anchors", "(num_anchors, 3)", unit="m", frame="object canonical",
                     doc="datasets/anchors.py rule"),
        tensor_field("decimated_vertices", "(num_decimated_vertices, 3)", unit="m",
                     frame="object canonical"),
        tensor_field("decimated_faces", "(num_decimated_faces, 3)", dtype=pa.int32()),
        tensor_field("sdf", "(sdf_resolution, sdf_resolution, sdf_resolution)", unit="m",
                     frame="object canonical", doc="axes (z, y, x), negative inside; "
                     "see datasets/object_table.py"),
        tensor_field("sdf_origin", "(3,)", unit="m", frame="object canonical",
                     doc="position (x, y, z) of sdf[0, 0, 0]"),
        pa.field("sdf_voxel_size", pa.float32(), nullable=False,
                 metadata={"unit": "m", "doc": "isotropic sample spacing"}),
    ],
    metadata={"table": "objects"},
)


@dataclass(frozen=True)
class ObjectRecord:
    """One object of the table: its asset, decimated mesh and SDF grid (module docstring)."""

    asset: ObjectAsset
    decimated_vertices: np.ndarray   # (V', 3) float32
    decimated_faces: np.ndarray      # (F', 3) int32
    sdf: np.ndarray                  # (R, R, R) float32, axes (z, y, x), negative inside
    sdf_origin: np.ndarray           # (3,) float32, (x, y, z) of sdf[0, 0, 0]
    sdf_voxel_size: float            # metres

    def sdf_points(self) -> np.ndarray:
        """The grid's sample positions, (R, R, R, 3) float32, matching ``sdf``."""
        return sdf_sample_points(self.sdf_origin, self.sdf_voxel_size, self.sdf.shape[0])


def sdf_sample_points(origin: np.ndarray, voxel_size: float, resolution: int) -> np.ndarray:
    """Sample positions, (R, R, R, 3) float32 (x, y, z): ``[iz, iy, ix] -> origin +
    voxel_size * (ix, iy, iz)``."""
    steps = voxel_size * np.arange(resolution)
    z, y, x = np.meshgrid(steps, steps, steps, indexing="ij")
    return (np.stack([x, y, z], axis=-1) + np.asarray(origin)).astype(np.float32)


def decimate_mesh(vertices: np.ndarray, faces: np.ndarray,
                  max_faces: int = DEFAULT_MAX_FACES) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to at most ``max_faces`` faces; small meshes are returned as is."""
    if len(faces) <= max_faces:
        return np.asarray(vertices, np.float32), np.asarray(faces, np.int32)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    small = mesh.simplify_quadric_decimation(face_count=max_faces)
    return np.asarray(small.vertices, np.float32), np.asarray(small.faces, np.int32)


def mesh_sdf_grid(vertices: np.ndarray, faces: np.ndarray,
                  resolution: int = DEFAULT_SDF_RESOLUTION,
                  padding: float = DEFAULT_SDF_PADDING) -> tuple[np.ndarray, np.ndarray, float]:
    """A mesh's signed-distance grid by the module's convention.

    Returns:
        (sdf (R, R, R) float32 axes (z, y, x), negative inside; origin (3,) float32;
        voxel_size in metres).
    """
    if resolution < 2:
        raise InputFormatError(f"sdf resolution must be >= 2, got {resolution}")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    lo, hi = mesh.bounds
    side = float((hi - lo).max()) + 2.0 * padding
    voxel = float(np.float32(side / (resolution - 1)))
    origin = ((lo + hi) / 2.0 - side / 2.0).astype(np.float32)
    points = sdf_sample_points(origin, voxel, resolution).reshape(-1, 3)  # (R^3, 3)
    inside_positive = trimesh.proximity.signed_distance(mesh, points)
    sdf = (-inside_positive).reshape((resolution,) * 3).astype(np.float32)
    return sdf, origin, voxel


def build_object_record(asset: ObjectAsset, resolution: int = DEFAULT_SDF_RESOLUTION,
                        padding: float = DEFAULT_SDF_PADDING,
                        max_faces: int = DEFAULT_MAX_FACES) -> ObjectRecord:
    """An :class:`ObjectAsset` -> its table row: decimated mesh and SDF grid added."""
    dec_v, dec_f = decimate_mesh(asset.vertices, asset.faces, max_faces)
    sdf, origin, voxel = mesh_sdf_grid(dec_v, dec_f, resolution, padding)
    return ObjectRecord(asset=asset, decimated_vertices=dec_v, decimated_faces=dec_f, sdf=sdf,
                        sdf_origin=origin, sdf_voxel_size=voxel)


def object_table(records: list[ObjectRecord]) -> pa.Table:
    """Records -> a table of :data:`OBJECT_SCHEMA`, in the given order."""
    a = [r.asset for r in records]
    cols: dict[str, pa.Array] = {
        "name": pa.array([x.name for x in a], pa.string()),
        "category": pa.array([x.category for x in a], pa.string()),
        "source_path": pa.array([x.source_path for x in a], pa.string()),
    }
    counts = {"num_vertices": [len(x.vertices) for x in a], "num_faces": [len(x.faces) for x in a],
              "num_anchors": [len(x.anchors) for x in a],
              "num_decimated_vertices": [len(r.decimated_vertices) for r in records],
              "num_decimated_faces": [len(r.decimated_faces) for r in records],
              "sdf_resolution": [r.sdf.shape[0] for r in records]}
    cols.update({k: pa.array(v, pa.int32()) for k, v in counts.items()})
    cols["vertices"] = tensor_column([x.vertices for x in a])
    cols["faces"] = tensor_column([x.faces for x in a], np.int32)
    cols["anchors"] = tensor_column([x.anchors for x in a])
    cols["decimated_vertices"] = tensor_column([r.decimated_vertices for r in records])
    cols["decimated_faces"] = tensor_column([r.decimated_faces for r in records], np.int32)
    cols["sdf"] = tensor_column([r.sdf for r in records])
    cols["sdf_origin"] = tensor_column([r.sdf_origin for r in records])
    cols["sdf_voxel_size"] = pa.array([r.sdf_voxel_size for r in records], pa.float32())
    return pa.Table.from_pydict(cols, schema=OBJECT_SCHEMA)


def write_object_table(records: list[ObjectRecord], path: Path) -> None:
    """Write ``meta/objects.parquet`` atomically."""
    atomic_write_table(object_table(records), Path(path))


def read_object_table(path: Path) -> dict[str, ObjectRecord]:
    """Read an object table back: name -> :class:`ObjectRecord`, in stored order."""
    table = read_parquet(Path(path))
    missing = [n for n in OBJECT_SCHEMA.names if n not in table.column_names]
    if missing:
        raise InputFormatError(f"{path}: not an object table, missing columns {missing}; "
                               f"re-run `s2c ingest`")
    n = {k: table.column(k).to_numpy() for k in OBJECT_SCHEMA.names if k.startswith(("num_", "sdf_r"))}
    rows = range(table.num_rows)

    def arrays(col: str, shape, dtype=np.float32) -> list[np.ndarray]:
        return column_arrays(table.column(col), [shape(r) for r in rows], dtype)

    verts = arrays("vertices", lambda r: (int(n["num_vertices"][r]), 3))
    faces = arrays("faces", lambda r: (int(n["num_faces"][r]), 3), np.int32)
    anchors = arrays("anchors", lambda r: (int(n["num_anchors"][r]), 3))
    dec_v = arrays("decimated_vertices", lambda r: (int(n["num_decimated_vertices"][r]), 3))
    dec_f = arrays("decimated_faces", lambda r: (int(n["num_decimated_faces"][r]), 3), np.int32)
    sdf = arrays("sdf", lambda r: (int(n["sdf_resolution"][r]),) * 3)
    origin = arrays("sdf_origin", lambda r: (3,))
    voxel = table.column("sdf_voxel_size").to_pylist()
    meta = {k: table.column(k).to_pylist() for k in ("name", "category", "source_path")}
    out: dict[str, ObjectRecord] = {}
    for r in rows:
        asset = ObjectAsset(name=meta["name"][r], category=meta["category"][r],
                            vertices=verts[r], faces=faces[r], anchors=anchors[r],
                            source_path=meta["source_path"][r])
        out[asset.name] = ObjectRecord(asset=asset, decimated_vertices=dec_v[r].copy(),
                                       decimated_faces=dec_f[r].copy(), sdf=sdf[r].copy(),
                                       sdf_origin=origin[r].copy(), sdf_voxel_size=float(voxel[r]))
    return out
