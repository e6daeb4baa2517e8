"""The capsule body and the feet's sole points (penetration S30, stance S31), contact and
spacing gaps measured between surfaces (S27, S28)."""

import numpy as np
import pytest
import torch

from factories import make_energy_batch, make_still_clip
from sketch2colab.datasets.skeleton import ANKLES, FEET, REST_OFFSETS, TOE_JOINT_HEIGHT
from sketch2colab.models.energies import (
    BONE_RADII, HEEL_HEIGHT_FRACTIONS, JOINT_RADII, SDFGrid, body_gaps, capsule_axis_samples,
    capsule_body_sdf, capsule_sample_radii, contact_distances, floor_depth, foot_skating_energy,
    ground_energy, heel_heights, penetration_energy, sole_heights, spacing_distances,
    spacing_energy, toe_heights,
)
from sketch2colab.models.energies.body import FOOT_BONES
from sketch2colab.models.energies.physics import stance_mask
from sketch2colab.storyboard import scales


def _t(x):
    return torch.tensor(x, dtype=torch.float64)


def _standing(scale=1.0, frames=3):
    """(1, 1, N, 22, 3) the still clip's rest-pose body scaled about the floor point below it."""
    pos = torch.tensor(make_still_clip(num_frames=frames, humans=1).positions, dtype=torch.float64)
    return pos[None] * scale


def test_heel_height_is_the_rest_skeletons_ankle_above_its_toe_joint():
    # rest skeleton: the ankle sits 0.061 m above the foot joint, along a 0.135 m foot bone
    assert HEEL_HEIGHT_FRACTIONS[0] == pytest.approx(0.061 / np.linalg.norm(REST_OFFSETS[10]))
    for scale in (0.9, 1.0, 1.1):
        pos = _standing(scale)
        expected = scale * -REST_OFFSETS[list(FEET), 1]  # a scaled rest body: (left, right)
        torch.testing.assert_close(heel_heights(pos)[0, 0], _t(expected))
        sole = sole_heights(pos)[0, 0]  # (N, 4): heel soles = toe joints' heights, flat foot
        torch.testing.assert_close(sole[:, :2], pos[0, 0, :, list(FEET), 1])
        torch.testing.assert_close(sole[:, 2:], pos[0, 0, :, list(FEET), 1])


def test_soles_of_two_bodies_with_different_feet_rest_on_one_floor():
    # ingest's floor (y = 0) is the thinnest foot's planted toe joint; the floor people stand
    # on lies TOE_JOINT_HEIGHT * size below it, and a 1.1x body's toe joints rest 3 mm higher
    small = _standing(1.0)[0, 0]
    small[..., 1] -= small[:, list(FEET), 1].amin()  # toe joints exactly at y = 0
    large = _standing(1.1)[0, 0]
    large[..., 1] -= large[:, list(FEET), 1].amin() - 0.1 * TOE_JOINT_HEIGHT
    large[..., 0] += 1.0
    pos = torch.stack([small, large])[None]  # (1, 2, N, 22, 3)
    torch.testing.assert_close(toe_heights(pos)[0], _t([[0.03, 0.03], [0.033, 0.033]]))
    torch.testing.assert_close(floor_depth(pos), _t([0.03]))
    # flat feet: heel and toe soles at the toe joints' heights less each body's lift (the rest
    # skeleton's left toe joint sits 2 mm above its right one)
    flat = pos[0, :, :, list(FEET), 1] - _t([0.0, 0.1 * TOE_JOINT_HEIGHT])[:, None, None]
    sole = sole_heights(pos)[0]  # (H, N, 4)
    torch.testing.assert_close(sole[..., :2], flat)
    torch.testing.assert_close(sole[..., 2:], flat)
    assert flat[:, :, 1].abs().max() < 1e-12
    # a padded slot (any values) does not move the floor
    padded = torch.cat([pos, 0.5 * pos[:, :1]], 1)
    mask = torch.tensor([[True, True, False]])
    torch.testing.assert_close(floor_depth(padded, mask), _t([0.03]))
    assert floor_depth(padded).item() == pytest.approx(0.015)
    # so both people's heels and toes are in stance, and E_gnd's supports meet that floor
    s_3d = _t([0.27])
    assert stance_mask(pos, s_3d).all()
    anchors = torch.full((1, 1, 3, 2, 3), 0.0, dtype=torch.float64)
    anchors[..., 1] = -0.03  # an object's base on the floor people stand on
    support = torch.ones(1, 1, 2, dtype=torch.bool)
    assert ground_energy(pos, s_3d, anchors, support).item() < 1e-12  # rounding of d
    anchors[..., 1] = -0.04  # 1 cm under it: 6 of 6 + 12 foot samples
    assert ground_energy(pos, s_3d, anchors, support).item() == pytest.approx(
        6 * (0.01 / 0.27) ** 2 / (6 + 2 * 3 * 4), rel=1e-5)  # float32 clip: d to ~1e-8 m


def test_resting_feet_do_not_penetrate_the_floor():
    pos = _standing(frames=2)
    pos[..., 1] -= pos[..., list(FEET), 1].amin()  # toe joints exactly on the floor
    s_3d = _t([0.27])
    assert penetration_energy(pos, s_3d).item() == 0.0
    assert ground_energy(pos, s_3d).item() == 0.0
    samples = capsule_axis_samples(pos, 3)
    lowest = samples[..., 1] - capsule_sample_radii(3, pos)[:, :, None]
    assert lowest.min().item() >= -1e-12
    # the untapered foot capsule (r = 3 cm) of the rest table would reach under the floor
    foot = FOOT_BONES[0]  # the left ankle -> foot bone
    untapered = samples[..., foot * 3 + 2, 1] - BONE_RADII["left_foot"]
    assert untapered.min().item() < -0.015
    # a foot 1 cm under the floor does penetrate
    pos[..., 1] -= 0.01
    assert penetration_energy(pos, s_3d).item() > 0


def test_stance_is_detected_at_heels_and_toes_on_ground_truth(ground_truth_clips):
    for clips, _, _ in ground_truth_clips.values():
        pos = torch.tensor(np.stack([c.positions for c in clips]))
        s_3d = _t([scales.s_3d(c.positions) for c in clips])
        stance = stance_mask(pos, s_3d)  # (B, H, N − 1, 4): L/R heel, L/R toe
        toe = pos[..., list(FEET), :]
        # the generator's planted feet: a toe joint at rest at its person's resting height
        # (people's feet differ in thickness, so only the thinnest rest at y = 0)
        rest = toe[..., 1].amin(dim=(2, 3), keepdim=True)  # (B, H, 1, 1)
        planted = ((toe[:, :, :-1, :, 1] - rest < 1e-6)
                   & ((toe[:, :, 1:] - toe[:, :, :-1]).norm(dim=-1) < 1e-6))
        assert (rest[:, :, 0, 0].amax(1) - rest[:, :, 0, 0].amin(1) > 1e-4).any()
        assert planted.float().mean() > 0.5
        # flat: the ankle too at rest at its lowest (a planted toe with the heel raised or
        # rolling is no heel stance)
        ankle = pos[..., list(ANKLES), :]
        low = ankle[..., 1].amin(dim=2, keepdim=True)  # (B, H, 1, 2)
        flat = planted & (ankle[:, :, :-1, :, 1] - low < 1e-6) & (
            (ankle[:, :, 1:] - ankle[:, :, :-1]).norm(dim=-1) < 1e-6)
        assert flat.float().mean() > 0.4
        heels, toes = stance[..., :2], stance[..., 2:]
        assert heels[flat].all() and toes[planted].all()
        ankle_height = pos[:, :, :-1, list(ANKLES), 1] / s_3d.view(-1, 1, 1, 1)
        assert (ankle_height > 0.015).all()  # the printed z test would never find heel stance


def test_foot_skating_counts_sliding_heels_now():
    pos = _standing(frames=6)
    pos[..., 1] -= pos[..., list(FEET), 1].amin()
    s_3d = _t([0.5])
    assert foot_skating_energy(pos, s_3d).item() == 0.0
    pos[..., 0] += 0.01 * torch.arange(6, dtype=torch.float64)[:, None]  # slide 1 cm / frame
    stance = stance_mask(pos, s_3d)
    assert stance[..., 0].all() and stance[..., 2].all()  # left heel and toe (right toe: 2 mm up)
    assert foot_skating_energy(pos, s_3d).item() == pytest.approx(
        stance.double().mean().item() * (0.01 / 0.5) ** 2)


def test_contact_gap_is_measured_from_the_hands_surface():
    b = make_energy_batch(clips=1, num_frames=2, humans=1)
    grids = SDFGrid(b["sdf_values"], b["sdf_origin"], b["sdf_voxel"])
    positions = b["positions"].clone()
    centre = b["object_poses"][0, 0, :, :3]  # 0.6 × 0.4 × 0.4 box, identity rotation
    positions[0, 0, :, 20] = centre + _t([0.34, 0.0, 0.0])  # wrist 4 cm off the end face
    gap = contact_distances(positions, b["object_poses"], grids, torch.tensor([[[0, 20, 0]]]))
    assert JOINT_RADII[20] == BONE_RADII["left_wrist"] == 0.035
    torch.testing.assert_close(gap[0, 0], _t([0.005, 0.005]))  # 0.04 − 0.035: a grip


def _two_people(gap_between_wrists):
    """Two standing bodies whose left wrists are ``gap_between_wrists`` apart along x."""
    first = _standing(frames=2)[0, 0]
    second = first.clone()
    second[..., 0] += first[:, 20, 0].max() - first[..., 0].min() + 0.5  # bodies 0.5 m apart
    second[:, 20] = first[:, 20] + _t([gap_between_wrists, 0.0, 0.0])  # reach over
    return torch.stack([first, second])[None]  # (1, 2, N, 22, 3)


def test_spacing_gap_hand_computed_and_it_fires_before_contact():
    pos = _two_people(0.08)  # wrist spheres 8 − 2·3.5 = 1 cm apart; the forearm ends there too
    margin = _t([0.04 * 0.27])  # m_sp s_3D ≈ 1.1 cm
    gaps = spacing_distances(pos, margin)  # (1, 2·22, N)
    torch.testing.assert_close(gaps[0, 20], _t([0.01, 0.01]))
    torch.testing.assert_close(gaps[0, 22 + 20], _t([0.01, 0.01]))
    s_3d = _t([0.27])
    active = torch.ones_like(gaps, dtype=torch.bool)
    assert spacing_energy(gaps, active, s_3d).item() > 0  # E_sp can fire
    assert spacing_distances(_two_people(0.5), margin)[0, 20].isinf().all()  # far: not measured
    active[0, [20, 42]] = False  # intended contact: the hands' pairs are off
    assert spacing_energy(gaps, active, s_3d).item() == 0.0


def test_body_gaps_broadphase_equals_brute_force_with_gradients():
    gen = torch.Generator().manual_seed(3)
    pos = _two_people(0.07) + 0.01 * torch.randn(1, 2, 2, 22, 3, generator=gen,
                                                 dtype=torch.float64)
    pos = torch.cat([pos, _two_people(0.6)])  # clip 1: apart
    pos.requires_grad_()
    radii = torch.tensor(JOINT_RADII, dtype=torch.float64).view(1, 1, 1, 22)
    margin = _t([0.02, 0.02])
    slow = torch.stack([capsule_body_sdf(pos[:, 0], pos[:, 1]),
                        capsule_body_sdf(pos[:, 1], pos[:, 0])], 1) - radii  # (B, H, N, 22)
    near = slow <= 0.02
    assert near[0].any() and not near[1].any()
    shortfall = lambda g: (0.02 - g).clamp_min(0).square().sum()  # noqa: E731
    want, = torch.autograd.grad(shortfall(slow), pos)
    measured = {}
    for dense in (None, False, True):  # auto, one by one, whole frames
        fast = body_gaps(pos, radii, pos, margin, dense=dense)
        torch.testing.assert_close(fast[near], slow[near])
        assert (fast[~near] > 0.02).all()
        measured[dense] = fast.isfinite()
        got, = torch.autograd.grad(shortfall(fast), pos)
        torch.testing.assert_close(got, want)
    # the per-frame pass measures whole frames but leaves the far spheres unmeasured, as the
    # per-sphere one does: the far spheres of a frame that holds a near one stay +inf
    in_near_frame = measured[True].any(-1, keepdim=True)  # (B, H, N, 1)
    assert torch.equal(measured[True], measured[False])
    assert (in_near_frame & ~measured[True]).any()
    masked = body_gaps(pos, radii, pos, margin, human_mask=torch.tensor([[True, False]] * 2))
    assert masked.isinf().all()  # a padded body is never measured


def test_gradcheck_contact_and_spacing_gaps():
    b = make_energy_batch(clips=1, num_frames=2, humans=1)
    grids = SDFGrid(b["sdf_values"], b["sdf_origin"], b["sdf_voxel"])
    pos = b["positions"].clone()
    pos[0, 0, :, 20] = b["object_poses"][0, 0, :, :3] + _t([0.33, 0.05, 0.02])
    pos.requires_grad_()
    pairs = torch.tensor([[[0, 20, 0]]])
    assert torch.autograd.gradcheck(
        lambda p: contact_distances(p, b["object_poses"], grids, pairs), (pos,))
    people = (_two_people(0.075)[:, :, :1] + 0.003).requires_grad_()  # one frame
    assert torch.autograd.gradcheck(
        lambda p: spacing_distances(p, _t([0.02]))[0, [20, 42]], (people,))
