"""The printed / previous forms of the energies issue 15 changed, measured on the same clips.

Used by ``energies_ground_truth.py`` to print each baseline next to the library's figure:

* Eq. (S21) as printed, dist = −τ log Σ_s exp(−d_s/τ) (same floored arc lengths): is the
  truth still lower than a noisy copy under E_tr, and on how many active truth frames is the
  distance negative;
* contact measured from the wrist joint's centre (the object SDF at the wrist) instead of the
  hand's surface: the gap during intended contact against the target m_cnt s_3D;
* heel stance tested at the ankle's height (as printed) instead of the heel's sole point;
* the plain foot capsule (r = 3 cm) instead of the one tapered to the sole;
* spacing between joint centres instead of body surfaces;
and a diagnostic of the data: how much of E_pen(truth) comes from the head and neck capsules,
and how deep the truth's head joints are inside the object meshes (exact trimesh distances).
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from sketch2colab.datasets.rotations import Q2R
from sketch2colab.datasets.skeleton import ANKLES, BONES, FEET, HEAD, JOINT_INDEX
from sketch2colab.models import energies as E
from sketch2colab.models.energies.body import FOOT_BONES
from sketch2colab.models.energies.penetration import _human_scene_depth
from sketch2colab.models.energies.ground_truth import ground_truth_motion, noisy_motion
from sketch2colab.models.energies.terms import hand_pairs
from sketch2colab.storyboard.camera import PROJECTIONS

CFG = E.DEFAULT_CONFIG
BATCH = 16


def printed_soft_distance(points, vertices, segment_mask, scale, tau, min_arc_length):
    """Eq. (S21) exactly as printed (the library's form before issue 15), dense."""
    shape = (-1,) + (1,) * (vertices.dim() - 1)
    x_bar, v_bar = points / scale.view(shape), vertices / scale.view(shape)
    starts, ends = v_bar[..., :-1, :], v_bar[..., 1:, :]
    has = segment_mask.any(-1)
    mask = segment_mask | ~has[..., None]
    arc = (E.safe_norm(ends - starts) * mask).sum(-1).clamp_min(min_arc_length)
    d = E.point_segment_distances(x_bar, starts, ends) / arc[..., None, None]
    d = d.masked_fill(~mask[..., None, :], float("inf"))
    return torch.where(has[..., None], -tau * torch.logsumexp(-d / tau, -1), 0.0)


def _trajectory(motion, t, distance):
    """(E_tr^2D, E_tr^3D, dist_2D, active) with the polyline distance ``distance``."""
    pos, n = motion["positions"], t.num_frames
    paths = E.gather_trajectory_joints(pos, t.trajectory_joints)  # (B, H, Jt, N, 3)
    pixels = E.project_clip_points(paths, t.intrinsics, t.world_to_camera,
                                   PROJECTIONS[t.camera_model])
    weights = E.path_gate(t.intervals, n, CFG)  # g_qual,tr = 1, λ̄ = 1, as in energy_terms
    d2 = distance(pixels, t.polylines_2d, t.segments_2d, E.guard_scale(t.s_2d, 1.0),
                  CFG.tau_seg, CFG.min_arc_length)
    d3 = distance(paths, t.paths_3d, t.segments_3d, t.s_3d, CFG.tau_seg, CFG.min_arc_length_3d)
    act2 = E.trajectory_activity(t.intervals, t.trajectory_mask, t.segments_2d, n)
    act3 = E.trajectory_activity(t.intervals, t.trajectory_mask, t.segments_3d, n)
    return (E.active_mean(weights * d2.square(), act2), E.active_mean(d3.square(), act3),
            d2, act2)


def _s21_rows(motion, noisy, t):
    rows = {}
    for name, fn in (("printed S21", printed_soft_distance), ("library", E.soft_polyline_distance)):
        gt2, gt3, dist, active = _trajectory(motion, t, fn)
        no2, no3, _, _ = _trajectory(noisy, t, fn)
        rows[name] = (gt2 < no2, gt3 < no3, (dist[active] < 0).double(), no2 / gt2, no3 / gt3)
    return rows


def _contact_rows(motion, t):
    """Gaps (m) during intended contact and E_cnt(truth): wrist centre vs hand surface."""
    pos, poses = motion["positions"], motion["object_poses"]
    pairs = hand_pairs(t)
    rows = torch.cat([pairs, torch.zeros_like(pairs[..., :1])], -1)  # object slot 0 (O = 1)
    active = t.contact_window.flatten(1, 2) & t.hand_object_contact[:, None, None]
    centre = E.joint_surface_distances(pos, poses, t.grids, rows)
    surface = E.contact_distances(pos, poses, t.grids, rows)
    return {name: (d[active], E.contact_energy(d, active, t.s_3d, CFG))
            for name, d in (("wrist centre", centre), ("hand surface", surface))}


def _stance_rows(motion, t):
    """Share of the truth's planted toe frames whose heel is found in stance: ankle vs sole."""
    pos, s = motion["positions"], t.s_3d.view(-1, 1, 1, 1)
    toe = pos[..., list(FEET), :]
    still = (toe[:, :, 1:] - toe[:, :, :-1]).norm(dim=-1) < 1e-6
    planted = (toe[:, :, :-1, :, 1] < 1e-6) & still  # the generator's planted feet
    rise = (pos[:, :, 1:, list(ANKLES), 1] - pos[:, :, :-1, list(ANKLES), 1]).abs() / s
    ankle = (pos[:, :, :-1, list(ANKLES), 1] / s < CFG.eps_z) & (rise < CFG.eps_v)
    sole = E.stance_mask(pos, t.s_3d, CFG)[..., :2]
    return {"ankle height (printed)": ankle[planted], "heel sole point": sole[planted]}


def _foot_rows(motion):
    """Lowest point (m) of the foot capsules on the truth: plain r = 3 cm vs tapered."""
    pos = motion["positions"]
    samples = E.capsule_axis_samples(pos, CFG.capsule_samples)[..., 1]  # (B, H, N, M)
    index = [b * CFG.capsule_samples + i for b in FOOT_BONES for i in range(CFG.capsule_samples)]
    tapered = E.capsule_sample_radii(CFG.capsule_samples, pos)[:, :, None, index]
    return {"plain foot capsule": (samples[..., index] - E.BONE_RADII["left_foot"]).amin(),
            "tapered to the sole": (samples[..., index] - tapered).amin()}


def _spacing_rows(motion, t):
    """Smallest cross-human distance / s_3D with spacing active: joint centres vs surfaces."""
    pos, s = motion["positions"], t.s_3d
    centres = (pos[:, 0, :, :, None] - pos[:, 1, :, None]).norm(dim=-1).amin(-1)  # (B, N, 22)
    active = t.spacing_active.view(*t.human_mask.shape, 22, -1)[:, 0].transpose(1, 2)
    exact = torch.full_like(s, 10.0)  # measure every gap up to 10 m exactly (no culling)
    gaps = E.spacing_distances(pos, exact, t.human_mask)[:, :22].transpose(1, 2)
    return {"joint centres": (centres / s.view(-1, 1, 1))[active].min(),
            "body surfaces": (gaps / s.view(-1, 1, 1))[active].min()}


def _head_rows(motion, t, clips, objects):
    """Share of the truth's human–scene penetration from the head and neck capsules, and the
    deepest head joint inside an object mesh (exact signed distance, m; negative inside)."""
    pos = motion["positions"]
    samples = E.capsule_axis_samples(pos, CFG.capsule_samples)
    radii = E.capsule_sample_radii(CFG.capsule_samples, pos)[:, :, None]
    depth = _human_scene_depth(samples, radii, motion["object_poses"], t.grids, t.object_mask)
    squared = ((-depth) / t.s_3d.view(-1, 1, 1, 1)).clamp_min(0).square().sum((0, 1, 2))  # (M,)
    bones = [b for b, (_, c) in enumerate(BONES) if c in (HEAD, JOINT_INDEX["neck"])]
    head = squared.view(len(BONES), -1)[bones].sum()
    deepest = []
    for c, clip in enumerate(clips):
        record = objects[clip.object_names[0]]
        mesh = trimesh.Trimesh(record.asset.vertices, record.asset.faces, process=False)
        rot = Q2R(torch.tensor(clip.object_poses[0, :, 3:], dtype=torch.float64)).numpy()
        rel = clip.positions[:, :, HEAD] - clip.object_poses[0, :, :3]  # (H, N, 3)
        local = np.einsum("nji,hnj->hni", rot, rel).reshape(-1, 3)  # Rᵀ (p − t)
        deepest.append(-trimesh.proximity.signed_distance(mesh, local).max())
    return torch.stack([head, squared.sum()]), torch.tensor(min(deepest))


def baseline_report(source: str, clips, boards, objects, sigma: float) -> None:
    """Print every baseline of the module docstring for one format's clips."""
    rows: dict[str, list] = {}
    generator = torch.Generator().manual_seed(0)
    for i in range(0, len(clips), BATCH):
        part = clips[i:i + BATCH]
        part_boards = [E.without_perturbations(b) for b in boards[i:i + BATCH]]
        t = E.build_guidance_targets(part_boards, objects or None, [c.object_names for c in part],
                                     dtype=torch.float64)
        motion = ground_truth_motion(part)
        for key, value in _s21_rows(motion, noisy_motion(motion, generator, sigma), t).items():
            rows.setdefault(("s21", key), []).append(value)
        if t.grids is not None:
            for key, value in _contact_rows(motion, t).items():
                rows.setdefault(("cnt", key), []).append(value)
            rows.setdefault(("head", "head"), []).append(_head_rows(motion, t, part, objects))
        for group, fn in (("stance", _stance_rows), ("spacing", _spacing_rows)):
            for key, value in fn(motion, t).items():
                rows.setdefault((group, key), []).append(value)
        for key, value in _foot_rows(motion).items():
            rows.setdefault(("foot", key), []).append(value)
    _print_baselines(source, len(clips), rows)


def _print_baselines(source: str, count: int, rows: dict) -> None:
    cat = lambda xs: torch.cat([x.reshape(-1) for x in xs])  # noqa: E731
    print(f"\n{source}: baselines on the same {count} clips (clean storyboards, truth vs noise)")
    for name in ("printed S21", "library"):
        parts = rows[("s21", name)]
        low2, low3, negative = (cat([p[k] for p in parts]) for k in range(3))
        r2, r3 = (cat([p[k] for p in parts]).median() for k in (3, 4))
        print(f"  {name:12s} E_tr^2D truth lower on {int(low2.sum())}/{len(low2)}, E_tr^3D on "
              f"{int(low3.sum())}/{len(low3)} clips; median E(noisy)/E(gt) {float(r2):.3g}, "
              f"{float(r3):.3g}; active truth frames with dist < 0: {float(negative.mean()):.1%}")
    for name in ("wrist centre", "hand surface"):
        if ("cnt", name) in rows:
            gaps, energy = (cat([p[k] for p in rows[("cnt", name)]]) for k in range(2))
            print(f"  contact from the {name:12s}: median gap in intended contact "
                  f"{1e3 * float(gaps.median()):6.1f} mm (target m_cnt s_3D ~ 2.7 mm); "
                  f"median E_cnt(gt) {float(energy.median()):.4f}")
    if ("head", "head") in rows:
        shares = torch.stack([p[0] for p in rows[("head", "head")]]).sum(0)
        deepest = torch.stack([p[1] for p in rows[("head", "head")]]).min()
        print(f"  E_pen(gt) of the bodies against the scene: {float(shares[0] / shares[1]):.1%} "
              f"from the head and neck capsules; deepest head joint {1e3 * float(deepest):.1f} mm "
              f"from the object mesh (negative: inside) — the generator's crouch, not the energy")
    for name, flags in ((k[1], cat(v)) for k, v in rows.items() if k[0] == "stance"):
        print(f"  heel stance by {name:22s}: {float(flags.double().mean()):.1%} of the truth's "
              f"planted-foot frames")
    for name, low in ((k[1], torch.stack(v).min()) for k, v in rows.items() if k[0] == "foot"):
        print(f"  {name:20s}: lowest point on the truth {1e3 * float(low):6.1f} mm")
    for name, low in ((k[1], torch.stack(v).min()) for k, v in rows.items() if k[0] == "spacing"):
        print(f"  spacing between {name:13s}: smallest distance / s_3D with spacing on "
              f"{float(low):.3f} (margin m_sp = {CFG.m_sp})")
