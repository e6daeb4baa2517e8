"""A tiny example set of hand-drawn frames, made from a storyboard folder.

Real hand-drawn sets (the paper's 682 CORE4D frames) are not public; this writes frames in
the same format (docs/hand_drawn_format.md) so the import path can be tried and tested.
For every keyframe of the first ``clips`` storyboards it writes:

- the JSON: the clean keypose with a wobbly hand (Gaussian jitter of ``wobble_px``), every
  trajectory's clean polyline from the previous keyframe's frame to this one (the motion
  "leading into" the panel, jittered; the last panel runs to the clip's end), and the arrow
  on the one panel whose piece holds the arrow's tail;
- the PNG: those strokes and the stick figure drawn in dark pencil on white, each bone a
  slightly bent line, as a person would sketch it.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from sketch2colab.datasets.shard_folder import atomic_write_bytes, clip_seed
from sketch2colab.datasets.skeleton import HEAD, KINEMATIC_CHAINS
from sketch2colab.storyboard.hand_drawn import SketchFrame, SketchStroke, sketch_frame_document
from sketch2colab.storyboard.shards import load_storyboard_folder
from sketch2colab.storyboard.types import Storyboard

PENCIL = (40, 40, 40)


def _panel_strokes(sb: Storyboard, k: int, rng: np.random.Generator, wobble: float
                   ) -> tuple[SketchStroke, ...]:
    """Clean polyline pieces with frames in [frame[k-1], frame[k]] (the first panel from frame 0,
    the last to the clip's end): consecutive pieces share an end vertex, and the panels
    together hold every vertex of every trajectory."""
    lo = int(sb.keyframe_frames[k - 1]) if k > 0 else 0
    hi = int(sb.keyframe_frames[k]) if k < sb.num_keyframes - 1 else sb.num_frames
    strokes = []
    for traj in sb.trajectories:
        keep = (traj.clean_frames >= lo) & (traj.clean_frames <= hi)
        if keep.sum() < 2:
            continue
        points = traj.clean[keep] + rng.normal(0.0, wobble, (int(keep.sum()), 2))
        arrow_frame = traj.clean_frames[np.argmin(np.linalg.norm(traj.clean - traj.arrow[0], axis=1))]
        has_arrow = lo <= arrow_frame <= hi and (k == 0 or arrow_frame > lo)
        strokes.append(SketchStroke(traj.human, traj.joint, points.astype(np.float32),
                                    np.asarray(traj.arrow, np.float32) if has_arrow else None))
    return tuple(strokes)


def _bent_line(img: np.ndarray, a: np.ndarray, b: np.ndarray, rng: np.random.Generator,
               thickness: int) -> None:
    """A line from a to b through a midpoint pushed sideways by up to 4% of its length."""
    d = b - a
    mid = (a + b) / 2 + np.array([-d[1], d[0]]) * rng.uniform(-0.04, 0.04)
    cv2.polylines(img, [np.round(np.stack([a, mid, b])).astype(np.int32)], False, PENCIL,
                  thickness, cv2.LINE_AA)


def draw_sketch_image(frame: SketchFrame, rng: np.random.Generator) -> np.ndarray:
    """The frame's drawing, (height, width) uint8 grey (white paper, dark pencil)."""
    width, height = frame.canvas
    img = np.full((height, width, 3), 255, np.uint8)
    for stroke in frame.strokes:
        cv2.polylines(img, [np.round(stroke.points).astype(np.int32)], False, PENCIL, 1, cv2.LINE_AA)
        if stroke.arrow is not None:
            tail, head = np.round(stroke.arrow).astype(int)
            cv2.arrowedLine(img, tuple(tail), tuple(head), PENCIL, 2, cv2.LINE_AA, 0, 0.4)
    for h in range(len(frame.joints)):
        for chain in KINEMATIC_CHAINS:
            for a, b in zip(chain[:-1], chain[1:]):
                if frame.drawn[h, a] and frame.drawn[h, b]:
                    _bent_line(img, frame.joints[h, a], frame.joints[h, b], rng, 2)
        if frame.drawn[h, HEAD]:
            centre = tuple(np.round(frame.joints[h, HEAD]).astype(int))
            cv2.circle(img, centre, max(4, width // 60), PENCIL, 2, cv2.LINE_AA)
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def sketch_frames_of(sb: Storyboard, seed: int = 0, wobble_px: float = 2.0) -> list[SketchFrame]:
    """One example frame per keyframe of ``sb`` (image paths are bare file names)."""
    rng = np.random.default_rng(clip_seed(seed, sb.clip_id))
    frames = []
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in sb.clip_id)
    for k in range(sb.num_keyframes):
        joints = sb.keyposes_2d_clean[k] + rng.normal(0.0, wobble_px, sb.keyposes_2d_clean[k].shape)
        name = f"{safe}_k{k}"
        frames.append(SketchFrame(
            clip_id=sb.clip_id, location=float(sb.keyframe_locations[k]),
            joints=joints.astype(np.float32), drawn=np.asarray(sb.keypose_visibility[k], bool),
            strokes=_panel_strokes(sb, k, rng, wobble_px),
            canvas=(sb.camera.width, sb.camera.height),
            json_path=Path(f"{name}.json"), image_path=Path(f"{name}.png")))
    return frames


def make_example_sketches(storyboard_dir: str | Path, out_dir: str | Path, clips: int = 2,
                          seed: int = 0, wobble_px: float = 2.0) -> list[Path]:
    """Write example frames (PNG + JSON) for the first ``clips`` storyboards of a folder.

    Returns:
        the JSON paths written, in clip then keyframe order.
    """
    out = Path(out_dir)
    written = []
    for i, sb in enumerate(load_storyboard_folder(storyboard_dir)):
        if i >= clips:
            break
        for frame in sketch_frames_of(sb, seed, wobble_px):
            rng = np.random.default_rng(clip_seed(seed + 1, f"{sb.clip_id}:{frame.location}"))
            _, png = cv2.imencode(".png", draw_sketch_image(frame, rng))
            atomic_write_bytes(out / frame.image_path, png.tobytes())
            doc = json.dumps(sketch_frame_document(frame), indent=1)
            atomic_write_bytes(out / frame.json_path, (doc + "\n").encode())
            written.append(out / frame.json_path)
    return written
