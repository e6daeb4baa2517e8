"""Hand-drawn storyboard frames (Supp. S4.1, last paragraph; format in docs/hand_drawn_format.md).

A sketch folder holds, per drawn frame, a PNG image and a JSON file (any names, any
sub-folders; the JSON names its image). :func:`read_sketch_frame` validates one JSON file;
:func:`apply_sketches` replaces all or a seeded subset of one storyboard's synthesized
keyframes with the frames drawn for its clip, keeping exactly the same conditioning
interface (same fields, shapes and dtypes); :func:`import_sketches` does it for a whole
storyboard folder and writes a new one.

Replacement (the paper: "all or a subset ... on average the replacement ratio is 0.78"):
of the n keyframes of a clip that have a drawn frame, ``floor(ratio * n + u)`` with
u ~ U[0, 1) are replaced (stochastic rounding: the expected ratio is exactly ``ratio``),
chosen uniformly with the clip's generator ``clip_seed(seed, clip_id)``. A replaced keyframe
gets the drawn joints in ``keyposes_2d`` (undrawn joints: 0 and not visible), the drawn
strokes replace the strokes of the drawn (human, joint) trajectories, a drawn arrow replaces
the synthesized one, ``hand_drawn[k]`` is set and ``s_2d`` is recomputed. Locations, frames,
clean projections, 3D targets, camera and silhouettes stay those of the motion.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import (
    SKIPPED_PATH, atomic_write_bytes, clip_seed, fingerprint_files, list_shards, read_info,
    read_parquet, write_info,
)
from sketch2colab.datasets.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS
from sketch2colab.storyboard.scales import s_2d
from sketch2colab.storyboard.shards import (
    KIND, read_shard_skips, read_storyboard_shard, write_storyboard_shard,
)
from sketch2colab.storyboard.types import Storyboard, Trajectory

FORMAT = "sketch2colab-hand-drawn"
FORMAT_VERSION = 1
DEFAULT_RATIO = 0.78
DEFAULT_TOLERANCE = 1.0  # frames between a drawn location and a synthesized one


@dataclass(frozen=True)
class SketchStroke:
    """One drawn polyline of a (human, joint) trajectory, canvas pixels (L, 2) float32."""

    human: int
    joint: int
    points: np.ndarray
    arrow: np.ndarray | None = None  # (2, 2) [tail, head] pixels, if drawn


@dataclass(frozen=True)
class SketchFrame:
    """One hand-drawn storyboard frame, already scaled to its own canvas pixels.

    Attributes:
        clip_id: the motion clip it belongs to.
        location: storyboard location k in [0, N].
        joints: (H, 22, 2) float32 pixels (0 where not drawn).
        drawn: (H, 22) bool, the joint was drawn (the JSON gave coordinates, not null).
        strokes: drawn trajectory polylines.
        canvas: (width, height) of the drawing, pixels.
        json_path, image_path: where it was read from.
    """

    clip_id: str
    location: float
    joints: np.ndarray
    drawn: np.ndarray
    strokes: tuple[SketchStroke, ...]
    canvas: tuple[int, int]
    json_path: Path
    image_path: Path


def _fail(path: Path, msg: str) -> InputFormatError:
    return InputFormatError(f"{path}: {msg}")


def _point_array(value, path: Path, what: str, rows: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise _fail(path, f"{what} must be a list of [x, y] pixel pairs") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or (rows is not None and len(arr) != rows) or len(arr) < 1:
        want = f"{rows} [x, y] pairs" if rows else "a list of [x, y] pairs"
        raise _fail(path, f"{what} must be {want}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise _fail(path, f"{what} contains NaN or inf")
    return arr.astype(np.float32)


def _joint_index(value, path: Path, where: str) -> int:
    if isinstance(value, str) and value in JOINT_INDEX:
        return JOINT_INDEX[value]
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < NUM_JOINTS:
        return value
    raise _fail(path, f"{where}: unknown joint {value!r}; use a name of datasets/skeleton.py "
                      f"JOINT_NAMES or an index in [0, {NUM_JOINTS})")


def _read_humans(humans, path: Path) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(humans, list) or not humans:
        raise _fail(path, "'humans' must be a non-empty list of {\"joints\": {...}} objects")
    joints = np.zeros((len(humans), NUM_JOINTS, 2), np.float32)
    drawn = np.zeros((len(humans), NUM_JOINTS), bool)
    for h, human in enumerate(humans):
        table = human.get("joints") if isinstance(human, dict) else None
        if not isinstance(table, dict):
            raise _fail(path, f"humans[{h}] needs a 'joints' object keyed by joint name")
        for name in JOINT_NAMES:
            if name not in table:
                raise _fail(path, f"humans[{h}] has no joint {name!r}; give [x, y] pixels, or "
                                  f"null for a joint that is not drawn")
            if table[name] is not None:
                joints[h, JOINT_INDEX[name]] = _point_array([table[name]], path,
                                                            f"humans[{h}].joints.{name}", 1)[0]
                drawn[h, JOINT_INDEX[name]] = True
        extra = sorted(set(table) - set(JOINT_NAMES))
        if extra:
            raise _fail(path, f"humans[{h}] has unknown joints {extra}")
    return joints, drawn


def _read_strokes(strokes, num_humans: int, path: Path) -> tuple[SketchStroke, ...]:
    if not isinstance(strokes, list):
        raise _fail(path, "'strokes' must be a list (possibly empty)")
    out = []
    for s, stroke in enumerate(strokes):
        where = f"strokes[{s}]"
        if not isinstance(stroke, dict) or not {"human", "joint", "points"} <= set(stroke):
            raise _fail(path, f"{where} needs 'human', 'joint' and 'points'")
        human = stroke["human"]
        if not isinstance(human, int) or not 0 <= human < num_humans:
            raise _fail(path, f"{where}: human must be an index in [0, {num_humans}), got {human!r}")
        arrow = stroke.get("arrow")
        out.append(SketchStroke(
            human=human, joint=_joint_index(stroke["joint"], path, where),
            points=_point_array(stroke["points"], path, f"{where}.points"),
            arrow=None if arrow is None else _point_array(arrow, path, f"{where}.arrow", 2)))
    return tuple(out)


def read_sketch_frame(json_path: str | Path) -> SketchFrame:
    """Read and validate one hand-drawn frame (JSON + the PNG it names).

    Raises:
        InputFormatError: a one-line message naming the file and what to fix (missing joint,
            unknown joint, bad coordinates, missing or mis-sized image, wrong format).
    """
    path = Path(json_path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise _fail(path, f"not a readable JSON file ({err})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise _fail(path, f"not a hand-drawn frame: expected \"format\": \"{FORMAT}\"")
    if doc.get("version") != FORMAT_VERSION:
        raise _fail(path, f"hand-drawn format version {doc.get('version')!r}, this sketch2colab "
                          f"reads {FORMAT_VERSION}")
    for key in ("clip_id", "location", "image", "canvas", "humans"):
        if key not in doc:
            raise _fail(path, f"missing key {key!r} (see docs/hand_drawn_format.md)")
    canvas = doc["canvas"]
    if not (isinstance(canvas, list) and len(canvas) == 2 and all(isinstance(c, int) and c > 0 for c in canvas)):
        raise _fail(path, f"'canvas' must be [width, height] in pixels, got {canvas!r}")
    location = doc["location"]
    if isinstance(location, bool) or not isinstance(location, (int, float)) or not np.isfinite(location):
        raise _fail(path, f"'location' must be a number k in [0, N], got {location!r}")
    image_path = path.parent / str(doc["image"])
    image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED) if image_path.is_file() else None
    if image is None:
        raise _fail(path, f"image {doc['image']!r} is missing or not a PNG next to the JSON file")
    if (image.shape[1], image.shape[0]) != tuple(canvas):
        raise _fail(path, f"image {doc['image']!r} is {image.shape[1]}x{image.shape[0]} px but "
                          f"'canvas' says {canvas[0]}x{canvas[1]}")
    joints, drawn = _read_humans(doc["humans"], path)
    return SketchFrame(clip_id=str(doc["clip_id"]), location=float(location), joints=joints,
                       drawn=drawn, strokes=_read_strokes(doc.get("strokes", []), len(joints), path),
                       canvas=(canvas[0], canvas[1]), json_path=path, image_path=image_path)


def sketch_frame_document(frame: SketchFrame) -> dict:
    """The JSON document of a frame (inverse of :func:`read_sketch_frame`)."""
    humans = [{"joints": {name: (frame.joints[h, j].tolist() if frame.drawn[h, j] else None)
                          for j, name in enumerate(JOINT_NAMES)}} for h in range(len(frame.joints))]
    strokes = [{"human": s.human, "joint": JOINT_NAMES[s.joint], "points": s.points.tolist(),
                **({"arrow": s.arrow.tolist()} if s.arrow is not None else {})} for s in frame.strokes]
    return {"format": FORMAT, "version": FORMAT_VERSION, "clip_id": frame.clip_id,
            "location": frame.location, "image": frame.image_path.name,
            "canvas": list(frame.canvas), "humans": humans, "strokes": strokes}


def load_sketch_folder(folder: str | Path) -> dict[str, list[SketchFrame]]:
    """Every ``*.json`` frame under ``folder`` (recursively), by clip id, sorted by location."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFormatError(f"{folder}: no such sketch folder")
    by_clip: dict[str, list[SketchFrame]] = {}
    for path in sorted(folder.rglob("*.json")):
        frame = read_sketch_frame(path)
        by_clip.setdefault(frame.clip_id, []).append(frame)
    if not by_clip:
        raise InputFormatError(f"{folder}: no hand-drawn frames (*.json) found")
    return {c: sorted(f, key=lambda x: x.location) for c, f in by_clip.items()}


def _match_keyframes(sb: Storyboard, frames: Sequence[SketchFrame], tolerance: float) -> list[int]:
    """Keyframe index of each drawn frame (nearest location, at most ``tolerance`` away)."""
    locs = np.asarray(sb.keyframe_locations, np.float64)
    matched: list[int] = []
    for frame in frames:
        k = int(np.argmin(np.abs(locs - frame.location)))
        if abs(locs[k] - frame.location) > tolerance:
            raise _fail(frame.json_path, f"location {frame.location:g} is not within {tolerance:g} of "
                                         f"any keyframe location of clip {sb.clip_id!r} "
                                         f"({', '.join(f'{x:.2f}' for x in locs)})")
        if k in matched:
            raise _fail(frame.json_path, f"a second drawing for keyframe k = {locs[k]:.2f} of clip "
                                         f"{sb.clip_id!r}; keep one drawing per keyframe")
        matched.append(k)
    return matched


def choose_replacements(num_drawn: int, ratio: float, rng: np.random.Generator) -> np.ndarray:
    """Indices (sorted) of the drawn frames to use: floor(ratio * n + u) of them, u ~ U[0, 1)."""
    if not 0.0 <= ratio <= 1.0:
        raise InputFormatError(f"--ratio must be in [0, 1], got {ratio}")
    count = min(num_drawn, int(np.floor(ratio * num_drawn + rng.random())))
    return np.sort(rng.choice(num_drawn, size=count, replace=False))


def _replace_trajectories(sb: Storyboard, frames: Sequence[SketchFrame]) -> tuple[Trajectory, ...]:
    """Drawn strokes (in frame order, scaled to the storyboard canvas) replace tracked ones."""
    tracked = {(t.human, t.joint): i for i, t in enumerate(sb.trajectories)}
    drawn: dict[int, list[SketchStroke]] = {}
    for frame in frames:
        scale = sb.camera.width / frame.canvas[0]
        for stroke in frame.strokes:
            key = (stroke.human, stroke.joint)
            if key not in tracked:
                raise _fail(frame.json_path, f"a stroke for human {key[0]} joint {JOINT_NAMES[key[1]]!r}, "
                                             f"which clip {sb.clip_id!r} has no trajectory for")
            drawn.setdefault(tracked[key], []).append(dataclasses.replace(
                stroke, points=(stroke.points * scale).astype(np.float32),
                arrow=None if stroke.arrow is None else (stroke.arrow * scale).astype(np.float32)))
    trajs = list(sb.trajectories)
    for i, strokes in drawn.items():
        arrows = [s.arrow for s in strokes if s.arrow is not None]
        trajs[i] = dataclasses.replace(trajs[i], strokes=tuple(s.points for s in strokes),
                                       arrow=arrows[0] if arrows else trajs[i].arrow,
                                       stroke_sources=())
    return tuple(trajs)


def apply_sketches(sb: Storyboard, frames: Sequence[SketchFrame], ratio: float,
                   rng: np.random.Generator, tolerance: float = DEFAULT_TOLERANCE) -> Storyboard:
    """Replace keyframes of ``sb`` with drawn frames (see the module docstring).

    Args:
        sb: the synthesized storyboard.
        frames: the drawn frames of ``sb.clip_id``.
        ratio: expected fraction of the drawn frames that replace keyframes, in [0, 1].
        rng: the clip's generator (draws the count and the subset).
        tolerance: how far (in location units) a drawn location may be from a keyframe's.
    """
    matched = _match_keyframes(sb, frames, tolerance)
    width, height = sb.camera.width, sb.camera.height
    for frame in frames:
        if frame.canvas[0] * height != frame.canvas[1] * width:
            raise _fail(frame.json_path, f"canvas {frame.canvas[0]}x{frame.canvas[1]} has another aspect "
                                         f"ratio than the storyboard's {width}x{height}")
        if len(frame.joints) != sb.keyposes_2d.shape[1]:
            raise _fail(frame.json_path, f"draws {len(frame.joints)} humans, clip {sb.clip_id!r} "
                                         f"has {sb.keyposes_2d.shape[1]}")
    chosen = choose_replacements(len(frames), ratio, rng)
    keyposes = np.array(sb.keyposes_2d, np.float32, copy=True)
    visible = np.array(sb.keypose_visibility, bool, copy=True)
    hand = (np.zeros(sb.num_keyframes, bool) if sb.hand_drawn is None
            else np.array(sb.hand_drawn, bool, copy=True))
    used = [frames[i] for i in chosen]
    for frame in used:
        k, scale = matched[frames.index(frame)], width / frame.canvas[0]
        pts = frame.joints * scale                                               # (H, 22, 2)
        on_canvas = np.all((pts >= 0) & (pts < np.array([width, height])), axis=-1)
        keyposes[k] = np.where(frame.drawn[..., None], pts, 0.0)
        visible[k] = frame.drawn & on_canvas
        hand[k] = True
    trajs = _replace_trajectories(sb, used)
    scale_2d = s_2d(keyposes, visible, [s for t in trajs for s in t.strokes])
    return dataclasses.replace(sb, keyposes_2d=keyposes, keypose_visibility=visible,
                               trajectories=trajs, hand_drawn=hand, s_2d=scale_2d)


def check_clip_ids(sketches: Mapping[str, Sequence[SketchFrame]], known: set[str], where: Path) -> None:
    """Every drawn clip id must exist in the storyboard folder (one-line error otherwise)."""
    for clip_id, frames in sketches.items():
        if clip_id not in known:
            raise _fail(frames[0].json_path, f"clip id {clip_id!r} is not in the storyboard folder "
                                             f"{where}; fix 'clip_id' or pass the right --storyboard")


def import_sketches(storyboard_dir: str | Path, sketches_dir: str | Path, out_dir: str | Path,
                    ratio: float = DEFAULT_RATIO, seed: int = 0,
                    tolerance: float = DEFAULT_TOLERANCE) -> dict[str, int]:
    """Write a copy of a storyboard folder with hand-drawn frames replacing keyframes.

    The output mirrors the input's shards and rows; ``meta/info.json`` keeps the input's
    config and adds ``import_sketches`` (ratio, seed, tolerance) and the fingerprints of the
    input folder and the sketch files. Clip generators are ``clip_seed(seed, clip_id)``.

    Returns:
        {"clips": clips with drawn frames, "keyframes": keyframes replaced}.

    Raises:
        InputFormatError: bad sketch files, a sketch of a clip not in the folder, ``out_dir``
            equal to the input.
    """
    src, out = Path(storyboard_dir), Path(out_dir)
    if out.resolve() == src.resolve():
        raise InputFormatError(f"{out}: --out must be a new folder, not the input storyboard folder")
    info = read_info(src, KIND)
    sketches = load_sketch_folder(sketches_dir)
    shards = list_shards(src)
    known = {c for p in shards for c in read_parquet(p, ["clip_id"]).column("clip_id").to_pylist()}
    check_clip_ids(sketches, known, src)
    counts = {"clips": 0, "keyframes": 0}
    for shard in shards:
        boards, splits = read_storyboard_shard(shard)
        for i, sb in enumerate(boards):
            if sb.clip_id in sketches:
                rng = np.random.default_rng(clip_seed(seed, sb.clip_id))
                boards[i] = apply_sketches(sb, sketches[sb.clip_id], ratio, rng, tolerance)
                counts["clips"] += 1
                counts["keyframes"] += int(boards[i].hand_drawn.sum())
        write_storyboard_shard(out / shard.relative_to(src), boards, splits, read_shard_skips(shard))
    if (src / SKIPPED_PATH).is_file():
        atomic_write_bytes(out / SKIPPED_PATH, (src / SKIPPED_PATH).read_bytes())
    sketch_files = [f.json_path for frames in sketches.values() for f in frames]
    sketch_files += [f.image_path for frames in sketches.values() for f in frames]
    write_info(out, dataclasses.replace(
        info, stage="import-sketches",
        config={**info.config, "import_sketches": {"ratio": ratio, "seed": seed, "tolerance": tolerance}},
        input_fingerprints={**info.input_fingerprints, "storyboard": fingerprint_files(shards),
                            "sketches": fingerprint_files(sketch_files)},
        extra={**info.extra, "hand_drawn": counts}))
    return counts
