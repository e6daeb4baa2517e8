"""The generator's body model: SMPL-like bones posed by two-bone IK, positions from FK.

A body is the rest skeleton of :mod:`sketch2colab.datasets.skeleton` scaled by a height
factor. Per frame it is driven by a pelvis planar path, planned ankle targets
(``gait.py``), wrist targets with blend weights, and a crouch amount. Everything becomes
**local joint rotations + root translation**; positions always come from
:func:`sketch2colab.datasets.rotations.forward_kinematics`, so rotations and positions agree
and bone lengths are constant.

Steps of :func:`animate_body`:

1. pelvis height: standing height lowered by the crouch, and capped wherever a leg could not
   reach its ankle target (so planted feet never slide);
2. crouch: per frame the smallest forward bend (pelvis tilt, spine pitch, pelvis drop) that
   lets both
   arms reach their active wrist targets, smoothed over time;
3. legs: two-bone IK hip -> knee -> ankle with the knee towards the foot's heading, the
   foot kept flat;
4. arms: idle targets (hanging, swinging against the opposite leg) blended with the wrist
   targets, two-bone IK shoulder -> elbow -> wrist with the elbow down and out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from sketch2colab.datasets.rotations import A2R, forward_kinematics, yaw_rotation
from sketch2colab.datasets.skeleton import NUM_JOINTS, PARENTS, REST_OFFSETS, REST_POSE
from sketch2colab.datasets.synth.gait import FootPlan

LEGS = ((1, 4, 7, 10), (2, 5, 8, 11))      # hip, knee, ankle, foot; left then right
ARMS = ((13, 16, 18, 20), (14, 17, 19, 21))  # collar, shoulder, elbow, wrist
SPINE = (3, 6, 9)
MAX_PITCH = 1.0      # rad, total forward spine bend at full crouch
MAX_TILT = 0.6       # rad, forward pelvis tilt (hip flexion) at full crouch
MAX_DROP = 0.48      # pelvis drop at full crouch, as a fraction of body scale (metres)
CROUCH_LEVELS = 13
REACH_MARGIN = 0.97  # fraction of the arm length a target must be within for the search


@dataclass(frozen=True)
class BodyShape:
    """A person's proportions: the SMPL-like rest skeleton scaled by ``scale``."""

    scale: float

    @property
    def offsets(self) -> np.ndarray:
        """(22, 3) rest offsets from each joint's parent, metres."""
        return REST_OFFSETS * self.scale

    @property
    def ankle_height(self) -> float:
        """Ankle height above the floor with the foot flat (foot joint at y = 0)."""
        return float(-self.offsets[10, 1])

    @property
    def stand_height(self) -> float:
        """Pelvis height standing straight, metres."""
        return float((REST_POSE[0, 1] - REST_POSE[7, 1]) * self.scale + self.ankle_height)

    @property
    def ankle_rest(self) -> np.ndarray:
        """(2, 2) standing ankle ``[x, z]`` offsets from the pelvis (left, right)."""
        return REST_POSE[[7, 8]][:, [0, 2]] * self.scale

    def bone(self, joint: int) -> float:
        return float(np.linalg.norm(self.offsets[joint]))


@dataclass(frozen=True)
class BodyMotion:
    """One person's generated motion (N frames).

    Attributes:
        local_rotations: (N, 22, 3, 3) local joint rotations (root: global orientation).
        root_positions: (N, 3) pelvis positions, metres.
        global_rotations: (N, 22, 3, 3).
        positions: (N, 22, 3) joint positions, metres.
    """

    local_rotations: np.ndarray
    root_positions: np.ndarray
    global_rotations: np.ndarray
    positions: np.ndarray


def _frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal frames (..., 3, 3) with columns [p, s_perp, p x s_perp]."""
    p = primary / np.linalg.norm(primary, axis=-1, keepdims=True)
    s = secondary - (secondary * p).sum(-1, keepdims=True) * p
    s = s / np.linalg.norm(s, axis=-1, keepdims=True)
    return np.stack([p, s, np.cross(p, s)], axis=-1)


def two_bone_ik(root: np.ndarray, target: np.ndarray, l1: float, l2: float,
                pole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Middle-joint and end positions of a two-bone chain reaching for ``target``.

    Args:
        root, target, pole: (..., 3); ``pole`` is the side the middle joint sticks out to.
        l1, l2: bone lengths, metres.

    Returns:
        (middle (..., 3), end (..., 3)); ``end == target`` when it is within reach,
        otherwise the closest point along the root-target line.
    """
    d = target - root
    dist = np.linalg.norm(d, axis=-1, keepdims=True)
    u = d / np.maximum(dist, 1e-9)
    dist = np.clip(dist, abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-7))
    a = (l1 * l1 - l2 * l2 + dist * dist) / (2.0 * dist)  # law of cosines, along u
    b = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
    side = pole - (pole * u).sum(-1, keepdims=True) * u
    side = side / np.linalg.norm(side, axis=-1, keepdims=True)
    return root + a * u + b * side, root + dist * u


def _bone_rotation(vector: np.ndarray, pole: np.ndarray, rest: np.ndarray,
                   rest_pole: np.ndarray) -> np.ndarray:
    """Global rotation (..., 3, 3) turning the rest bone (and its pole) onto ``vector``."""
    rest_frame = _frame(np.broadcast_to(rest, vector.shape), np.broadcast_to(rest_pole, vector.shape))
    return _frame(vector, pole) @ np.swapaxes(rest_frame, -1, -2)


def _root_rotation(yaw: np.ndarray, crouch: np.ndarray) -> np.ndarray:
    """(..., 3, 3) pelvis orientation: heading ``yaw`` then a forward tilt with the crouch."""
    tilt = np.zeros((*crouch.shape, 3))
    tilt[..., 0] = MAX_TILT * crouch
    return yaw_rotation(yaw) @ A2R(tilt)


def _torso_locals(yaw: np.ndarray, crouch: np.ndarray) -> np.ndarray:
    """(..., 22, 3, 3) locals: root yaw and tilt, spine bent by ``crouch``, head kept level."""
    local = np.broadcast_to(np.eye(3), (*yaw.shape, NUM_JOINTS, 3, 3)).copy()
    local[..., 0, :, :] = _root_rotation(yaw, crouch)
    pitch = np.zeros((*yaw.shape, 3))
    pitch[..., 0] = crouch * MAX_PITCH / len(SPINE)
    for j in SPINE:
        local[..., j, :, :] = A2R(pitch)
    pitch[..., 0] = -0.5 * crouch * (MAX_PITCH + MAX_TILT)
    local[..., 12, :, :] = A2R(pitch)
    return local


def _pelvis_height(shape: BodyShape, root: np.ndarray, plan: FootPlan, crouch: np.ndarray,
                   fps: float) -> np.ndarray:
    """(..., N) pelvis heights for crouch (..., N): step 1 of the module docstring."""
    rot = _root_rotation(np.broadcast_to(root[:, 2], crouch.shape), crouch)  # (..., N, 3, 3)
    bound = np.full(crouch.shape, np.inf)
    for f, (hip, knee, ankle, _) in enumerate(LEGS):
        hip_offset = rot @ shape.offsets[hip]  # (..., N, 3)
        hip_xz = root[:, :2] + hip_offset[..., [0, 2]]
        horiz = np.linalg.norm(plan.ankles[f][:, [0, 2]] - hip_xz, axis=-1)
        reach = 0.995 * (shape.bone(knee) + shape.bone(ankle))
        vertical = np.sqrt(np.maximum(reach ** 2 - horiz ** 2, 0.0))
        bound = np.minimum(bound, plan.ankles[f][:, 1] + vertical - hip_offset[..., 1])
    wanted = 0.985 * shape.stand_height - MAX_DROP * shape.scale * crouch
    smooth = gaussian_filter1d(np.minimum(wanted, bound), 0.08 * fps, axis=-1, mode="nearest")
    return np.minimum(smooth, bound)


def _shoulders(shape: BodyShape, root: np.ndarray, height: np.ndarray, crouch: np.ndarray):
    """Torso FK: (locals, globals, positions) with legs and arms at rest; (..., N, 22, ...)."""
    local = _torso_locals(np.broadcast_to(root[:, 2], crouch.shape), crouch)
    root_pos = np.stack(np.broadcast_arrays(root[:, 0], height, root[:, 1]), axis=-1)
    glob, pos = forward_kinematics(local, root_pos, shape.offsets)
    return local, glob, pos


def _crouch_curve(shape: BodyShape, root, plan, targets, weights, fps) -> np.ndarray:
    """(N,) crouch in [0, 1]: step 2 of the module docstring (searched where a hand reaches)."""
    active = np.flatnonzero((weights > 0.0).any(0))
    required = np.zeros(len(root))
    if len(active) == 0:
        return required
    levels = np.linspace(0.0, 1.0, CROUCH_LEVELS)[:, None] * np.ones(len(root))  # (G, N)
    height = _pelvis_height(shape, root, plan, levels, fps)[:, active]  # (G, A)
    _, _, pos = _shoulders(shape, root[active], height, levels[:, active])  # (G, A, 22, 3)
    ok = np.ones((CROUCH_LEVELS, len(active)), bool)
    for h, (_, shoulder, elbow, wrist) in enumerate(ARMS):
        reach = REACH_MARGIN * (shape.bone(elbow) + shape.bone(wrist))
        close = np.linalg.norm(pos[:, :, shoulder] - targets[h, active], axis=-1) <= reach
        ok &= close | (weights[h, active] <= 0.0)
    first = np.where(ok.any(0), ok.argmax(0), CROUCH_LEVELS - 1)
    required[active] = levels[first, 0]
    window = max(1, int(0.6 * fps))
    smooth = gaussian_filter1d(maximum_filter1d(required, window), 0.15 * fps, mode="nearest")
    return np.clip(np.maximum(smooth, required), 0.0, 1.0)


def _leg_rotations(shape, glob, pos, plan):
    """Global hip, knee, ankle rotations (N, 3, 3) per leg from IK onto the ankle targets."""
    out = {}
    for f, (hip, knee, ankle, _) in enumerate(LEGS):
        forward = np.stack([np.sin(plan.yaw[f]), np.zeros_like(plan.yaw[f]), np.cos(plan.yaw[f])], -1)
        mid, end = two_bone_ik(pos[:, hip], plan.ankles[f], shape.bone(knee), shape.bone(ankle),
                               forward)
        z = np.array([0.0, 0.0, 1.0])
        out[hip] = _bone_rotation(mid - pos[:, hip], forward, shape.offsets[knee], z)
        out[knee] = _bone_rotation(end - mid, forward, shape.offsets[ankle], z)
        out[ankle] = yaw_rotation(plan.yaw[f])
    return out


def _arm_targets(shape, root, pos, plan, targets, weights):
    """(2, N, 3) wrist targets: idle hanging/swinging arms blended with the given targets."""
    rot = yaw_rotation(root[:, 2])  # (N, 3, 3)
    out = []
    for h, (_, shoulder, elbow, wrist) in enumerate(ARMS):
        side = 1.0 if h == 0 else -1.0
        opposite = plan.ankles[1 - h] - pos[:, 0]
        swing = np.clip(0.4 * np.einsum("ni,ni->n", opposite, rot[:, :, 2]), -0.15, 0.15)
        drop = 0.93 * (shape.bone(elbow) + shape.bone(wrist))
        local = np.stack([np.full_like(swing, side * 0.06), np.full_like(swing, -drop), swing], -1)
        idle = pos[:, shoulder] + np.einsum("nij,nj->ni", rot, local)
        out.append(idle + weights[h][:, None] * (targets[h] - idle))
    return np.stack(out)


def _arm_rotations(shape, root, glob, pos, wrist_targets):
    """Global shoulder and elbow rotations (N, 3, 3) per arm from IK onto the wrist targets."""
    rot = yaw_rotation(root[:, 2])
    out = {}
    for h, (_, shoulder, elbow, wrist) in enumerate(ARMS):
        side = 1.0 if h == 0 else -1.0
        pole = rot @ np.array([0.5 * side, -1.0, -0.3])
        mid, end = two_bone_ik(pos[:, shoulder], wrist_targets[h], shape.bone(elbow),
                               shape.bone(wrist), pole)
        back = np.array([0.0, 0.0, -1.0])
        out[shoulder] = _bone_rotation(mid - pos[:, shoulder], pole, shape.offsets[elbow], back)
        out[elbow] = _bone_rotation(end - mid, pole, shape.offsets[wrist], back)
        out[wrist] = out[elbow]
    return out


def animate_body(shape: BodyShape, root: np.ndarray, plan: FootPlan, targets: np.ndarray,
                 weights: np.ndarray, fps: float) -> BodyMotion:
    """Pose a body over N frames (module docstring, steps 1-4).

    Args:
        shape: the person's proportions.
        root: (N, 3) pelvis planar path ``[x, z, yaw]``.
        plan: planted-foot ankle targets for this path.
        targets: (2, N, 3) wrist targets (left, right), metres, world frame.
        weights: (2, N) how much each wrist follows its target (0 idle, 1 on target).
        fps: frames per second.

    Returns:
        The :class:`BodyMotion`.
    """
    crouch = _crouch_curve(shape, root, plan, targets, weights, fps)
    height = _pelvis_height(shape, root, plan, crouch, fps)
    local, glob, pos = _shoulders(shape, root, height, crouch)
    rotations = _leg_rotations(shape, glob, pos, plan)
    rotations.update(_arm_rotations(shape, root, glob, pos,
                                    _arm_targets(shape, root, pos, plan, targets, weights)))
    for joint in sorted(rotations):
        parent = PARENTS[joint]
        parent_global = rotations.get(parent, glob[:, parent])
        local[:, joint] = np.swapaxes(parent_global, -1, -2) @ rotations[joint]
    root_pos = np.stack([root[:, 0], height, root[:, 1]], axis=-1)
    glob, pos = forward_kinematics(local, root_pos, shape.offsets)
    return BodyMotion(local_rotations=local, root_positions=root_pos, global_rotations=glob,
                      positions=pos)
