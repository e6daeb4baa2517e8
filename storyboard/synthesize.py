"""Storyboard synthesis from motion: the per-clip algorithm (Supp. S4.1 steps 1–7).

:func:`synthesize_storyboard` is a pure function of (clip, object meshes, config, seed): one
``numpy.random.Generator`` seeded with the per-clip seed drives every random choice in a
fixed order, so the same inputs give bit-identical storyboards (the caller derives the seed
with ``shard_folder.clip_seed(global_seed, clip_id)`` and stores it).

Steps (numbered as in Supp. S4.1; step 2 runs first, as it needs no camera and the camera
frames the keyframes' figures):

2. keyframes: events (:func:`events.detect_events`), K locations
   (:func:`keyframes.select_keyframes`), frames ν(k) − 1 (Eq. S1);
1. camera: :func:`camera.fit_camera_to_clip`;
3. keyposes: exact projections, visibility, dislocated copies (:mod:`.perturb`);
4. trajectories: smoothed 3D tracks, projected, resampled by arc length over active
   intervals (:mod:`.trajectories`);
5. perturbations: jitter, Perlin normal noise, thinning, breaks, arrows (:mod:`.perturb`);
6. silhouettes: per object and keyframe (:mod:`.silhouettes`);
7. scales s_2D, s_3D and the 3D targets (:mod:`.scales`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import MotionClip, ObjectAsset
from scipy.spatial.transform import Rotation
from sketch2colab.storyboard import scales
from sketch2colab.storyboard.camera import CameraConfig, fit_camera_to_clip
from sketch2colab.storyboard.events import EventConfig, detect_events
from sketch2colab.storyboard.keyframes import (KeyframeConfig, frames_to_locations, nu,
                                               select_keyframes)
from sketch2colab.storyboard.perturb import PerturbConfig, dislocate_keyposes, perturb_polylines
from sketch2colab.storyboard.silhouettes import (SilhouetteConfig, SilhouetteMesh, clip_meshes,
                                                 object_silhouettes)
from sketch2colab.storyboard.trajectories import (TrajectoryConfig, active_intervals,
                                                  arc_length_frames, sample_tracks, smooth_tracks)
from sketch2colab.storyboard.types import Camera, Storyboard, Trajectory


@dataclass(frozen=True)
class StoryboardConfig:
    """Every storyboard-synthesis parameter, one frozen sub-config per step.

    ``StoryboardConfig.from_dict({"camera": {"model": "orthographic"}})`` builds one from a
    (TOML-loaded) mapping; :meth:`to_dict` is its inverse (JSON-ready, for ``info.json``).
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    events: EventConfig = field(default_factory=EventConfig)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    trajectories: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    perturb: PerturbConfig = field(default_factory=PerturbConfig)
    silhouettes: SilhouetteConfig = field(default_factory=SilhouetteConfig)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, _SECTIONS[f.name]):
                raise ConfigError(f"storyboard config section {f.name!r} must be a "
                                  f"{_SECTIONS[f.name].__name__}, got {type(value).__name__}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "StoryboardConfig":
        """Build from {section: {field: value}}; unknown sections or fields raise ConfigError."""
        unknown = set(values) - set(_SECTIONS)
        if unknown:
            raise ConfigError(f"unknown storyboard config sections {sorted(unknown)}; "
                              f"valid: {sorted(_SECTIONS)}")
        sections = {}
        for name, section_cls in _SECTIONS.items():
            given = dict(values.get(name, {}))
            valid = {f.name for f in dataclasses.fields(section_cls)}
            if set(given) - valid:
                raise ConfigError(f"unknown storyboard.{name} fields {sorted(set(given) - valid)}; "
                                  f"valid: {sorted(valid)}")
            sections[name] = section_cls(**{k: tuple(v) if isinstance(v, list) else v
                                            for k, v in given.items()})
        return cls(**sections)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """{section: {field: value}} with tuples as lists (JSON/TOML friendly)."""
        def plain(value: Any) -> Any:
            if isinstance(value, (tuple, list)):
                return [plain(v) for v in value]
            return dict(value) if isinstance(value, Mapping) else value
        return {name: {f.name: plain(getattr(getattr(self, name), f.name))
                       for f in dataclasses.fields(getattr(self, name))} for name in _SECTIONS}


_SECTIONS = {"camera": CameraConfig, "events": EventConfig, "keyframes": KeyframeConfig, "trajectories": TrajectoryConfig,
             "perturb": PerturbConfig, "silhouettes": SilhouetteConfig}


class _StepClock:
    """Adds each step's CPU time of the calling thread (s) to ``timings[step]`` when a dict is
    given: a per-core cost, less affected than wall time by other processes on the machine."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings, self.last = timings, time.thread_time()

    def __call__(self, step: str) -> None:
        if self.timings is not None:
            now = time.thread_time()
            self.timings[step] = self.timings.get(step, 0.0) + now - self.last
            self.last = now


def _object_rotations(poses: np.ndarray) -> np.ndarray:
    """(O, N, 3, 3) world-from-object rotations of (O, N, 7) poses (quaternion w first, the
    convention of ``datasets.rotations``); scipy's, as torch's per-call cost of ``Q2R`` would
    be a tenth of the per-clip budget."""
    quats = poses[..., 3:].reshape(-1, 4).astype(np.float64)
    if not len(quats):
        return np.zeros((*poses.shape[:2], 3, 3))
    return Rotation.from_quat(quats, scalar_first=True).as_matrix().reshape(*poses.shape[:2], 3, 3)


def _check_objects(clip: MotionClip, objects: Mapping[str, ObjectAsset]) -> None:
    missing = [name for name in clip.object_names if name not in objects]
    if missing:
        raise InputFormatError(f"clip {clip.clip_id!r}: no mesh for object {missing[0]!r} in the "
                               f"object table; re-run `s2c ingest` so meta/objects.parquet has it")


def _keyposes(clip: MotionClip, camera: Camera, frames: np.ndarray, config: StoryboardConfig,
              rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Step 3: (clean, perturbed, visibility, 3D) keyposes, (K, H, 22, ·)."""
    keyed = clip.positions[:, frames]                                            # (H, K, 22, 3)
    depth = camera.depth(keyed)                                                  # (H, K, 22)
    clean = camera.project(keyed).transpose(1, 0, 2, 3)                          # (K, H, 22, 2)
    visible = ((depth.transpose(1, 0, 2) > 0) & (clean >= 0).all(-1)
               & (clean[..., 0] < camera.width) & (clean[..., 1] < camera.height))
    drawn = dislocate_keyposes(clean, config.perturb, rng)
    keyposes_3d = keyed.transpose(1, 0, 2, 3).astype(np.float32)
    return clean.astype(np.float32), drawn, visible, keyposes_3d


def _clean_trajectories(clip: MotionClip, camera: Camera, config: TrajectoryConfig) -> list[tuple]:
    """Step 4: (human, joint, interval, clean (L, 2), frames (L,), points_3d (L, 3)) per track.

    One smoothed 3D curve per track gives both targets: ``points_3d`` samples it and the
    clean polyline is its projection, so the two agree vertex by vertex.
    """
    joints = list(config.joints)
    tracks = smooth_tracks(clip.positions[:, :, joints].transpose(0, 2, 1, 3), config)  # (H, J_t, N, 3)
    flat = tracks.reshape(-1, *tracks.shape[2:])                                 # (H·J_t, N, 3)
    uv = camera.project(flat)                                                    # (H·J_t, N, 2)
    size = max(camera.width, camera.height)
    intervals = active_intervals(uv, config)
    frames, counts = arc_length_frames(uv, intervals, config.spacing_fraction * size,
                                       config.chord_error_fraction * size)      # (L,), (T,)
    points = sample_tracks(flat, np.repeat(np.arange(len(flat)), counts), frames)  # (L, 3)
    clean = camera.project(points).astype(np.float32)                            # (L, 2)
    frames, points = frames.astype(np.float32), points.astype(np.float32)
    bounds = np.concatenate([[0], np.cumsum(counts)]).tolist()
    out = []
    for t, (beg, end) in enumerate(intervals.tolist()):
        h, j = divmod(t, len(joints))
        a, b = bounds[t], bounds[t + 1]
        out.append((h, joints[j], (beg, end), clean[a:b], frames[a:b], points[a:b]))
    return out


def _silhouettes(clip: MotionClip, meshes: list[SilhouetteMesh], rotations: np.ndarray,
                 frames: np.ndarray, camera: Camera, config: SilhouetteConfig) -> np.ndarray:
    """Step 6: (O, K, H_s, W_s) uint8."""
    out = np.zeros((clip.num_objects, len(frames), *config.size), np.uint8)
    for o, mesh in enumerate(meshes):
        out[o] = object_silhouettes(mesh, rotations[o, frames], clip.object_poses[o, frames, :3],
                                    clip.object_anchors[o, frames], camera, config)
    return out


def synthesize_storyboard(clip: MotionClip, objects: Mapping[str, ObjectAsset],
                          config: StoryboardConfig, seed: int,
                          decimated: Mapping[str, ObjectAsset] | None = None,
                          timings: dict[str, float] | None = None) -> Storyboard:
    """The storyboard conditions of one clip (Supp. S4.1 steps 1–7).

    Args:
        clip: the motion clip.
        objects: meshes by name; ``clip.object_names[o]`` must be a key.
        config: all synthesis parameters.
        seed: the per-clip seed (stored in the result).
        decimated: optional already-decimated meshes by name, preferred for silhouettes.
        timings: optional dict that receives each step's CPU time (this thread) in seconds,
            added to what it holds (benchmarks).

    Raises:
        InputFormatError: an object of the clip has no mesh in ``objects``.
    """
    _check_objects(clip, objects)
    clock = _StepClock(timings)
    rng = np.random.default_rng(seed)
    meshes = clip_meshes(clip.object_names, objects, decimated, config.silhouettes.max_faces)
    rotations = _object_rotations(clip.object_poses)                              # (O, N, 3, 3)
    boxes = np.array([[m.vertices.min(0), m.vertices.max(0)] for m in meshes]).reshape(-1, 2, 3)
    events = detect_events(clip.positions, clip.fps, config.events, rotations,
                           clip.object_poses[..., :3], clip.object_anchors, boxes)
    frames = select_keyframes(events, clip.num_frames, config.keyframes, rng)
    locations = frames_to_locations(frames, clip.num_frames)
    clock("keyframes")
    camera = fit_camera_to_clip(clip, config.camera, rng, frames)
    clock("camera")
    clean, drawn, visible, keyposes_3d = _keyposes(clip, camera, frames, config, rng)
    clock("keyposes")
    tracks = _clean_trajectories(clip, camera, config.trajectories)
    clock("trajectories")
    drawn_tracks = perturb_polylines([t[3] for t in tracks], config.perturb, rng)
    trajectories = [Trajectory(human, joint, interval, strokes, polyline, poly_frames, points_3d,
                               arrow, sources)
                    for (human, joint, interval, polyline, poly_frames, points_3d), (strokes, sources, arrow)
                    in zip(tracks, drawn_tracks)]
    clock("perturbations")
    silhouettes = _silhouettes(clip, meshes, rotations, frames, camera, config.silhouettes)
    clock("silhouettes")
    s_2d = scales.s_2d(drawn, visible, [s for t in trajectories for s in t.strokes])
    s_3d = scales.s_3d(clip.positions)
    clock("scales")
    return Storyboard(
        clip_id=clip.clip_id, seed=int(seed), num_frames=clip.num_frames,
        keyframe_locations=locations, keyframe_frames=nu(locations, clip.num_frames) - 1,
        keyposes_2d=drawn, keyposes_2d_clean=clean, keypose_visibility=visible,
        keyposes_3d=keyposes_3d, camera=camera, trajectories=tuple(trajectories),
        silhouettes=silhouettes, s_2d=s_2d, s_3d=s_3d, events=events,
        hand_drawn=np.zeros(len(frames), bool))
