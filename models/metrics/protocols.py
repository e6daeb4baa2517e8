"""Evaluation protocols (Supp. S4.5, after Sketch2Anim [13] and OmniControl [11]).

A protocol turns a clip's storyboard constraints into two (B, H, N, J) masks: what the model is
**conditioned** on and where errors are **evaluated**.

- **Average**: condition on every storyboard constraint; evaluate over the constrained
  (human, frame, joint) entries — the two masks are equal.
- **Cross**: per clip, one non-empty subset of the six Cross joints
  (``skeleton.CROSS_PROTOCOL_JOINTS`` = pelvis, left foot, right foot, head, left wrist, right
  wrist; 2⁶ − 1 = 63 subsets) is drawn uniformly with the clip's seed
  ``clip_seed(global_seed, clip_id)``, so a clip always gets the same subset (and every method
  evaluated with the same ``global_seed`` the same subsets). The model is conditioned on the
  subset's joints and errors are evaluated over all joints (default all 22; ``evaluate_joints``
  narrows it) at the *constrained frames* of each human: the frames where the full storyboard
  constrains any of that human's joints.

  Our generators are conditioned on storyboards, not on per-joint hints, so "conditioned on the
  subset" is a storyboard: :func:`cross_storyboard` keeps the joint trajectories of the subset
  joints (their drawn strokes over their own active intervals; every Cross joint is a
  trajectory joint, ``skeleton.TRAJECTORY_JOINTS``) and drops the others. The keyposes stay
  whole — a keypose sketch is a drawing of the whole body, as in Sketch2Anim's Cross setting,
  where the joint combination selects the trajectory controls. ``s2c sample --protocol cross``
  samples from these storyboards and ``s2c evaluate --protocol cross`` measures Traj-2D / 3D
  over all joints at the constrained frames; Key-2D / 3D are those of the whole keyposes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from itertools import combinations

import numpy as np
import torch

from sketch2colab.datasets.shard_folder import clip_seed
from sketch2colab.datasets.skeleton import CROSS_PROTOCOL_JOINTS, NUM_JOINTS
from sketch2colab.models.metrics.validation import as_bool
from sketch2colab.storyboard.types import Storyboard

# The 63 non-empty subsets of the Cross joints, smallest first (joint order within a subset
# follows CROSS_PROTOCOL_JOINTS).
CROSS_SUBSETS: tuple[tuple[int, ...], ...] = tuple(
    subset for size in range(1, len(CROSS_PROTOCOL_JOINTS) + 1)
    for subset in combinations(CROSS_PROTOCOL_JOINTS, size)
)
ALL_JOINTS: tuple[int, ...] = tuple(range(NUM_JOINTS))


@dataclass(frozen=True)
class ProtocolMasks:
    """Masks of one protocol, (B, H, N, J) bool each.

    Attributes:
        condition: entries the model is conditioned on.
        evaluate: entries the control metrics are measured on.
    """

    condition: torch.Tensor
    evaluate: torch.Tensor

    def __post_init__(self) -> None:
        if self.condition.shape != self.evaluate.shape or self.condition.ndim != 4:
            raise ValueError(f"protocol masks must be (B, H, N, J) of one shape, got "
                             f"{tuple(self.condition.shape)} and {tuple(self.evaluate.shape)}")


def cross_subset(clip_id: str, global_seed: int) -> tuple[int, ...]:
    """The Cross-protocol joint subset of one clip, drawn from its ``(global_seed, clip_id)`` seed."""
    rng = np.random.default_rng(clip_seed(global_seed, clip_id))
    return CROSS_SUBSETS[int(rng.integers(len(CROSS_SUBSETS)))]


def cross_joint_mask(clip_ids: Sequence[str], global_seed: int) -> torch.Tensor:
    """(B, J) bool: True on each clip's Cross subset (see :func:`cross_subset`)."""
    mask = torch.zeros(len(clip_ids), NUM_JOINTS, dtype=torch.bool)
    for row, clip_id in enumerate(clip_ids):
        mask[row, list(cross_subset(clip_id, global_seed))] = True
    return mask


def cross_storyboard(storyboard: Storyboard, global_seed: int) -> Storyboard:
    """The storyboard a model is conditioned on under the Cross protocol: the trajectories of the
    clip's Cross subset joints (:func:`cross_subset`) and the whole keyposes (module docstring).

    A subset joint the storyboard has no trajectory for (a config or hand-drawn storyboard
    without it) conditions nothing; :func:`cross_protocol` still evaluates every joint.
    """
    subset = set(cross_subset(storyboard.clip_id, global_seed))
    return replace(storyboard, trajectories=tuple(t for t in storyboard.trajectories if t.joint in subset))


def average_protocol(constraint_mask: torch.Tensor) -> ProtocolMasks:
    """Average protocol: condition on and evaluate over the storyboard constraints.

    Args:
        constraint_mask: (B, H, N, J) bool χ, the storyboard's constrained entries.
    """
    mask = as_bool("constraint_mask", constraint_mask, (None, None, None, NUM_JOINTS))
    return ProtocolMasks(condition=mask, evaluate=mask)


def cross_protocol(constraint_mask: torch.Tensor, clip_ids: Sequence[str], global_seed: int,
                   evaluate_joints: Sequence[int] = ALL_JOINTS) -> ProtocolMasks:
    """Cross protocol masks (see the module docstring).

    Args:
        constraint_mask: (B, H, N, J) bool χ, the storyboard's constrained entries.
        clip_ids: (B,) clip ids, seeding each clip's subset.
        global_seed: the evaluation's global seed.
        evaluate_joints: joints errors are measured over (default all 22).
    """
    mask = as_bool("constraint_mask", constraint_mask, (len(clip_ids), None, None, NUM_JOINTS))
    if not evaluate_joints or not all(0 <= j < NUM_JOINTS for j in evaluate_joints):
        raise ValueError(f"evaluate_joints must be non-empty joint indices in [0, {NUM_JOINTS}), "
                         f"got {tuple(evaluate_joints)}")
    frames = mask.any(dim=-1, keepdim=True)  # (B, H, N, 1) constrained frames per human
    subset = cross_joint_mask(clip_ids, global_seed).to(mask.device)[:, None, None, :]  # (B, 1, 1, J)
    evaluated = torch.zeros(NUM_JOINTS, dtype=torch.bool, device=mask.device)
    evaluated[list(evaluate_joints)] = True
    return ProtocolMasks(condition=frames & subset, evaluate=frames & evaluated)


def trajectory_constraint_mask(storyboard: Storyboard, num_humans: int) -> np.ndarray:
    """χ of a storyboard's trajectories: (H, N, J) bool, True inside each active interval.

    Args:
        storyboard: one clip's storyboard.
        num_humans: H of the clip.
    """
    mask = np.zeros((num_humans, storyboard.num_frames, NUM_JOINTS), dtype=bool)
    for trajectory in storyboard.trajectories:
        begin, end = trajectory.active_interval
        mask[trajectory.human, begin:end + 1, trajectory.joint] = True
    return mask
