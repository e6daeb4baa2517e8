"""CTMC states and pseudo-labels (Supp. S2.6, Table S7): state groups, contact probability, the
pseudo-labels of hand-built clips (approach -> grasp -> carry -> release, a handshake), and the
generator's phase files mapped back to ingested clips."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from factories import make_box_asset
from sketch2colab.datasets.anchors import transform_points
from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.rotations import R2six
from sketch2colab.datasets.skeleton import WRISTS
from sketch2colab.datasets.synth.phase_labels import phase_labels_json
from sketch2colab.models.phases import (STATE_NAMES, clip_pseudo_labels, contact_probability, frames_from_latent,
                                        ground_truth_clip_phases, hand_target_kinematics, level_occupancy,
                                        pool_to_latent, state_groups)

FPS, N = 15.0, 72
GRIP = np.array([-0.34, 0.0, 0.0])  # object frame: 4 cm off the box's −x face


def test_state_groups_and_contact_probability_per_s():
    assert state_groups(3) == {"approach": (0,), "contact": (1,), "hold": (2,)}
    assert state_groups(2) == {"approach": (0,), "contact": (1,), "hold": ()}
    assert state_groups(4) == {"approach": (0,), "contact": (1, 3), "hold": (2,)}
    assert state_groups(5) == {"approach": (0, 4), "contact": (1, 3), "hold": (2,)}
    pi = {2: [0.3, 0.7], 3: [0.2, 0.3, 0.5], 4: [0.1, 0.2, 0.3, 0.4], 5: [0.1, 0.2, 0.3, 0.15, 0.25]}
    expected = {2: 0.7, 3: 0.8, 4: 0.9, 5: 0.65}  # π(contact) (+ π(hold) + π(release))
    for s, values in pi.items():
        assert float(contact_probability(torch.tensor(values))) == pytest.approx(expected[s])
    torch.testing.assert_close(level_occupancy(torch.tensor([0.1, 0.2, 0.3, 0.15, 0.25])),
                               torch.tensor([0.35, 0.35, 0.3]))
    with pytest.raises(ValueError, match="S = 1"):
        contact_probability(torch.ones(4, 1))


def test_pool_to_latent_and_back_hand_case():
    per_frame = torch.arange(12.0).reshape(1, 6, 2)                          # N = 6, C = 2
    pooled = pool_to_latent(per_frame, 3)
    torch.testing.assert_close(pooled, torch.tensor([[[1.0, 2.0], [5.0, 6.0], [9.0, 10.0]]]))
    torch.testing.assert_close(frames_from_latent(pooled, 6)[0, :2], pooled[0, :1].expand(2, 2))


def _body(at: np.ndarray) -> np.ndarray:
    """(N, 22, 3): every joint at ``at`` (N, 3), feet on the floor."""
    pos = np.repeat(at[:, None], 22, 1).copy()
    pos[:, [7, 8, 10, 11], 1] = 0.0
    return pos


def _lerp(a, b, count):
    return a + (b - a) * np.linspace(0.0, 1.0, count)[:, None]


def _carry_clip() -> MotionClip:
    """Frames 0–11 approach (far), 12–23 reach the grip, 24–44 hold (the box moves at 30–44),
    45–56 let go and back away, 57–71 walk away."""
    asset = make_box_asset(extents=(0.6, 0.4, 0.4))
    trans = np.zeros((N, 3))
    trans[:, 1] = 1.0
    trans[30:45, 0] = np.linspace(0.0, 0.6, 15)
    trans[45:, 0] = 0.6
    poses = np.concatenate([trans, np.tile([1.0, 0.0, 0.0, 0.0], (N, 1))], -1)[None]   # (1, N, 7)
    grip = trans + GRIP
    wrist = np.concatenate([_lerp(np.array([-3.0, 1.0, 0.0]), np.array([-1.3, 1.0, 0.0]), 12),
                            _lerp(np.array([-1.3, 1.0, 0.0]), grip[24], 12), grip[24:45],
                            _lerp(grip[44], grip[44] - [0.96, 0.0, 0.0], 12),
                            _lerp(grip[44] - [1.0, 0.0, 0.0], np.array([-3.0, 1.0, 0.0]), 15)])
    person = _body(np.stack([wrist[:, 0] - 0.5, np.full(N, 0.9), np.zeros(N)], -1))
    person[:, WRISTS[1]] = wrist
    person[:, WRISTS[0]] = wrist + [0.0, 0.0, -0.4] - [0.3, 0.0, 0.0]           # left hand stays off the box
    other = _body(np.tile([6.0, 0.9, 3.0], (N, 1)))
    positions = np.stack([person, other]).astype(np.float32)
    six = np.broadcast_to(R2six(np.eye(3)), (2, N, 22, 6)).astype(np.float32)
    anchors = transform_points(poses, asset.anchors[None])
    return MotionClip("carry", "seq", positions, six, FPS, poses.astype(np.float32), anchors.astype(np.float32),
                      (asset.name,))


BOX = np.array([[[-0.3, -0.2, -0.2], [0.3, 0.2, 0.2]]])


def test_kinematics_of_a_hand_that_moves_with_a_turning_box():
    n = 20
    angle = np.linspace(0.0, 1.0, n)
    quat = np.stack([np.cos(angle / 2), np.zeros(n), np.sin(angle / 2), np.zeros(n)], -1)   # about +y
    rot = np.stack([[np.cos(angle), np.zeros(n), np.sin(angle)], [np.zeros(n), np.ones(n), np.zeros(n)],
                    [-np.sin(angle), np.zeros(n), np.cos(angle)]]).transpose(2, 0, 1)        # (n, 3, 3)
    trans = np.stack([np.linspace(0, 1, n), np.ones(n), np.zeros(n)], -1)
    positions = _body(trans + [0.0, 0.0, 2.0])[None]
    positions[0, :, WRISTS[1]] = (rot @ GRIP) + trans                         # rigidly on the box
    poses = np.concatenate([trans, quat], -1)[None]
    anchors = transform_points(poses, make_box_asset().anchors[None])
    dist, speed = hand_target_kinematics(positions, FPS, poses, anchors, BOX)
    np.testing.assert_allclose(dist[1], 0.04, atol=1e-6)                      # channel 1 = right hand of human 0 (anchors are float32)
    np.testing.assert_allclose(speed[1], 0.0, atol=1e-6)                      # still in the box's frame
    assert (speed[0] > 0.1).all()                                             # the free left hand is not


def test_pseudo_labels_of_approach_grasp_carry_release():
    clip = _carry_clip()
    labels = {s: clip_pseudo_labels(clip, BOX, s) for s in (1, 2, 3, 4, 5)}
    for s, lab in labels.items():
        assert lab.shape == (N, s) and np.allclose(lab.sum(-1), 1.0) and (lab >= -1e-6).all()
    names = {s: np.array(STATE_NAMES[s])[lab.argmax(-1)] for s, lab in labels.items()}
    spans = {"approach": range(0, 6), "reach": range(15, 22), "carry": range(26, 43),
             "let_go": range(47, 54), "away": range(62, 72)}
    expected = {
        3: {"approach": "approach_withdraw", "reach": "contact_release", "carry": "hold_carry",
            "let_go": "contact_release", "away": "approach_withdraw"},
        2: {"approach": "approach_withdraw", "reach": "contact", "carry": "contact", "let_go": "contact",
            "away": "approach_withdraw"},
        4: {"approach": "approach_withdraw", "reach": "contact", "carry": "hold_carry", "let_go": "release",
            "away": "approach_withdraw"},
        5: {"approach": "approach", "reach": "contact", "carry": "hold_carry", "let_go": "release",
            "away": "withdraw"},
    }
    for s, table in expected.items():
        for span, state in table.items():
            assert set(names[s][list(spans[span])]) == {state}, (s, span, names[s][list(spans[span])])
    assert np.all(labels[1] == 1.0)


def test_pseudo_labels_of_a_handshake_without_objects():
    n = 60
    shake = 0.03 * np.sin(np.arange(n) / FPS * 2 * np.pi * 2.5)
    meet = np.stack([np.zeros(n), 1.0 + shake, np.zeros(n)], -1)
    a_wrist = np.concatenate([_lerp(np.array([-1.2, 1.0, 0.3]), np.array([-0.9, 1.0, 0.3]), 10),
                              _lerp(np.array([-0.9, 1.0, 0.3]), meet[20] - [0.03, 0, 0], 10),
                              meet[20:40] - [0.03, 0.0, 0.0], _lerp(meet[39] - [0.03, 0, 0], np.array([-1.2, 1.0, 0.3]), 20)])
    b_wrist = a_wrist * [-1.0, 1.0, 1.0]
    bodies = []
    for wrist, side in ((a_wrist, -1.0), (b_wrist, 1.0)):
        body = _body(np.stack([np.full(n, side * 1.0), np.full(n, 0.9), np.zeros(n)], -1))
        body[:, WRISTS[1]] = wrist
        body[:, WRISTS[0]] = [side * 1.0, 0.8, -0.3]
        bodies.append(body)
    six = np.broadcast_to(R2six(np.eye(3)), (2, n, 22, 6)).astype(np.float32)
    clip = MotionClip("shake", "seq", np.stack(bodies).astype(np.float32), six, FPS)
    dist, speed = hand_target_kinematics(clip.positions, FPS, clip.object_poses, clip.object_anchors, np.zeros((0, 2, 3)))
    np.testing.assert_allclose(dist[1, 22:38], 0.06, atol=1e-5)              # wrist to the other's wrist
    np.testing.assert_allclose(speed[1, 22:38], 0.0, atol=1e-4)              # shaking together
    lab = clip_pseudo_labels(clip, np.zeros((0, 2, 3)), 3).argmax(-1)
    assert set(lab[:4]) == {0} and set(lab[24:37]) == {2} and set(lab[14:19]) == {1}


def _write_phase_file(path, phases):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(phase_labels_json(phases, FPS)))


def test_ground_truth_phases_map_back_to_the_raw_window(tmp_path):
    phases = np.zeros((2, 50), np.int8)
    phases[0, 12:20], phases[1, 15:18] = 1, 2
    _write_phase_file(tmp_path / "human_object_motions" / "20231002" / "004" / "phase_labels.json", phases)
    _write_phase_file(tmp_path / "phase_labels" / "7.json", phases[::-1].copy())
    clip = _carry_clip()
    window = clip.window(0, 20, "core4d:20231002/004:10").replace(source_id="20231002/004", start_frame=10,
                                                                  dataset="core4d")
    got = ground_truth_clip_phases(tmp_path, window)
    np.testing.assert_array_equal(got, phases.max(0)[10:30])                  # the more engaged person
    ih = window.replace(source_id="7", dataset="interhuman")
    np.testing.assert_array_equal(ground_truth_clip_phases(tmp_path, ih), phases.max(0)[10:30])
    assert ground_truth_clip_phases(tmp_path, window.replace(source_id="20231002/005")) is None
    with pytest.raises(InputFormatError, match="ingested from"):
        ground_truth_clip_phases(tmp_path, window.replace(start_frame=40))


def test_frame_contact_gate_hand_computed_for_each_state_set():
    from sketch2colab.models.phases import frame_contact_gate

    # S = 3, two latent steps over four frames: g = w_cnt π(contact) + w_hold π(hold)
    pi = torch.tensor([[[0.2, 0.3, 0.5], [0.6, 0.4, 0.0]]], dtype=torch.float64)
    gate = frame_contact_gate(pi, 4, w_cnt=2.0, w_hold=4.0)
    assert torch.allclose(gate, torch.tensor([[2.6, 2.6, 0.8, 0.8]], dtype=torch.float64))
    # S = 2: the contact state merges hold (no hold group)
    two = frame_contact_gate(torch.tensor([[[0.3, 0.7]]], dtype=torch.float64), 2, 2.0, 4.0)
    assert torch.allclose(two, torch.tensor([[1.4, 1.4]], dtype=torch.float64))
    # S = 4 (A, C, H, R): release counts with contact
    four = frame_contact_gate(torch.tensor([[[0.1, 0.2, 0.3, 0.4]]], dtype=torch.float64), 1, 2.0, 4.0)
    assert torch.allclose(four, torch.tensor([[2 * 0.6 + 4 * 0.3]], dtype=torch.float64))
