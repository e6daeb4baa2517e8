"""Average and Cross evaluation protocols (Supp. S4.5)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sketch2colab.datasets.skeleton import CROSS_PROTOCOL_JOINTS, HEAD, NUM_JOINTS, PELVIS, WRISTS
from sketch2colab.models.metrics import (
    CROSS_SUBSETS, ProtocolMasks, average_protocol, cross_joint_mask, cross_protocol, cross_storyboard, cross_subset,
    trajectory_constraint_mask, trajectory_error_3d,
)
from sketch2colab.storyboard.types import Camera, Storyboard, Trajectory


def test_cross_subsets_are_the_63_non_empty_combinations():
    assert len(CROSS_SUBSETS) == 63
    assert len({frozenset(s) for s in CROSS_SUBSETS}) == 63
    assert all(s and set(s) <= set(CROSS_PROTOCOL_JOINTS) for s in CROSS_SUBSETS)


def test_cross_subset_is_deterministic_per_clip_and_covers_all_subsets():
    ids = [f"clip-{i:05d}" for i in range(1500)]
    drawn = [cross_subset(clip_id, 0) for clip_id in ids]
    assert drawn == [cross_subset(clip_id, 0) for clip_id in ids]
    assert all(len(s) >= 1 for s in drawn)
    assert len(set(drawn)) == 63  # P(missing one) < 63 (62/63)^1500 ~ 1e-9
    other_seed = [cross_subset(clip_id, 1) for clip_id in ids]
    assert sum(a != b for a, b in zip(drawn, other_seed)) > 1300  # ~ 62/63 differ


def test_cross_joint_mask_rows_match_subsets():
    ids = ["a", "b", "c"]
    mask = cross_joint_mask(ids, 7)
    assert mask.shape == (3, NUM_JOINTS)
    for row, clip_id in zip(mask, ids):
        assert set(torch.nonzero(row).flatten().tolist()) == set(cross_subset(clip_id, 7))


def _constraints() -> torch.Tensor:
    """(2, 2, 6, 22): clip 0 human 0 left wrist on frames 1-3; clip 1 human 1 head on frame 5."""
    chi = torch.zeros(2, 2, 6, NUM_JOINTS, dtype=torch.bool)
    chi[0, 0, 1:4, WRISTS[0]] = True
    chi[1, 1, 5, HEAD] = True
    return chi


def test_average_protocol_uses_the_constraints_for_both_masks():
    masks = average_protocol(_constraints())
    assert torch.equal(masks.condition, _constraints())
    assert torch.equal(masks.evaluate, _constraints())


def test_cross_protocol_masks():
    chi = _constraints()
    ids = ["clip-a", "clip-b"]
    masks = cross_protocol(chi, ids, global_seed=3)
    frames = chi.any(-1)  # (B, H, N)
    for b, clip_id in enumerate(ids):
        subset = torch.zeros(NUM_JOINTS, dtype=torch.bool)
        subset[list(cross_subset(clip_id, 3))] = True
        expected_condition = frames[b][..., None] & subset
        assert torch.equal(masks.condition[b], expected_condition)
        assert torch.equal(masks.evaluate[b], frames[b][..., None].expand(2, 6, NUM_JOINTS))
    assert int(masks.evaluate[0].sum()) == 3 * NUM_JOINTS
    assert bool(masks.condition[0].any()) and bool(masks.condition[1].any())  # never empty
    narrowed = cross_protocol(chi, ids, 3, evaluate_joints=CROSS_PROTOCOL_JOINTS)
    assert int(narrowed.evaluate[0].sum()) == 3 * len(CROSS_PROTOCOL_JOINTS)
    batched_equals_single = cross_protocol(chi[1:], ids[1:], 3)
    assert torch.equal(batched_equals_single.condition, masks.condition[1:])


def test_cross_measures_all_joints_average_only_constrained():
    chi = _constraints()[:1]
    target = torch.zeros(1, 2, 6, NUM_JOINTS, 3, dtype=torch.float64)
    generated = target.clone()
    generated[0, 0, :, PELVIS, 0] = 2.2  # unconstrained joint far off
    average = trajectory_error_3d(generated, target, average_protocol(chi).evaluate)
    cross = trajectory_error_3d(generated, target, cross_protocol(chi, ["clip-a"], 0).evaluate)
    assert float(average[0]) == 0.0
    assert float(cross[0]) == pytest.approx(2.2 / NUM_JOINTS)


def test_bad_inputs():
    with pytest.raises(ValueError, match="evaluate_joints"):
        cross_protocol(_constraints(), ["a", "b"], 0, evaluate_joints=(22,))
    with pytest.raises(ValueError, match="constraint_mask must have shape"):
        cross_protocol(_constraints(), ["a"], 0)
    with pytest.raises(ValueError, match="protocol masks"):
        ProtocolMasks(torch.zeros(1, 2, 3, 22, dtype=torch.bool), torch.zeros(1, 2, 4, 22, dtype=torch.bool))


def _storyboard(trajectories: tuple[Trajectory, ...], num_frames: int = 8) -> Storyboard:
    camera = Camera(np.eye(3), np.eye(4), 512, 512)
    empty_k = np.zeros((0, 2, NUM_JOINTS, 2), np.float32)
    return Storyboard(
        clip_id="sb", seed=0, num_frames=num_frames, keyframe_locations=np.zeros(0, np.float32),
        keyframe_frames=np.zeros(0, np.int64), keyposes_2d=empty_k, keyposes_2d_clean=empty_k,
        keypose_visibility=np.zeros((0, 2, NUM_JOINTS), bool),
        keyposes_3d=np.zeros((0, 2, NUM_JOINTS, 3), np.float32), camera=camera,
        trajectories=trajectories, silhouettes=np.zeros((0, 0, 4, 4), np.uint8), s_2d=100.0, s_3d=0.3)


def _trajectory(human: int, joint: int, interval: tuple[int, int]) -> Trajectory:
    line = np.zeros((2, 2), np.float32)
    return Trajectory(human=human, joint=joint, active_interval=interval, strokes=(line,), clean=line,
                      clean_frames=np.array(interval), points_3d=np.zeros((2, 3), np.float32), arrow=line)


def test_trajectory_constraint_mask_from_storyboard():
    board = _storyboard((_trajectory(0, WRISTS[1], (2, 4)), _trajectory(1, PELVIS, (0, 7))))
    chi = trajectory_constraint_mask(board, num_humans=2)
    assert chi.shape == (2, 8, NUM_JOINTS)
    assert np.flatnonzero(chi[0, :, WRISTS[1]]).tolist() == [2, 3, 4]
    assert chi[1, :, PELVIS].all()
    assert int(chi.sum()) == 3 + 8


def test_cross_storyboard_keeps_the_subset_trajectories_and_the_whole_keyposes():
    from factories import make_storyboard

    for clip_id in ("clip-000", "clip-001", "clip-002"):
        sb = make_storyboard(clip_id=clip_id)
        restricted = cross_storyboard(sb, global_seed=4)
        subset = set(cross_subset(clip_id, 4))
        assert {(t.human, t.joint) for t in restricted.trajectories} == {
            (t.human, t.joint) for t in sb.trajectories if t.joint in subset}
        humans = {t.human for t in sb.trajectories}
        assert len(restricted.trajectories) == len(subset) * len(humans)  # every Cross joint is drawn per human
        np.testing.assert_array_equal(restricted.keyposes_2d, sb.keyposes_2d)
        np.testing.assert_array_equal(restricted.keypose_visibility, sb.keypose_visibility)
        assert restricted.s_2d == sb.s_2d and restricted.camera is sb.camera
        again = cross_storyboard(sb, global_seed=4)
        assert [(t.human, t.joint) for t in again.trajectories] == [(t.human, t.joint) for t in restricted.trajectories]
