"""Guidance targets from storyboards alone, and every energy term assembled from them."""

import dataclasses

import numpy as np
import pytest
import torch

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.skeleton import NUM_JOINTS, TRAJECTORY_JOINTS, WRISTS
from sketch2colab.models.energies import (
    TERM_NAMES, build_guidance_targets, contact_windows, energy_terms, frame_features,
)
from sketch2colab.models.energies.ground_truth import ground_truth_motion, noisy_motion
from sketch2colab.pipelines.training.data import DataConfig, storyboard_arrays
from sketch2colab.storyboard.synthesize import StoryboardConfig, synthesize_storyboard
from sketch2colab.storyboard.types import Event

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _targets(clips, boards, objects, **kwargs):
    return build_guidance_targets(boards, objects, [c.object_names for c in clips],
                                  dtype=torch.float64, **kwargs)


def _noisy(clips, seed=0, **kwargs):
    return noisy_motion(ground_truth_motion(clips, **kwargs), torch.Generator().manual_seed(seed))


def test_contact_windows_follow_onset_and_offset_events():
    events = (Event(3, "contact_onset", 0, 20), Event(7, "contact_offset", 0, 20),
              Event(5, "contact_offset", 1, 21),  # no onset before it: in contact from frame 0
              Event(2, "contact_onset", 1, 20), Event(4, "contact_onset", 1, 20),  # two partners
              Event(6, "contact_offset", 1, 20), Event(1, "stance_onset", 0, 10))
    windows = contact_windows(events, num_humans=2, num_frames=10)
    expected = np.zeros((2, 2, 10), bool)
    expected[0, 0, 3:7] = True
    expected[1, 1, :5] = True
    expected[1, 0, 2:] = True  # one offset for two onsets: still holding at the end
    np.testing.assert_array_equal(windows, expected)
    assert not contact_windows((), 2, 10).any()


def test_targets_of_an_object_clip(ground_truth_clips):
    clips, boards, objects = ground_truth_clips["core4d"]
    t = _targets(clips, boards, objects)
    b, k = len(clips), max(sb.num_keyframes for sb in boards)
    assert t.keyposes_2d.shape == (b, k, 2, NUM_JOINTS, 2) and t.human_mask.all()
    assert t.grids is not None and t.object_points.shape == (b, 1, 256, 3)
    assert t.hand_object_contact.all() and t.contact_window.any()
    for i, (clip, sb) in enumerate(zip(clips, boards)):
        record = objects[clip.object_names[0]]
        support = t.support_mask[i, 0].numpy()
        base = record.asset.vertices[:, 1].min()
        np.testing.assert_allclose(record.asset.anchors[support, 1], base, atol=1e-3)
        window = contact_windows(sb.events, 2, sb.num_frames)
        np.testing.assert_array_equal(t.contact_window[i].numpy(), window)
        spacing = t.spacing_active[i].view(2, NUM_JOINTS, -1).numpy()
        np.testing.assert_array_equal(spacing[:, list(WRISTS)], ~window)  # off in contact
        assert spacing[:, [0, 15]].all()  # pelvis, head: always on
        for tr in sb.trajectories:
            slot = list(t.trajectory_joints[i, tr.human]).index(tr.joint)
            expected = tr.human * len(TRAJECTORY_JOINTS) + TRAJECTORY_JOINTS.index(tr.joint)
            assert t.lift_slot[i, tr.human, slot] == expected
            assert tuple(t.intervals[i, tr.human, slot].tolist()) == tr.active_interval
            assert t.segments_2d[i, tr.human, slot].sum() == sum(len(s) - 1 for s in tr.strokes)


def test_targets_of_clips_without_objects(ground_truth_clips):
    clips, boards, _ = ground_truth_clips["interhuman"]
    t = _targets(clips, boards, None)
    assert t.grids is None and t.object_points is None and not t.object_mask.any()
    assert not t.hand_object_contact.any()
    # hand–hand contact (recorded under human 0) switches spacing off for both people's hands
    for i, sb in enumerate(boards):
        touching = contact_windows(sb.events, 2, sb.num_frames).any((0, 1))
        spacing = t.spacing_active[i].view(2, NUM_JOINTS, -1)[:, list(WRISTS)].numpy()
        assert not spacing[..., touching].any() and spacing[..., ~touching].all()


def test_builder_rejects_inconsistent_batches(ground_truth_clips):
    clips, boards, objects = ground_truth_clips["core4d"]
    names = [c.object_names for c in clips]
    short = dataclasses.replace(boards[1], num_frames=60)
    with pytest.raises(InputFormatError, match="60 frames"):
        build_guidance_targets([boards[0], short], objects, names[:2])
    with pytest.raises(InputFormatError, match="max_humans=1"):
        build_guidance_targets(boards[:1], objects, names[:1], max_humans=1)
    with pytest.raises(InputFormatError, match="no object-table record"):
        build_guidance_targets(boards[:1], {}, names[:1])


def test_energy_terms_are_every_term_per_clip_and_finite(ground_truth_clips):
    for clips, boards, objects in ground_truth_clips.values():
        t = _targets(clips, boards, objects or None)
        motion = {k: v.requires_grad_() for k, v in _noisy(clips).items()}
        terms = energy_terms(motion, t)
        assert sorted(terms) == sorted(TERM_NAMES)
        for name, value in terms.items():
            assert value.shape == (len(clips),) and torch.isfinite(value).all(), name
            grads = torch.autograd.grad(value.sum(), list(motion.values()), allow_unused=True)
            assert all(g is None or torch.isfinite(g).all() for g in grads), name


def test_clips_without_objects_have_zero_contact_with_zero_gradient(ground_truth_clips):
    clips, boards, _ = ground_truth_clips["interhuman"]
    t = _targets(clips, boards, None)
    motion = {k: v.requires_grad_() for k, v in _noisy(clips).items()}
    terms = energy_terms(motion, t)
    assert torch.equal(terms["cnt"], torch.zeros(len(clips), dtype=torch.float64))
    grad, = torch.autograd.grad(terms["cnt"].sum(), motion["positions"])
    assert torch.equal(grad, torch.zeros_like(grad))


def test_zero_s_2d_gives_zero_energy_and_finite_gradients(ground_truth_clips):
    # a clip with no annotated 2D point: the 2D energies are 0 and their gradients must be too
    clips, boards, objects = ground_truth_clips["core4d"]
    t = _targets(clips[:1], boards[:1], objects)
    bare = dataclasses.replace(t, s_2d=torch.zeros_like(t.s_2d),
                               keypose_mask=torch.zeros_like(t.keypose_mask),
                               segments_2d=torch.zeros_like(t.segments_2d))
    motion = {k: v.requires_grad_() for k, v in _noisy(clips[:1]).items()}
    terms = energy_terms(motion, bare)
    for name in ("key_2d", "tr_2d"):
        assert terms[name].item() == 0.0
        grad, = torch.autograd.grad(terms[name].sum(), motion["positions"])
        assert torch.equal(grad, torch.zeros_like(grad)), name
    annotated = dataclasses.replace(t, s_2d=torch.zeros_like(t.s_2d))  # a stored s_2D of 0
    total = sum(energy_terms(motion, annotated).values())
    grad, = torch.autograd.grad(total.sum(), motion["positions"])
    assert torch.isfinite(total).all() and torch.isfinite(grad).all()


def test_padded_slots_do_not_change_the_present_ones(ground_truth_clips):
    c_clips, c_boards, objects = ground_truth_clips["core4d"]
    i_clips, i_boards, _ = ground_truth_clips["interhuman"]
    # different keyframe counts and trajectory counts (one trajectory fewer in the first)
    first = dataclasses.replace(c_boards[0], trajectories=c_boards[0].trajectories[:-1])
    k = 2 if first.num_keyframes != 2 else 3
    second = synthesize_storyboard(i_clips[0], {}, StoryboardConfig.from_dict(
        {"keyframes": {"num_keyframes": [k, k]}}), seed=5)
    assert first.num_keyframes != second.num_keyframes == k
    assert len(first.trajectories) != len(second.trajectories)
    clips = [c_clips[0], i_clips[0]]
    batch = _targets(clips, [first, second], objects, max_humans=3, max_objects=2)
    motion = _noisy(clips, max_humans=3, max_objects=2)
    gen = torch.Generator().manual_seed(1)
    garbage = lambda x: 5 * torch.randn(x.shape, generator=gen, dtype=x.dtype)  # noqa: E731
    motion["positions"][:, 2] = garbage(motion["positions"][:, 2])  # padded human
    motion["rotations_6d"][:, 2] = garbage(motion["rotations_6d"][:, 2])
    motion["object_poses"][:, 1, :, :3] = garbage(motion["object_poses"][:, 1, :, :3])
    motion["object_poses"][1, 0, :, :3] = garbage(motion["object_poses"][1, 0, :, :3])
    motion["object_anchors"][:, 1] = garbage(motion["object_anchors"][:, 1])
    motion["object_anchors"][1] = garbage(motion["object_anchors"][1])
    together = energy_terms(motion, batch)
    assert together["cnt"][0] > 0 and together["pen"][0] > 0
    for i, board in enumerate([first, second]):
        alone = _targets(clips[i:i + 1], [board], objects if i == 0 else None)
        one = {k: v[i:i + 1, :2] if k in ("positions", "rotations_6d") else v[i:i + 1, :1]
               for k, v in motion.items()}
        for name, value in energy_terms(one, alone).items():
            torch.testing.assert_close(together[name][i], value[0], rtol=1e-10, atol=1e-15,
                                       msg=f"clip {i}, term {name}")


def test_with_lifted_swaps_in_the_aligners_proxies(ground_truth_clips):
    clips, boards, objects = ground_truth_clips["core4d"]
    t = _targets(clips, boards, objects)
    arrays = [storyboard_arrays(sb, c, DataConfig(trajectory_points=16), 2)
              for sb, c in zip(boards, clips)]
    slots = torch.tensor(np.stack([a["tr_3d"] for a in arrays]),
                         dtype=torch.float64)  # (B, 2 · len(TRAJECTORY_JOINTS), 16, 3)
    mask = torch.tensor(np.stack([a["tr_mask"] for a in arrays]))
    mask[0, 1] = False  # no lift for human 0's left wrist in clip 0
    lifted = t.with_lifted(t.keyposes_3d + 0.01, slots, mask)
    assert lifted.paths_3d.shape[-2:] == (16, 3)
    for tr in boards[1].trajectories:
        slot = list(t.trajectory_joints[1, tr.human]).index(tr.joint)
        torch.testing.assert_close(lifted.paths_3d[1, tr.human, slot],
                                   slots[1, tr.human * len(TRAJECTORY_JOINTS)
                                         + TRAJECTORY_JOINTS.index(tr.joint)])
    wrist = list(t.trajectory_joints[0, 0]).index(20)
    assert not lifted.segments_3d[0, 0, wrist].any() and lifted.segments_3d[0, 1].any()
    motion = ground_truth_motion(clips)
    assert (energy_terms(motion, lifted)["key_3d"] > energy_terms(motion, t)["key_3d"]).all()
    with pytest.raises(ValueError, match="keyposes_3d must be"):
        t.with_lifted(t.keyposes_3d[:, :1], slots, mask)
    with pytest.raises(ValueError, match="trajectory_slots_3d"):
        t.with_lifted(t.keyposes_3d, slots[:, :len(TRAJECTORY_JOINTS)],  # one human's slots
                      mask[:, :len(TRAJECTORY_JOINTS)])


def test_frame_features_for_the_ctmc(ground_truth_clips):
    clips, boards, objects = ground_truth_clips["core4d"]
    t = _targets(clips, boards, objects, max_humans=3)
    motion = ground_truth_motion(clips, max_humans=3)
    f = frame_features(motion, t)
    b, n = len(clips), clips[0].num_frames
    assert f["hand_object"].shape == (b, n, 3, 2) and f["foot_ground"].shape == (b, n, 3, 4)
    assert f["has_object"].all() and (f["hand_object"][:, :, 2] == 0).all()  # padded human
    inside = f["contact_window"][:, :, :2] > 0
    # a gripping hand's surface is within a few millimetres of the object (gap / s_3D ~ 0.02)
    assert f["hand_object"][:, :, :2][inside].median() < 0.05
    assert f["hand_object"][:, :, :2][~inside].median() > 0.5
    assert (f["foot_ground"][:, :, :2].amin(1) < 1e-6).all()  # every foot rests at some point
    people = ground_truth_clips["interhuman"]
    g = frame_features(ground_truth_motion(people[0]), _targets(people[0], people[1], None))
    assert not g["has_object"].any() and (g["hand_object"] == 0).all()


def test_energy_terms_gradients_match_finite_differences(ground_truth_clips):
    for clips, boards, objects in ground_truth_clips.values():
        t = _targets(clips[:1], boards[:1], objects or None)
        motion = _noisy(clips[:1], seed=3)
        gen = torch.Generator().manual_seed(4)
        direction = {k: torch.randn(v.shape, generator=gen, dtype=v.dtype)
                     for k, v in motion.items()}
        leaves = {k: v.clone().requires_grad_() for k, v in motion.items()}
        terms = energy_terms(leaves, t)
        # E_foot's stance mask is a step function: the step must not flip a sole across ε_z
        # (with 1e-6 one InterHuman sole, 2e-6 s_3D from it, flipped)
        eps = 1e-7
        plus = energy_terms({k: v + eps * direction[k] for k, v in motion.items()}, t)
        minus = energy_terms({k: v - eps * direction[k] for k, v in motion.items()}, t)
        for name in TERM_NAMES:
            grads = torch.autograd.grad(terms[name].sum(), list(leaves.values()), allow_unused=True)
            analytic = sum((g * direction[k]).sum() for g, k in zip(grads, leaves) if g is not None)
            numeric = (plus[name] - minus[name]).sum() / (2 * eps)
            assert float(analytic) == pytest.approx(float(numeric), rel=1e-5, abs=1e-12), name


def test_targets_move_to_a_device_as_a_whole(ground_truth_clips):
    clips, boards, objects = ground_truth_clips["core4d"]
    moved = _targets(clips[:1], boards[:1], objects).to("meta")
    tensors = [getattr(moved, f.name) for f in dataclasses.fields(moved)
               if isinstance(getattr(moved, f.name), torch.Tensor)] + list(moved.grids)
    assert len(tensors) > 20 and all(x.device.type == "meta" for x in tensors)
    assert moved.num_frames == 120 and moved.camera_model == boards[0].camera.model
