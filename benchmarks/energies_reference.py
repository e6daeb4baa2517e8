"""A plain per-frame Python-loop implementation of the guidance energies (baseline of energies.py).

The same math as ``sketch2colab.models.energies`` (Supp. S2.5, Eqs. S14–S33, S45, S50–S52),
written the straightforward way, independently of the library: loops over clips, frames,
keyframes, trajectories, pairs, humans and objects, vectorised only within one item (the 22
joints of one pose, the segments of one polyline, the capsule samples of one body). Camera
projection, quaternion rotation, Savitzky–Golay fit (``numpy.polyfit`` per window) and the
trilinear SDF lookup are written out here too. Only constants are shared with the library
(the skeleton's bones and the capsule radii, which define the body model).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from sketch2colab.datasets.skeleton import BONES
from sketch2colab.models.energies.config import EnergyConfig
from sketch2colab.models.energies.sdf import BONE_RADIUS_LIST

FEET = (7, 8, 10, 11)  # ankles as heels, feet as toes
PARENT = [p for p, _ in BONES]
CHILD = [c for _, c in BONES]


def _segments(polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return polyline[:-1], polyline[1:]


def prepare_reference(entries: list[dict], dtype: torch.dtype) -> list[dict]:
    """Per-clip inputs in plain Python form: lists of items, each with its own small tensors."""
    tensor = lambda x: torch.tensor(np.asarray(x), dtype=dtype)  # noqa: E731
    clips = []
    for e in entries:
        n = e["gt"]["positions"].shape[1]
        trajectories = []
        for t in e["trajectories"]:
            pieces = [_segments(s) for s in t["strokes"] if len(s) > 1]
            starts = np.concatenate([a for a, _ in pieces])
            ends = np.concatenate([b for _, b in pieces])
            trajectories.append(dict(
                human=t["human"], joint=t["joint"],
                begin=int(t["interval"][0]), end=int(t["interval"][1]),
                starts_2d=tensor(starts), ends_2d=tensor(ends),
                starts_3d=tensor(t["points_3d"][:-1]), ends_3d=tensor(t["points_3d"][1:]),
                lifted_frames=np.asarray(t["lifted_frames"], np.float64)))
        keyframes = [dict(location=float(loc), keyposes_2d=tensor(e["keyposes_2d"][k]),
                          keyposes_3d=tensor(e["keyposes_3d"][k]),
                          visible=torch.tensor(e["visibility"][k]))
                     for k, loc in enumerate(e["locations"])]
        active = lambda mask: [int(i) for i in np.flatnonzero(mask)]  # noqa: E731
        clips.append(dict(
            num_frames=n, keyframes=keyframes, trajectories=trajectories,
            intrinsics=tensor(e["intrinsics"]), world_to_camera=tensor(e["world_to_camera"]),
            s_2d=e["s_2d"], s_3d=e["s_3d"],
            anchor_pairs=[(h, j, o, a, active(m)) for h, j, o, a, m in e["anchor_pairs"]],
            surface_pairs=[(h, j, o, active(m)) for h, j, o, m in e["surface_pairs"]],
            spacing_pairs=[(h, j, h2, j2, active(m)) for h, j, h2, j2, m in e["spacing_pairs"]],
            objects=[dict(sdf=tensor(o["sdf"]), origin=tensor(o["origin"]), voxel=o["voxel"],
                          surface=tensor(o["surface"]), support=active(o["support"]))
                     for o in e["objects"]],
            t=e["t"], occupancy=tensor(e["occupancy"]), w_cnt=e["w_cnt"], w_hold=e["w_hold"]))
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
                  cfg: EnergyConfig) -> torch.Tensor:
    """Eqs. (S20)–(S21) for one point and one polyline's segments."""
    a, b = starts / scale, ends / scale
    arc = torch.linalg.vector_norm(b - a, dim=-1).sum().clamp_min(cfg.min_arc_length)
    d = point_segment((point / scale)[None], a, b)[0] / arc
    return -cfg.tau_seg * torch.logsumexp(-d / cfg.tau_seg, 0)


def savgol_at(series: np.ndarray, n: int, window: int, order: int) -> np.ndarray:
    """SG fit of (N, 3) ``series`` evaluated at frame n ("interp" edges: fit the end window)."""
    half = window // 2
    first = min(max(n - half, 0), len(series) - window)
    x = np.arange(window, dtype=np.float64)
    coef = np.polyfit(x, series[first:first + window], order)  # (order + 1, 3)
    return np.array([np.polyval(coef[:, d], n - first) for d in range(3)])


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
    n_frames = clip["num_frames"]
    sigma_k = cfg.sigma_k_frames / n_frames
    sum_2d = sum_3d = pos.new_zeros(())
    count = 0
    for key in clip["keyframes"]:
        frame = min(max(round(key["location"] * (n_frames - 1) / n_frames), 0), n_frames - 1)
        gate = max(math.exp(-((frame / (n_frames - 1) - other["location"] / n_frames) ** 2)
                            / (2 * sigma_k ** 2)) for other in clip["keyframes"])
        for h in range(pos.shape[0]):
            visible = key["visible"][h]
            target_2d = key["keyposes_2d"][h]
            lifted = project(key["keyposes_3d"][h], clip["intrinsics"], clip["world_to_camera"])
            cycle = torch.linalg.vector_norm(lifted - target_2d, dim=-1) / clip["s_2d"]
            quality = torch.exp(-cycle ** 2 / (2 * cfg.sigma_cyc ** 2))
            weight = cfg.lambda_key_2d_bar * gate * quality
            pixels = project(pos[h, frame], clip["intrinsics"], clip["world_to_camera"])
            err_2d = (((pixels - target_2d) / clip["s_2d"]) ** 2).sum(-1)
            err_3d = (((pos[h, frame] - key["keyposes_3d"][h]) / clip["s_3d"]) ** 2).sum(-1)
            sum_2d = sum_2d + (weight * err_2d)[visible].sum()
            sum_3d = sum_3d + err_3d[visible].sum()
            count += int(visible.sum())
    count = max(count, 1)
    return sum_2d / count, sum_3d / count


def trajectory_terms(pos: torch.Tensor, clip: dict,
                     cfg: EnergyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """E_tr^2D (S24, with S15, S17, S19) and E_tr^3D (S25) of one clip."""
    n_frames = clip["num_frames"]
    sum_2d = sum_3d = pos.new_zeros(())
    count = 0
    for tr in clip["trajectories"]:
        lifted = tr["lifted_frames"]
        for n in range(max(tr["begin"], 0), min(tr["end"], n_frames - 1) + 1):
            residual = np.linalg.norm(lifted[n] - savgol_at(lifted, n, cfg.sg_window, cfg.sg_order))
            quality = math.exp(-(residual / clip["s_3d"]) ** 2 / (2 * cfg.sigma_lift3d ** 2))
            path = (1 / (1 + math.exp(-(n - tr["begin"]) / cfg.sigma_n))
                    * 1 / (1 + math.exp(-(tr["end"] - n) / cfg.sigma_n)))
            p = pos[tr["human"], n, tr["joint"]]
            pixel = project(p, clip["intrinsics"], clip["world_to_camera"])
            d2 = soft_distance(pixel, tr["starts_2d"], tr["ends_2d"], clip["s_2d"], cfg)
            d3 = soft_distance(p, tr["starts_3d"], tr["ends_3d"], clip["s_3d"], cfg)
            sum_2d = sum_2d + cfg.lambda_tr_2d_bar * path * quality * d2 ** 2
            sum_3d = sum_3d + d3 ** 2
            count += 1
    count = max(count, 1)
    return sum_2d / count, sum_3d / count


def object_frame(points: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    return (points - pose[:3]) @ quaternion_matrix(pose[3:])


def interaction_terms(pos: torch.Tensor, anchors: torch.Tensor, poses: torch.Tensor, clip: dict,
                      cfg: EnergyConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """E_cnt (S27) and E_sp (S28) of one clip, pair by pair and frame by frame."""
    s = clip["s_3d"]
    contact, count = pos.new_zeros(()), 0
    for h, j, o, a, frames in clip["anchor_pairs"]:
        for n in frames:
            d = torch.linalg.vector_norm(pos[h, n, j] - anchors[o, n, a])
            contact, count = contact + huber(d / s - cfg.m_cnt, cfg.delta), count + 1
    for h, j, o, frames in clip["surface_pairs"]:
        obj = clip["objects"][o]
        for n in frames:
            local = object_frame(pos[h, n, j][None], poses[o, n])
            d = trilinear_sdf(local, obj["sdf"], obj["origin"], obj["voxel"])[0]
            contact, count = contact + huber(d / s - cfg.m_cnt, cfg.delta), count + 1
    spacing, sp_count = pos.new_zeros(()), 0
    for h, j, h2, j2, frames in clip["spacing_pairs"]:
        for n in frames:
            d = torch.linalg.vector_norm(pos[h, n, j] - pos[h2, n, j2])
            spacing = spacing + huber((cfg.m_sp - d / s).clamp_min(0.0), cfg.delta)
            sp_count += 1
    return contact / max(count, 1), spacing / max(sp_count, 1)


def penetration_term(pos: torch.Tensor, poses: torch.Tensor, clip: dict,
                     cfg: EnergyConfig) -> torch.Tensor:
    """E_pen (S30) of one clip, frame by frame: capsule-sample spheres and object samples."""
    s, samples = clip["s_3d"], cfg.capsule_samples
    radii = torch.tensor(BONE_RADIUS_LIST, dtype=pos.dtype)
    sample_radii = radii.repeat_interleave(samples)
    frac = (torch.arange(samples, dtype=pos.dtype) + 0.5) / samples
    total, count = pos.new_zeros(()), 0
    for n in range(pos.shape[1]):
        bodies = []
        for h in range(pos.shape[0]):
            start, end = pos[h, n, PARENT], pos[h, n, CHILD]  # (21, 3)
            bodies.append((start[:, None] + frac[:, None] * (end - start)[:, None]).reshape(-1, 3))
        for h, points in enumerate(bodies):
            scene = points[:, 1]
            for o, obj in enumerate(clip["objects"]):
                local = object_frame(points, poses[o, n])
                lookup = trilinear_sdf(local, obj["sdf"], obj["origin"], obj["voxel"])
                scene = torch.minimum(scene, lookup)
            total = total + ((-(scene - sample_radii) / s).clamp_min(0.0) ** 2).sum()
            count += len(points)
            for h2 in range(pos.shape[0]):
                if h2 != h:
                    to_bones = point_segment(points, pos[h2, n, PARENT], pos[h2, n, CHILD]) - radii
                    depth = to_bones.min(1).values - sample_radii
                    total = total + cfg.lambda_hh * ((-depth / s).clamp_min(0.0) ** 2).sum()
        for o, obj in enumerate(clip["objects"]):
            world = obj["surface"] @ quaternion_matrix(poses[o, n, 3:]).T + poses[o, n, :3]
            scene = world[:, 1]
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
    """E_foot (S31), E_gnd (S32) and E_sm (S33) of one clip, frame by frame."""
    s = clip["s_3d"]
    humans, n_frames = pos.shape[:2]
    foot = ground = smooth = pos.new_zeros(())
    foot_count = ground_count = smooth_count = 0
    for h in range(humans):
        for n in range(n_frames):
            feet = pos[h, n, list(FEET)] / s
            ground = ground + ((-feet[:, 1]).clamp_min(0.0) ** 2).sum()
            ground_count += len(FEET)
            if n < n_frames - 1:
                velocity = pos[h, n + 1, list(FEET)] / s - feet
                stance = (feet[:, 1] < cfg.eps_z) & (velocity[:, 1].abs() < cfg.eps_v)
                foot = foot + ((velocity[:, 0] ** 2 + velocity[:, 2] ** 2) * stance.detach()).sum()
                foot_count += len(FEET)
            if 0 < n < n_frames - 1:
                dp = (pos[h, n + 1] - 2 * pos[h, n] + pos[h, n - 1]) / s
                dr = rot[h, n + 1] - 2 * rot[h, n] + rot[h, n - 1]
                smooth = smooth + (dp ** 2).sum() + (dr ** 2).sum()
                smooth_count += pos.shape[2]
    for o, obj in enumerate(clip["objects"]):
        for n in range(n_frames):
            for a in obj["support"]:
                ground = ground + (-anchors[o, n, a, 1] / s).clamp_min(0.0) ** 2
                ground_count += 1
    return foot / foot_count, ground / ground_count, smooth / smooth_count


def reference_clip(motion: dict[str, torch.Tensor], b: int, clip: dict,
                   cfg: EnergyConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """All energies of clip b and its weighted total (S50–S52, S29, S45)."""
    pos, rot = motion["positions"][b], motion["rotations_6d"][b]
    anchors, poses = motion["anchors"][b], motion["object_poses"][b]
    values = dict(zip(("key_2d", "key_3d"), keyframe_terms(pos, clip, cfg)))
    values.update(zip(("tr_2d", "tr_3d"), trajectory_terms(pos, clip, cfg)))
    values.update(zip(("cnt", "sp"), interaction_terms(pos, anchors, poses, clip, cfg)))
    values["pen"] = penetration_term(pos, poses, clip, cfg)
    values.update(zip(("foot", "gnd", "sm"), physics_terms(pos, rot, anchors, clip, cfg)))
    t = clip["t"]
    lam_key = cfg.lambda_key_max * (1 - t) ** 2
    lam_tr = cfg.lambda_tr_max * 4 * t * (1 - t)
    lam_phys = cfg.lambda_phys_max / (1 + math.exp(-10 * (t - 0.6)))
    gate = clip["w_cnt"] * clip["occupancy"][1] + clip["w_hold"] * clip["occupancy"][2]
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
