"""Fixture factories: tiny, deterministic data for tests (STYLE.md rule 11)."""

from __future__ import annotations

import numpy as np
import trimesh

from sketch2colab.datasets.anchors import mesh_anchors, transform_points
from sketch2colab.datasets.motion import MotionClip, ObjectAsset
from sketch2colab.datasets.rotations import A2R, R2six, forward_kinematics, yaw_rotation, R2Q
from sketch2colab.datasets.skeleton import NUM_JOINTS, REST_OFFSETS, REST_POSE


def make_box_asset(name: str = "box001", extents=(0.6, 0.4, 0.4)) -> ObjectAsset:
    """A box mesh centred at its origin, as an ObjectAsset with anchors."""
    mesh = trimesh.creation.box(extents=extents)
    return ObjectAsset(name=name, category=name[:-3], vertices=mesh.vertices, faces=mesh.faces,
                       anchors=mesh_anchors(mesh.vertices, mesh.faces))


def make_clip(num_frames: int = 16, humans: int = 2, objects: int = 1, seed: int = 0,
              fps: float = 30.0, clip_id: str = "clip-000", speed: float = 1.0) -> MotionClip:
    """Two people facing each other, drifting along +X with small random joint rotations.

    Pelvis height is the rest pose's leg length so the feet are near y = 0. Objects are
    boxes between the two people, 1 m up, moving with them.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / fps
    positions, rotations = [], []
    for h in range(humans):
        local = rng.normal(0.0, 0.1, size=(num_frames, NUM_JOINTS, 3))
        local[:, 0] = 0.0
        local_r = A2R(local)
        yaw = 0.0 if h == 0 else np.pi
        local_r[:, 0] = yaw_rotation(np.full(num_frames, yaw))
        root = np.stack([speed * t, np.full(num_frames, -REST_POSE[:, 1].min()),
                         np.full(num_frames, -0.6 if h == 0 else 0.6)], -1)
        glob_r, pos = forward_kinematics(local_r, root, REST_OFFSETS)
        positions.append(pos)
        rotations.append(R2six(glob_r))
    asset = make_box_asset()
    poses = np.zeros((objects, num_frames, 7))
    poses[:, :, 0] = speed * t
    poses[:, :, 1] = 1.0
    poses[:, :, 3] = 1.0
    anchors = transform_points(poses, np.repeat(asset.anchors[None], objects, 0))
    return MotionClip(
        clip_id=clip_id, source_id=clip_id, positions=np.stack(positions),
        rotations_6d=np.stack(rotations), fps=fps, object_poses=poses.astype(np.float32),
        object_anchors=anchors, object_names=(asset.name,) * objects, dataset="factory",
    )
