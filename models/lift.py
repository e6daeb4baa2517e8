"""The 2D -> 3D lift of storyboard keyposes and trajectories through the known sketch camera (Supp. S2.4).

The lift-then-fuse path of S2.4 turns the drawn 2D keyposes K_2D and trajectories T_2D into
3D proxies K̂_3D, T̂_3D in world metres. Every storyboard stores its camera Π_cam, so each
drawn point fixes a ray; what is unknown is the depth along it. The lift predicts that depth
relative to a **person-relative reference** found by geometry, never to the world origin:

* keyposes — the person's feet stand on the floor (y = 0 after ingest): the rays of the
  ankles and toes meet the planes y = ``FOOT_HEIGHTS_M`` at the person's ground depth z_a
  (:func:`plane_depth`). A small MLP reads the drawn pose in metres at that depth, the camera's
  tilt and the joints' visibility, and predicts each joint's depth offset δ_j from z_a, a
  bounded correction of z_a and a few-pixel correction of each drawn joint (dislocations are
  part of the drawing). K̂_3D[j] = unproject(ray_j, z_a e^c + δ_j).
* trajectories — all strokes of a person are resampled to P points by arc length, so point p
  of every stroke is the same fraction of its path. The toes' strokes meet the floor; the
  person's ground depth at fraction p is their mean, and a joint h_j metres above the ground
  is closer to a downward-looking camera by h_j (R e_y)_z. A transformer over the person's
  strokes refines every point's depth (and its pixel) from that reference. The joint heights
  h_j are learned, starting from the rest pose's standing heights.

The bone-length prior enters as a loss (:func:`bone_length_loss`): lifted bones should have the
rest-pose lengths of ``datasets.skeleton`` (the built-in bodies vary by ~5 % around them).
Output layers start at zero, so an untrained lift returns the geometric reference.

Notation: ``rays`` -> ((u - c_x)/f_x, (v - c_y)/f_y) (perspective; metres for orthographic),
``depth`` -> camera-frame z, ``origin``/``direction`` -> X = origin + z · direction.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from sketch2colab.datasets.skeleton import ANKLES, BONES, FEET, NUM_JOINTS, PELVIS, REST_POSE, TRAJECTORY_JOINTS

# Heights above the floor of the ankles and toes of a standing body (rest pose: toes ~2 cm,
# ankles 6 cm above the toes), metres.
FOOT_HEIGHTS_M: dict[int, float] = {ANKLES[0]: 0.08, ANKLES[1]: 0.08, FEET[0]: 0.02, FEET[1]: 0.02}
# Bone-length prior: the rest pose's bone lengths, metres, in ``BONES`` order.
BONE_LENGTHS_M = np.array([np.linalg.norm(REST_POSE[c] - REST_POSE[p]) for p, c in BONES], np.float32)
# Standing heights of the trajectory joints (rest pose, toes at FOOT_HEIGHTS_M), the start of h_j.
_STANDING_HEIGHT = {j: FOOT_HEIGHTS_M.get(j, float(REST_POSE[j, 1] - REST_POSE[list(FEET), 1].mean())
                                          + FOOT_HEIGHTS_M[FEET[0]]) for j in TRAJECTORY_JOINTS}
_MAX_PIXEL_FIX = 8.0  # px: the largest correction of a drawn point (dislocations are 1-2 % of 512 px)
_MIN_DEPTH, _MAX_DEPTH = 0.1, 100.0


def camera_rays(uv: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
    """Pixels (B, ..., 2) -> normalised rays ((u - c_x) / f_x, (v - c_y) / f_y); intrinsics (B, 3, 3)."""
    shape = (uv.shape[0],) + (1,) * (uv.ndim - 2)
    f = torch.stack([intrinsics[:, 0, 0], intrinsics[:, 1, 1]], -1).reshape(*shape, 2)
    c = intrinsics[:, :2, 2].reshape(*shape, 2)
    return (uv - c) / f


def ray_geometry(rays: torch.Tensor, world_to_camera: torch.Tensor,
                 orthographic: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World ``origin`` and ``direction`` (B, ..., 3) with X = origin + z direction at camera depth z.

    Perspective: X_c = z (x_r, y_r, 1); orthographic: X_c = (x_r, y_r, z) (K holds pixels per
    metre). Then X_w = R^T (X_c - t) with world_to_camera = [R | t].
    """
    shape = (rays.shape[0],) + (1,) * (rays.ndim - 2)
    rot_t = world_to_camera[:, :3, :3].transpose(1, 2).reshape(*shape, 3, 3)  # R^T
    centre = -(rot_t @ world_to_camera[:, :3, 3].reshape(*shape, 3, 1))[..., 0]  # (B, ..., 3) camera centre
    ortho = orthographic.reshape(*shape, 1)
    ones = torch.ones_like(rays[..., :1])
    direction = (rot_t @ torch.cat([torch.where(ortho, 0.0, 1.0) * rays, ones], -1)[..., None])[..., 0]
    origin = centre + (rot_t @ torch.cat([torch.where(ortho, 1.0, 0.0) * rays, 0 * ones], -1)[..., None])[..., 0]
    return origin.expand_as(direction), direction


def unproject_rays(rays: torch.Tensor, depth: torch.Tensor, world_to_camera: torch.Tensor,
                   orthographic: torch.Tensor) -> torch.Tensor:
    """Inverse of Π_cam: rays (B, ..., 2) at camera depth (B, ...) -> world points (B, ..., 3)."""
    origin, direction = ray_geometry(rays, world_to_camera, orthographic)
    return origin + depth[..., None] * direction


def plane_depth(origin: torch.Tensor, direction: torch.Tensor,
                height: torch.Tensor | float) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera depth where each ray meets the horizontal plane y = ``height``, and whether it does.

    Solves origin_y + z direction_y = height. Rays that do not go down towards the plane in
    front of the camera are invalid (their depth is clamped and should not be used).

    Args:
        origin, direction: (..., 3) from :func:`ray_geometry`.
        height: metres, broadcastable to (...).

    Returns:
        depth (...) clamped to [0.1, 100] m, valid (...) bool.
    """
    dy = direction[..., 1]
    safe = torch.where(dy < -1e-4, dy, torch.full_like(dy, -1e-4))
    z = (height - origin[..., 1]) / safe
    valid = (dy < -1e-4) & (z > _MIN_DEPTH) & (z < _MAX_DEPTH)
    return z.clamp(_MIN_DEPTH, _MAX_DEPTH), valid


def bone_lengths(points: torch.Tensor) -> torch.Tensor:
    """(..., 22, 3) joints -> (..., 21) bone lengths in ``BONES`` order."""
    parent, child = zip(*BONES)
    return (points[..., list(child), :] - points[..., list(parent), :]).norm(dim=-1)


def bone_length_loss(points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared deviation (m²) of lifted bone lengths from the rest-pose prior over masked poses.

    Args:
        points: (..., 22, 3) lifted joints; mask: (...) bool, poses that count.
    """
    prior = torch.as_tensor(BONE_LENGTHS_M, device=points.device, dtype=points.dtype)
    err = (bone_lengths(points) - prior).pow(2).mean(-1)
    m = mask.to(err.dtype)
    return (err * m).sum() / m.sum().clamp_min(1.0)


def _focal(intrinsics: torch.Tensor, ndim: int) -> torch.Tensor:
    """(B, 1, ..., 2) focal lengths (pixels, or pixels per metre) for ``ndim``-dimensional points."""
    return torch.stack([intrinsics[:, 0, 0], intrinsics[:, 1, 1]], -1).reshape(-1, *([1] * (ndim - 2)), 2)


def _mlp(c_in: int, width: int, c_out: int) -> nn.Sequential:
    net = nn.Sequential(nn.Linear(c_in, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                        nn.Linear(width, c_out))
    nn.init.zeros_(net[-1].weight)
    nn.init.zeros_(net[-1].bias)
    return net


class KeyposeLift(nn.Module):
    """Drawn keyposes (B, K, H, 22, 2) px -> K̂_3D (B, K, H, 22, 3) world metres (module docstring)."""

    def __init__(self, width: int = 128) -> None:
        super().__init__()
        j = NUM_JOINTS
        self.net = _mlp(2 * j + j + 4, width, j + 2 * j + 1)  # in: pose (m), visibility, camera up, depth

    def anchor_depth(self, origin: torch.Tensor, direction: torch.Tensor, batch: dict) -> torch.Tensor:
        """z_a (B, K, H): mean floor depth of the foot joints (origin/direction (B, K, H, 22, 3)).
        Without one valid foot ray, the camera depth of the world origin stands in."""
        joints = list(FOOT_HEIGHTS_M)
        heights = torch.tensor(list(FOOT_HEIGHTS_M.values()), device=origin.device, dtype=origin.dtype)
        z, valid = plane_depth(origin[..., joints, :], direction[..., joints, :], heights)  # (B, K, H, 4)
        w = valid.to(z.dtype)
        fallback = batch["world_to_camera"][:, 2, 3].clamp_min(1.0).reshape(-1, 1, 1)
        return torch.where(w.sum(-1) > 0, (z * w).sum(-1) / w.sum(-1).clamp_min(1.0), fallback)

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        """Returns ``kf_3d`` (B, K, H, 22, 3) and ``kf_anchor_depth`` (B, K, H) metres."""
        e, ortho = batch["world_to_camera"], batch["orthographic"]
        rays = camera_rays(batch["kf_2d"], batch["intrinsics"])  # (B, K, H, 22, 2)
        origin, direction = ray_geometry(rays, e, ortho)
        z_a = self.anchor_depth(origin, direction, batch)  # (B, K, H)
        scale = torch.where(ortho.reshape(-1, 1, 1), torch.ones_like(z_a), z_a)[..., None, None]
        pose = (rays - rays[..., PELVIS:PELVIS + 1, :]) * scale  # (B, K, H, 22, 2) metres in the image plane
        up = e[:, :3, 1].reshape(-1, 1, 1, 3).expand(*z_a.shape, 3)  # world up in camera coordinates
        inp = torch.cat([pose.flatten(-2), batch["kf_vis"].to(pose.dtype), up, (z_a / 10.0)[..., None]], -1)
        out = self.net(inp)  # (B, K, H, 22 + 44 + 1)
        j = NUM_JOINTS
        delta = 1.5 * torch.tanh(out[..., :j])  # (B, K, H, 22) depth offsets from z_a, metres
        fix = _MAX_PIXEL_FIX * torch.tanh(out[..., j:3 * j].reshape(*out.shape[:-1], j, 2))  # px
        depth = z_a[..., None] * torch.exp(0.2 * torch.tanh(out[..., -1:])) + delta
        rays = rays + fix / _focal(batch["intrinsics"], rays.ndim)
        return {"kf_3d": unproject_rays(rays, depth.clamp_min(_MIN_DEPTH), e, ortho), "kf_anchor_depth": z_a}


class TrajectoryLift(nn.Module):
    """Drawn trajectories (B, S, P, 2) px, S = H x |TRAJECTORY_JOINTS| -> T̂_3D (B, S, P, 3) world metres."""

    def __init__(self, max_humans: int, width: int = 64, layers: int = 2, heads: int = 4) -> None:
        super().__init__()
        self.max_humans, nt = max_humans, len(TRAJECTORY_JOINTS)
        self.height = nn.Parameter(torch.tensor([_STANDING_HEIGHT[j] for j in TRAJECTORY_JOINTS]))
        self.feet = [TRAJECTORY_JOINTS.index(j) for j in FEET if j in TRAJECTORY_JOINTS]
        self.inp = nn.Linear(3 + 1 + nt + 1, width)  # metric position (3), arc fraction, joint one-hot, log depth
        layer = nn.TransformerEncoderLayer(width, heads, 2 * width, dropout=0.0, batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(width, 3)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def reference_depth(self, origin: torch.Tensor, direction: torch.Tensor, mask: torch.Tensor,
                        world_to_camera: torch.Tensor) -> torch.Tensor:
        """Geometric depth (B, H, J_t, P) of every point: the person's ground depth from their toe
        strokes at the same arc fraction, moved up by the joint's height; a joint's own plane
        y = h_j where the person has no valid toe stroke (and for the toes themselves)."""
        b, h, nt, p = origin.shape[:4]
        z_own, valid = plane_depth(origin, direction, self.height.reshape(1, 1, nt, 1))  # (B, H, J_t, P)
        feet_ok = (valid & mask[..., None])[:, :, self.feet]  # (B, H, 2, P)
        w = feet_ok.to(z_own.dtype)
        ground = (z_own[:, :, self.feet] * w).sum(2) / w.sum(2).clamp_min(1.0)  # (B, H, P) at toe height
        up_z = world_to_camera[:, 2, 1].reshape(b, 1, 1, 1)  # camera-z change per metre up
        foot_h = self.height[self.feet].mean()
        from_ground = ground[:, :, None] + (self.height.reshape(1, 1, nt, 1) - foot_h) * up_z
        use_ground = (w.sum(2) > 0)[:, :, None].expand(b, h, nt, p).clone()
        use_ground[:, :, self.feet] = False
        return torch.where(use_ground, from_ground, z_own)

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        """Returns ``tr_3d`` (B, S, P, 3) and ``tr_reference_depth`` (B, S, P) metres."""
        e, ortho = batch["world_to_camera"], batch["orthographic"]
        b, s, p = batch["tr_2d"].shape[:3]
        h, nt = self.max_humans, len(TRAJECTORY_JOINTS)
        rays = camera_rays(batch["tr_2d"], batch["intrinsics"]).reshape(b, h, nt, p, 2)  # slots (human, joint)
        mask = batch["tr_mask"].reshape(b, h, nt)
        origin, direction = ray_geometry(rays, e, ortho)
        z_ref = self.reference_depth(origin, direction, mask, e)  # (B, H, J_t, P)
        x_ref = origin + z_ref[..., None] * direction  # (B, H, J_t, P, 3) world
        tok_mask = mask[..., None].expand(b, h, nt, p).reshape(b * h, nt * p)
        centre = _masked_centre(x_ref.reshape(b * h, nt * p, 3), tok_mask)  # (B*H, 1, 3)
        frac = torch.linspace(0.0, 1.0, p, device=rays.device).expand(b, h, nt, p)
        joint = torch.eye(nt, device=rays.device)[None, None, :, None].expand(b, h, nt, p, nt)
        log_z = torch.log(z_ref / _masked_centre_depth(z_ref, mask))
        feats = torch.cat([x_ref.reshape(b * h, nt * p, 3) - centre, frac.reshape(b * h, nt * p, 1),
                           joint.reshape(b * h, nt * p, nt), log_z.reshape(b * h, nt * p, 1)], -1)
        keep = tok_mask.clone()
        keep[:, 0] |= ~keep.any(1)  # attention needs one token
        y = self.out(self.body(self.inp(feats), src_key_padding_mask=~keep))  # (B*H, J_t*P, 3)
        y = y.reshape(b, h, nt, p, 3)
        depth = (z_ref + torch.tanh(y[..., 0])).clamp_min(_MIN_DEPTH)  # ±1 m around the reference
        fixed = rays + _MAX_PIXEL_FIX * torch.tanh(y[..., 1:]) / _focal(batch["intrinsics"], rays.ndim)
        tr_3d = unproject_rays(fixed, depth, e, ortho)
        return {"tr_3d": tr_3d.reshape(b, s, p, 3), "tr_reference_depth": z_ref.reshape(b, s, p)}


def _masked_centre(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean (M, 1, 3) of the masked rows of x (M, T, 3)."""
    w = mask[..., None].to(x.dtype)
    return (x * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)


def _masked_centre_depth(z: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per person mean depth (B, H, 1, 1) of z (B, H, J_t, P) over the present strokes."""
    w = mask[..., None].to(z.dtype).expand_as(z)
    return ((z * w).sum((2, 3)) / w.sum((2, 3)).clamp_min(1.0)).clamp_min(_MIN_DEPTH)[..., None, None]


class CameraRayLift(nn.Module):
    """K̂_3D and T̂_3D of a collated storyboard batch (:class:`KeyposeLift`, :class:`TrajectoryLift`)."""

    def __init__(self, max_humans: int, width: int = 128) -> None:
        super().__init__()
        self.keyposes = KeyposeLift(width)
        self.trajectories = TrajectoryLift(max_humans, width=max(32, width // 2))

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        return {**self.keyposes(batch), **self.trajectories(batch)}

