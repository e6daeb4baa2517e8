"""models/align.py, models/lift.py: InfoNCE, unprojection, the encoders, the camera-ray lift, f_γ,
L_lat (S34), E_lat (S35)."""

import math

import numpy as np
import pytest
import torch

from factories import make_clip, make_storyboard
from sketch2colab.datasets.skeleton import REST_POSE, TRAJECTORY_JOINTS
from sketch2colab.models.align import (AlignConfig, StoryboardAligner, camera_rays, condition_masks,
                                       info_nce, latent_energy, latent_loss, unproject_rays)
from sketch2colab.models.lift import (BONE_LENGTHS_M, FOOT_HEIGHTS_M, KeyposeLift, TrajectoryLift,
                                      bone_length_loss, plane_depth, ray_geometry)
from sketch2colab.pipelines.training.data import (DataConfig, MotionWindowDataset, collate_batch,
                                                  compute_feature_stats, read_split, resample_polyline)
from sketch2colab.pipelines.training.stage_align import lift_errors, retrieval_topk
from sketch2colab.storyboard.camera import look_at, project_points, project_points_orthographic

CFG = AlignConfig(width=16, embed_dim=8, layers=1, heads=2, trajectory_points=8, silhouette_size=16, lift_width=16)
DATA = DataConfig(clip_frames=16, window_frames=16, trajectory_points=8, silhouette_size=16)


def _batch(n=3):
    clips = [make_clip(num_frames=16, seed=i, clip_id=f"c{i}") for i in range(n)]
    sbs = {c.clip_id: make_storyboard(c, seed=i) for i, c in enumerate(clips)}
    ds = MotionWindowDataset(clips, compute_feature_stats(clips), DATA, 2, 1, storyboards=sbs)
    return collate_batch([ds[i] for i in range(len(ds))], 2, 1)


def test_info_nce_hand_case():
    a = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    b = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    tau = 0.5
    # logits = I / tau; each row: -log(e^{2} / (e^{2} + e^{0}))
    expected = -math.log(math.exp(2.0) / (math.exp(2.0) + 1.0))
    assert float(info_nce(a, b, tau)) == pytest.approx(expected, rel=1e-6)
    masked = info_nce(torch.randn(3, 2), torch.randn(3, 2), 0.07, torch.tensor([True, False, False]))
    assert float(masked) == 0.0  # one row: no negatives, no loss


@pytest.mark.parametrize("ortho", [False, True])
def test_unproject_inverts_projection(ortho):
    torch.manual_seed(0)
    sb = make_storyboard(make_clip(num_frames=8))
    k = torch.tensor(sb.camera.intrinsics, dtype=torch.float64)[None]
    e = torch.tensor(sb.camera.world_to_camera, dtype=torch.float64)[None]
    pts = torch.randn(1, 5, 3, dtype=torch.float64) * 0.5 + torch.tensor([0.3, 1.0, 0.0])
    proj = project_points_orthographic if ortho else project_points
    uv = proj(pts, k, e)
    depth = (pts @ e[0, :3, :3].T + e[0, :3, 3])[..., 2]
    back = unproject_rays(camera_rays(uv, k), depth, e, torch.tensor([ortho]))
    torch.testing.assert_close(back, pts)


def test_resample_polyline_hand_case():
    line = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    np.testing.assert_allclose(resample_polyline(line, 4)[:, 0], [0.0, 1.0, 2.0, 3.0])
    pts3 = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    # parameterised by the reference's arc length: the midpoint falls at 1.5 / 3 of it
    np.testing.assert_allclose(resample_polyline(pts3, 3, reference=line)[1, 0], 1.25)


def test_aligner_shapes_and_masks():
    torch.manual_seed(0)
    batch = _batch()
    model = StoryboardAligner(CFG, latent_dim=4)
    s2, s3 = model.encode_2d(batch), model.encode_3d(batch)
    for y in ("kf", "tr", "o"):
        assert s2[y].shape == s3[y].shape == (3, 8)
        torch.testing.assert_close(s2[y].norm(dim=-1), torch.ones(3))
    assert s2["kf_3d"].shape == batch["kf_3d"].shape == (3, 3, 2, 22, 3)
    slots = 2 * len(TRAJECTORY_JOINTS)  # (human, trajectory joint) slots
    assert s2["tr_3d"].shape == batch["tr_3d"].shape == (3, slots, 8, 3)
    f = model.project_latent(torch.randn(3, 4, 3, 4), torch.tensor([[True, True, False]] * 3))
    assert f.shape == (3, 8)
    assert all(m.all() for m in condition_masks(batch).values())


def test_latent_energy_and_loss_hand_case():
    f = torch.tensor([[1.0, 0.0]])
    s = {"kf": torch.tensor([[0.0, 1.0]]), "tr": torch.tensor([[1.0, 0.0]]), "o": torch.tensor([[0.0, 0.0]])}
    # Eq. (S35): 2 + 0 + 1
    assert latent_energy(f, s).tolist() == [3.0]
    masks = {y: torch.tensor([True]) for y in s}
    # Eq. (S34) with a batch of one: InfoNCE is 0, so L_lat is the sum of squared errors
    assert float(latent_loss(f, s, masks)) == pytest.approx(3.0)
    f2 = torch.tensor([[1.0, 0.0]], requires_grad=True)
    s3 = {y: v.clone().requires_grad_(True) for y, v in s.items()}
    latent_loss(f2, s3, masks).backward()
    assert s3["kf"].grad is None or float(s3["kf"].grad.abs().sum()) == 0.0  # sg[.] on the MSE


def test_retrieval_topk_hand_case():
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    k = torch.tensor([[1.0, 0.0], [1.0, 0.1], [0.0, 1.0]])
    out = retrieval_topk(q, k, torch.ones(3, dtype=torch.bool), ks=(1, 2))
    # cosines: query 0 -> key 0 (own) best: rank 0. Query 1 -> key 2 beats its own key 1: rank 1.
    # Query 2 = (1, 1) -> key 1 (0.77) beats its own key 2 (0.71), key 0 ties it (0.71) and a
    # tie counts against the query: rank 2. So top-1 = 1/3 and top-2 = 2/3.
    assert out["top1"] == pytest.approx(1 / 3) and out["top2"] == pytest.approx(2 / 3)
    assert out["gallery"] == 3


def test_retrieval_topk_scores_collapsed_embeddings_zero():
    # An encoder that maps every clip to one embedding must not look perfect.
    same = torch.ones(4, 8)
    out = retrieval_topk(same, same, torch.ones(4, dtype=torch.bool), ks=(1, 3))
    assert out["top1"] == 0.0 and out["top3"] == 0.0
    masked = retrieval_topk(torch.eye(4), torch.eye(4), torch.tensor([True, True, False, False]))
    assert masked == {"top1": 1.0, "top5": 1.0, "gallery": 2.0}


def test_alignment_training_beats_chance_on_built_in_clips(training_chain):
    # Clips made by the real stages (synth -> ingest -> storyboard): make_clip's clips differ only
    # by small joint jitter and share camera, object and silhouettes, so their InfoNCE cannot
    # leave the chance plateau log(B); built-in clips differ as real data does.
    data = DataConfig(motion_dir=str(training_chain["motion"]), storyboard_dir=str(training_chain["storyboard"]),
                      trajectory_points=8, silhouette_size=16)
    clips, boards = read_split(data, "train", with_storyboards=True)
    clips = clips[:8]
    ds = MotionWindowDataset(clips, compute_feature_stats(clips), data, 2, 1, storyboards=boards)
    batch = collate_batch([ds[i] for i in range(len(ds))], 2, 1)
    assert all(m.all() for m in condition_masks(batch).values())
    torch.manual_seed(0)
    model = StoryboardAligner(CFG)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    history = []
    # 40 steps: the object InfoNCE leaves the chance plateau later when clips share a mesh
    # (their silhouettes then differ only by pose); these 8 clips show 6 meshes
    for _ in range(40):
        s2, s3 = model.encode_2d(batch), model.encode_3d(batch)
        nce = [info_nce(s2[y], s3[y]) for y in ("kf", "tr", "o")]
        err = lift_errors(s2, batch)  # the stage's masked lift loss: K varies, padded slots are not
        lift = sum((err[y].pow(2) * err[f"{y}_mask"]).sum() / err[f"{y}_mask"].sum() for y in ("kf", "tr"))
        opt.zero_grad()
        (sum(nce) + lift).backward()
        opt.step()
        history.append([float(v.detach()) for v in nce] + [float(lift.detach())])
    chance = math.log(len(ds))  # InfoNCE of embeddings that carry no information about the pairing
    first, last = np.array(history[0]), np.array(history[-1])
    assert (last[:3] < chance).all(), last
    assert last[:3].sum() < 0.7 * 3 * chance, last
    assert last[3] < 0.5 * first[3], (first, last)


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="temperature"):
        AlignConfig(temperature=0.0)
    with pytest.raises(ValueError, match="silhouette_size"):
        AlignConfig(silhouette_size=10)
    with pytest.raises(ValueError, match="lift must be one of"):
        AlignConfig(lift="mlp")


# --- the camera-ray lift (models/lift.py) ----------------------------------------------------

def _camera(eye=(0.0, 3.0, 6.0), target=(0.0, 0.8, 0.0), focal=800.0):
    k = torch.tensor([[focal, 0.0, 256.0], [0.0, focal, 256.0], [0.0, 0.0, 1.0]])[None]
    e = torch.tensor(look_at(np.array(eye), np.array(target)), dtype=torch.float32)[None]
    return k, e


def _standing(x=0.0, z=0.0):
    """The rest pose standing at (x, z), its ankles and toes exactly FOOT_HEIGHTS_M above the floor, (22, 3)."""
    toe = REST_POSE[[10, 11], 1].mean()
    body = REST_POSE + [x, FOOT_HEIGHTS_M[10] - toe, z]
    for j, height in FOOT_HEIGHTS_M.items():
        body[j, 1] = height  # moves the ankles by ~1 mm
    return torch.tensor(body, dtype=torch.float32)


def test_plane_depth_hand_case():
    # camera at height 3 looking straight down (-Y): the floor y = 0 is 3 m away along its axis,
    # the plane y = 1 is 2 m away; a ray that goes up never meets the floor.
    origin = torch.tensor([[0.0, 3.0, 0.0], [0.0, 3.0, 0.0], [0.0, 3.0, 0.0]])
    direction = torch.tensor([[0.0, -1.0, 0.0], [0.6, -1.0, 0.0], [0.0, 0.5, 1.0]])
    depth, valid = plane_depth(origin, direction, torch.tensor([0.0, 1.0, 0.0]))
    assert depth[:2].tolist() == pytest.approx([3.0, 2.0]) and valid.tolist() == [True, True, False]


@pytest.mark.parametrize("ortho", [False, True])
def test_ray_geometry_matches_unprojection(ortho):
    k, e = _camera()
    uv = torch.tensor([[[100.0, 300.0], [256.0, 256.0]]])
    rays = camera_rays(uv, k)
    origin, direction = ray_geometry(rays, e, torch.tensor([ortho]))
    for z in (2.0, 7.5):
        torch.testing.assert_close(origin + z * direction, unproject_rays(rays, torch.full((1, 2), z), e,
                                                                          torch.tensor([ortho])))


def _keypose_batch(bodies):
    """A batch of one clip, one keyframe, the given (H, 22, 3) bodies drawn exactly by a known camera."""
    k, e = _camera()
    pts = torch.stack(bodies)[None, None]  # (1, 1, H, 22, 3)
    uv = project_points(pts.reshape(1, -1, 3), k, e).reshape(*pts.shape[:-1], 2)
    return {"kf_2d": uv, "kf_vis": torch.ones(pts.shape[:-1], dtype=torch.bool), "intrinsics": k,
            "world_to_camera": e, "orthographic": torch.tensor([False])}, pts


def test_keypose_lift_anchor_is_the_persons_ground_depth():
    # Untrained (zero-initialised outputs), the lift puts every joint at the floor depth of the
    # person's ankles and toes, wherever the person stands: the reference is the person, not the
    # world origin (the first heads' |t|).
    batch, pts = _keypose_batch([_standing(-1.0, 0.5), _standing(1.5, -2.0)])
    lift = KeyposeLift(width=16)
    out = lift(batch)
    e = batch["world_to_camera"][0]
    cam_z = (pts @ e[:3, :3].T + e[:3, 3])[..., 2]  # (1, 1, H, 22) true camera depths
    feet = list(FOOT_HEIGHTS_M)
    torch.testing.assert_close(out["kf_anchor_depth"], cam_z[..., feet].mean(-1), atol=1e-4, rtol=1e-5)
    # each lifted joint lies on its own camera ray: it projects back to the drawn pixel
    back = project_points(out["kf_3d"].reshape(1, -1, 3), batch["intrinsics"], e[None])
    torch.testing.assert_close(back.reshape(batch["kf_2d"].shape), batch["kf_2d"], atol=1e-3, rtol=1e-4)


def test_bone_length_prior_is_zero_on_the_rest_pose():
    body = torch.tensor(REST_POSE, dtype=torch.float32)[None]
    assert float(bone_length_loss(body, torch.tensor([True]))) == pytest.approx(0.0, abs=1e-10)
    longer = body * 1.1
    expected = float(np.mean((0.1 * BONE_LENGTHS_M) ** 2))
    assert float(bone_length_loss(longer, torch.tensor([True]))) == pytest.approx(expected, rel=1e-4)
    assert float(bone_length_loss(longer, torch.tensor([False]))) == 0.0


def test_trajectory_lift_reference_puts_the_toes_on_the_floor():
    # Two frames of a person standing still: the toe strokes lift to the floor exactly, and every
    # other joint's reference is the ground depth moved up by its height (joint heights start at
    # the rest pose's, so the reference of the rest pose's own joints is exact up to the
    # ground point's offset below the joint).
    k, e = _camera()
    body = _standing(0.3, -0.5)
    nt = len(TRAJECTORY_JOINTS)
    pts = body[list(TRAJECTORY_JOINTS)][None, None, :, None].expand(1, 1, nt, 2, 3)  # (B, H, J_t, P, 3)
    pts = torch.cat([pts, torch.zeros_like(pts)], 1).reshape(1, 2 * nt, 2, 3)  # second human absent
    uv = project_points(pts.reshape(1, -1, 3), k, e).reshape(1, 2 * nt, 2, 2)
    mask = torch.tensor([[True] * nt + [False] * nt])
    batch = {"tr_2d": uv, "tr_mask": mask, "intrinsics": k, "world_to_camera": e,
             "orthographic": torch.tensor([False])}
    with torch.no_grad():
        out = TrajectoryLift(max_humans=2, width=16)(batch)
    lifted = out["tr_3d"][0, :nt]
    for j in (10, 11):
        i = TRAJECTORY_JOINTS.index(j)
        torch.testing.assert_close(lifted[i], pts[0, i], atol=1e-4, rtol=1e-4)
    err = (lifted - pts[0, :nt]).norm(dim=-1)
    # the rest pose's pelvis, head and wrists stand 5-14 cm (horizontally) off the toes' midpoint
    assert 0.04 < float(err.max()) < 0.15
