"""Per-sequence scales and active-element normalisation (Supp. S2.5.1)."""

import numpy as np
import pytest
import torch

from factories import make_clip
from sketch2colab.datasets.skeleton import SCALE_BONES
from sketch2colab.models.energies import active_mean, guard_scale, safe_norm, scale_3d
from sketch2colab.storyboard import scales


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def test_safe_norm_is_exact_and_has_zero_gradient_at_zero():
    v = _t([[3.0, 4.0], [0.0, 0.0]]).requires_grad_()
    norms = safe_norm(v)
    assert norms.tolist() == [5.0, 0.0]
    norms.sum().backward()
    assert torch.allclose(v.grad, _t([[0.6, 0.8], [0.0, 0.0]])) and torch.all(v.grad[1] == 0)


def test_active_mean_divides_by_the_number_of_active_elements():
    terms = _t([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], [1.0, 1.0, 1.0, 1.0]])
    active = torch.tensor([[True, False, True, False], [True, True, True, True],
                           [False, False, False, False]])
    # clip 0: (1 + 3) / 2; clip 1: 26 / 4; clip 2: no active element -> 0 (Z clamped to 1)
    assert active_mean(terms, active).tolist() == [2.0, 6.5, 0.0]


def test_active_mean_ignores_non_finite_inactive_entries_and_broadcasts():
    terms = _t([[[1.0, float("inf")], [3.0, float("nan")]]])  # (B=1, 2, 2)
    active = torch.tensor([[[True], [True]]]).expand(1, 2, 2) & torch.tensor([True, False])
    assert active_mean(terms, active).item() == 2.0
    # a (B, 1, 2) mask broadcasts over the rows: column 0 of both rows is active, Z = 2
    assert active_mean(_t([[[1.0, 9.0], [3.0, 9.0]]]), torch.tensor([[[True, False]]])).item() == 2.0


def test_scale_3d_is_the_mean_scale_bone_length():
    # a skeleton whose scale bones all have length 0.25 at frame 0 and 0.5 at frame 1
    positions = torch.zeros(1, 1, 2, 22, 3, dtype=torch.float64)
    for frame, length in enumerate((0.25, 0.5)):
        for parent, child in SCALE_BONES:
            positions[0, 0, frame, child] = positions[0, 0, frame, parent] + _t([0.0, length, 0.0])
    assert scale_3d(positions).item() == pytest.approx(0.375)


def test_s_2d_is_the_diagonal_of_the_tight_box_over_annotated_points():
    keyposes = np.zeros((1, 1, 22, 2))
    keyposes[0, 0, 3] = [10.0, 20.0]
    keyposes[0, 0, 4] = [40.0, 60.0]
    keyposes[0, 0, 5] = [-500.0, -500.0]  # not annotated: ignored
    visible = np.zeros((1, 1, 22), bool)
    visible[0, 0, [3, 4]] = True
    strokes = [np.array([[70.0, 30.0]])]
    # box x in [10, 70], y in [20, 60] -> diagonal sqrt(60² + 40²)
    assert scales.s_2d(keyposes, visible, strokes) == pytest.approx(float(np.hypot(60.0, 40.0)))


def test_s_2d_ignores_invisible_joints_even_when_none_is_visible():
    # one implementation: no joint visible -> only the strokes count (the undrawn joints of a
    # hand-drawn frame are stored as (0, 0) and must not stretch the box to the origin)
    keyposes = np.zeros((2, 2, 22, 2))
    strokes = [np.array([[100.0, 100.0], [130.0, 140.0]])]
    assert scales.s_2d(keyposes, np.zeros((2, 2, 22), bool), strokes) == pytest.approx(50.0)
    # nothing annotated, or every point on one pixel: the 1 px floor
    assert scales.s_2d(keyposes, np.zeros((2, 2, 22), bool), []) == scales.MIN_S_2D == 1.0
    assert scales.s_2d(keyposes, np.ones((2, 2, 22), bool), []) == 1.0


def test_guard_scale_keeps_positive_scales_and_raises_zero():
    s = _t([0.0, 0.5, 480.0])
    assert guard_scale(s, 1.0).tolist() == [1.0, 1.0, 480.0]


def test_scale_3d_agrees_with_the_storyboard_stage_and_batches_like_a_loop():
    clips = [make_clip(num_frames=6, seed=s) for s in range(3)]
    positions = torch.tensor(np.stack([c.positions for c in clips]))
    batched = scale_3d(positions)
    for i, clip in enumerate(clips):
        assert batched[i].item() == pytest.approx(scales.s_3d(clip.positions))
        assert scale_3d(positions[i:i + 1]).item() == pytest.approx(batched[i].item())
