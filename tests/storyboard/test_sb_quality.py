"""Storyboard quality measurements (storyboard/quality.py): hand-computed cases."""

import numpy as np

from factories import make_storyboard
from sketch2colab.storyboard.quality import (arrow_placement, covered, dislocation_fractions,
                                             keyframe_free_runs, projection_mismatch, stroke_offsets,
                                             stroke_sources, stroke_vertex_map)
from sketch2colab.storyboard.types import Trajectory


def _traj(clean, strokes, arrow, sources=()):
    clean = np.asarray(clean, np.float32)
    return Trajectory(human=0, joint=20, active_interval=(0, len(clean) - 1),
                      strokes=tuple(np.asarray(s, np.float32) for s in strokes), clean=clean,
                      clean_frames=np.arange(len(clean), dtype=np.float32),
                      points_3d=np.zeros((len(clean), 3), np.float32),
                      arrow=np.asarray(arrow, np.float32), stroke_sources=tuple(sources))


def test_keyframe_free_runs_and_coverage_hand_computed():
    assert keyframe_free_runs(np.array([10, 50]), 120).tolist() == [10, 39, 69]
    assert keyframe_free_runs(np.array([0, 1, 119]), 120).tolist() == [0, 0, 117, 0]
    assert covered(np.array([5, 20, 48]), np.array([3, 50])).tolist() == [True, False, True]
    assert covered(np.array([5]), np.array([], np.int64)).tolist() == [False]


def test_stroke_vertex_map_recovers_thinning():
    clean = np.stack([np.arange(20) * 10.0, np.zeros(20)], -1)
    source = np.array([2, 3, 4, 6, 7, 8, 9, 11, 12])             # 5 and 10 thinned away
    drawn = clean[source] + np.random.default_rng(0).uniform(-3, 3, (len(source), 2))
    assert stroke_vertex_map(drawn, clean).tolist() == source.tolist()


def test_stroke_offsets_use_the_stored_sources():
    clean = [[0, 0], [10, 0], [30, 0], [40, 0]]                  # spacings 10, 15, 15, 10
    traj = _traj(clean, [[[0, 3], [10, -4]], [[40, 1]]], [[0, 0], [0, 0]],
                 [np.array([0, 1]), np.array([3])])
    moved, spacing = stroke_offsets(traj)
    assert np.allclose(moved, [3, 4, 1]) and np.allclose(spacing, [10, 15, 10])
    assert [s.tolist() for s in stroke_sources(traj)] == [[0, 1], [3]]


def test_arrow_placement_on_a_stroke_over_a_break_or_absent():
    clean = np.stack([np.arange(11) * 10.0, np.zeros(11)], -1)
    strokes = [clean[:4] + [0, 1], clean[7:] + [0, 1]]            # gap between vertices 3 and 7
    sources = [np.arange(4), np.arange(7, 11)]
    on = _traj(clean, strokes, [[75, 1], [87, 1]], sources)
    assert arrow_placement(on) == (True, False)
    over = _traj(clean, strokes, [[50, 0], [62, 0]], sources)
    assert arrow_placement(over) == (False, True)
    assert arrow_placement(_traj(clean, strokes, [[50, 0], [50, 0]], sources)) is None


def test_dislocation_fractions_hand_computed():
    clean = np.zeros((1, 2, 22, 2))
    drawn = clean.copy()
    drawn[0, 0, 3] = [3.0, 4.0]                                   # 5 px on a 250 px figure
    drawn[0, 1, 7] = [0.0, -1.0]                                  # 1 px on a 100 px figure
    fractions = dislocation_fractions(drawn, clean, np.array([[250.0, 100.0]]))
    assert np.allclose(fractions, [[0.02, 0.01]])


def test_projection_mismatch_is_zero_for_projected_points():
    sb = make_storyboard()
    traj = sb.trajectories[0]                                     # clean = Π(points_3d) there
    assert projection_mismatch(traj, sb.camera).max() < 1e-3
    shifted = _traj(np.asarray(traj.clean) + [3.0, 4.0], traj.strokes, traj.arrow)
    shifted = Trajectory(**{**shifted.__dict__, "points_3d": traj.points_3d})
    assert np.allclose(projection_mismatch(shifted, sb.camera), 5.0, atol=1e-3)
