"""Storyboard shards: the Arrow schema, writer and reader (DESIGN.md "Shard folders").

One row per clip, joined to the motion shards by ``clip_id``; a storyboard folder mirrors
its motion folder's ``data/<split>/shard-XXXXX.parquet`` structure. The schema below is the
one place that says how a :class:`~sketch2colab.storyboard.types.Storyboard` is stored.

Symbols used in the shapes of the field metadata:
    K  num_keyframes     H  num_humans        O  num_objects      T  num_trajectories
    L  sum(traj_clean_lengths)   S  sum(traj_stroke_counts)   P  sum(stroke_lengths)

Ragged data (trajectories and their stroke segments) is stored flat, concatenated in
trajectory order, with per-item length columns; silhouettes are lossless PNG bytes, one per
(object, keyframe) in object-major order; events are a list of structs. Skips recorded while
writing a shard travel in that file's schema metadata (key ``skipped``), so a resumed run
can rebuild ``meta/skipped.json`` from finished shards alone.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator, Sequence

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import (
    atomic_write_table, column_arrays, list_shards, read_info,
    read_parquet, tensor_column, tensor_field,
)
from sketch2colab.datasets.skeleton import NUM_JOINTS
from sketch2colab.datasets.sources import SkipRecord
from sketch2colab.storyboard.types import Camera, Event, Storyboard, Trajectory

KIND = "storyboard"
ROW_GROUP_SIZE = 64
SKIPPED_METADATA_KEY = b"skipped"

EVENT_TYPE = pa.struct([("frame", pa.int32()), ("kind", pa.string()), ("human", pa.int32()),
                        ("joint", pa.int32()), ("score", pa.float64())])

_I32, _I64, _F64, _BOOL = pa.int32(), pa.int64(), pa.float64(), pa.bool_()
_PX, _IMAGE = "pixels", "image (x right, y down, origin top-left)"

STORYBOARD_SCHEMA = pa.schema([
    pa.field("clip_id", pa.string(), nullable=False),
    pa.field("split", pa.string(), nullable=False),
    pa.field("seed", _I64, nullable=False, metadata={"doc": "per-clip seed from (global_seed, clip_id)"}),
    pa.field("num_frames", _I32, nullable=False),
    pa.field("num_humans", _I32, nullable=False),
    pa.field("num_keyframes", _I32, nullable=False),
    pa.field("num_objects", _I32, nullable=False),
    pa.field("num_trajectories", _I32, nullable=False),
    tensor_field("keyframe_locations", "(K,)", "frames", "storyboard location k in [0, N]"),
    tensor_field("keyframe_frames", "(K,)", "frames", "0-based motion frame", "nu(k) - 1, Eq. (S1)", _I64),
    tensor_field("keyposes_2d", "(K, H, 22, 2)", _PX, _IMAGE, "perturbed keyposes (dislocations)"),
    tensor_field("keyposes_2d_clean", "(K, H, 22, 2)", _PX, _IMAGE, "exact projections"),
    tensor_field("keypose_visibility", "(K, H, 22)", "", "", "in front of camera, on canvas", _BOOL),
    tensor_field("keyposes_3d", "(K, H, 22, 3)", "metres", "world (Y up)", "K_3D at nu(k)"),
    tensor_field("hand_drawn", "(K,)", "", "", "keyframe replaced by a hand-drawn sketch", _BOOL),
    pa.field("camera_model", pa.string(), nullable=False, metadata={"doc": "perspective|orthographic"}),
    pa.field("camera_width", _I32, nullable=False, metadata={"unit": _PX}),
    pa.field("camera_height", _I32, nullable=False, metadata={"unit": _PX}),
    tensor_field("camera_intrinsics", "(3, 3)", _PX, "", "K, OpenCV pinhole (storyboard/camera.py)", _F64),
    tensor_field("camera_world_to_camera", "(4, 4)", "metres", "world -> camera (x right, y down, z fwd)", "", _F64),
    tensor_field("traj_human", "(T,)", "", "", "human index of each trajectory", _I32),
    tensor_field("traj_joint", "(T,)", "", "", "joint index (datasets/skeleton.py)", _I32),
    tensor_field("traj_interval", "(T, 2)", "frames", "0-based, inclusive", "active interval", _I32),
    tensor_field("traj_arrow", "(T, 2, 2)", _PX, _IMAGE, "[tail, head] of the direction arrow"),
    tensor_field("traj_clean_lengths", "(T,)", "", "", "vertices per clean polyline", _I32),
    tensor_field("traj_clean", "(L, 2)", _PX, _IMAGE, "clean polylines, concatenated"),
    tensor_field("traj_clean_frames", "(L,)", "frames", "0-based", "fractional frame of each clean vertex"),
    tensor_field("traj_points_3d", "(L, 3)", "metres", "world (Y up)", "smoothed 3D joint path T_3D at traj_clean_frames"),
    tensor_field("traj_stroke_counts", "(T,)", "", "", "stroke segments per trajectory", _I32),
    tensor_field("stroke_lengths", "(S,)", "", "", "vertices per stroke segment", _I32),
    tensor_field("stroke_points", "(P, 2)", _PX, _IMAGE, "perturbed strokes, concatenated"),
    tensor_field("stroke_sources", "(P,)", "", "", "index into its trajectory's clean polyline "
                 "of the vertex each stroke vertex was drawn from; -1: unknown (hand-drawn)", _I32),
    pa.field("silhouette_height", _I32, nullable=False, metadata={"unit": _PX}),
    pa.field("silhouette_width", _I32, nullable=False, metadata={"unit": _PX}),
    pa.field("silhouettes_png", pa.list_(pa.binary()), nullable=False,
             metadata={"shape": "(O * K,) PNG of (H_s, W_s) uint8", "doc": "object-major masks"}),
    pa.field("events", pa.list_(EVENT_TYPE), nullable=False),
    pa.field("s_2d", _F64, nullable=False, metadata={"unit": _PX, "doc": "Supp. S2.5.1"}),
    pa.field("s_3d", _F64, nullable=False, metadata={"unit": "metres", "doc": "Supp. S2.5.1"}),
])


def encode_png(mask: np.ndarray) -> bytes:
    """Lossless PNG bytes of an (H_s, W_s) uint8 mask."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(mask, np.uint8))
    if not ok:
        raise ValueError(f"could not PNG-encode a mask of shape {mask.shape}")
    return buf.tobytes()


def decode_png(data: bytes, where: str) -> np.ndarray:
    """(H_s, W_s) uint8 mask from PNG bytes; corruption is a one-line error naming ``where``."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2:
        raise InputFormatError(f"{where}: a silhouette is not a single-channel PNG; re-run "
                               f"`s2c storyboard`")
    return img


def _sources(traj: Trajectory) -> list[np.ndarray]:
    """Per stroke, the clean-vertex index of each vertex (-1 where not known)."""
    if len(traj.stroke_sources) == len(traj.strokes):
        return [np.asarray(s).reshape(-1) for s in traj.stroke_sources]
    return [np.full(len(s), -1) for s in traj.strokes]


def _trajectory_arrays(trajs: Sequence[Trajectory]) -> dict[str, np.ndarray]:
    """Flatten one storyboard's trajectories into the ragged columns' per-row arrays."""
    strokes = [s for t in trajs for s in t.strokes]
    sources = [s for t in trajs for s in _sources(t)]
    cat = lambda parts, width: (np.concatenate([np.reshape(p, (-1, width)) for p in parts])
                                if parts else np.zeros((0, width)))
    return {
        "traj_human": np.array([t.human for t in trajs]),
        "traj_joint": np.array([t.joint for t in trajs]),
        "traj_interval": np.array([t.active_interval for t in trajs]).reshape(-1, 2),
        "traj_arrow": np.array([t.arrow for t in trajs]).reshape(-1, 2, 2),
        "traj_clean_lengths": np.array([len(t.clean) for t in trajs]),
        "traj_clean": cat([t.clean for t in trajs], 2),
        "traj_clean_frames": np.concatenate([np.asarray(t.clean_frames).reshape(-1) for t in trajs])
        if trajs else np.zeros(0),
        "traj_points_3d": cat([t.points_3d for t in trajs], 3),
        "traj_stroke_counts": np.array([len(t.strokes) for t in trajs]),
        "stroke_lengths": np.array([len(s) for s in strokes]),
        "stroke_points": cat(strokes, 2),
        "stroke_sources": np.concatenate(sources) if sources else np.zeros(0),
    }


_TENSOR_DTYPES = {f.name: f.type.value_type for f in STORYBOARD_SCHEMA
                  if pa.types.is_list(f.type) and f.metadata and b"shape" in f.metadata
                  and not pa.types.is_binary(f.type.value_type)}


def storyboard_table(storyboards: Sequence[Storyboard], splits: Sequence[str]) -> pa.Table:
    """Storyboards (one per row) -> a table of :data:`STORYBOARD_SCHEMA`.

    Args:
        storyboards: the rows, in the order they are written.
        splits: the motion split ("train"/"val"/"test") of each storyboard.
    """
    if len(splits) != len(storyboards):
        raise ValueError(f"{len(storyboards)} storyboards but {len(splits)} splits")
    per_row: dict[str, list[np.ndarray]] = {name: [] for name in _TENSOR_DTYPES}
    for sb in storyboards:
        k = sb.num_keyframes
        hand = sb.hand_drawn if sb.hand_drawn is not None else np.zeros(k, bool)
        arrays = {
            "keyframe_locations": sb.keyframe_locations, "keyframe_frames": sb.keyframe_frames,
            "keyposes_2d": sb.keyposes_2d, "keyposes_2d_clean": sb.keyposes_2d_clean,
            "keypose_visibility": sb.keypose_visibility, "keyposes_3d": sb.keyposes_3d,
            "hand_drawn": hand, "camera_intrinsics": sb.camera.intrinsics,
            "camera_world_to_camera": sb.camera.world_to_camera,
            **_trajectory_arrays(sb.trajectories),
        }
        for name, value in arrays.items():
            per_row[name].append(np.asarray(value))
    columns = {name: tensor_column(rows, np.dtype(_TENSOR_DTYPES[name].to_pandas_dtype()))
               for name, rows in per_row.items()}
    columns.update({
        "clip_id": pa.array([sb.clip_id for sb in storyboards], pa.string()),
        "split": pa.array(list(splits), pa.string()),
        "seed": pa.array([int(sb.seed) for sb in storyboards], _I64),
        "num_frames": pa.array([sb.num_frames for sb in storyboards], _I32),
        "num_humans": pa.array([sb.keyposes_2d.shape[1] for sb in storyboards], _I32),
        "num_keyframes": pa.array([sb.num_keyframes for sb in storyboards], _I32),
        "num_objects": pa.array([sb.silhouettes.shape[0] for sb in storyboards], _I32),
        "num_trajectories": pa.array([len(sb.trajectories) for sb in storyboards], _I32),
        "camera_model": pa.array([sb.camera.model for sb in storyboards], pa.string()),
        "camera_width": pa.array([sb.camera.width for sb in storyboards], _I32),
        "camera_height": pa.array([sb.camera.height for sb in storyboards], _I32),
        "silhouette_height": pa.array([sb.silhouettes.shape[2] for sb in storyboards], _I32),
        "silhouette_width": pa.array([sb.silhouettes.shape[3] for sb in storyboards], _I32),
        "silhouettes_png": pa.array([[encode_png(m) for m in sb.silhouettes.reshape(
            -1, *sb.silhouettes.shape[2:])] for sb in storyboards], pa.list_(pa.binary())),
        "events": pa.array([[{"frame": e.frame, "kind": e.kind, "human": e.human, "joint": e.joint,
                              "score": float(e.score)} for e in sb.events] for sb in storyboards],
                           pa.list_(EVENT_TYPE)),
        "s_2d": pa.array([float(sb.s_2d) for sb in storyboards], _F64),
        "s_3d": pa.array([float(sb.s_3d) for sb in storyboards], _F64),
    })
    return pa.Table.from_arrays([columns[f.name] for f in STORYBOARD_SCHEMA], schema=STORYBOARD_SCHEMA)


def write_storyboard_shard(path: Path, storyboards: Sequence[Storyboard], splits: Sequence[str],
                           skipped: Sequence[SkipRecord] = ()) -> None:
    """Write one shard atomically; ``skipped`` goes into the file's schema metadata."""
    table = storyboard_table(storyboards, splits)
    records = [{"source_id": s.source_id, "path": s.path, "reason": s.reason} for s in skipped]
    table = table.replace_schema_metadata({SKIPPED_METADATA_KEY: json.dumps(records).encode()})
    atomic_write_table(table, Path(path), row_group_size=ROW_GROUP_SIZE)


def read_shard_skips(path: Path) -> list[SkipRecord]:
    """The skips recorded in one finished shard (see :func:`write_storyboard_shard`)."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (pa.ArrowInvalid, OSError) as err:
        raise InputFormatError(f"{path}: unreadable Parquet file ({err}); delete it and "
                               f"re-run `s2c storyboard`") from None
    return [SkipRecord(**r) for r in json.loads(meta.get(SKIPPED_METADATA_KEY, b"[]"))]


def _ints(table: pa.Table, name: str) -> list[int]:
    return table.column(name).to_pylist()


def _split_rows(flat: np.ndarray, lengths: np.ndarray) -> list[np.ndarray]:
    return np.split(flat, np.cumsum(lengths)[:-1]) if len(lengths) else []


def _row_trajectories(arr: dict[str, np.ndarray]) -> tuple[Trajectory, ...]:
    clean = _split_rows(arr["traj_clean"], arr["traj_clean_lengths"])
    frames = _split_rows(arr["traj_clean_frames"], arr["traj_clean_lengths"])
    points = _split_rows(arr["traj_points_3d"], arr["traj_clean_lengths"])
    strokes = _split_rows(arr["stroke_points"], arr["stroke_lengths"])
    sources = _split_rows(arr["stroke_sources"], arr["stroke_lengths"])
    bounds = np.concatenate([[0], np.cumsum(arr["traj_stroke_counts"])])
    known = lambda parts: tuple(parts) if all((p >= 0).all() for p in parts) else ()
    return tuple(
        Trajectory(human=int(arr["traj_human"][t]), joint=int(arr["traj_joint"][t]),
                   active_interval=(int(arr["traj_interval"][t, 0]), int(arr["traj_interval"][t, 1])),
                   strokes=tuple(strokes[bounds[t]:bounds[t + 1]]), clean=clean[t],
                   clean_frames=frames[t], points_3d=points[t], arrow=arr["traj_arrow"][t],
                   stroke_sources=known(sources[bounds[t]:bounds[t + 1]]))
        for t in range(len(arr["traj_human"])))


def _row_shapes(table: pa.Table) -> dict[str, list[tuple[int, ...]]]:
    """Concrete per-row shapes of every tensor column, from the count columns."""
    k, h = _ints(table, "num_keyframes"), _ints(table, "num_humans")
    t = _ints(table, "num_trajectories")
    lengths = column_arrays(table.column("traj_clean_lengths"), [(n,) for n in t], np.int64)
    counts = column_arrays(table.column("traj_stroke_counts"), [(n,) for n in t], np.int64)
    stroke_len = column_arrays(table.column("stroke_lengths"), [(int(c.sum()),) for c in counts], np.int64)
    shapes = {
        "keyframe_locations": [(n,) for n in k], "keyframe_frames": [(n,) for n in k],
        "hand_drawn": [(n,) for n in k],
        "keyposes_2d": [(a, b, NUM_JOINTS, 2) for a, b in zip(k, h)],
        "keyposes_2d_clean": [(a, b, NUM_JOINTS, 2) for a, b in zip(k, h)],
        "keypose_visibility": [(a, b, NUM_JOINTS) for a, b in zip(k, h)],
        "keyposes_3d": [(a, b, NUM_JOINTS, 3) for a, b in zip(k, h)],
        "camera_intrinsics": [(3, 3)] * len(k), "camera_world_to_camera": [(4, 4)] * len(k),
        "traj_human": [(n,) for n in t], "traj_joint": [(n,) for n in t],
        "traj_interval": [(n, 2) for n in t], "traj_arrow": [(n, 2, 2) for n in t],
        "traj_clean_lengths": [(n,) for n in t], "traj_stroke_counts": [(n,) for n in t],
        "traj_clean": [(int(x.sum()), 2) for x in lengths],
        "traj_clean_frames": [(int(x.sum()),) for x in lengths],
        "traj_points_3d": [(int(x.sum()), 3) for x in lengths],
        "stroke_lengths": [(int(c.sum()),) for c in counts],
        "stroke_points": [(int(x.sum()), 2) for x in stroke_len],
        "stroke_sources": [(int(x.sum()),) for x in stroke_len],
    }
    return shapes


def storyboards_from_table(table: pa.Table, where: str = "storyboard shard") -> list[Storyboard]:
    """Inverse of :func:`storyboard_table`. ``where`` names the file in error messages."""
    missing = sorted(set(STORYBOARD_SCHEMA.names) - set(table.column_names))
    if missing:
        raise InputFormatError(f"{where}: missing storyboard columns {missing}; re-run `s2c storyboard`")
    shapes = _row_shapes(table)
    cols = {name: column_arrays(table.column(name), shapes[name],
                                np.dtype(_TENSOR_DTYPES[name].to_pandas_dtype()))
            for name in _TENSOR_DTYPES}
    plain = {name: table.column(name).to_pylist() for name in (
        "clip_id", "seed", "num_frames", "num_keyframes", "num_objects", "camera_model",
        "camera_width", "camera_height", "silhouette_height", "silhouette_width",
        "silhouettes_png", "events", "s_2d", "s_3d")}
    out = []
    for i, clip_id in enumerate(plain["clip_id"]):
        arr = {name: rows[i] for name, rows in cols.items()}
        masks = [decode_png(b, f"{where} clip {clip_id!r}") for b in plain["silhouettes_png"][i]]
        sil_shape = (plain["num_objects"][i], plain["num_keyframes"][i],
                     plain["silhouette_height"][i], plain["silhouette_width"][i])
        silhouettes = (np.stack(masks) if masks else np.zeros((0,) + sil_shape[2:], np.uint8))
        camera = Camera(intrinsics=arr["camera_intrinsics"], world_to_camera=arr["camera_world_to_camera"],
                        width=plain["camera_width"][i], height=plain["camera_height"][i],
                        model=plain["camera_model"][i])
        out.append(Storyboard(
            clip_id=clip_id, seed=plain["seed"][i], num_frames=plain["num_frames"][i],
            keyframe_locations=arr["keyframe_locations"], keyframe_frames=arr["keyframe_frames"],
            keyposes_2d=arr["keyposes_2d"], keyposes_2d_clean=arr["keyposes_2d_clean"],
            keypose_visibility=arr["keypose_visibility"], keyposes_3d=arr["keyposes_3d"],
            camera=camera, trajectories=_row_trajectories(arr),
            silhouettes=silhouettes.reshape(sil_shape), s_2d=plain["s_2d"][i], s_3d=plain["s_3d"][i],
            events=tuple(Event(**e) for e in plain["events"][i]), hand_drawn=arr["hand_drawn"]))
    return out


def read_storyboard_shard(path: Path) -> tuple[list[Storyboard], list[str]]:
    """One shard's storyboards and their splits."""
    table = read_parquet(Path(path))
    return storyboards_from_table(table, str(path)), table.column("split").to_pylist()


def load_storyboard_folder(path: str | Path, split: str | None = None) -> Iterator[Storyboard]:
    """Yield the storyboards of a storyboard shard folder, shard by shard, in row order.

    Args:
        path: a folder written by ``s2c storyboard`` (or ``s2c storyboard import-sketches``).
        split: "train", "val" or "test" to read one split only; None reads all.

    Raises:
        InputFormatError: not a storyboard folder, or a shard is unreadable.
        FormatVersionError: the folder was written with another format version.
    """
    folder = Path(path)
    read_info(folder, KIND)
    for shard in list_shards(folder, split):
        yield from storyboards_from_table(read_parquet(shard), str(shard))


def find_storyboard(path: str | Path, clip_id: str) -> tuple[Path, int, Storyboard]:
    """Locate one clip in a storyboard folder: (shard path, row index, storyboard).

    Raises:
        InputFormatError: the clip is not in the folder (the message says what to run).
    """
    folder = Path(path)
    read_info(folder, KIND)
    for shard in list_shards(folder):
        ids = read_parquet(shard, ["clip_id"]).column("clip_id").to_pylist()
        if clip_id in ids:
            row = ids.index(clip_id)
            table = read_parquet(shard).slice(row, 1)
            return shard, row, storyboards_from_table(table, str(shard))[0]
    raise InputFormatError(f"{folder}: no storyboard for clip {clip_id!r}; check the id "
                           f"(see the clip_id column) or run `s2c storyboard` first")
