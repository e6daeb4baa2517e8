"""Rotation conversions and forward kinematics, for any leading batch shape.

Glossary (after fairmotion's ``ops/conversions.py``); every function name follows it:

    A    axis-angle, (..., 3): unit axis times angle in radians
    R    rotation matrix, (..., 3, 3), acting on column vectors: v_world = R @ v_local
    Q    unit quaternion, (..., 4), **scalar first** (w, x, y, z), canonicalised to w >= 0
    six  the 6D representation, (..., 6)

The 6D convention (the one and only in this project): the first two **columns** of R,
flattened row-major, i.e. ``R[..., :, :2].reshape(..., 6)`` =
``[R00, R01, R10, R11, R20, R21]``. It is the layout InterHuman stores on disk, so its
files need no 6D re-packing. ``six2R`` re-orthonormalises with Gram-Schmidt (Zhou et al.,
"On the continuity of rotation representations", 2019).

Every function accepts a ``torch.Tensor`` (differentiable, any dtype/device) or a
``numpy.ndarray`` (computed in float64, returned in the input's float dtype).
"""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

import numpy as np
import torch

from sketch2colab.datasets.skeleton import PARENTS

Array = TypeVar("Array", np.ndarray, torch.Tensor)

_EPS = 1e-8


def _numpy_compatible(fn: Callable) -> Callable:
    """Let a torch implementation accept and return numpy arrays too."""

    @functools.wraps(fn)
    def wrapper(x, *args, **kwargs):
        if isinstance(x, torch.Tensor):
            return fn(x, *args, **kwargs)
        arr = np.asarray(x)
        dtype = arr.dtype if np.issubdtype(arr.dtype, np.floating) else np.float64
        args = tuple(_to_torch64(a) if isinstance(a, np.ndarray) else a for a in args)
        out = fn(_to_torch64(arr), *args, **kwargs)
        if isinstance(out, tuple):
            return tuple(o.numpy().astype(dtype) for o in out)
        return out.numpy().astype(dtype)

    return wrapper


def _to_torch64(arr: np.ndarray) -> torch.Tensor:
    """float64 tensor sharing memory where it can (copies read-only or strided inputs)."""
    return torch.from_numpy(np.require(arr, np.float64, ["C", "W"]))


def _skew(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) cross-product matrix."""
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [zero, -z, y, z, zero, -x, -y, x, zero], dim=-1
    ).reshape(*v.shape[:-1], 3, 3)


@_numpy_compatible
def A2R(a: Array) -> Array:
    """Axis-angle (..., 3) -> rotation matrix (..., 3, 3), by Rodrigues' formula.

    Uses the Taylor expansions of sin(θ)/θ and (1 - cos θ)/θ² near θ = 0 so the result and
    its gradient stay finite at the identity.
    """
    theta2 = (a * a).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < 1e-8
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = theta2_safe.sqrt()
    sin_term = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    cos_term = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    k = _skew(a)
    eye = torch.eye(3, dtype=a.dtype, device=a.device).expand_as(k)
    return eye + sin_term * k + cos_term * (k @ k)


@_numpy_compatible
def Q2R(q: Array) -> Array:
    """Quaternion (..., 4), scalar first -> rotation matrix (..., 3, 3). Normalises q."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


@_numpy_compatible
def R2Q(r: Array) -> Array:
    """Rotation matrix (..., 3, 3) -> unit quaternion (..., 4), scalar first, w >= 0.

    Shepperd's method: of the four candidate formulas, each entry uses the one with the
    largest denominator, which is always well conditioned.
    """
    m = r
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # Four candidates, each scaled by 4*(the component it is built around).
    cand = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m[..., 2, 1] - m[..., 1, 2],
                         m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + m00 - m11 - m22,
                         m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1],
                         1 - m00 + m11 - m22, m[..., 2, 1] + m[..., 1, 2]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                         m[..., 2, 1] + m[..., 1, 2], 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # (..., 4, 4): row i is 4*q_i*q
    diag = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                        1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = diag.argmax(-1)  # (...,)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return torch.where(q[..., :1] < 0, -q, q)


@_numpy_compatible
def Q2A(q: Array) -> Array:
    """Quaternion (..., 4) -> axis-angle (..., 3), angle in [0, π]."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    q = torch.where(q[..., :1] < 0, -q, q)
    xyz = q[..., 1:]
    s = xyz.norm(dim=-1, keepdim=True)
    angle = 2.0 * torch.atan2(s, q[..., :1])
    small = s < 1e-7
    # angle / sin(angle/2) -> 2 as angle -> 0
    factor = torch.where(small, 2.0 / q[..., :1].clamp_min(_EPS),
                         angle / torch.where(small, torch.ones_like(s), s))
    return xyz * factor


@_numpy_compatible
def A2Q(a: Array) -> Array:
    """Axis-angle (..., 3) -> quaternion (..., 4), scalar first, w >= 0."""
    return R2Q(A2R(a))


@_numpy_compatible
def R2A(r: Array) -> Array:
    """Rotation matrix (..., 3, 3) -> axis-angle (..., 3)."""
    return Q2A(R2Q(r))


@_numpy_compatible
def R2six(r: Array) -> Array:
    """Rotation matrix (..., 3, 3) -> 6D (..., 6) = ``R[..., :, :2]`` flattened row-major."""
    return r[..., :, :2].reshape(*r.shape[:-2], 6)


@_numpy_compatible
def six2R(six: Array) -> Array:
    """6D (..., 6) -> rotation matrix (..., 3, 3) by Gram-Schmidt on the two columns."""
    cols = six.reshape(*six.shape[:-1], 3, 2)  # (..., 3, 2): the two stored columns
    a1, a2 = cols[..., 0], cols[..., 1]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


@_numpy_compatible
def A2six(a: Array) -> Array:
    """Axis-angle (..., 3) -> 6D (..., 6)."""
    return R2six(A2R(a))


@_numpy_compatible
def six2A(six: Array) -> Array:
    """6D (..., 6) -> axis-angle (..., 3)."""
    return R2A(six2R(six))


@_numpy_compatible
def Q2six(q: Array) -> Array:
    """Quaternion (..., 4) -> 6D (..., 6)."""
    return R2six(Q2R(q))


@_numpy_compatible
def six2Q(six: Array) -> Array:
    """6D (..., 6) -> quaternion (..., 4)."""
    return R2Q(six2R(six))


@_numpy_compatible
def forward_kinematics(
    local_rotations: Array, root_positions: Array, offsets: Array,
    parents: tuple[int, ...] = PARENTS,
) -> tuple[Array, Array]:
    """Local joint rotations -> global rotations and joint positions.

    Args:
        local_rotations: (..., J, 3, 3) rotation of each joint relative to its parent; the
            root's is its global orientation.
        root_positions: (..., 3) world position of the root joint.
        offsets: (J, 3) or (..., J, 3) rest-pose offset of each joint from its parent, in
            the parent's frame (the root's entry is ignored).
        parents: parent index per joint, parents before children.

    Returns:
        (global_rotations (..., J, 3, 3), positions (..., J, 3)).
    """
    offsets = torch.as_tensor(offsets, dtype=local_rotations.dtype, device=local_rotations.device)
    offsets = offsets.expand(*local_rotations.shape[:-2], 3)
    global_r = [local_rotations[..., 0, :, :]]
    pos = [root_positions]
    for j in range(1, len(parents)):
        p = parents[j]
        global_r.append(global_r[p] @ local_rotations[..., j, :, :])
        pos.append(pos[p] + (global_r[p] @ offsets[..., j, :, None])[..., 0])
    return torch.stack(global_r, dim=-3), torch.stack(pos, dim=-2)


@_numpy_compatible
def global_to_local(global_rotations: Array, parents: tuple[int, ...] = PARENTS) -> Array:
    """Global joint rotations (..., J, 3, 3) -> local rotations relative to the parent."""
    parent_idx = [0 if p < 0 else p for p in parents]
    parent_r = global_rotations[..., parent_idx, :, :]
    local = parent_r.transpose(-1, -2) @ global_rotations
    return torch.cat([global_rotations[..., :1, :, :], local[..., 1:, :, :]], dim=-3)


@_numpy_compatible
def Qmul(q1: Array, q2: Array) -> Array:
    """Hamilton product of quaternions (..., 4), scalar first."""
    q2 = torch.as_tensor(q2, dtype=q1.dtype, device=q1.device)
    w1, x1, y1, z1 = q1.unbind(-1)
    w2, x2, y2, z2 = q2.unbind(-1)
    return torch.stack(
        [w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2],
        dim=-1,
    )


def yaw_rotation(angle: np.ndarray | float) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about +Y (the up axis) by ``angle`` radians."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, zero, s, zero, one, zero, -s, zero, c], -1).reshape(*angle.shape, 3, 3)
