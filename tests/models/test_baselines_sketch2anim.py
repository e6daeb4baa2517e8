"""Sketch2Anim-INT (Supp. S4.6): frozen backbone, zero-initialised controls shared across entities,
the keyframe / trajectory losses of [13] and the soft contact / penetration losses on hand cases."""

from __future__ import annotations

import pytest
import torch

from generation_factories import B, D_LAT, EMB, H, O, SIL, SMALL, T, fake_decode, make_conditions, randomize
from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.skeleton import TRAJECTORY_JOINTS, WRISTS
from sketch2colab.models.baselines.interaction import (CONTACT_ENTER_M, contact_flags, soft_contact_loss,
                                                      wrist_anchor_distances)
from sketch2colab.models.baselines.sketch2anim import (Sketch2AnimConfig, Sketch2AnimINT, keyframe_loss,
                                                       trajectory_loss)
from sketch2colab.models.denoiser import DenoiserConfig
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.models.energies import DEFAULT_CONFIG, huber, scale_3d


def _model(seed: int = 0) -> Sketch2AnimINT:
    torch.manual_seed(seed)
    model = Sketch2AnimINT(Sketch2AnimConfig(control_dim=16), DenoiserConfig(**SMALL), VPConfig(), D_LAT, H, O,
                           SIL, EMB)
    randomize(model.net)  # a "trained" backbone: every layer acts
    model.freeze_backbone()
    return model


def _inputs(seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, T, H + O, D_LAT, generator=g), torch.full((B,), 0.4),
            torch.ones(B, H + O, dtype=torch.bool))


def test_untrained_controls_leave_the_frozen_backbone_unchanged():
    model = _model()
    z, tau, mask = _inputs()
    cond = make_conditions()
    torch.testing.assert_close(model.eps(z, tau, cond, mask), model.eps(z, tau, None, mask), rtol=0, atol=0)
    # the ControlNet starts as a copy of the frozen encoder
    for a, b in zip(model.controls.control.parameters(), model.net.encoder.parameters()):
        assert a.equal(b)


def test_trained_controls_steer_kept_clips_only():
    model = _model()
    randomize(model.controls, seed=3)
    z, tau, mask = _inputs()
    cond = make_conditions()
    dropped = cond.dropped(torch.tensor([True, False]))
    bare = model.eps(z, tau, None, mask)
    out = model.eps(z, tau, dropped, mask)
    assert not torch.allclose(out[0], bare[0], atol=1e-4)
    torch.testing.assert_close(out[1], bare[1], rtol=0, atol=1e-6)


def test_entity_ids_tell_humans_apart_with_shared_weights():
    model = _model()
    randomize(model.controls, seed=3)
    cond = make_conditions()
    kf = model.controls.keyposes(cond, T)  # (B, T, V, R)
    # the same keypose for both humans gives different features only through e_h
    same = cond.__class__(**{**cond.__dict__, "keyposes_3d": cond.keyposes_3d[:, :, :1].expand_as(cond.keyposes_3d)})
    feats = model.controls.keyposes(same, T)
    assert feats.shape == kf.shape and not torch.allclose(feats[:, :, 0], feats[:, :, 1])
    with torch.no_grad():
        model.controls.ids.weight.zero_()
    feats = model.controls.keyposes(same, T)
    torch.testing.assert_close(feats[:, :, 0], feats[:, :, 1])


def test_loss_trains_the_controls_and_never_the_backbone():
    model = _model()
    z0, _, mask = _inputs()
    n = 4 * T  # fake_decode's frame count
    truth = {"positions": torch.randn(B, H, n, 22, 3), "object_anchors": torch.randn(B, O, n, 4, 3)}
    batch = {"tr_mask": torch.ones(B, H * len(TRAJECTORY_JOINTS), dtype=torch.bool),
             "tr_interval": torch.tensor([10.0, 60.0]).expand(B, H * len(TRAJECTORY_JOINTS), 2),
             "kf_3d": torch.randn(B, 3, H, 22, 3), "kf_time": torch.tensor([[0.0, 0.5, 1.0]] * B),
             "kf_mask": torch.ones(B, 3, dtype=torch.bool), "kf_human_mask": torch.ones(B, H, dtype=torch.bool)}
    def decode(z, m):  # fake_decode plus object anchors that move with the object slot's latent
        out = fake_decode(z, m)
        return {**out, "object_anchors": out["object_poses"][..., None, :3].expand(-1, -1, -1, 4, -1)}

    loss, parts = model.loss(z0, make_conditions(), mask, decode, truth, batch,
                             generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert set(parts) == {"eps_mse", "traj", "key", "contact", "pen"} and torch.isfinite(loss)
    assert all(p.grad is None for p in model.net.parameters())
    assert all(not p.requires_grad for p in model.net.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.controls.parameters())


def test_keyframe_loss_hand_case():
    positions = torch.zeros(1, 2, 5, 22, 3)
    batch = {"kf_3d": torch.zeros(1, 2, 2, 22, 3), "kf_time": torch.tensor([[0.5, 1.0]]),
             "kf_mask": torch.tensor([[True, False]]), "kf_human_mask": torch.tensor([[True, True]])}
    batch["kf_3d"][0, 0, 1, :, 0] = 2.0  # human 1 at keyframe 0 is 2 m off in x; keyframe 1 is padding
    batch["kf_3d"][0, 1] = 9.0
    positions[0, 1, 2, :, 0] = 1.0  # frame 2 = 0.5 (N − 1): 1 m left
    # (human 0: 0, human 1: 1 m²) averaged over the two (keyframe, human) pairs
    assert keyframe_loss(positions, batch).item() == pytest.approx(0.5)


def test_trajectory_loss_counts_active_frames_of_real_trajectories_only():
    positions, truth = torch.zeros(1, 2, 10, 22, 3), torch.zeros(1, 2, 10, 22, 3)
    slots = 2 * len(TRAJECTORY_JOINTS)
    mask = torch.zeros(1, slots, dtype=torch.bool)
    mask[0, 0] = True  # human 0's pelvis only
    interval = torch.tensor([2.0, 5.0]).expand(1, slots, 2)
    positions[0, 0, 3, 0, 1] = 2.0  # inside the interval: (2 m)² on one of 4 active frames
    positions[0, 0, 8, 0, 1] = 5.0  # outside it
    positions[0, 1, 3, 0, 1] = 5.0  # human 1's pelvis has no trajectory
    loss = trajectory_loss(positions, truth, {"tr_mask": mask, "tr_interval": interval})
    assert loss.item() == pytest.approx(4.0 / 4)


def test_soft_contact_loss_hand_case():
    n = 6
    truth = torch.zeros(1, 2, n, 22, 3)
    truth[..., 1] = torch.linspace(0, 1.7, 22)[None, None, None, :]  # a vertical body, scale > 0
    truth[:, :, :, WRISTS[1], 2] = 1.0  # right wrists 1 m in front
    truth[:, 1, ..., 0] += 5.0  # human 1 stands 5 m away
    anchors = torch.zeros(1, 1, n, 1, 3)
    anchors[0, 0, :, 0] = truth[0, 0, 0, WRISTS[0]]  # human 0's left wrist touches the anchor
    pred = truth.clone()
    pred[0, 0, :, WRISTS[0], 0] += 0.3  # the prediction lets go by 0.3 m
    mask = torch.ones(1, 3, dtype=torch.bool)
    gt = wrist_anchor_distances(truth, anchors, mask[:, 2:])
    flags = contact_flags(gt)
    assert flags[0, 0, 0].all() and flags.sum() == n and CONTACT_ENTER_M == 0.10  # one hand in contact
    loss = soft_contact_loss({"positions": pred, "object_anchors": anchors},
                             {"positions": truth, "object_anchors": anchors}, mask)
    s = scale_3d(truth)[0]
    expected = huber(torch.tensor(0.3) / s - DEFAULT_CONFIG.m_cnt, DEFAULT_CONFIG.delta)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    no_object = torch.tensor([[True, True, False]])
    assert soft_contact_loss({"positions": pred, "object_anchors": anchors},
                             {"positions": truth, "object_anchors": anchors}, no_object).item() == 0.0


def test_config_errors_show_the_value():
    with pytest.raises(ConfigError, match="-1"):
        Sketch2AnimConfig(lambda_key=-1)
    with pytest.raises(ConfigError, match="1.5"):
        Sketch2AnimConfig(cond_dropout=1.5)
