"""datasets/motion.py, skeleton.py and anchors.py."""

import numpy as np
import pytest
import trimesh

from factories import make_box_asset, make_clip
from sketch2colab.datasets import MotionClip, ObjectAsset
from sketch2colab.datasets.anchors import NUM_ANCHORS, matrix_to_pose7, mesh_anchors, transform_points
from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.rotations import A2R
from sketch2colab.datasets.skeleton import BONES, JOINT_NAMES, KINEMATIC_CHAINS, PARENTS


def test_skeleton_facts():
    assert len(JOINT_NAMES) == len(PARENTS) == 22
    assert JOINT_NAMES[20] == "left_wrist" and PARENTS[21] == 19
    assert all(PARENTS[j] < j for j in range(1, 22))
    assert len(BONES) == 21
    for chain in KINEMATIC_CHAINS:
        assert all(PARENTS[c] == p for p, c in zip(chain, chain[1:]))


def test_clip_validates_and_casts():
    clip = make_clip(num_frames=8)
    assert clip.positions.dtype == np.float32 and clip.num_frames == 8
    assert clip.num_humans == 2 and clip.num_objects == 1
    bad = clip.positions.copy()
    bad[0, 3, 5, 1] = np.nan
    with pytest.raises(InputFormatError, match="positions contains NaN"):
        clip.replace(positions=bad)
    with pytest.raises(InputFormatError, match=r"positions must have shape \(\*, \*, 22, 3\)"):
        clip.replace(positions=clip.positions[..., :2])
    with pytest.raises(InputFormatError, match="do not match"):
        clip.replace(object_poses=clip.object_poses[:, :4])
    with pytest.raises(InputFormatError, match="split must be one of"):
        clip.replace(split="dev")


def test_person_only_clip_and_window():
    clip = make_clip(num_frames=10, objects=0)
    assert clip.object_poses.shape == (0, 10, 7) and clip.num_objects == 0
    win = make_clip(num_frames=10).window(2, 5, "w")
    assert win.num_frames == 5 and win.start_frame == 2 and win.clip_id == "w"
    np.testing.assert_array_equal(win.positions, make_clip(num_frames=10).positions[:, 2:7])


def test_box_anchors_rule():
    anchors = mesh_anchors(*(lambda m: (m.vertices, m.faces))(trimesh.creation.box(extents=(0.6, 0.4, 0.2))))
    assert anchors.shape == (NUM_ANCHORS, 3)
    # Corners, sorted lexicographically by (x, y, z).
    expected = [(sx * 0.3, sy * 0.2, sz * 0.1) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    np.testing.assert_allclose(anchors[:8], expected, atol=1e-6)
    # Handles: centres of the two faces across the longest (x) axis, negative end first.
    np.testing.assert_allclose(anchors[8:], [[-0.3, 0, 0], [0.3, 0, 0]], atol=1e-6)


def test_anchors_move_rigidly_with_pose():
    asset = make_box_asset()
    m = np.eye(4)
    m[:3, :3] = A2R(np.array([0.0, 0.7, 0.0]))
    m[:3, 3] = [1.0, 0.5, -2.0]
    pose = matrix_to_pose7(m[None, None])
    world = transform_points(pose, asset.anchors[None])
    np.testing.assert_allclose(world[0, 0], asset.anchors @ m[:3, :3].T + m[:3, 3], atol=1e-5)


def test_object_asset_validation():
    with pytest.raises(InputFormatError, match="face indices out of range"):
        ObjectAsset("x001", "x", np.zeros((3, 3)), np.array([[0, 1, 5]]), np.zeros((1, 3)))
