"""The storyboard data model (Supp. S1 "Storyboard conditions", S4.1 steps 1-7).

One :class:`Storyboard` per motion clip, joined to it by ``clip_id``. Coordinates are
pixels on a square canvas (default 512) with the camera of :mod:`.camera`; frames are
0-based motion frames; keyframe *locations* k live in [0, N] (Supp. S1) and map to frames
by ν(k) of Eq. (S1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sketch2colab.storyboard.camera import PROJECTIONS, project_points_numpy


@dataclass(frozen=True)
class Camera:
    """A fixed virtual camera for one clip (see :mod:`.camera` for the convention).

    Attributes:
        intrinsics: (3, 3) K in pixels.
        world_to_camera: (4, 4) extrinsics.
        width, height: canvas size in pixels.
        model: "perspective" (pinhole) or "orthographic".
    """

    intrinsics: np.ndarray
    world_to_camera: np.ndarray
    width: int
    height: int
    model: str = "perspective"

    def __post_init__(self) -> None:
        if self.model not in PROJECTIONS:
            raise ValueError(f"camera model must be one of {sorted(PROJECTIONS)}, got {self.model!r}")

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Π_cam for numpy points (..., 3) -> pixels (..., 2), float64.

        Uses the numpy fast path of the same formulas (``camera.project_points_numpy``).
        """
        return project_points_numpy(points_world, self.intrinsics, self.world_to_camera, self.model)

    def depth(self, points_world: np.ndarray) -> np.ndarray:
        """Camera-frame depth z_c (...,) of world points (..., 3)."""
        pts = np.asarray(points_world, np.float64)
        e = np.asarray(self.world_to_camera, np.float64)
        return pts @ e[2, :3] + e[2, 3]


@dataclass(frozen=True)
class Event:
    """A motion-salient event found by keyframe detection (S4.1 step 2).

    ``kind`` is one of ``events.EVENT_KINDS``: "contact_onset", "contact_offset", "handoff",
    "root_start", "root_stop", "root_reversal", "root_turn", "speed_peak", "stance_onset",
    "stance_offset" (what each means, and its ``human``/``joint``/``score``: the module
    docstring of :mod:`.events`); ``human``/``joint`` are -1 where not applicable.
    """

    frame: int
    kind: str
    human: int = -1
    joint: int = -1
    score: float = 0.0


@dataclass(frozen=True)
class Trajectory:
    """A 2D joint trajectory T_2D^(h,j) (S4.1 steps 4-5).

    Attributes:
        human, joint: which joint of which human.
        active_interval: (n_beg, n_end), 0-based inclusive frames.
        strokes: the perturbed, hand-drawn-looking polyline as separate stroke segments
            (breaks split it), each (L_s, 2) float32 pixels.
        clean: (L, 2) float32 clean polyline, pixels: the projection of ``points_3d``, its
            vertices equally spaced in arc length (:mod:`.trajectories`).
        clean_frames: (L,) float32 fractional 0-based frame of each clean vertex.
        points_3d: (L, 3) float32 world-space smoothed joint path at ``clean_frames`` (the 3D
            target T_3D the alignment encoders lift to).
        arrow: (2, 2) float32 pixels, [tail, head] of the direction-of-motion arrow, both on
            one of ``strokes`` (tail = head: no arrow).
        stroke_sources: per stroke, (L_s,) int32 index into ``clean`` of the vertex each
            stroke vertex was drawn from (so drawn − clean is the perturbation); empty where
            unknown (hand-drawn strokes).
    """

    human: int
    joint: int
    active_interval: tuple[int, int]
    strokes: tuple[np.ndarray, ...]
    clean: np.ndarray
    clean_frames: np.ndarray
    points_3d: np.ndarray
    arrow: np.ndarray
    stroke_sources: tuple[np.ndarray, ...] = ()


@dataclass(frozen=True)
class Storyboard:
    """Storyboard conditions C = (K_2D, T_2D, S_2D) for one clip, plus 3D targets.

    Shapes: K keyframes, H humans, J = 22 joints, O objects, H_s × W_s silhouettes.

    Attributes:
        clip_id: the motion clip it conditions.
        seed: the per-clip seed (from ``(global_seed, clip_id)``) that regenerates it.
        num_frames: N of the clip.
        keyframe_locations: (K,) float32 locations k in [0, N].
        keyframe_frames: (K,) int64 = ν(k) - 1 (Eq. S1), 0-based frames.
        keyposes_2d: (K, H, 22, 2) float32 perturbed keyposes (joint dislocations), pixels.
        keyposes_2d_clean: (K, H, 22, 2) float32 exact projections, pixels.
        keypose_visibility: (K, H, 22) bool, in front of the camera and on the canvas.
        keyposes_3d: (K, H, 22, 3) float32 3D keyposes at ν(k) (the lift target K_3D).
        camera: the clip's fixed camera.
        trajectories: one per (human, trajectory joint).
        silhouettes: (O, K, H_s, W_s) uint8 object masks, 0-255.
        s_2d: pixels, diagonal of the tight box over annotated 2D joints and stroke vertices.
        s_3d: metres, mean bone length over ``skeleton.SCALE_BONES``.
        events: detected events, by frame.
        hand_drawn: (K,) bool, True where a hand-drawn sketch replaced the keyframe.
    """

    clip_id: str
    seed: int
    num_frames: int
    keyframe_locations: np.ndarray
    keyframe_frames: np.ndarray
    keyposes_2d: np.ndarray
    keyposes_2d_clean: np.ndarray
    keypose_visibility: np.ndarray
    keyposes_3d: np.ndarray
    camera: Camera
    trajectories: tuple[Trajectory, ...]
    silhouettes: np.ndarray
    s_2d: float
    s_3d: float
    events: tuple[Event, ...] = ()
    hand_drawn: np.ndarray | None = None

    @property
    def num_keyframes(self) -> int:
        return len(self.keyframe_locations)
