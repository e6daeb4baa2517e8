"""Fixture factories: tiny, deterministic data for tests (STYLE.md rule 11)."""

from __future__ import annotations

from pathlib import Path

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


def make_storyboard(clip: MotionClip | None = None, num_keyframes: int = 3, seed: int = 0,
                    canvas: int = 512, silhouette_size: int = 16, clip_id: str = "clip-000"):
    """A hand-built Storyboard of ``clip`` (default ``make_clip``), independent of synthesis.

    Camera 5 m in front of the pair looking along -Z; keyposes are exact projections plus
    1 px noise; one trajectory per (human, TRAJECTORY_JOINTS) with its perturbed polyline
    broken in two strokes; silhouettes are filled rectangles; two events.
    """
    from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS
    from sketch2colab.storyboard.types import Camera, Event, Storyboard, Trajectory

    clip = clip if clip is not None else make_clip(num_frames=16, clip_id=clip_id)
    rng = np.random.default_rng(seed)
    n = clip.num_frames
    rot = np.diag([1.0, -1.0, -1.0])
    world_to_camera = np.eye(4)
    world_to_camera[:3, :3] = rot
    world_to_camera[:3, 3] = -rot @ np.array([0.3, 1.0, 5.0])
    intr = np.array([[500.0, 0.0, canvas / 2], [0.0, 500.0, canvas / 2], [0.0, 0.0, 1.0]])
    camera = Camera(intrinsics=intr, world_to_camera=world_to_camera, width=canvas, height=canvas)
    locations = np.linspace(0, n, num_keyframes).astype(np.float32)
    frames = np.round(locations * (n - 1) / n).astype(np.int64)  # Eq. (S1), 0-based
    pos3d = np.transpose(clip.positions[:, frames], (1, 0, 2, 3))  # (K, H, 22, 3)
    clean = camera.project(pos3d).astype(np.float32)
    trajs = []
    for h in range(clip.num_humans):
        for j in TRAJECTORY_JOINTS:
            poly = camera.project(clip.positions[h, :, j]).astype(np.float32)  # (N, 2)
            noisy = poly + rng.normal(0, 1.5, poly.shape).astype(np.float32)
            cut = max(2, n // 2)
            trajs.append(Trajectory(
                human=h, joint=j, active_interval=(0, n - 1),
                strokes=(noisy[:cut], noisy[cut + 1:]), clean=poly,
                clean_frames=np.arange(n, dtype=np.float32), points_3d=clip.positions[h, :, j].copy(),
                arrow=np.stack([poly[n // 2 - 1], poly[n // 2]]).astype(np.float32),
                stroke_sources=(np.arange(cut, dtype=np.int32), np.arange(cut + 1, n, dtype=np.int32))))
    sil = np.zeros((clip.num_objects, num_keyframes, silhouette_size, silhouette_size), np.uint8)
    sil[:, :, 4:12, 3:13] = 255
    return Storyboard(
        clip_id=clip.clip_id, seed=int(rng.integers(2**62)), num_frames=n,
        keyframe_locations=locations, keyframe_frames=frames,
        keyposes_2d=clean + rng.normal(0, 1.0, clean.shape).astype(np.float32),
        keyposes_2d_clean=clean, keypose_visibility=rng.random(clean.shape[:3]) > 0.1,
        keyposes_3d=pos3d.astype(np.float32), camera=camera, trajectories=tuple(trajs),
        silhouettes=sil, s_2d=float(np.linalg.norm(np.ptp(clean.reshape(-1, 2), 0))), s_3d=0.25,
        events=(Event(frame=3, kind="speed_peak", human=0, joint=20, score=1.5),
                Event(frame=9, kind="contact_onset", human=1, joint=21, score=0.25)),
        hand_drawn=np.zeros(num_keyframes, bool))


# --- Real on-disk formats (CORE4D-Real, InterHuman) for the loader tests -------------------
# Hand-built minimal folders following the format spec literally (datasets/core4d.py
# and datasets/interhuman.py document the same layouts). Each writer returns the ground truth
# the files were built from, so tests can compare what a loader reads back.

def core4d_person_poses(local_aa: np.ndarray, transl: np.ndarray, seed: int = 0) -> dict:
    """A CORE4D ``person*_poses.npz`` dict from local axis-angles (N, 22, 3) and transl (N, 3).

    ``joints`` (N, 127, 3) holds the FK body joints (REST_OFFSETS skeleton) in 0-21 and
    random points after; ``expression`` is included, ``vertices`` is not.
    """
    rng = np.random.default_rng(seed)
    n = len(local_aa)
    _, body = forward_kinematics(A2R(local_aa), transl, REST_OFFSETS)
    joints = np.concatenate([body, rng.normal(0.0, 0.5, (n, 127 - NUM_JOINTS, 3))], axis=1)
    return {"betas": np.zeros((n, 10)), "expression": np.zeros((n, 10)),
            "global_orient": local_aa[:, 0].copy(), "transl": transl.copy(),
            "body_pose": local_aa[:, 1:].copy(), "left_hand_pose": np.zeros((n, 12)),
            "right_hand_pose": np.zeros((n, 12)), "joints": joints}


def save_core4d_person(path, poses: dict) -> None:
    """Write a person dict the way CORE4D does: ``np.savez(path, poses)`` -> ``arr_0``."""
    with open(path, "wb") as handle:
        np.savez(handle, poses)


def write_core4d_root(root, sequence_ids=("20231002/004", "20231002/005", "20231003_1/tst"),
                      num_frames: int = 6, seed: int = 0, obj_name: str = "Box021",
                      mesh_path: str = "box/box021_m.obj", label: str = "move1_carry") -> dict:
    """A minimal CORE4D-Real root: one box mesh, labels and one folder per sequence.

    Returns:
        ``{sequence_id: {"local_aa" (2, N, 22, 3), "positions" (2, N, 22, 3),
        "global_r" (2, N, 22, 3, 3), "object_transforms" (N, 4, 4)}}``.
    """
    import json
    from pathlib import Path

    root = Path(root)
    mesh_file = root / "object_models" / mesh_path
    mesh_file.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=(0.6, 0.4, 0.3)).export(mesh_file)
    rng = np.random.default_rng(seed)
    truth = {}
    for sid in sequence_ids:
        folder = root / "human_object_motions" / sid
        folder.mkdir(parents=True, exist_ok=True)
        local_aa = rng.normal(0.0, 0.3, (2, num_frames, NUM_JOINTS, 3))
        transl = rng.normal(0.0, 1.0, (2, num_frames, 3)) + [0.0, 0.9, 0.0]
        glob, pos = forward_kinematics(A2R(local_aa), transl, REST_OFFSETS)
        for h in range(2):
            save_core4d_person(folder / f"person{h + 1}_poses.npz",
                               core4d_person_poses(local_aa[h], transl[h], seed=h))
        transforms = np.tile(np.eye(4), (num_frames, 1, 1))
        transforms[:, :3, :3] = yaw_rotation(np.linspace(0.0, 1.0, num_frames))
        transforms[:, :3, 3] = rng.normal(0.0, 1.0, (num_frames, 3))
        np.save(folder / "smooth_objposes.npy", transforms)
        (folder / "object_metadata.json").write_text(json.dumps(
            {"obj_name": obj_name, "obj_model_path": f"/data/object_models/{mesh_path}"}))
        truth[sid] = {"local_aa": local_aa, "positions": pos, "global_r": glob,
                      "object_transforms": transforms}
    (root / "action_labels.json").write_text(json.dumps({sid: label for sid in sequence_ids}))
    return truth


# The Z-up -> Y-up matrix, written out here on purpose (not imported from the
# loader) so fixtures built with it can catch a wrong constant in datasets/interhuman.py.
INTERHUMAN_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def interhuman_person_rows(local_r: np.ndarray, root_pos_y: np.ndarray, seed: int = 0,
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Processed InterHuman rows (T, 492), Z up, from Y-up local rotations (T, 22, 3, 3).

    Returns:
        (rows (T, 492), Y-up global rotations (T, 22, 3, 3), Y-up positions (T, 22, 3)).
    """
    rng = np.random.default_rng(seed)
    t = len(local_r)
    glob, pos = forward_kinematics(local_r, root_pos_y, REST_OFFSETS)
    pos_z = pos @ INTERHUMAN_Z_UP_TO_Y_UP  # p_z = Cᵀ p_y, as row vectors
    extra_joints = rng.normal(0.0, 0.5, (t, 62 - NUM_JOINTS, 3))
    hands = R2six(A2R(rng.normal(0.0, 0.3, (t, 30, 3))))
    rows = np.concatenate([pos_z.reshape(t, -1), extra_joints.reshape(t, -1),
                           R2six(local_r[:, 1:]).reshape(t, -1), hands.reshape(t, -1)], axis=1)
    return rows, glob, pos


def write_interhuman_root(root, ids=("1", "2", "3", "4"), num_frames: int = 8, seed: int = 0,
                          raw_ids=None, splits=None, ignore=()) -> dict:
    """A minimal InterHuman root: processed motions, optional raw pkls, annots, split lists.

    Args:
        raw_ids: ids that get a ``motions/<id>.pkl`` (default: all).
        splits: ``{"train": [...], "val": [...], "test": [...]}`` (default: ids round-robin).
        ignore: ids written to ``ignore_list.txt``.

    Returns:
        ``{id: {"positions" (2, T, 22, 3) Y up floored, "global_r" (2, T, 22, 3, 3) Y up}}``.
    """
    import pickle
    from pathlib import Path

    from sketch2colab.datasets.rotations import R2A

    root = Path(root)
    raw_ids = ids if raw_ids is None else raw_ids
    if splits is None:
        splits = {name: list(ids[i::3]) for i, name in enumerate(("train", "val", "test"))}
    for sub in ("motions_processed/person1", "motions_processed/person2", "motions", "annots"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    truth = {}
    for sid in ids:
        raw, globs, positions = {}, [], []
        for h in range(2):
            local_aa = rng.normal(0.0, 0.3, (num_frames, NUM_JOINTS, 3))
            local_r = A2R(local_aa)
            local_r[:, 0] = yaw_rotation(rng.uniform(-np.pi, np.pi, num_frames)) @ local_r[:, 0]
            root_pos = rng.normal(0.0, 1.0, (num_frames, 3)) + [0.0, 1.0, 0.0]
            rows, glob, pos = interhuman_person_rows(local_r, root_pos, seed=h)
            np.save(root / "motions_processed" / f"person{h + 1}" / f"{sid}.npy", rows)
            raw[f"person{h + 1}"] = {
                "trans": root_pos @ INTERHUMAN_Z_UP_TO_Y_UP,
                "root_orient": R2A(INTERHUMAN_Z_UP_TO_Y_UP.T @ local_r[:, 0]),
                "pose_body": R2A(local_r[:, 1:]).reshape(num_frames, 63),
                "betas": np.zeros(10)}
            globs.append(glob)
            positions.append(pos)
        if sid in raw_ids:
            with open(root / "motions" / f"{sid}.pkl", "wb") as handle:
                pickle.dump(raw, handle)
        (root / "annots" / f"{sid}.txt").write_text(
            f"two people greet {sid}\nthey shake hands\none waves at the other\n")
        positions = np.stack(positions)
        positions[..., 1] -= positions[..., 1].min()
        truth[sid] = {"positions": positions, "global_r": np.stack(globs)}
    for name in ("train", "val", "test"):
        (root / f"{name}.txt").write_text("".join(f"{i}\n" for i in splits.get(name, ())))
    (root / "ignore_list.txt").write_text("".join(f"{i}\n" for i in ignore))
    return truth


def make_energy_batch(clips: int = 2, num_frames: int = 16, humans: int = 2, objects: int = 1,
                      keyframes: int = 3, dtype=None, seed: int = 0) -> dict:
    """Batched torch inputs of the guidance energies, built from ``make_clip`` ground truth.

    Storyboard conditions are the exact projections of the ground truth (keyposes at
    ``keyframes`` locations, the last one padded out; trajectories of the pelvis and both
    wrists with a break after their first third and one padded vertex), the lifted 3D
    proxies are the 3D ground truth, and the camera looks along −Z from (0, 1, 6).
    Object SDF grids are the analytic box SDF of ``make_box_asset`` on a 9³ grid.
    """
    import torch

    from sketch2colab.models.energies.normalization import keyframe_frame_index, scale_3d
    from sketch2colab.storyboard.camera import project_points

    dtype = dtype or torch.float64
    data = [make_clip(num_frames, humans, objects, seed=seed + c, clip_id=f"clip-{c:03d}")
            for c in range(clips)]
    pos = torch.tensor(np.stack([d.positions for d in data]), dtype=dtype)  # (B, H, N, 22, 3)
    rot6 = torch.tensor(np.stack([d.rotations_6d for d in data]), dtype=dtype)
    poses = torch.tensor(np.stack([d.object_poses for d in data]), dtype=dtype)
    anchors = torch.tensor(np.stack([d.object_anchors for d in data]), dtype=dtype)
    intr = torch.tensor([[500.0, 0, 256], [0, 500.0, 256], [0, 0, 1]], dtype=dtype)
    w2c = torch.eye(4, dtype=dtype)
    w2c[:3, :3] = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]], dtype=dtype)
    w2c[:3, 3] = -(w2c[:3, :3] @ torch.tensor([0.0, 1.0, 6.0], dtype=dtype))
    intr, w2c = intr.expand(clips, 3, 3).clone(), w2c.expand(clips, 4, 4).clone()
    locations = torch.linspace(0, num_frames, keyframes, dtype=dtype).expand(clips, -1).clone()
    kf_mask = torch.ones(clips, keyframes, dtype=torch.bool)
    kf_mask[:, -1] = False
    frames = keyframe_frame_index(locations, num_frames)
    batch = torch.arange(clips)[:, None]
    kp3 = pos.transpose(1, 2)[batch, frames]  # (B, K, H, 22, 3)
    kp2 = project_points(kp3.reshape(clips, -1, 3), intr, w2c).reshape(*kp3.shape[:-1], 2)
    joints = torch.tensor([0, 20, 21]).expand(clips, humans, 3).clone()  # (B, H, Jt)
    paths3 = pos.transpose(2, 3)[:, :, [0, 20, 21]]  # (B, H, Jt, N, 3)
    paths2 = project_points(paths3.reshape(clips, -1, 3), intr, w2c).reshape(
        *paths3.shape[:-1], 2)
    seg_mask = torch.ones(clips, humans, 3, num_frames, dtype=torch.bool)
    seg_mask[..., num_frames // 3] = False  # a break between two strokes
    seg_mask[..., -1] = False  # the padding vertex
    intervals = torch.tensor([1.0, num_frames - 2], dtype=dtype).expand(clips, humans, 3, 2)
    extents = torch.tensor([0.6, 0.4, 0.4], dtype=dtype)
    axes = [torch.linspace(-0.45, 0.45, 9, dtype=dtype)] * 3
    gz, gy, gx = torch.meshgrid(*axes, indexing="ij")
    grid_points = torch.stack([gx, gy, gz], -1)  # (D, H, W, 3) x, y, z
    q = grid_points.abs() - extents / 2
    box = q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)  # analytic box SDF
    asset = make_box_asset()
    surface = torch.tensor(asset.vertices, dtype=dtype)
    return dict(
        positions=pos, rotations_6d=rot6, object_poses=poses, anchors=anchors,
        intrinsics=intr, world_to_camera=w2c, locations=locations, keyframe_mask=kf_mask,
        keyposes_2d=kp2, keyposes_3d=kp3, joint_mask=torch.ones(kp2.shape[:-1], dtype=torch.bool),
        joints=joints, polylines=torch.cat([paths2, paths2[..., -1:, :]], -2),  # + 1 padding vertex
        lifted_paths=torch.cat([paths3, paths3[..., -1:, :]], -2), segment_mask=seg_mask,
        intervals=intervals.clone(), trajectory_mask=torch.ones(clips, humans, 3, dtype=torch.bool),
        s_3d=scale_3d(pos), s_2d=torch.full((clips,), 300.0, dtype=dtype),
        sdf_values=box.expand(clips, objects, 9, 9, 9).clone(),
        sdf_origin=torch.full((clips, objects, 3), -0.45, dtype=dtype),
        sdf_voxel=torch.full((clips, objects), 0.1125, dtype=dtype),
        object_points=surface.expand(clips, objects, -1, 3).clone(),
    )


def make_sb_motion_folder(root, clips_per_shard=((("train", 0), 3), (("val", 0), 2)),
                          num_frames: int = 30, objects: int = 1):
    """A tiny motion shard folder for the storyboard stage: shards of ``make_clip`` clips.

    Args:
        root: folder to write.
        clips_per_shard: ((split, shard index), clip count) pairs.
        num_frames, objects: passed to ``make_clip``.

    Returns:
        the folder's Path; clip ids are ``<split>-<index>-<i>``.
    """
    from pathlib import Path

    from sketch2colab.datasets.motion_shards import write_motion_shard
    from sketch2colab.datasets.object_table import build_object_record, write_object_table
    from sketch2colab.datasets.shard_folder import (FORMAT_VERSIONS, OBJECTS_PATH, FolderInfo,
                                                    shard_path, write_info)

    root = Path(root)
    rows = {}
    for (split, index), count in clips_per_shard:
        clips = [make_clip(num_frames=num_frames, objects=objects, seed=10 * index + i,
                           clip_id=f"{split}-{index}-{i}", speed=0.3 + 0.2 * i).replace(split=split)
                 for i in range(count)]
        write_motion_shard(clips, shard_path(root, split, index))
        rows[split] = rows.get(split, 0) + count
    write_object_table([build_object_record(make_box_asset(), resolution=4)], root / OBJECTS_PATH)
    write_info(root, FolderInfo(kind="motion", format_version=FORMAT_VERSIONS["motion"],
                                stage="test", code_version="0", fps=30.0, rows_per_split=rows))
    return root


class FakeSequenceSource:
    """An in-memory :class:`SequenceSource` over factory clips (for ingest tests).

    ``bad_ids`` raise ``InputFormatError`` when loaded, as a loader does for a broken file;
    ``load_counts`` records how often each id was loaded (resume tests).
    """

    def __init__(self, sequences, objects, dataset="fake", fps=30.0, bad_ids=(), scan_skips=()):
        self.dataset, self.fps, self.root = dataset, fps, f"<memory:{dataset}>"
        self._sequences, self._objects = dict(sequences), dict(objects)
        self._bad, self._scan_skips = set(bad_ids), list(scan_skips)
        self.load_counts: dict[str, int] = {}

    def sequence_ids(self):
        return sorted(set(self._sequences) | self._bad)

    def load_sequence(self, source_id):
        from sketch2colab.datasets.errors import InputFormatError
        self.load_counts[source_id] = self.load_counts.get(source_id, 0) + 1
        if source_id in self._bad:
            raise InputFormatError(f"{self.root}/{source_id}.npz: transl contains NaN")
        return self._sequences[source_id]

    def objects(self):
        return dict(self._objects)

    def scan_skips(self):
        return list(self._scan_skips)


def make_source(num_sequences: int = 4, num_frames: int = 40, bad_ids=(), dataset: str = "fake",
                splits=("train", "train", "val", "test"), seed: int = 0) -> FakeSequenceSource:
    """A fake source of ``num_sequences`` two-person + box sequences named ``seq000``...

    Splits cycle through ``splits``; sequence i has ``num_frames + 7 * i`` frames and its
    pair faces a different yaw (so canonicalisation has work to do).
    """
    from sketch2colab.datasets.canonicalize import transform_clip
    sequences = {}
    for i in range(num_sequences):
        sid = f"seq{i:03d}"
        clip = make_clip(num_frames + 7 * i, seed=seed + i, clip_id=sid, fps=30.0)
        clip = transform_clip(clip, yaw_rotation(0.7 * i + 0.3), np.array([i, 0.05 * i, -i]))
        sequences[sid] = clip.replace(split=splits[i % len(splits)], dataset=dataset,
                                      action=f"act{i % 2}", text=f"two people, take {i}")
    asset = make_box_asset()
    return FakeSequenceSource(sequences, {asset.name: asset}, dataset=dataset, bad_ids=bad_ids)


def assert_storyboards_equal(a, b) -> None:
    """Field-by-field equality of two Storyboards (arrays exactly, dtypes included)."""
    import dataclasses as _dc

    def same(x, y, where):
        if _dc.is_dataclass(x):
            assert type(x) is type(y), where
            for f in _dc.fields(x):
                same(getattr(x, f.name), getattr(y, f.name), f"{where}.{f.name}")
        elif isinstance(x, (tuple, list)):
            assert len(x) == len(y), f"{where}: {len(x)} != {len(y)}"
            for i, (p, q) in enumerate(zip(x, y)):
                same(p, q, f"{where}[{i}]")
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            x, y = np.asarray(x), np.asarray(y)
            assert x.shape == y.shape, f"{where}: shape {x.shape} != {y.shape}"
            assert x.dtype.kind == y.dtype.kind, f"{where}: dtype {x.dtype} != {y.dtype}"
            np.testing.assert_array_equal(x, y, err_msg=where)
        else:
            assert x == y, f"{where}: {x!r} != {y!r}"

    same(a, b, "storyboard")


def make_training_folders(root, num_train: int = 6, num_val: int = 3, num_frames: int = 16,
                          with_storyboards: bool = True):
    """Motion (and storyboard) shard folders of ``make_clip`` clips under ``root``, written with
    the real shard writers. Returns (motion_dir, storyboard_dir or None) as Paths.
    """
    from pathlib import Path

    from sketch2colab.datasets.motion_shards import write_motion_shard
    from sketch2colab.datasets.shard_folder import FORMAT_VERSIONS, FolderInfo, shard_path, write_info
    from sketch2colab.storyboard.shards import write_storyboard_shard

    root = Path(root)
    motion, sb_dir = root / "motion", root / "storyboards"
    for kind, folder in (("motion", motion), ("storyboard", sb_dir)):
        if kind == "storyboard" and not with_storyboards:
            continue
        write_info(folder, FolderInfo(kind=kind, format_version=FORMAT_VERSIONS[kind], stage="factory",
                                      code_version="0"))
    for split, count, base in (("train", num_train, 0), ("val", num_val, 100)):
        clips = [make_clip(num_frames=num_frames, seed=base + i, clip_id=f"{split}-{i:03d}",
                           speed=0.5 + 0.15 * i).replace(split=split) for i in range(count)]
        write_motion_shard(clips, shard_path(motion, split, 0))
        if with_storyboards:
            sbs = [make_storyboard(c, seed=base + i) for i, c in enumerate(clips)]
            write_storyboard_shard(shard_path(sb_dir, split, 0), sbs, [split] * len(sbs))
    return motion, (sb_dir if with_storyboards else None)


def make_still_clip(num_frames: int = 60, humans: int = 2, objects: int = 1, fps: float = 30.0,
                    clip_id: str = "still-000") -> MotionClip:
    """Rest-pose people standing still (feet on y = 0), human 0 at z = -0.6 facing +Z, human 1
    at z = +0.6 facing -Z, and static boxes (extents 0.6 × 0.4 × 0.4) at (0, 1, 0).

    A clean base for constructed-event tests: edit ``positions`` with ``clip.replace``
    (``rotations_6d`` are identity placeholders; only positions are meaningful).
    """
    lift = -REST_POSE[:, 1].min()
    bodies = []
    for h in range(humans):
        body = REST_POSE + [0.0, lift, 0.0]
        if h % 2:
            body = body * [-1.0, 1.0, -1.0]  # yaw by pi
        bodies.append(body + [0.0, 0.0, -0.6 if h % 2 == 0 else 0.6])
    positions = np.repeat(np.stack(bodies)[:, None], num_frames, 1)           # (H, N, 22, 3)
    rotations = np.zeros((humans, num_frames, NUM_JOINTS, 6))
    rotations[..., [0, 3]] = 1.0                                               # identity, 6D
    asset = make_box_asset()
    poses = np.zeros((objects, num_frames, 7))
    poses[:, :, 1] = 1.0
    poses[:, :, 3] = 1.0
    anchors = transform_points(poses, np.repeat(asset.anchors[None], objects, 0))
    return MotionClip(clip_id=clip_id, source_id=clip_id, positions=positions, rotations_6d=rotations,
                      fps=fps, object_poses=poses, object_anchors=anchors,
                      object_names=(asset.name,) * objects, dataset="factory")


def make_training_chain(root, sequences: int = 10, clip_frames: int = 120, seed: int = 0,
                        source: str = "core4d") -> dict:
    """Motion and storyboard shard folders made by the real stages: ``s2c synth`` (``source``'s
    format, core4d or interhuman) -> ``s2c ingest`` -> ``s2c storyboard``, for the training tests.

    Clips are ``clip_frames`` long (N = 120, as every config uses) with stride ``clip_frames``
    (storyboards describe whole clips, so align-stage items equal clips). Ten sequences is the
    fewest for which the paper's 80/5/15 split gives a non-empty val split (one sequence), 30
    the fewest for two.

    Returns:
        ``{"motion": Path, "storyboard": Path}``.
    """
    from pathlib import Path

    from sketch2colab.pipelines.cli import main

    root = Path(root)
    raw, motion, sb_dir = root / "raw", root / "motion", root / "storyboard"
    steps = (["synth", "--out", str(raw), "--clips", str(sequences), "--seed", str(seed), "--format", source],
             ["ingest", "--source", source, "--root", str(raw / source), "--out", str(motion),
              "--clip-frames", str(clip_frames), "--stride", str(clip_frames), "--seed", str(seed)],
             ["storyboard", "--motion", str(motion), "--out", str(sb_dir), "--seed", str(seed)])
    for argv in steps:
        if main(argv) != 0:
            raise RuntimeError(f"s2c {' '.join(argv)} failed")
    return {"motion": motion, "storyboard": sb_dir}


def make_ground_truth_clips(root, sequences: int = 3, seed: int = 0) -> dict:
    """120-frame clips of the built-in generator with their storyboards, per format.

    ``s2c synth --format both`` -> ``s2c ingest --clip-frames 120`` (CORE4D and InterHuman
    formats) -> the storyboard synthesis of Supp. S4.1 (default config, per-clip seed = index).

    Returns:
        ``{"core4d" | "interhuman": (clips, storyboards, objects)}``; ``objects`` is the
        object table by name (empty for InterHuman).
    """
    from pathlib import Path

    from sketch2colab.datasets.motion_shards import load_motion_folder, load_motion_objects
    from sketch2colab.pipelines.cli import main
    from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard

    root = Path(root)
    if main(["synth", "--out", str(root / "raw"), "--clips", str(sequences), "--seed", str(seed),
             "--format", "both"]) != 0:
        raise RuntimeError("s2c synth failed")
    out = {}
    for source in ("core4d", "interhuman"):
        motion = root / "motion" / source
        if main(["ingest", "--source", source, "--root", str(root / "raw" / source), "--out",
                 str(motion), "--clip-frames", "120", "--stride", "120"]) != 0:
            raise RuntimeError(f"s2c ingest --source {source} failed")
        clips = list(load_motion_folder(motion))
        objects = load_motion_objects(motion) if source == "core4d" else {}
        boards = [synthesize_storyboard(c, {n: objects[n].asset for n in c.object_names},
                                        StoryboardConfig(), i) for i, c in enumerate(clips)]
        out[source] = (clips, boards, objects)
    return out


TINY_CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "tiny.toml")


def train_cli(stage: str, sets: list[str], *extra: str) -> int:
    """``s2c train STAGE --config tiny.toml [extra] --set ...`` through the CLI; its exit status."""
    from sketch2colab.pipelines.cli import main

    argv = ["train", stage, "--config", TINY_CONFIG, *extra]
    for item in sets:
        argv += ["--set", item]
    return main(argv)


def make_generated_folder(folder, clips, shift=(0.0, 0.0, 0.0), frames=None, joint=None, protocol=None,
                          split: str = "val", sampler: str = "ddpm", steps: int = 1000, seed: int = 1,
                          seconds: float = 0.1):
    """A generated-motion folder (as ``s2c sample`` writes one) holding copies of ``clips`` in
    ``split``, sample 0 each, translated by ``shift`` metres (only ``joint`` of the humans if
    given, the objects not then), cut to ``frames``; ``protocol`` (name, seed): the sampling
    record ``s2c sample --protocol`` writes; the rows' records take sampler, steps, seed, seconds."""
    from sketch2colab.datasets.generated_shards import (KIND, GenerationRecord, generated_clip_id,
                                                        write_generated_shard)
    from sketch2colab.datasets.shard_folder import FORMAT_VERSIONS, FolderInfo, shard_path, write_info

    config = {"sample": {"protocol": protocol[0], "protocol_seed": protocol[1]}} if protocol else {}
    write_info(folder, FolderInfo(kind=KIND, format_version=FORMAT_VERSIONS[KIND], stage="sample", code_version="0",
                                  config=config))
    out, records = [], []
    for c in clips:
        d = np.asarray(shift, np.float32)
        poses, positions = c.object_poses.copy(), c.positions.copy()
        if joint is None:
            poses[..., :3] += d
            positions += d
        else:
            positions[:, :, joint] += d
        gen = c.replace(clip_id=generated_clip_id(c.clip_id, 0), positions=positions, object_poses=poses,
                        object_anchors=c.object_anchors + (d if joint is None else 0.0))
        if frames is not None:
            gen = gen.window(0, frames, gen.clip_id)
        out.append(gen)
        records.append(GenerationRecord(gen.clip_id, c.clip_id, 0, seed, sampler, steps, 1.6, seconds,
                                        np.zeros((0, 0))))
    write_generated_shard(shard_path(folder, split, 0), out, records)
    return folder
