"""What a scene script is: per-person drive signals, the object's track, the scene's texts.

A :class:`SceneScript` is everything ``animate.py`` needs to make motion: per person a
:class:`PersonScript` (body, style, pelvis path, wrist contact targets with weights, body
controls, and contacts attached to the partner's body), at most one object with its
world-from-object transforms, and the labels (CORE4D action label, InterHuman sentences).
Time runs on the frame grid ``k / fps``; every scene lasts ``MIN_DURATION``-``MAX_DURATION``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.rotations import yaw_rotation
from sketch2colab.datasets.synth.body import BodyControls, BodyShape, Style
from sketch2colab.datasets.synth.meshes import floor_height
from sketch2colab.datasets.synth.paths import keyframe_track

MIN_DURATION = 8.0   # s; every scene lasts 8-12 s so ingest gets a 120-frame window at 15 fps
MAX_DURATION = 12.0  # s


@dataclass(frozen=True)
class Attachment:
    """A wrist target on the partner's body: ``partner joint + its rotation @ offset``."""

    hand: int            # 0 left, 1 right
    joint: int           # the partner's joint
    offset: np.ndarray   # (3,) in that joint's global frame, metres


@dataclass(frozen=True)
class PersonScript:
    """What drives one body (N frames).

    Attributes:
        shape, style: the person.
        root: (N, 3) planar pelvis path ``[x, z, yaw]``.
        targets: (2, N, 3) wrist contact targets (left, right), world, metres; entries of
            attached hands are filled in by ``animate.py`` from the partner's motion.
        weights: (2, N) contact weights in [0, 1] (the phase labels come from them).
        controls: the body controls (``body.BodyControls``).
        attachments: contacts on the partner's body (the partner is animated first).
    """

    shape: BodyShape
    style: Style
    root: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    controls: BodyControls
    attachments: tuple[Attachment, ...] = ()


@dataclass(frozen=True)
class SceneScript:
    """A whole scene: two people, at most one object, labels."""

    scenario: str
    fps: float
    people: tuple[PersonScript, PersonScript]
    asset: ObjectAsset | None
    object_transforms: np.ndarray | None  # (N, 4, 4) world-from-object, float64
    action: str                           # CORE4D label "<class>_<detail>" ("" if none)
    texts: tuple[str, str, str]
    support_height: float = 0.0           # m, height of the surface the object rests on at the end


def frame_times(end: float, fps: float) -> np.ndarray:
    """Frame times of a scene that ends at ``end`` s (at least ``MIN_DURATION``)."""
    return np.arange(int(round(max(end, MIN_DURATION) * fps))) / fps


def on_frame(t: float, fps: float) -> float:
    """The time of the first frame at or after ``t`` (frame k is at ``k / fps``).

    A grip that completes at ``t`` is snapped with this, so the frame before an object first
    moves already has the grip at weight 1 (the object moves only between held frames).
    """
    return float(np.ceil(t * fps - 1e-9)) / fps


@dataclass(frozen=True)
class ObjectTrack:
    """An object's keyframed motion: planar pose (N, 3), transforms (N, 4, 4), lift (N,)."""

    planar: np.ndarray
    transforms: np.ndarray
    lift: np.ndarray
    fps: float

    def at(self, t: float) -> np.ndarray:
        """Planar pose at time ``t`` (the nearest frame)."""
        return self.planar[min(int(round(t * self.fps)), len(self.planar) - 1)]

    @classmethod
    def from_keys(cls, asset: ObjectAsset, times: np.ndarray, keys: list[tuple[float, ...]]
                  ) -> "ObjectTrack":
        """Keys ``(t, x, z, yaw, lift)``; the object stands on the floor at lift 0."""
        key_t = np.array([k[0] for k in keys])
        values = np.array([k[1:] for k in keys], np.float64)
        values[:, 2] = np.unwrap(values[:, 2])
        track = keyframe_track(key_t, values, times)  # (N, 4)
        transforms = np.tile(np.eye(4), (len(times), 1, 1))
        transforms[:, :3, :3] = yaw_rotation(track[:, 2])
        transforms[:, :3, 3] = np.stack(
            [track[:, 0], floor_height(asset) + track[:, 3], track[:, 1]], -1)
        return cls(planar=track[:, :3], transforms=transforms, lift=track[:, 3],
                   fps=1.0 / (times[1] - times[0]))

    def world(self, point: np.ndarray) -> np.ndarray:
        """(N, 3) world track of a canonical-frame point."""
        return self.transforms[:, :3, :3] @ point + self.transforms[:, :3, 3]
