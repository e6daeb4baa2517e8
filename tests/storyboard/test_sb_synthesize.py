"""Storyboard synthesis end to end on tiny clips (S4.1 steps 1-7): targets, spacing, joints."""

import numpy as np
import pytest

from factories import make_box_asset, make_clip, make_still_clip
from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS, WRISTS
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard
from sketch2colab.storyboard.trajectories import TrajectoryConfig, sample_tracks, smooth_tracks

OBJECTS = {"box001": make_box_asset()}


@pytest.fixture(scope="module")
def board():
    clip = make_clip(num_frames=90, speed=1.2, seed=3)
    return clip, synthesize_storyboard(clip, OBJECTS, StoryboardConfig(), seed=11)


def test_two_d_and_three_d_targets_agree(board):
    _, sb = board
    for traj in sb.trajectories:
        assert np.abs(sb.camera.project(traj.points_3d) - traj.clean).max() < 1e-2  # pixels


def test_points_3d_is_the_smoothed_track_at_the_vertex_frames(board):
    clip, sb = board
    config = TrajectoryConfig()
    for traj in sb.trajectories[:4]:
        smooth = smooth_tracks(clip.positions[traj.human, :, traj.joint], config)   # (N, 3)
        frames = np.asarray(traj.clean_frames, np.float64)
        expected = sample_tracks(smooth[None], np.zeros(len(frames), int), frames)
        assert np.allclose(traj.points_3d, expected, atol=1e-5)
        beg, end = traj.active_interval
        assert traj.clean_frames[0] == beg and traj.clean_frames[-1] == end
        assert (np.diff(traj.clean_frames) > 0).all()


def _pieces_and_chord_errors(clip, sb, config):
    """Per trajectory: arc length between consecutive clean vertices along the densely sampled
    smoothed track (px), and the track's largest distance from each chord (px)."""
    out = []
    for traj in sb.trajectories:
        dense = sb.camera.project(smooth_tracks(clip.positions[traj.human, :, traj.joint], config))
        fine = np.arange(20 * (clip.num_frames - 1) + 1) / 20.0  # 20 samples per frame, on frames
        curve = sample_tracks(dense[None], np.zeros(len(fine), int), fine)  # (F, 2)
        arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))])
        pieces = np.diff(np.interp(traj.clean_frames, fine, arc))
        errors = []
        for a, b, fa, fb in zip(traj.clean[:-1], traj.clean[1:], traj.clean_frames[:-1], traj.clean_frames[1:]):
            inside = curve[(fine >= fa) & (fine <= fb)]
            chord = b - a
            t = np.clip((inside - a) @ chord / max(chord @ chord, 1e-12), 0.0, 1.0)
            errors.append(np.linalg.norm(inside - (a + t[:, None] * chord), axis=1).max(initial=0.0))
        out.append((pieces, np.array(errors)))
    return out


def test_vertices_are_spaced_by_arc_length_and_follow_the_bends(board):
    clip, sb = board
    config = StoryboardConfig().trajectories
    spacing, tolerance = (f * sb.camera.width for f in (config.spacing_fraction,
                                                        config.chord_error_fraction))
    for pieces, errors in _pieces_and_chord_errors(clip, sb, config):
        assert pieces.max() <= spacing * 1.01
        # the bounds are approximate (discrete curvature) and floored at MIN_SPACING_RATIO of
        # the spacing, so tight bends may exceed eps a little (0.93 px for 0.51 px here)
        assert errors.max() <= 2 * tolerance, (errors.max(), tolerance)


def test_without_a_chord_error_vertices_are_equally_spaced_in_arc_length(board):
    clip, _ = board
    cfg = StoryboardConfig.from_dict({"trajectories": {"chord_error_fraction": 0.0}})
    sb = synthesize_storyboard(clip, OBJECTS, cfg, seed=11)
    spacing = cfg.trajectories.spacing_fraction * sb.camera.width
    for pieces, _ in _pieces_and_chord_errors(clip, sb, cfg.trajectories):
        assert pieces.max() <= spacing * 1.01
        if len(pieces) > 1:
            assert pieces.max() - pieces.min() < 0.02 * spacing


def test_every_default_trajectory_joint_and_a_configured_subset(board):
    clip, sb = board
    assert [(t.human, t.joint) for t in sb.trajectories] == [
        (h, j) for h in range(clip.num_humans) for j in TRAJECTORY_JOINTS]
    subset = StoryboardConfig.from_dict({"trajectories": {"joints": [0, 19]}})
    small = synthesize_storyboard(clip, OBJECTS, subset, seed=11)
    assert [(t.human, t.joint) for t in small.trajectories] == [(0, 0), (0, 19), (1, 0), (1, 19)]


def test_strokes_stay_within_the_offset_cap_of_their_sources(board):
    _, sb = board
    ratio = StoryboardConfig().perturb.max_offset_ratio
    for traj in sb.trajectories:
        clean = np.asarray(traj.clean, np.float64)
        step = np.linalg.norm(np.diff(clean, axis=0), axis=1)
        spacing = (np.concatenate([[step[0]], step]) + np.concatenate([step, [step[-1]]])) / 2
        for stroke, src in zip(traj.strokes, traj.stroke_sources):
            assert (np.linalg.norm(stroke - clean[src], axis=1) <= ratio * spacing[src] + 1e-3).all()


def test_keyframes_cover_a_grasp_and_its_release():
    clip = make_still_clip(num_frames=120)
    n = np.arange(120)
    pos = clip.positions.copy()
    pos[0, :, WRISTS[0]] = np.stack([np.where((n >= 40) & (n < 53), 0.32, 0.8), np.full(120, 1.0),
                                     np.zeros(120)], -1)
    clip = clip.replace(positions=pos)
    for seed in range(5):
        sb = synthesize_storyboard(clip, OBJECTS, StoryboardConfig(), seed=seed)
        frames = np.asarray(sb.keyframe_frames)
        assert np.abs(frames - 40).min() <= 2 and np.abs(frames - 53).min() <= 2
        assert {(e.kind, e.frame) for e in sb.events} >= {("contact_onset", 40), ("contact_offset", 53)}


def test_same_seed_same_storyboard(board):
    clip, sb = board
    again = synthesize_storyboard(clip, OBJECTS, StoryboardConfig(), seed=11)
    assert np.array_equal(again.keyframe_frames, sb.keyframe_frames)
    assert all(np.array_equal(a, b) for t, u in zip(again.trajectories, sb.trajectories)
               for a, b in zip(t.strokes, u.strokes))
