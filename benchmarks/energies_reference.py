"""A plain per-frame Python-loop implementation of the guidance energies (baseline of energies.py).

The same math as ``sketch2colab.models.energies`` (Supp. S2.5, Eqs. S14–S33, S45, S50–S52,
with the library's documented deviations: the soft minimum of S21 over log d_s, floored arc
lengths, contact and spacing gaps between surfaces, sole points for stance, the foot capsule
tapered to the sole, the floor a toe joint's height below the lowest joint), written the straightforward way, independently of the library: loops
over clips, frames, keyframes, trajectories, pairs, humans and objects, vectorised only within
one item (the 22 joints of a pose, the segments of one polyline, the capsule samples of one
body). Camera projection, quaternion rotation and the trilinear SDF lookup are written out
here too. Shared with the library: the inputs (one clip's slice of a ``GuidanceTargets``) and
the constants that define the body model (skeleton bones, capsule and joint radii, the rest
skeleton's heel- and toe-height fractions).
"""

from __future__ import annotations

import math

import torch

from sketch2colab.datasets.skeleton import ANKLES, BONES, FEET
from sketch2colab.models.energies.body import (BONE_RADIUS_LIST, HEEL_HEIGHT_FRACTIONS, JOINT_RADII,
                                               TOE_HEIGHT_FRACTIONS)
from sketch2colab.models.energies.config import EnergyConfig

PARENT = [p for p, _ in BONES]
CHILD = [c for _, c in BONES]
WRISTS = (20, 21)
FOOT_BONE_INDEX = [BONES.index((a, f)) for a, f in zip(ANKLES, FEET)]


def _segments(vertices: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    index = valid.nonzero()[:, 0]
    return vertices[index], vertices[index + 1]


def _clip_trajectories(targets, b: int, humans: list[int]) -> list[dict]:
    out = []
    for h in humans:
        for s in range(targets.trajectory_joints.shape[2]):
            if not targets.trajectory_mask[b, h, s]:
                continue
            starts_2d, ends_2d = _segments(targets.polylines_2d[b, h, s],
                                           targets.segments_2d[b, h, s])
            starts_3d, ends_3d = _segments(targets.paths_3d[b, h, s], targets.segments_3d[b, h, s])
            out.append(dict(human=h, joint=int(targets.trajectory_joints[b, h, s]),
                            begin=int(targets.intervals[b, h, s, 0]),
                            end=int(targets.intervals[b, h, s, 1]), starts_2d=starts_2d,
                            ends_2d=ends_2d, starts_3d=starts_3d, ends_3d=ends_3d))
    return out


def _clip_objects(targets, b: int) -> list[dict]:
    if targets.grids is None:
        return []
    return [dict(sdf=targets.grids.values[b, o], origin=targets.grids.origin[b, o],
                 voxel=float(targets.grids.voxel_size[b, o]), surface=targets.object_points[b, o],
                 support=[int(a) for a in targets.support_mask[b, o].nonzero()[:, 0]])
            for o in range(targets.object_mask.shape[1]) if targets.object_mask[b, o]]


def prepare_reference(targets, t: torch.Tensor, occupancy: torch.Tensor, w_cnt: float,
                      w_hold: float) -> list[dict]:
    """Per-clip inputs in plain Python form: lists of real items, each with its own tensors."""
    clips = []
    for b in range(targets.batch_size):
        humans = [h for h in range(targets.human_mask.shape[1]) if targets.human_mask[b, h]]
        keyframes = [dict(location=float(targets.locations[b, k]),
                          keyposes_2d=targets.keyposes_2d[b, k],
                          keyposes_3d=targets.keyposes_3d[b, k], visible=targets.keypose_mask[b, k])
                     for k in range(targets.locations.shape[1]) if targets.keyframe_mask[b, k]]
        objects = _clip_objects(targets, b)
        frames = lambda mask: [int(n) for n in mask.nonzero()[:, 0]]  # noqa: E731
        contacts = [(h, WRISTS[w], frames(targets.contact_window[b, h, w])) for h in humans
                    for w in range(2)] if objects and targets.hand_object_contact[b] else []
        spacing = {h: targets.spacing_active[b, h * 22:(h + 1) * 22].T for h in humans}  # (N, 22)
        clips.append(dict(
            num_frames=targets.num_frames, humans=humans, keyframes=keyframes,
            trajectories=_clip_trajectories(targets, b, humans), intrinsics=targets.intrinsics[b],
            world_to_camera=targets.world_to_camera[b], s_2d=float(targets.s_2d[b]),
            s_3d=float(targets.s_3d[b]), objects=objects, contacts=contacts, spacing=spacing,
            t=float(t[b]), occupancy=occupancy[b], w_cnt=w_cnt, w_hold=w_hold))
    return clips


def project(points: torch.Tensor, intrinsics: torch.Tensor,
            world_to_camera: torch.Tensor) -> torch.Tensor:
    """Pinhole projection of (..., 3) world points to (..., 2) pixels."""
    cam = points @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    cam = cam / cam[..., 2:3].clamp_min(1e-6)
    return (cam @ intrinsics.T)[..., :2]


def quaternion_matrix(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q / q.norm()
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])])


def point_segment(points: torch.Tensor, starts: torch.Tensor, ends: torch.Tensor) -> torch.Tensor:
    """(P, S) distances of points (P, D) to segments (S, D); a zero-length segment is a point."""
    along = ends - starts
    length2 = (along * along).sum(-1)
    degenerate = length2 <= 1e-18
    rel = points[:, None, :] - starts[None]
    t = (rel * along[None]).sum(-1) / torch.where(degenerate, torch.ones_like(length2), length2)
    t = torch.where(degenerate, torch.zeros_like(t), t.clamp(0.0, 1.0))
    return torch.linalg.vector_norm(rel - t[..., None] * along[None], dim=-1)


def soft_distance(point: torch.Tensor, starts: torch.Tensor, ends: torch.Tensor, scale: float,
                  tau: float, min_arc: float) -> torch.Tensor:
    """The library's S20–S21 for one point and one polyline: (Σ_s d_s^(−1/τ))^(−τ)."""
    a, b = starts / scale, ends / scale
    arc = torch.linalg.vector_norm(b - a, dim=-1).sum().clamp_min(min_arc)
    d = point_segment((point / scale)[None], a, b)[0] / arc
    return torch.exp(-tau * torch.logsumexp(-torch.log(d) / tau, 0))


def trilinear_sdf(points: torch.Tensor, sdf: torch.Tensor, origin: torch.Tensor,
                  voxel: float) -> torch.Tensor:
    """SDF (M,) at object-frame points (M, 3): trilinear inside the grid box, + distance outside."""
    size = sdf.shape[0]
    top = origin + voxel * (size - 1)
    inside = torch.maximum(torch.minimum(points, top), origin)
    grid = (inside - origin) / voxel
    low = grid.detach().floor().long().clamp(0, size - 2)
    fx, fy, fz = (grid - low).unbind(1)
    ix, iy, iz = low.unbind(1)
    wx, wy, wz = (1 - fx, fx), (1 - fy, fy), (1 - fz, fz)
    value = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                value = value + wx[dx] * wy[dy] * wz[dz] * sdf[iz + dz, iy + dy, ix + dx]
    return value + torch.linalg.vector_norm(points - inside, dim=-1)


def huber(r: torch.Tensor, delta: float) -> torch.Tensor:
    return torch.where(r.abs() <= delta, r * r / (2 * delta), r.abs() - delta / 2)


def keyframe_terms(pos: torch.Tensor, clip: dict,
                   cfg: EnergyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """E_key^2D (S22, with S14, S16, S18) and E_key^3D (S23) of one clip."""
    n_frames, s_2d = clip["num_frames"], max(clip["s_2d"], 1.0)
    sigma_k = cfg.sigma_k_frames / n_frames
    sum_2d = sum_3d = pos.new_zeros(())
    count = 0
    for key in clip["keyframes"]:
        frame = min(max(round(key["location"] * (n_frames - 1) / n_frames), 0), n_frames - 1)
        gate = max(math.exp(-((frame / (n_frames - 1) - other["location"] / n_frames) ** 2)
                            / (2 * sigma_k ** 2)) for other in clip["keyframes"])
        for h in clip["humans"]:
            visible = key["visible"][h]
            target_2d = key["keyposes_2d"][h]
            lifted = project(key["keyposes_3d"][h], clip["intrinsics"], clip["world_to_camera"])
            cycle = torch.linalg.vector_norm(lifted - target_2d, dim=-1) / s_2d
            quality = torch.exp(-cycle ** 2 / (2 * cfg.sigma_cyc ** 2))
            weight = cfg.lambda_key_2d_bar * gate * quality
            pixels = project(pos[h, frame], clip["intrinsics"], clip["world_to_camera"])
            err_2d = (((pixels - target_2d) / s_2d) ** 2).sum(-1)
            err_3d = (((pos[h, frame] - key["keyposes_3d"][h]) / clip["s_3d"]) ** 2).sum(-1)
            sum_2d = sum_2d + (weight * err_2d)[visible].sum()
            sum_3d = sum_3d + err_3d[visible].sum()
            count += int(visible.sum())
    count = max(count, 1)
    return sum_2d / count, sum_3d / count


def trajectory_terms(pos: torch.Tensor, clip: dict,
                     cfg: EnergyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """E_tr^2D (S24, with S15, S19; g_qual,tr = 1) and E_tr^3D (S25) of one clip."""
    n_frames, s_2d = clip["num_frames"], max(clip["s_2d"], 1.0)
    sum_2d = sum_3d = pos.new_zeros(())
    count_2d = count_3d = 0
    for tr in clip["trajectories"]:
        for n in range(max(tr["begin"], 0), min(tr["end"], n_frames - 1) + 1):
            path = (1 / (1 + math.exp(-(n - tr["begin"]) / cfg.sigma_n))
                    * 1 / (1 + math.exp(-(tr["end"] - n) / cfg.sigma_n)))
            p = pos[tr["human"], n, tr["joint"]]
            if len(tr["starts_2d"]):
                pixel = project(p, clip["intrinsics"], clip["world_to_camera"])
                d2 = soft_distance(pixel, tr["starts_2d"], tr["ends_2d"], s_2d, cfg.tau_seg,
                                   cfg.min_arc_length)
                sum_2d, count_2d = sum_2d + cfg.lambda_tr_2d_bar * path * d2 ** 2, count_2d + 1
            if len(tr["starts_3d"]):
                d3 = soft_distance(p, tr["starts_3d"], tr["ends_3d"], clip["s_3d"], cfg.tau_seg,
                                   cfg.min_arc_length_3d)
                sum_3d, count_3d = sum_3d + d3 ** 2, count_3d + 1
    return sum_2d / max(count_2d, 1), sum_3d / max(count_3d, 1)


def object_frame(points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    return (points - pose[:3]) @ quaternion_matrix(pose[3:])


def body_gap(point: torch.Tensor, bones_of: torch.Tensor) -> torch.Tensor:
    """D_body(x) of a capsule body (22, 3) at points (P, 3): min over bones of dist − r_bone."""
    radii = torch.tensor(BONE_RADIUS_LIST, dtype=point.dtype)
    return (point_segment(point, bones_of[PARENT], bones_of[CHILD]) - radii).min(1).values


def interaction_terms(pos: torch.Tensor, poses: torch.Tensor, clip: dict,
                      cfg: EnergyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """E_cnt (S27) and E_sp (S28) of one clip, pair by pair and frame by frame."""
    s = clip["s_3d"]
    contact, count = pos.new_zeros(()), 0
    for h, j, frames in clip["contacts"]:
        for n in frames:
            gaps = [trilinear_sdf(object_frame(pos[h, n, j][None], poses[o, n]), obj["sdf"],
                                  obj["origin"], obj["voxel"])[0]
                    for o, obj in enumerate(clip["objects"])]
            d = torch.stack(gaps).min() - JOINT_RADII[j]  # gap hand surface – nearest object
            contact, count = contact + huber(d / s - cfg.m_cnt, cfg.delta), count + 1
    spacing, sp_count = pos.new_zeros(()), 0
    radii = torch.tensor(JOINT_RADII, dtype=pos.dtype)
    for h, active in clip["spacing"].items():  # active: (N, 22) bool
        others = [h2 for h2 in clip["humans"] if h2 != h]
        sp_count += int(active.sum())
        for n in range(pos.shape[1]) if others else ():
            if not active[n].any():
                continue
            d = torch.stack([body_gap(pos[h, n], pos[h2, n]) for h2 in others]).min(0).values
            shortfall = (cfg.m_sp - (d - radii) / s).clamp_min(0.0)  # the pose's 22 joints
            spacing = spacing + huber(shortfall, cfg.delta)[active[n]].sum()
    return contact / max(count, 1), spacing / max(sp_count, 1)


def _foot_length(pos: torch.Tensor, h: int, side: int) -> torch.Tensor:
    """Frame-mean ankle–foot bone length of one foot."""
    return torch.linalg.vector_norm(pos[h, :, FEET[side]] - pos[h, :, ANKLES[side]], dim=-1).mean()


def heel_height(pos: torch.Tensor, h: int, side: int) -> torch.Tensor:
    """h_heel of one foot: its frame-mean ankle–foot length times the rest fraction."""
    return _foot_length(pos, h, side) * HEEL_HEIGHT_FRACTIONS[side]


def toe_height(pos: torch.Tensor, h: int, side: int) -> torch.Tensor:
    """d of one foot: its toe joint's height above the sole, frame-mean foot length times the
    rest fraction."""
    return _foot_length(pos, h, side) * TOE_HEIGHT_FRACTIONS[side]


def floor_below_zero(pos: torch.Tensor, humans: list[int]) -> torch.Tensor:
    """How far the floor people stand on lies below y = 0: the thinnest foot's d (0 without humans)."""
    depths = [toe_height(pos, h, side) for h in humans for side in (0, 1)]
    return torch.stack(depths).min() if depths else pos.new_zeros(())


def sample_radii(pos: torch.Tensor, h: int, samples: int) -> torch.Tensor:
    """(21·S,) capsule-sample radii of body h, the foot bones tapered to the sole."""
    frac = (torch.arange(samples, dtype=pos.dtype) + 0.5) / samples
    rows = []
    for bone, radius in enumerate(BONE_RADIUS_LIST):
        row = torch.full((samples,), radius, dtype=pos.dtype)
        if bone in FOOT_BONE_INDEX:
            row = torch.minimum(row, (1 - frac) * heel_height(pos, h, FOOT_BONE_INDEX.index(bone)))
        rows.append(row)
    return torch.cat(rows)


def penetration_term(pos: torch.Tensor, poses: torch.Tensor, clip: dict,
                     cfg: EnergyConfig) -> torch.Tensor:
    """E_pen (S30) of one clip, frame by frame: capsule-sample spheres and object samples."""
    s, samples, humans = clip["s_3d"], cfg.capsule_samples, clip["humans"]
    radii = {h: sample_radii(pos, h, samples) for h in humans}
    frac = (torch.arange(samples, dtype=pos.dtype) + 0.5) / samples
    floor = floor_below_zero(pos, humans)  # object samples meet the ground plane there
    total, count = pos.new_zeros(()), 0
    for n in range(pos.shape[1]):
        for h in humans:
            start, end = pos[h, n, PARENT], pos[h, n, CHILD]  # (21, 3)
            points = (start[:, None] + frac[:, None] * (end - start)[:, None]).reshape(-1, 3)
            scene = points[:, 1]
            for o, obj in enumerate(clip["objects"]):
                local = object_frame(points, poses[o, n])
                scene = torch.minimum(scene, trilinear_sdf(local, obj["sdf"], obj["origin"],
                                                           obj["voxel"]))
            total = total + ((-(scene - radii[h]) / s).clamp_min(0.0) ** 2).sum()
            count += len(points)
            for h2 in humans:
                if h2 != h:
                    depth = body_gap(points, pos[h2, n]) - radii[h]
                    total = total + cfg.lambda_hh * ((-depth / s).clamp_min(0.0) ** 2).sum()
        for o, obj in enumerate(clip["objects"]):
            world = obj["surface"] @ quaternion_matrix(poses[o, n, 3:]).T + poses[o, n, :3]
            scene = world[:, 1] + floor
            for o2, other in enumerate(clip["objects"]):
                if o2 != o:
                    local = object_frame(world, poses[o2, n])
                    scene = torch.minimum(scene, trilinear_sdf(local, other["sdf"], other["origin"],
                                                               other["voxel"]))
            total = total + ((-scene / s).clamp_min(0.0) ** 2).sum()
            count += len(world)
    return total / max(count, 1)


def physics_terms(pos: torch.Tensor, rot: torch.Tensor, anchors: torch.Tensor, clip: dict,
                  cfg: EnergyConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """E_foot (S31, at the sole points), E_gnd (S32) and E_sm (S33) of one clip."""
    s, n_frames = clip["s_3d"], pos.shape[1]
    joints = list(ANKLES + FEET)  # heels (ankles), toes (feet)
    foot = ground = smooth = pos.new_zeros(())
    foot_count = ground_count = smooth_count = 0
    floor = floor_below_zero(pos, clip["humans"])
    for h in clip["humans"]:
        heel = torch.stack([heel_height(pos, h, 0), heel_height(pos, h, 1)]).detach()
        # sole heights above the floor: minus the foot's own d, plus the floor's depth below y = 0
        lift = (floor - torch.stack([toe_height(pos, h, 0), toe_height(pos, h, 1)])).detach()
        for n in range(n_frames):
            feet = pos[h, n, joints] / s
            ground = ground + ((-feet[:, 1]).clamp_min(0.0) ** 2).sum()
            ground_count += len(joints)
            if n < n_frames - 1:
                velocity = pos[h, n + 1, joints] / s - feet
                sole = torch.cat([pos[h, n, list(ANKLES), 1] - heel + lift, pos[h, n, list(FEET), 1] + lift]) / s
                stance = (sole < cfg.eps_z) & (velocity[:, 1].abs() < cfg.eps_v)
                foot = foot + ((velocity[:, 0] ** 2 + velocity[:, 2] ** 2) * stance.detach()).sum()
                foot_count += len(joints)
            if 0 < n < n_frames - 1:
                dp = (pos[h, n + 1] - 2 * pos[h, n] + pos[h, n - 1]) / s
                dr = rot[h, n + 1] - 2 * rot[h, n] + rot[h, n - 1]
                smooth = smooth + (dp ** 2).sum() + (dr ** 2).sum()
                smooth_count += pos.shape[2]
    for o, obj in enumerate(clip["objects"]):
        for n in range(n_frames):
            for a in obj["support"]:
                ground = ground + (-(anchors[o, n, a, 1] + floor) / s).clamp_min(0.0) ** 2
                ground_count += 1
    return foot / foot_count, ground / ground_count, smooth / smooth_count


def reference_clip(motion: dict[str, torch.Tensor], b: int, clip: dict,
                   cfg: EnergyConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """All energies of clip b and its weighted total (S50–S52, S29, S45)."""
    pos, rot = motion["positions"][b], motion["rotations_6d"][b]
    anchors, poses = motion["object_anchors"][b], motion["object_poses"][b]
    values = dict(zip(("key_2d", "key_3d"), keyframe_terms(pos, clip, cfg)))
    values.update(zip(("tr_2d", "tr_3d"), trajectory_terms(pos, clip, cfg)))
    values.update(zip(("cnt", "sp"), interaction_terms(pos, poses, clip, cfg)))
    values["pen"] = penetration_term(pos, poses, clip, cfg)
    values.update(zip(("foot", "gnd", "sm"), physics_terms(pos, rot, anchors, clip, cfg)))
    t = clip["t"]
    lam_key = cfg.lambda_key_max * (1 - t) ** 2
    lam_tr = cfg.lambda_tr_max * 4 * t * (1 - t)
    lam_phys = cfg.lambda_phys_max / (1 + math.exp(-10 * (t - 0.6)))
    softplus = lambda w: math.log1p(math.exp(w))  # noqa: E731  (S45: weights kept >= 0)
    gate = (softplus(clip["w_cnt"]) * clip["occupancy"][1]
            + softplus(clip["w_hold"]) * clip["occupancy"][2])
    total = (lam_key * (values["key_2d"] + cfg.lambda_key_3d * values["key_3d"])
             + lam_tr * (values["tr_2d"] + cfg.lambda_tr_3d * values["tr_3d"])
             + cfg.lambda_int * (gate * values["cnt"] + cfg.lambda_sp * values["sp"])
             + lam_phys * (values["pen"] + values["foot"] + values["gnd"] + values["sm"]))
    return total, values


def reference_forward_backward(motion: dict[str, torch.Tensor], clips: list[dict],
                               cfg: EnergyConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Clip by clip: energies, then backward of the clip's total into ``motion``'s ``.grad``.

    Each clip's energies depend on that clip's motion only, so per-clip backward passes sum to
    the gradient of Σ_clips total (and keep the graph of one clip in memory, not 64).

    Returns:
        (B,) totals and {term: (B,)}, detached.
    """
    for tensor in motion.values():
        tensor.grad = None
    totals, rows = [], {}
    for b, clip in enumerate(clips):
        total, values = reference_clip(motion, b, clip, cfg)
        total.backward()
        totals.append(total.detach())
        for k, v in values.items():
            rows.setdefault(k, []).append(v.detach())
    return torch.stack(totals), {k: torch.stack(v) for k, v in rows.items()}
