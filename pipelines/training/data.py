"""One training loader for every stage: motion shards joined with storyboard shards by clip id.

Items are fixed-length windows of a clip: normalised per-entity features (``models/features``)
plus the raw fields metrics need and, when a storyboard folder is given, the storyboard
conditions as arrays (keyposes, resampled trajectories, silhouettes, camera).
:func:`collate_batch` pads entities to the model's fixed slots (V = H + O, humans first) and
keyframes to the batch maximum, with masks.

Normalisation uses :class:`FeatureStats` computed on the training windows (the stats travel in
every checkpoint, so later stages and the frozen decoder normalise identically).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset, DistributedSampler

from sketch2colab.datasets.anchors import NUM_ANCHORS
from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS
from sketch2colab.models.evaluator_text import clip_text
from sketch2colab.models.features import (FeatureStats, human_features, object_features,
                                          pack_entities)
from sketch2colab.storyboard.types import Storyboard


@dataclass(frozen=True)
class DataConfig:
    """Where the shards are and how windows and storyboard arrays are cut.

    One motion folder: ``motion_dir`` (+ ``storyboard_dir``). Several at once (the paper's
    CORE4D + InterHuman union, Tables S2 / S4): ``motion_dirs`` (+ ``storyboard_dirs``, paired
    by position); a split is then the union of the folders' splits. Set one form, not both.

    Attributes:
        motion_dir: a motion shard folder (``s2c ingest``).
        storyboard_dir: a storyboard shard folder (``s2c storyboard``); "" for motion only.
        motion_dirs: several motion shard folders, read together.
        storyboard_dirs: their storyboard folders, one per motion folder (or none).
        clip_frames: N, frames of a whole clip: what storyboard stages train on (one clip =
            one item, clips of another length are left out), what the VQ-VAE is evaluated on
            and what its latent statistics are computed over. 120 in every config (Table S6).
        window_frames: frames per VQ-VAE training window (<= clip_frames), cut from the clips
            every ``window_stride`` frames and at the clip's end, so the windows cover the
            world-position range of whole clips.
        window_stride: frames between window starts (motion-only stages).
        trajectory_points: P, points each trajectory polyline is resampled to.
        silhouette_size: side the object silhouettes are resized to, pixels.
    """

    motion_dir: str = ""
    storyboard_dir: str = ""
    motion_dirs: tuple[str, ...] = ()
    storyboard_dirs: tuple[str, ...] = ()
    clip_frames: int = 120
    window_frames: int = 120
    window_stride: int = 30
    trajectory_points: int = 32
    silhouette_size: int = 32

    def __post_init__(self) -> None:
        for name in ("clip_frames", "window_frames", "window_stride", "trajectory_points", "silhouette_size"):
            if getattr(self, name) < 2:
                raise ConfigError(f"data.{name} must be >= 2, got {getattr(self, name)}")
        if self.window_frames > self.clip_frames:
            raise ConfigError(f"data.window_frames ({self.window_frames}) must be <= data.clip_frames "
                              f"({self.clip_frames}): VQ-VAE windows are cut from whole clips")
        for name in ("motion_dirs", "storyboard_dirs"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise ConfigError(f"data.{name} must be a list of folder names, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        if self.motion_dirs and (self.motion_dir or self.storyboard_dir):
            raise ConfigError("set either data.motion_dir (+ storyboard_dir) or data.motion_dirs "
                              f"(+ storyboard_dirs), not both; got motion_dir={self.motion_dir!r}, "
                              f"motion_dirs={list(self.motion_dirs)}")
        if self.storyboard_dirs and len(self.storyboard_dirs) != len(self.motion_dirs):
            raise ConfigError(f"data.storyboard_dirs needs one folder per data.motion_dirs entry, got "
                              f"{len(self.storyboard_dirs)} for {len(self.motion_dirs)}")

    @property
    def folders(self) -> tuple[tuple[str, str], ...]:
        """(motion folder, storyboard folder or "") pairs, one per source."""
        if self.motion_dirs:
            return tuple(zip(self.motion_dirs, self.storyboard_dirs or ("",) * len(self.motion_dirs)))
        return ((self.motion_dir, self.storyboard_dir),)


def resample_polyline(points: np.ndarray, num: int, reference: np.ndarray | None = None) -> np.ndarray:
    """Resample a polyline to ``num`` points equally spaced in arc length.

    Args:
        points: (L, C) vertices, L >= 1.
        num: output count.
        reference: optional (L, C') polyline whose arc length parameterises ``points``
            (the 3D points of a trajectory are spaced by its clean 2D polyline).

    Returns:
        (num, C) float32.
    """
    ref = points if reference is None else reference
    seg = np.linalg.norm(np.diff(ref, axis=0), axis=-1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if len(points) == 1 or s[-1] <= 1e-9:
        s = np.linspace(0.0, 1.0, len(points))
    target = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(target, s, points[:, c]) for c in range(points.shape[1])], -1).astype(np.float32)


def _resize_masks(masks: np.ndarray, size: int) -> np.ndarray:
    """(..., Hs, Ws) uint8 -> (..., size, size) float32 in [0, 1] (area resampling)."""
    import cv2

    flat = masks.reshape(-1, *masks.shape[-2:])
    out = [cv2.resize(m, (size, size), interpolation=cv2.INTER_AREA) for m in flat]
    return (np.stack(out) if out else np.zeros((0, size, size))).reshape(*masks.shape[:-2], size, size).astype(np.float32) / 255.0


def camera_arrays(sb: Storyboard) -> dict[str, np.ndarray]:
    """The storyboard camera as arrays: intrinsics (3, 3), world_to_camera (4, 4), orthographic ()."""
    return {"intrinsics": np.asarray(sb.camera.intrinsics, np.float32),
            "world_to_camera": np.asarray(sb.camera.world_to_camera, np.float32),
            "orthographic": np.array(sb.camera.model == "orthographic")}


def storyboard_arrays(sb: Storyboard, clip: MotionClip, cfg: DataConfig, max_humans: int) -> dict[str, np.ndarray]:
    """Storyboard conditions of one clip as arrays (keyframe axis K unpadded).

    Returns:
        kf_2d (K, H, 22, 2) px, kf_3d (K, H, 22, 3) m, kf_vis (K, H, 22), kf_time (K,) in
        [0, 1]; tr_2d (S, P, 2) px and tr_3d (S, P, 3) m with tr_mask (S,) and tr_interval
        (S, 2) (the active interval [n_beg, n_end], frames), S = max_humans *
        len(TRAJECTORY_JOINTS) slots ordered (human, joint); sil (O, K, s, s) in [0, 1];
        obj_3d (O, K, 7 + 3 K_o) object pose and anchors at the keyframes; the camera.
    """
    p, joints = cfg.trajectory_points, list(TRAJECTORY_JOINTS)
    slots = max_humans * len(joints)
    tr_2d, tr_3d = np.zeros((slots, p, 2), np.float32), np.zeros((slots, p, 3), np.float32)
    tr_mask, tr_interval = np.zeros(slots, bool), np.zeros((slots, 2), np.float32)
    last = max(clip.num_frames - 1, 1)
    for traj in sb.trajectories:
        if traj.joint not in joints or traj.human >= max_humans or len(traj.clean) == 0:
            continue
        slot = traj.human * len(joints) + joints.index(traj.joint)
        drawn = np.concatenate(traj.strokes) if traj.strokes else traj.clean
        tr_2d[slot] = resample_polyline(np.asarray(drawn, np.float64), p)
        tr_3d[slot] = resample_polyline(np.asarray(traj.points_3d, np.float64), p,
                                        reference=np.asarray(traj.clean, np.float64))
        tr_mask[slot] = True
        tr_interval[slot] = traj.active_interval
    frames = np.asarray(sb.keyframe_frames, np.int64)
    obj = object_features(torch.from_numpy(clip.object_poses[:, frames]),
                          torch.from_numpy(clip.object_anchors[:, frames])).numpy()
    return {"kf_2d": np.asarray(sb.keyposes_2d, np.float32), "kf_3d": np.asarray(sb.keyposes_3d, np.float32),
            "kf_vis": np.asarray(sb.keypose_visibility, bool),
            "kf_time": frames.astype(np.float32) / last,
            "tr_2d": tr_2d, "tr_3d": tr_3d, "tr_mask": tr_mask, "tr_interval": tr_interval,
            "sil": _resize_masks(np.asarray(sb.silhouettes, np.uint8), cfg.silhouette_size),
            "obj_3d": obj.astype(np.float32), **camera_arrays(sb)}


def _raw_features(clip: MotionClip) -> tuple[np.ndarray, np.ndarray]:
    # torch.tensor copies: clip arrays read from shards are read-only
    hum = human_features(torch.tensor(clip.positions), torch.tensor(clip.rotations_6d), clip.fps)
    obj = object_features(torch.tensor(clip.object_poses), torch.tensor(clip.object_anchors))
    return hum.numpy(), obj.numpy()


def compute_feature_stats(clips: Sequence[MotionClip]) -> FeatureStats:
    """Per-channel mean/std over every frame of ``clips`` (the training split)."""
    if not clips:
        raise InputFormatError("no training clips to compute feature statistics from")
    hum, obj = zip(*(_raw_features(c) for c in clips))
    return FeatureStats.from_features(np.concatenate([h.reshape(-1, h.shape[-1]) for h in hum]),
                                      np.concatenate([o.reshape(-1, o.shape[-1]) for o in obj]))


def window_starts(num_frames: int, window: int, stride: int) -> list[int]:
    """Starts of ``window``-frame windows every ``stride`` frames plus one ending at the last frame."""
    if num_frames < window:
        return []
    starts = list(range(0, num_frames - window + 1, stride))
    return starts if starts[-1] == num_frames - window else starts + [num_frames - window]


class MotionWindowDataset(Dataset):
    """Fixed-length windows of clips, optionally joined with their storyboards.

    Without storyboards every window ``[s, s + W)`` with s a multiple of ``window_stride``
    is an item, plus the window that ends at the clip's last frame (so every frame and the
    whole world-position range of the clip is covered). With storyboards (which describe
    whole clips) a clip is one item and must have exactly ``clip_frames`` frames; clips
    without a storyboard are dropped.

    Args:
        window_frames: W (default: ``cfg.clip_frames`` with storyboards, else ``cfg.window_frames``).
    """

    def __init__(self, clips: Sequence[MotionClip], stats: FeatureStats, cfg: DataConfig,
                 max_humans: int, max_objects: int,
                 storyboards: Mapping[str, Storyboard] | None = None, window_frames: int | None = None) -> None:
        self.cfg, self.stats, self.storyboards = cfg, stats, storyboards
        self.max_humans, self.max_objects = max_humans, max_objects
        n = self.window_frames = window_frames or (cfg.clip_frames if storyboards is not None else cfg.window_frames)
        if storyboards is not None:
            clips = [c for c in clips if c.clip_id in storyboards and c.num_frames == n]
        self.clips = list(clips)
        for c in self.clips:
            if c.num_humans > max_humans or c.num_objects > max_objects:
                raise InputFormatError(f"clip {c.clip_id!r} has {c.num_humans} humans / {c.num_objects} "
                                       f"objects; raise model.max_humans / max_objects")
        starts = (lambda c: [0]) if storyboards is not None else (lambda c: window_starts(c.num_frames, n,
                                                                                            cfg.window_stride))
        self.windows = [(i, s) for i, c in enumerate(self.clips) for s in starts(c)]
        self._features = [_raw_features(c) for c in self.clips]
        self._boards: dict[int, dict[str, np.ndarray]] = {}  # storyboard arrays per clip, made on first use

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> dict:
        ci, start = self.windows[index]
        clip, (hum, obj) = self.clips[ci], self._features[ci]
        sl = slice(start, start + self.window_frames)
        item = {
            "clip_id": clip.clip_id, "start": start, "text": clip_text(clip),
            "human_features": (hum[:, sl] - self.stats.human_mean) / self.stats.human_std,
            "object_features": (obj[:, sl] - self.stats.object_mean) / self.stats.object_std,
            "positions": clip.positions[:, sl], "object_poses": clip.object_poses[:, sl],
            "object_anchors": clip.object_anchors[:, sl],
        }
        if self.storyboards is not None:
            item.update(self._storyboard_arrays(ci))
        return item

    def _storyboard_arrays(self, ci: int) -> dict[str, np.ndarray]:
        """:func:`storyboard_arrays` of clip ``ci``, made once: they depend on nothing but the clip
        and its storyboard (resampling the polylines was most of an item's cost), and are
        read-only (``collate_batch`` copies them into the batch)."""
        arrays = self._boards.get(ci)
        if arrays is None:
            clip = self.clips[ci]
            arrays = storyboard_arrays(self.storyboards[clip.clip_id], clip, self.cfg, self.max_humans)
            for a in arrays.values():
                a.setflags(write=False)
            self._boards[ci] = arrays
        return arrays


def why_no_items(dataset: MotionWindowDataset, split: str) -> str:
    """Why ``dataset`` (of ``split``) has no windows, and what to change, in one sentence.

    Storyboard datasets take whole clips of exactly ``clip_frames`` frames; motion-only ones
    take windows of ``window_frames`` out of longer clips. The common cause is a motion folder
    ingested with another ``--clip-frames`` than the config's window (the paper config's
    N = 120 on clips made for the tiny config).
    """
    cfg, n = dataset.cfg, dataset.window_frames
    if dataset.storyboards is not None:
        lengths = sorted({sb.num_frames for sb in dataset.storyboards.values()})
        if not lengths:
            return (f"{cfg.storyboard_dir} has no storyboards in its {split} split "
                    f"(s2c info {cfg.storyboard_dir})")
        if n not in lengths:
            return (f"its storyboards are of {'/'.join(map(str, lengths))}-frame clips, and this stage "
                    f"trains on whole clips of exactly data.clip_frames = {n} frames; ingest again "
                    f"with --clip-frames {n} and re-run s2c storyboard, or set "
                    f"--set data.clip_frames={lengths[-1]}")
        return (f"none of the {split} storyboards of {n}-frame clips has its clip in "
                f"{cfg.motion_dir}; pass the motion folder the storyboards were made from")
    lengths = sorted({c.num_frames for c in dataset.clips})
    if not lengths:
        return f"{cfg.motion_dir} has no {split} clips (s2c info {cfg.motion_dir})"
    return (f"its {len(dataset.clips)} clips are {'/'.join(map(str, lengths))} frames long, shorter "
            f"than one window of data.window_frames = {n} frames; ingest again with "
            f"--clip-frames {n} (or more), or set --set data.window_frames={lengths[-1]}")


def _pad_axis(arrays: list[np.ndarray], axis: int, size: int) -> np.ndarray:
    """Stack arrays after zero-padding ``axis`` to ``size`` (into one preallocated array)."""
    shape = list(arrays[0].shape)
    shape[axis] = size
    out = np.zeros((len(arrays), *shape), dtype=np.result_type(*arrays))
    for i, a in enumerate(arrays):
        if a.shape[:axis] + a.shape[axis + 1:] != arrays[0].shape[:axis] + arrays[0].shape[axis + 1:]:
            raise ValueError(f"arrays differ beyond axis {axis}: {a.shape} vs {arrays[0].shape}")
        index = [slice(None)] * a.ndim
        index[axis] = slice(0, a.shape[axis])
        out[(i, *index)] = a
    return out


def collate_batch(items: list[dict], max_humans: int, max_objects: int) -> dict:
    """Stack items, padding entities to the slots and keyframes to the batch maximum.

    Returns clip_id and text (B,) lists (the clip's text or action label, for the optional text
    route) and tensors: features (B, V, N, D), entity_mask (B, V); positions (B, H, N, 22, 3),
    object_poses (B, O, N, 7), object_anchors (B, O, N, K_o, 3); with storyboards also
    kf_* (B, K, H, ...), kf_mask (B, K), tr_* (B, S, ...), sil (B, O, K, s, s), obj_3d
    (B, O, K, D_o), obj_mask (B, O), intrinsics, world_to_camera, orthographic.
    """
    packed = [pack_entities(torch.from_numpy(np.ascontiguousarray(it["human_features"])),
                            torch.from_numpy(np.ascontiguousarray(it["object_features"])),
                            max_humans, max_objects) for it in items]
    batch = {"clip_id": [it["clip_id"] for it in items], "text": [it["text"] for it in items],
             "start": torch.tensor([it["start"] for it in items]),
             "features": torch.stack([f for f, _ in packed]).float(),
             "entity_mask": torch.stack([m for _, m in packed])}
    batch["positions"] = torch.from_numpy(_pad_axis([it["positions"] for it in items], 0, max_humans))
    batch["object_poses"] = torch.from_numpy(_pad_axis([it["object_poses"] for it in items], 0, max_objects))
    # clips without objects store K_o = 0 anchors: pad every clip to NUM_ANCHORS
    anchors = [np.pad(a, ((0, 0), (0, 0), (0, NUM_ANCHORS - a.shape[2]), (0, 0))) for a in
               (it["object_anchors"] for it in items)]
    batch["object_anchors"] = torch.from_numpy(_pad_axis(anchors, 0, max_objects))
    if "kf_2d" in items[0]:
        batch.update(_collate_storyboards(items, max_humans, max_objects))
    return batch


def _collate_storyboards(items: list[dict], max_humans: int, max_objects: int) -> dict:
    k = max(it["kf_2d"].shape[0] for it in items)
    out = {}
    for name in ("kf_2d", "kf_3d", "kf_vis"):
        padded = [_pad_axis([it[name]], 1, max_humans)[0] for it in items]
        out[name] = torch.from_numpy(_pad_axis(padded, 0, k))
    out["kf_time"] = torch.from_numpy(_pad_axis([it["kf_time"] for it in items], 0, k))
    out["kf_mask"] = torch.stack([torch.arange(k) < it["kf_2d"].shape[0] for it in items])
    out["kf_human_mask"] = torch.stack([torch.arange(max_humans) < it["kf_2d"].shape[1] for it in items])
    for name in ("tr_2d", "tr_3d", "tr_mask", "tr_interval", "intrinsics", "world_to_camera", "orthographic"):
        out[name] = torch.from_numpy(np.stack([it[name] for it in items]))
    for name in ("sil", "obj_3d"):
        padded = [_pad_axis([it[name]], 1, k)[0] for it in items]
        out[name] = torch.from_numpy(_pad_axis(padded, 0, max_objects)).float()
    out["obj_mask"] = torch.stack([torch.arange(max_objects) < it["sil"].shape[0] for it in items])
    return out


#: the keyframe axis K of each collated storyboard tensor (padded to the batch's largest K)
KEYFRAME_AXIS = {"kf_2d": 1, "kf_3d": 1, "kf_vis": 1, "kf_time": 1, "kf_mask": 1, "sil": 2, "obj_3d": 2}


def batch_row(batch: dict, i: int) -> dict:
    """Clip ``i`` of a collated batch as ``collate_batch`` of that item alone gives it: every
    tensor and list cut to ``[i:i + 1]``, the keyframe axis to the clip's own keyframe count."""
    k = int(batch["kf_mask"][i].sum()) if "kf_mask" in batch else None
    row = {}
    for name, value in batch.items():
        if isinstance(value, (torch.Tensor, list, tuple)):
            value = value[i:i + 1]
        if k is not None and name in KEYFRAME_AXIS:
            value = value.narrow(KEYFRAME_AXIS[name], 0, k)
        row[name] = value
    return row


class ResumableSampler(DistributedSampler):
    """DistributedSampler (one replica when not distributed) that can start mid-epoch.

    The order of an epoch depends only on (seed, epoch), so a resumed run that calls
    ``set_epoch(e)`` and ``set_start(i)`` sees exactly the items an uninterrupted run would.
    """

    def __init__(self, dataset: Dataset, seed: int, shuffle: bool = True, num_replicas: int = 1,
                 rank: int = 0, drop_last: bool = False) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=drop_last)
        self.start = 0

    def set_start(self, start: int) -> None:
        """Skip the first ``start`` indices of this rank's epoch order (once)."""
        self.start = start

    def __iter__(self) -> Iterator[int]:
        indices = list(super().__iter__())[self.start:]
        self.start = 0
        return iter(indices)

    def __len__(self) -> int:
        return self.num_samples - self.start


def read_split(cfg: DataConfig, split: str, with_storyboards: bool) -> tuple[list[MotionClip], dict | None]:
    """Clips of one split from every motion folder of ``cfg`` and, if asked, their storyboards by clip id."""
    clips: list[MotionClip] = []
    boards: dict[str, Storyboard] | None = {} if with_storyboards else None
    for motion_dir, storyboard_dir in cfg.folders:
        more, more_boards = _read_folder(motion_dir, storyboard_dir, split, with_storyboards)
        clips += more
        if boards is not None:
            boards.update(more_boards)
    ids = [c.clip_id for c in clips]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})[:3]
        raise InputFormatError(f"clip ids {dup} appear in more than one of data.motion_dirs "
                               f"{[m for m, _ in cfg.folders]}; list each motion folder once")
    return clips, boards


def _read_folder(motion_dir: str, storyboard_dir: str, split: str,
                 with_storyboards: bool) -> tuple[list[MotionClip], dict]:
    from sketch2colab.datasets.motion_shards import load_motion_folder

    if not motion_dir:
        raise ConfigError("data.motion_dir is not set; pass --set data.motion_dir=MOTION_DIR "
                          "(or data.motion_dirs=[...] for several folders)")
    if not Path(motion_dir).is_dir():
        raise InputFormatError(f"{motion_dir}: motion folder not found; run `s2c ingest` first")
    clips = list(load_motion_folder(motion_dir, split))
    if not with_storyboards:
        return clips, {}
    if not storyboard_dir:
        raise ConfigError(f"no storyboard folder for motion folder {motion_dir}; pass --set "
                          "data.storyboard_dir=SB_DIR (or data.storyboard_dirs=[...], one per motion folder)")
    if not Path(storyboard_dir).is_dir():
        raise InputFormatError(f"{storyboard_dir}: storyboard folder not found; run `s2c storyboard` first")
    from sketch2colab.storyboard.shards import load_storyboard_folder

    return clips, {sb.clip_id: sb for sb in load_storyboard_folder(storyboard_dir, split)}
