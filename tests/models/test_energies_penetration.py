"""SDF fields and the penetration energy, Eq. (S30)."""

import numpy as np
import pytest
import torch

from factories import make_box_asset, make_energy_batch
from sketch2colab.datasets.object_table import build_object_record
from sketch2colab.datasets.rotations import A2Q, Q2R
from sketch2colab.datasets.skeleton import TOE_JOINT_HEIGHT
from sketch2colab.models.energies import (
    BONE_RADII, EnergyConfig, SDFGrid, capsule_axis_samples, capsule_body_sdf, floor_depth,
    grid_sdf, object_sdf, penetration_energy, sample_object_surface, sdf_grids_from_records,
    world_to_object,
)
from sketch2colab.models.energies.sdf import capsule_sample_radii, nearest_object_sdf


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def _unit_box_grid():
    """Analytic SDF of the unit cube [-0.5, 0.5]³ on a 5³ grid spanning [-1, 1]³."""
    axis = torch.linspace(-1, 1, 5, dtype=torch.float64)
    gz, gy, gx = torch.meshgrid(axis, axis, axis, indexing="ij")
    q = torch.stack([gx, gy, gz], -1).abs() - 0.5
    values = q.clamp_min(0).norm(dim=-1) + q.amax(-1).clamp_max(0)  # (D, H, W)
    return values[None], _t([[-1.0, -1.0, -1.0]]), _t([0.5])


def test_sdf_lookup_inside_a_unit_box():
    values, origin, voxel = _unit_box_grid()
    points = _t([[[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [0.0, -0.4, 0.1], [0.75, 0.0, 0.0]]])
    # centre −0.5 (a grid point); x = 0.25: halfway between −0.5 (x = 0) and 0 (x = 0.5);
    # (0, −0.4, 0.1): only the corner (0, 0, 0) of its cell is non-zero (−0.5), with trilinear
    # weight (1 − 0.8)(1 − 0.2) -> −0.08; x = 0.75: halfway between 0 and 0.5
    expected = _t([[-0.5, -0.25, -0.08, 0.25]])
    assert torch.allclose(grid_sdf(points, values, origin, voxel), expected)


def test_sdf_outside_the_grid_adds_the_distance_to_the_grid_box():
    values, origin, voxel = _unit_box_grid()
    far = _t([[[3.0, 0.0, 0.0]]])  # grid box ends at x = 1 where the SDF is 0.5
    assert grid_sdf(far, values, origin, voxel).item() == pytest.approx(0.5 + 2.0)


def test_world_to_object_and_object_sdf_follow_the_pose():
    values, origin, voxel = _unit_box_grid()
    grids = SDFGrid(values[None], origin[None], voxel[None])
    quat = torch.from_numpy(A2Q(np.array([0.0, np.pi / 2, 0.0])))  # 90° about +Y
    pose = torch.cat([_t([2.0, 1.0, 0.0]), quat]).view(1, 1, 1, 7)
    local = world_to_object(_t([[2.0, 1.0, 0.25]]), pose[0, 0])
    assert torch.allclose(local, _t([[-0.25, 0.0, 0.0]]), atol=1e-12)  # R_y(90°)ᵀ (0, 0, 0.25)
    d = object_sdf(_t([[[[2.0, 1.0, 0.25], [2.0, 1.0, 0.0]]]]), pose, grids)
    assert torch.allclose(d, _t([[[[-0.25, -0.5]]]]), atol=1e-12)


def test_capsule_body_sdf_hand_computed():
    pos = torch.zeros(22, 3, dtype=torch.float64)
    pos[:, 0] = torch.arange(22, dtype=torch.float64) * 10.0  # bones far apart along x
    pos[20] = pos[18] + _t([0.0, 0.0, 1.0])  # left forearm: elbow -> wrist along z
    point = pos[18] + _t([0.1, 0.0, 0.5])  # 10 cm from the forearm axis
    d = capsule_body_sdf(point[None], pos)
    assert d.item() == pytest.approx(0.1 - BONE_RADII["left_wrist"])


def test_capsule_samples_lie_on_bones():
    samples = capsule_axis_samples(torch.zeros(1, 22, 3, dtype=torch.float64) + 1.0, 3)
    assert samples.shape == (1, 63, 3) and torch.allclose(samples, torch.ones_like(samples))


def test_object_surface_samples_are_on_the_mesh_and_seeded():
    box = make_box_asset(extents=(0.6, 0.4, 0.4))
    a = sample_object_surface(box.vertices, box.faces, 50, np.random.default_rng(0))
    b = sample_object_surface(box.vertices, box.faces, 50, np.random.default_rng(0))
    np.testing.assert_array_equal(a, b)
    on_face = np.isclose(np.abs(a) / [0.3, 0.2, 0.2], 1.0, atol=1e-5).any(-1)
    assert a.shape == (50, 3) and on_face.all()


def _grids(b):
    return SDFGrid(b["sdf_values"], b["sdf_origin"], b["sdf_voxel"])


def _apart_and_lifted(b):
    """Ground truth moved so nothing touches: humans 1.5 m apart, 10 cm up; box 3 m away."""
    pos = b["positions"].clone()
    pos[:, 0, ..., 2] -= 1.0
    pos[:, 1, ..., 2] += 1.0
    pos[..., 1] += 0.1 - pos[..., 1].amin()
    poses = b["object_poses"].clone()
    poses[..., 0] += 3.0
    return pos, poses


def test_penetration_is_zero_when_nothing_overlaps():
    b = make_energy_batch(clips=2, num_frames=4)
    pos, poses = _apart_and_lifted(b)
    e = penetration_energy(pos, b["s_3d"], poses, b["object_points"], _grids(b))
    assert torch.equal(e, torch.zeros(2, dtype=torch.float64))


def test_penetration_hand_computed_object_below_ground():
    b = make_energy_batch(clips=1, num_frames=4)
    pos, poses = _apart_and_lifted(b)
    poses[..., 1] = 0.1  # box centre 0.1 m up: its 4 bottom corners are 0.1 m below y = 0
    e = penetration_energy(pos, b["s_3d"], poses, b["object_points"], _grids(b))
    count = 4 * (2 * 63 + 8)  # N · (H · 21 · S + O · P)
    # objects meet the floor people stand on, TOE_JOINT_HEIGHT below the rest-size bodies'
    # toe joints (y = 0): the corners are 0.1 − 0.03 m into it
    torch.testing.assert_close(floor_depth(pos), _t([TOE_JOINT_HEIGHT]))
    expected = 4 * 4 * ((0.1 - TOE_JOINT_HEIGHT) / b["s_3d"].item()) ** 2 / count
    assert e.item() == pytest.approx(expected)
    ground_only = penetration_energy(pos, b["s_3d"])
    assert ground_only.item() == 0.0


def test_penetration_counts_human_overlap_and_human_in_object():
    b = make_energy_batch(clips=1, num_frames=3)
    pos, poses = _apart_and_lifted(b)
    free = penetration_energy(pos, b["s_3d"], poses, b["object_points"], _grids(b))
    overlap = pos.clone()
    overlap[:, 1] = overlap[:, 0] + _t([0.05, 0.0, 0.0])  # two bodies almost coincide
    assert penetration_energy(overlap, b["s_3d"], poses, b["object_points"], _grids(b)) > free
    hh_off = EnergyConfig(lambda_hh=0.0)
    assert penetration_energy(overlap, b["s_3d"], poses, b["object_points"], _grids(b),
                              cfg=hh_off).item() == 0.0
    poses_in = poses.clone()
    poses_in[..., :3] = pos[:, 0, :, 0][:, None]  # box around human 0's pelvis
    assert penetration_energy(pos, b["s_3d"], poses_in, b["object_points"], _grids(b)) > free


def test_padding_objects_are_ignored():
    b = make_energy_batch(clips=1, num_frames=3, objects=2)
    pos, poses = _apart_and_lifted(b)
    poses[:, 1, :, :3] = pos[:, 0, :, 0]  # object 1 sits inside human 0 and below ground
    poses[:, 1, :, 1] = 0.0
    mask = torch.tensor([[True, False]])
    e = penetration_energy(pos, b["s_3d"], poses, b["object_points"], _grids(b), mask)
    assert e.item() == 0.0


def test_batched_equals_per_clip_loop():
    b = make_energy_batch(clips=3, num_frames=3)
    pos = b["positions"].clone()
    full = penetration_energy(pos, b["s_3d"], b["object_poses"], b["object_points"], _grids(b))
    for c in range(3):
        one = {k: v[c:c + 1] for k, v in b.items()}
        e = penetration_energy(pos[c:c + 1], one["s_3d"], one["object_poses"],
                               one["object_points"], _grids(one))
        assert e.item() == pytest.approx(full[c].item())


def test_gradcheck():
    b = make_energy_batch(clips=1, num_frames=2, objects=2)
    base = b["positions"][:, :, :1].clone()  # one frame
    base[:, 1] = base[:, 0] + _t([0.07, 0.013, 0.021])  # overlapping bodies
    free_joints = [0, 3, 9, 18, 20]  # the spine and one arm move, the rest is fixed
    free = base[:, :, :, free_joints].clone().requires_grad_()
    poses = b["object_poses"][:, :, :1].clone()
    poses[:, 0, :, :3] = base[:, 0, :, 0] + _t([0.011, 0.023, 0.037])
    poses[:, 1, :, :3] = poses[:, 0, :, :3] + _t([0.13, -0.05, 0.07])  # objects overlap
    poses[:, 1, :, 1] = 0.05  # and dip below the ground
    poses = poses.requires_grad_()

    def energy(joints, q):
        pos = base.clone()
        pos[:, :, :, free_joints] = joints
        return penetration_energy(pos, b["s_3d"], q, b["object_points"], _grids(b))

    assert torch.autograd.gradcheck(energy, (free, poses))


def test_sdf_grid_from_the_ingest_object_table_record():
    # the 0.6 x 0.4 x 0.4 box as ingest stores it: R = 17 puts a grid point on the box centre
    record = build_object_record(make_box_asset(), resolution=17, padding=0.05)
    grids = sdf_grids_from_records([[record], [None, record]], dtype=torch.float64)
    assert grids.values.shape == (2, 2, 17, 17, 17)
    assert grids.voxel_size[0, 0].item() == pytest.approx(0.7 / 16)
    # centre: 0.2 m inside; 0.1 m up: 0.1 m inside; 5 cm above the top face: 0.05 m outside
    # (the box SDF is linear along y between the grid points used, so trilinear is exact)
    points = _t([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.25, 0.0]])
    pose = _t([1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0]).view(1, 1, 1, 7)  # translated, no rotation
    world = (points + pose[0, 0, 0, :3]).view(1, 1, 3, 3)
    d = object_sdf(world, pose, SDFGrid(*(g[:1, :1] for g in grids)))
    assert torch.allclose(d[0, 0, 0], _t([-0.2, -0.1, 0.05]), atol=1e-5)
    padded = object_sdf(world, pose, SDFGrid(*(g[1:, :1] for g in grids)))
    assert (padded > 0.9).all()  # a padding slot is far outside everywhere
    with pytest.raises(ValueError, match="share one resolution"):
        sdf_grids_from_records([[record, build_object_record(make_box_asset(), resolution=5)]])


def test_gradcheck_sdf_fields():
    values, origin, voxel = _unit_box_grid()
    points = _t([[[0.13, -0.21, 0.37], [0.61, 0.07, -0.33], [1.7, 0.2, 0.1]]]).requires_grad_()
    assert torch.autograd.gradcheck(lambda p: grid_sdf(p, values, origin, voxel), (points,))
    pos = torch.zeros(22, 3, dtype=torch.float64)
    pos[:, 0] = torch.arange(22, dtype=torch.float64) * 0.3
    pos[:, 1] = torch.linspace(0.0, 0.5, 22, dtype=torch.float64)
    pos = pos.requires_grad_()
    queries = (pos[[4, 18]].detach() + _t([[0.05, 0.11, 0.02], [0.07, -0.03, 0.04]])).requires_grad_()
    assert torch.autograd.gradcheck(capsule_body_sdf, (queries, pos))


def _brute_force_penetration(pos, s_3d, poses, points, grids, cfg=EnergyConfig()):
    """S30 without any broadphase: every sample against every object grid and every bone."""
    samples = capsule_axis_samples(pos, cfg.capsule_samples)  # (B, H, N, M, 3)
    radii = capsule_sample_radii(cfg.capsule_samples, pos)[:, :, None]  # (B, H, 1, M)
    b, h, n, m, _ = samples.shape
    per_object = object_sdf(samples.transpose(1, 2).reshape(b, n, h * m, 3), poses, grids)
    scene = torch.minimum(samples[..., 1], per_object.amin(1).reshape(b, n, h, m).transpose(1, 2))
    scale = s_3d.view(-1, 1, 1, 1)
    total = ((radii - scene) / scale).clamp_min(0).square().flatten(1).sum(1)
    depth = capsule_body_sdf(samples, pos.roll(1, dims=1)) - radii
    total = total + cfg.lambda_hh * (-depth / scale).clamp_min(0).square().flatten(1).sum(1)
    world = points[:, :, None] @ Q2R(poses[..., 3:]).transpose(-1, -2) + poses[..., None, :3]
    floor = floor_depth(pos).view(-1, 1, 1, 1)  # objects meet the floor people stand on
    total = total + (-(world[..., 1] + floor) / scale).clamp_min(0).square().flatten(1).sum(1)
    return total / (n * (h * m + points.shape[1] * points.shape[2]))


def test_broadphase_equals_brute_force_with_gradients():
    # three clips: bodies overlapping and touching the box, bodies apart, a box sunk in the
    # floor; the broadphase must give the brute-force values and gradients
    b = make_energy_batch(clips=3, num_frames=3)
    gen = torch.Generator().manual_seed(8)
    pos, poses = _apart_and_lifted(b)
    pos[0, 1] = pos[0, 0] + _t([0.09, 0.02, 0.05])  # clip 0: overlapping bodies
    poses[0, 0, :, :3] = pos[0, 0, :, 20] + _t([0.25, 0.0, 0.0])  # box at human 0's hand
    poses[2, 0, :, 1] = 0.15  # clip 2: box 5 cm into the floor
    pos = (pos + 0.01 * torch.randn(pos.shape, generator=gen, dtype=torch.float64)).requires_grad_()
    poses = poses.requires_grad_()
    grids = _grids(b)
    fast = penetration_energy(pos, b["s_3d"], poses, b["object_points"], grids)
    slow = _brute_force_penetration(pos, b["s_3d"], poses, b["object_points"], grids)
    assert (fast[[0, 2]] > 0).all() and fast[1].item() == 0.0
    torch.testing.assert_close(fast, slow, rtol=1e-12, atol=1e-15)
    grads = torch.autograd.grad(fast.sum(), (pos, poses))
    expected = torch.autograd.grad(slow.sum(), (pos, poses))
    for got, want in zip(grads, expected):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-13)


def test_nearest_object_sdf_is_exact_within_reach():
    b = make_energy_batch(clips=2, num_frames=2, objects=2)
    grids = _grids(b)
    gen = torch.Generator().manual_seed(9)
    centre = b["object_poses"][:, :1, :, None, :3]  # (B, 1, N, 1, 3) object 0's centre
    points = (centre + 0.6 * torch.randn(2, 1, 2, 400, 3, generator=gen, dtype=torch.float64))[:, 0]
    reach = torch.full((400,), 0.05, dtype=torch.float64)
    mask = torch.tensor([[True, True], [True, False]])
    fast = nearest_object_sdf(points, b["object_poses"], grids, reach, mask)
    slow = object_sdf(points, b["object_poses"], grids).masked_fill(~mask[:, :, None, None],
                                                                      float("inf")).amin(1)
    within = slow <= 0.05
    assert within.any() and (~within).any()
    torch.testing.assert_close(fast[within], slow[within])
    assert (fast[~within] > 0.05).all()


def test_human_human_term_hand_computed_on_collapsed_bodies():
    # every joint of body 0 at c0 and of body 1 at c1, 0.15 m apart and 2 m up: every bone is a
    # point, so D_body^(1)(c0) = 0.15 − max r_bone = 0.05 and a sample sphere of radius r
    # sinks r − 0.05 into the other body (S = 1 sample per bone, both directions)
    pos = torch.zeros(1, 2, 1, 22, 3, dtype=torch.float64)
    pos[..., 1] = 2.0
    pos[0, 1, ..., 0] = 0.15
    s_3d = _t([0.5])
    cfg = EnergyConfig(capsule_samples=1)
    depths = [r - 0.05 for r in BONE_RADII.values() if r > 0.05]
    expected = 2 * sum((d / 0.5) ** 2 for d in depths) / (1 * 2 * 21)
    assert penetration_energy(pos, s_3d, cfg=cfg).item() == pytest.approx(expected)
