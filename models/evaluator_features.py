"""Motion features of the text–motion evaluator, comparable across frame rates.

Clips come at 15 fps (CORE4D) or 30 fps (InterHuman). Before any feature is computed a clip is
**resampled to one common rate** f_c (``EvaluatorConfig.feature_fps``, 15 Hz by default, the lower
of the two, so no frame is invented): sample k sits at time t_k = k / f_c for
t_k <= (N - 1) / fps, and each field is interpolated linearly between the two nearest source
frames (a clip of 120 frames gives 120 samples at 15 fps and 60 samples of a 30 fps clip,
both spanning the clip's real duration; when fps / f_c is an integer the samples are exact
source frames). Rotations are interpolated in 6D and re-orthonormalised (Gram-Schmidt,
``six2R``); object rotations go through 6D as well (q and -q give the same 6D, so no sign
flips), back to unit quaternions with w >= 0.

Per-entity features are the latent space's (``models/features.py``: positions, global 6D
rotations, velocities in m/s at f_c, foot contacts; object pose and anchors), normalised with
:class:`~sketch2colab.models.features.FeatureStats` of the evaluator's training clips and
packed into the fixed slots (humans first, then objects).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.rotations import Q2six, R2six, six2Q, six2R
from sketch2colab.models.features import (OBJECT_WIDTH, FeatureStats, human_features, normalize, object_features,
                                          pack_entities)

_RATE_TOL = 1e-6


def resample_times(num_frames: int, fps: float, target_fps: float) -> np.ndarray:
    """Fractional source-frame positions of the samples at ``target_fps`` (K,).

    Args:
        num_frames: N, source frames.
        fps: source rate, Hz.
        target_fps: f_c, Hz.

    Returns:
        (K,) float64 positions k * fps / f_c, K = floor((N - 1) f_c / fps) + 1.
    """
    count = int(np.floor((num_frames - 1) * target_fps / fps + _RATE_TOL)) + 1
    return np.arange(count) * (fps / target_fps)


def _lerp(values: np.ndarray, where: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of ``values`` along ``axis`` at fractional indices ``where`` (K,)."""
    n = values.shape[axis]
    lo = np.clip(np.floor(where + _RATE_TOL).astype(np.int64), 0, n - 1)
    hi = np.minimum(lo + 1, n - 1)
    w = np.clip(where - lo, 0.0, 1.0)
    shape = [1] * values.ndim
    shape[axis] = len(where)
    w = w.reshape(shape)
    return np.take(values, lo, axis=axis) * (1.0 - w) + np.take(values, hi, axis=axis) * w


def resample_clip(clip: MotionClip, target_fps: float) -> dict[str, np.ndarray]:
    """A clip's fields at ``target_fps`` (see the module docstring).

    Returns:
        positions (H, K, 22, 3) m, rotations_6d (H, K, 22, 6), object_poses (O, K, 7),
        object_anchors (O, K, K_o, 3), all float32.
    """
    where = resample_times(clip.num_frames, clip.fps, target_fps)
    pos = _lerp(clip.positions.astype(np.float64), where, axis=1)
    rot = R2six(six2R(_lerp(clip.rotations_6d.astype(np.float64), where, axis=1)))
    poses = clip.object_poses.astype(np.float64)
    obj_t = _lerp(poses[..., :3], where, axis=1)
    obj_q = six2Q(_lerp(Q2six(poses[..., 3:]), where, axis=1)) if len(poses) else np.zeros((0, len(where), 4))
    anchors = _lerp(clip.object_anchors.astype(np.float64), where, axis=1)
    return {"positions": pos.astype(np.float32), "rotations_6d": rot.astype(np.float32),
            "object_poses": np.concatenate([obj_t, obj_q], -1).astype(np.float32),
            "object_anchors": anchors.astype(np.float32)}


def raw_clip_features(clip: MotionClip, target_fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Unnormalised per-entity features at ``target_fps``: human (H, K, HUMAN_WIDTH), object (O, K, OBJECT_WIDTH)."""
    f = resample_clip(clip, target_fps)
    hum = human_features(torch.from_numpy(f["positions"]), torch.from_numpy(f["rotations_6d"]), target_fps)
    if clip.num_objects == 0:  # no anchors to concatenate: an empty (0, K, OBJECT_WIDTH)
        return hum.numpy(), np.zeros((0, hum.shape[1], OBJECT_WIDTH), np.float32)
    obj = object_features(torch.from_numpy(f["object_poses"]), torch.from_numpy(f["object_anchors"]))
    return hum.numpy(), obj.numpy()


def feature_stats(clips: Sequence[MotionClip], target_fps: float) -> FeatureStats:
    """Per-channel mean/std of the resampled features over every sample of ``clips``."""
    hum, obj = zip(*(raw_clip_features(c, target_fps) for c in clips))
    return FeatureStats.from_features(np.concatenate([h.reshape(-1, h.shape[-1]) for h in hum]),
                                      np.concatenate([o.reshape(-1, o.shape[-1]) for o in obj]))


def pack_clip(human: np.ndarray, objects: np.ndarray, stats: FeatureStats, max_humans: int,
              max_objects: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalise one clip's raw features and place them in the slots.

    Args:
        human: (H, K, HUMAN_WIDTH); objects: (O, K, OBJECT_WIDTH).

    Returns:
        features (V, K, FEATURE_WIDTH) normalised (absent slots zero), entity mask (V,).
    """
    feats, mask = pack_entities(torch.from_numpy(human), torch.from_numpy(objects), max_humans, max_objects)
    mean, std = stats.slot_tensors(max_humans, max_objects)
    return normalize(feats[None], mean, std, mask[None])[0], mask


def collate_clip_features(items: Sequence[tuple[torch.Tensor, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack packed clips of different lengths, zero-padding the frame axis.

    Args:
        items: (features (V, K_i, D), entity mask (V,)) per clip.

    Returns:
        ``features`` (B, V, K, D) float32, ``entity_mask`` (B, V) bool, ``frame_mask`` (B, K) bool.
    """
    length = max(f.shape[1] for f, _ in items)
    feats = torch.zeros(len(items), items[0][0].shape[0], length, items[0][0].shape[2])
    frames = torch.zeros(len(items), length, dtype=torch.bool)
    for i, (f, _) in enumerate(items):
        feats[i, :, :f.shape[1]] = f
        frames[i, :f.shape[1]] = True
    return {"features": feats, "entity_mask": torch.stack([m for _, m in items]), "frame_mask": frames}
