"""The generator's body model: SMPL-like bones posed by IK, positions from FK.

A body is the rest skeleton of :mod:`sketch2colab.datasets.skeleton` with per-person
proportions (:class:`BodyShape`: height factor and leg, arm, shoulder, torso and hip factors;
every bone keeps its rest direction, only lengths change) and a :class:`Style` (step length,
arm swing, relaxed arm and wrist, knee bend, sway, posture, handedness, toe-out). Per frame it
is driven by a pelvis path, :class:`BodyControls` (foot stances, gestures, torso bend / twist /
lean, look target, sitting, weight shift, knee bend) and wrist contact targets with weights.
Everything becomes **local joint rotations + root translation**; positions always come from
:func:`sketch2colab.datasets.rotations.forward_kinematics`, so rotations and positions agree and
bone lengths are constant.

Steps of :func:`animate_body`:

1. feet: the footstep plan (``gait.py``) under the path and stances;
2. pelvis and spine (``torso.py``): crouch = the smallest stoop-then-squat that lets both
   arms reach their active contact targets (searched, smoothed; where none reaches, the one
   that comes closest), plus the script's squat; where the stooping upper body would be in
   the object, a squat lift with the trunk up (``_crouch_curve``);
3. arms (``arms.py``): wrist targets, collars, two-bone IK shoulder -> elbow -> wrist, hands;
4. legs: two-bone IK hip -> knee -> ankle with the knee towards the foot's heading; ankles
   take the foot's rotation, toes bend while the heel is raised;
5. neck and head towards the look target (the neck extended, chin up, where the head would
   otherwise be in the object: ``_clear_head``).

With the scene's object (``obstacle.Obstacle``), steps 2 and 5 keep the chest, neck and head
out of it: a squat lift instead of a stoop where the hands still reach, the neck beyond that.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d, minimum_filter1d

from sketch2colab.datasets.rotations import A2R, forward_kinematics, yaw_rotation
from sketch2colab.datasets.skeleton import NUM_JOINTS, PARENTS, REST_OFFSETS, TOE_JOINT_HEIGHT
from sketch2colab.datasets.synth import arms, torso
from sketch2colab.datasets.synth.gait import FootGeometry, FootPlan, plan_footsteps
from sketch2colab.datasets.synth.obstacle import Obstacle

LEGS = ((1, 4, 7, 10), (2, 5, 8, 11))      # hip, knee, ankle, foot; left then right
CROUCH_LEVELS = 13
REACH_MARGIN = 0.97  # fraction of the arm length a target must be within for the search
CROUCH_COST = 0.3    # m of reach shortfall one full crouch must save to be chosen
SQUAT_LEAN = 0.5     # rad of spine bend at a full scripted squat
KNEE_FLOOR = 0.06    # m at scale 1: the knee joint's lowest height (kneeling on the floor)
TOE_HEIGHT = TOE_JOINT_HEIGHT  # m at scale 1: toe-joint centre above the sole, foot flat
HEEL_BACK = 0.17     # m at scale 1: heel contact point behind the toe joint
SCREW_HOME = 0.15    # rad of inward shin rotation per rad of knee bend
# steps 2 and 5 with an object: chest (spine3), neck and head keep their capsule radius
# (``skeleton.BONE_RADII``: spine3 0.10, neck 0.05, head 0.09) + 2 cm from its surface, at scale 1
CLEARANCE = (0.12, 0.07, 0.11)
UPRIGHT_HOLD = 0.5   # s, a squat lift extends this far around the frames a stoop would collide
UPRIGHT_SIGMA = 0.3  # s, Gaussian smoothing of the squat-lift share (the trunk rises gradually)
UPRIGHT_LEVELS = (0.25, 0.5, 0.75, 1.0)  # squat-lift shares the hands' reach is tested at
NECK_EXTENSIONS = tuple(np.linspace(0.0, 0.8, 9))  # rad of chin-up the head may take (step 5)
CAP_REACH_MARGIN = 0.95  # of the arm length: the squat lift leaves the hands this much slack
TOE_AXIS = 0.4       # tan of the metatarsal axis angle to the foot's lateral axis
_PART_JOINTS = {"hips": (1, 2), "legs": (4, 5, 7, 8, 10, 11), "torso": (3, 6, 9, 12, 13, 14, 15),
                "shoulders": (16, 17), "arms": (18, 19, 20, 21)}


@dataclass(frozen=True)
class BodyShape:
    """A person's proportions: the rest skeleton scaled by ``scale`` and per-part factors."""

    scale: float
    legs: float = 1.0
    arms: float = 1.0
    shoulders: float = 1.0
    torso: float = 1.0
    hips: float = 1.0

    @property
    def offsets(self) -> np.ndarray:
        """(22, 3) rest offsets from each joint's parent, metres."""
        factor = np.ones(NUM_JOINTS)
        for part, joints in _PART_JOINTS.items():
            factor[list(joints)] = getattr(self, part)
        return REST_OFFSETS * (self.scale * factor)[:, None]

    @property
    def foot(self) -> FootGeometry:
        """The feet of this body (``gait.FootGeometry``)."""
        size = self.scale * self.legs
        return FootGeometry(toe_to_ankle=-self.offsets[[10, 11]], toe_height=TOE_HEIGHT * size,
                            heel_back=HEEL_BACK * size)

    def _toe_from_pelvis(self) -> np.ndarray:
        off = self.offsets
        return np.stack([off[[h, k, a, f]].sum(0) for h, k, a, f in LEGS])  # (2, 3)

    @property
    def stand_height(self) -> float:
        """Pelvis height standing straight with the feet flat, metres."""
        return float(-self._toe_from_pelvis()[0, 1] + self.foot.toe_height)

    @property
    def toe_rest(self) -> np.ndarray:
        """(2, 2) standing toe-joint ``[x, z]`` offsets from the pelvis (left, right)."""
        return self._toe_from_pelvis()[:, [0, 2]]

    def bone(self, joint: int) -> float:
        """Length of the bone ending at ``joint``, metres."""
        return float(np.linalg.norm(self.offsets[joint]))


@dataclass(frozen=True)
class Style:
    """How a person moves (drawn per person per sequence, see ``actor.random_style``)."""

    step_length: float = 0.6   # m per step at scale 1
    arm_swing: float = 0.3     # rad of shoulder flexion at full stride
    elbow_bend: float = 0.3    # rad, relaxed elbow
    arm_out: float = 0.12      # rad, relaxed arm abduction
    knee_bend: float = 0.015   # fraction of standing height the pelvis sits lower
    sway: float = 0.2          # pelvis shift towards the supporting foot (fraction)
    posture: float = 0.0       # rad, upright spine lean (+ forward)
    wrist_flex: float = 0.15   # rad, relaxed hands
    hand: int = 1              # dominant hand: 0 left, 1 right
    toe_out: float = 0.1       # rad, each foot turned out when standing


@dataclass(frozen=True)
class BodyControls:
    """Per-frame controls of one body besides the pelvis path (N frames); see the module doc.

    Attributes:
        stance: (2, N, 3) toe floor poses ``[x, z, yaw]`` relative to the pelvis, body frame.
        gesture: (2, N, 3) wrist points relative to the shoulder, chest frame, metres.
        gesture_w: (2, N) gesture weights in [0, 1].
        wrist: (2, N, 2) extra hand flexion and twist, rad.
        bend, twist, side: (N,) spine forward bend, chest yaw and side lean (+ left), rad.
        look: (N, 3) world point to look at; look_w: (N,) in [0, 1].
        sit: (N,) 0 standing .. 1 seated.
        shift: (N,) lateral weight shift of the pelvis, metres (+ left).
        squat: (N,) scripted knee bend in [0, 1] (share of the full pelvis drop, with a
            forward lean of ``SQUAT_LEAN`` rad at 1).
        heel: (2, N) heel raise of a planted foot (resting leg), rad.
        rise: (N,) extra pelvis height (a jump), metres, capped by the legs' reach.
        lifts: (K, 5) scripted foot lifts ``[foot, t0, t1, height, kick]`` (``gait.add_lifts``).
    """

    stance: np.ndarray
    gesture: np.ndarray
    gesture_w: np.ndarray
    wrist: np.ndarray
    bend: np.ndarray
    twist: np.ndarray
    side: np.ndarray
    look: np.ndarray
    look_w: np.ndarray
    sit: np.ndarray
    shift: np.ndarray
    squat: np.ndarray
    heel: np.ndarray
    rise: np.ndarray
    lifts: np.ndarray

    @classmethod
    def neutral(cls, n: int, shape: BodyShape, style: Style) -> "BodyControls":
        """Standing relaxed: feet at rest turned out by the style's toe-out, nothing scripted."""
        stance = np.zeros((2, n, 3))
        for foot, sign in ((0, 1.0), (1, -1.0)):
            stance[foot, :, :2] = shape.toe_rest[foot]
            stance[foot, :, 2] = sign * style.toe_out
        z = np.zeros(n)
        return cls(stance=stance, gesture=np.zeros((2, n, 3)), gesture_w=np.zeros((2, n)),
                   wrist=np.zeros((2, n, 2)), bend=z, twist=z, side=z, look=np.zeros((n, 3)),
                   look_w=z, sit=z, shift=z, squat=z, heel=np.zeros((2, n)), rise=z,
                   lifts=np.zeros((0, 5)))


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
                pole: np.ndarray, min_height: float | None = None,
                prefer: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Middle-joint and end positions of a two-bone chain reaching for ``target``.

    Args:
        root, target, pole: (..., 3); ``pole`` is the side the middle joint sticks out to.
        l1, l2: bone lengths, metres.
        min_height: optional floor for the middle joint (y, metres): where the pole would put
            it lower, the chain turns about the root-end line by the least angle that keeps it
            there (a knee that would go through the floor kneels on it instead), turning
            towards ``prefer`` (..., 3) (e.g. the leg's outer side) so the choice is stable.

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
    centre = root + a * u
    if min_height is not None:
        other = np.cross(u, side)
        big_a, big_b = b[..., 0] * side[..., 1], b[..., 0] * other[..., 1]  # knee y = c + A cos + B sin
        need = min_height - centre[..., 1]
        radius = np.maximum(np.hypot(big_a, big_b), 1e-12)
        phi = np.arctan2(big_b, big_a)
        half = np.arccos(np.clip(need / radius, -1.0, 1.0))
        first = np.angle(np.exp(1j * (phi - half)))   # the allowed arc's ends, in (-pi, pi]
        second = np.angle(np.exp(1j * (phi + half)))
        if prefer is None:
            nearest = np.where(np.abs(first) < np.abs(second), first, second)
        else:
            lean = (side * prefer).sum(-1) * np.cos(first) + (other * prefer).sum(-1) * np.sin(first)
            lean2 = (side * prefer).sum(-1) * np.cos(second) + (other * prefer).sum(-1) * np.sin(second)
            nearest = np.where(lean >= lean2, first, second)
        theta = np.where(big_a >= need, 0.0, nearest)
        theta = np.where(need > radius, phi, theta)
        side = np.cos(theta)[..., None] * side + np.sin(theta)[..., None] * other
    return centre + b * side, root + dist * u


def _bone_rotation(vector: np.ndarray, pole: np.ndarray, rest: np.ndarray,
                   rest_pole: np.ndarray) -> np.ndarray:
    """Global rotation (..., 3, 3) turning the rest bone (and its pole) onto ``vector``."""
    rest_frame = _frame(np.broadcast_to(rest, vector.shape), np.broadcast_to(rest_pole, vector.shape))
    return _frame(vector, pole) @ np.swapaxes(rest_frame, -1, -2)


@dataclass(frozen=True)
class _Drive:
    """Everything of one body that does not depend on the crouch (computed once)."""

    shape: BodyShape
    style: Style
    root: np.ndarray       # (N, 3) path
    controls: BodyControls
    plan: FootPlan
    pelvis_xz: np.ndarray  # (N, 2) with the gait's and the script's lateral shift
    pelvis_yaw: np.ndarray  # (N,) with the gait's pelvis rotation
    shift: np.ndarray      # (N,) total lateral shift, metres (+ left)
    gaze_twist: np.ndarray  # (N,) chest yaw towards the look target, rad
    fps: float
    upright: np.ndarray    # (N,) squat-lift share of the crouch (``torso.stoop``), 0 = stoop first


def _torso_locals(d: _Drive, crouch: np.ndarray, frames: np.ndarray | slice = slice(None)):
    """Pelvis rotation (..., n, 3, 3), spine local rotation (..., n, 3, 3) and pelvis position
    (..., n, 3) for crouch (..., n) on ``frames`` (step 2)."""
    c, shape = d.controls, d.shape
    sit = c.sit[frames]
    upright = d.upright[frames]
    rot = torso.pelvis_rotation(d.pelvis_yaw[frames], crouch, sit, d.shift[frames], upright)
    hips = np.stack([rot @ shape.offsets[h] for h, _, _, _ in LEGS], axis=-3)  # (..., 2, n, 3)
    reach = np.array([0.995 * (shape.bone(k) + shape.bone(a)) for _, k, a, _ in LEGS])
    standing = (1.0 - d.style.knee_bend) * shape.stand_height
    knees = torso.knees(crouch, upright)
    drop = knees + c.squat[frames] * (1.0 - knees)
    wanted = (standing - torso.MAX_DROP * shape.scale * drop) * (1 - sit) \
        + sit * torso.SEAT_PELVIS * shape.scale + c.rise[frames]
    height = torso.pelvis_height(d.pelvis_xz[frames], hips, d.plan.ankles[:, frames], reach, wanted,
                                 d.fps)
    twist = c.twist[frames] + d.gaze_twist[frames] - 1.5 * (d.pelvis_yaw[frames] - d.root[frames, 2])
    spine = torso.spine_rotations(crouch, c.bend[frames] + SQUAT_LEAN * c.squat[frames], twist,
                                  c.side[frames], d.shift[frames], sit, d.style.posture, upright)
    xz = d.pelvis_xz[frames]
    return rot, spine, np.stack(np.broadcast_arrays(xz[:, 0], height, xz[:, 1]), axis=-1)


def _torso_pose(d: _Drive, crouch: np.ndarray):
    """Torso FK with legs and arms at rest: (locals, globals, positions), (N, 22, ...)."""
    rot, spine, root_pos = _torso_locals(d, crouch)
    local = np.broadcast_to(np.eye(3), (*crouch.shape, NUM_JOINTS, 3, 3)).copy()
    local[..., 0, :, :] = rot
    for j in torso.SPINE:
        local[..., j, :, :] = spine
    glob, pos = forward_kinematics(local, root_pos, d.shape.offsets)
    return local, glob, pos


def _rest_upper(d: _Drive, crouch: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shoulders (..., n, 2, 3) with the collars at rest (the chain 0-3-6-9-13/14-16/17) and the
    joints that keep ``CLEARANCE`` from the object (spine3, neck, head; ..., n, 3, 3) with the neck
    at rest."""
    rot, spine, pos = _torso_locals(d, crouch, frames)
    off = d.shape.offsets
    for j in torso.SPINE:
        pos = pos + np.einsum("...ij,j->...i", rot, off[j])
        rot = rot @ spine
    shoulders = np.stack([pos + np.einsum("...ij,j->...i", rot, off[c] + off[s])
                          for c, s in ((13, 16), (14, 17))], axis=-2)
    neck = pos + np.einsum("...ij,j->...i", rot, off[12])
    head = neck + np.einsum("...ij,j->...i", rot, off[15])
    return shoulders, np.stack([pos, neck, head], axis=-2)


def _upper_blocked(d: _Drive, crouch: np.ndarray, frames: np.ndarray, obstacle: Obstacle) -> np.ndarray:
    """(..., A) whether chest, neck or head at ``crouch`` (..., A) on ``frames`` (A,) are closer to
    the obstacle than ``CLEARANCE`` (or inside it)."""
    _, upper = _rest_upper(d, crouch, frames)                                      # (..., A, 3, 3)
    gap = obstacle.clearance(upper, np.broadcast_to(frames[:, None], upper.shape[-3:-1]))
    return (gap < np.asarray(CLEARANCE) * d.shape.scale).any(-1)


def _crouch_search(d: _Drive, targets: np.ndarray, weights: np.ndarray, active: np.ndarray,
                   margin: float = REACH_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """Crouch levels (A,) at the ``active`` frames (step 2) and whether the hands reach there (A,).

    The least crouch that reaches (within ``margin`` of the arm length); where none does, the
    one that comes closest (ties and small gains go to less crouch).
    """
    levels = np.linspace(0.0, 1.0, CROUCH_LEVELS)[:, None] * np.ones(len(active))  # (G, A)
    shoulders, _ = _rest_upper(d, levels, active)                                   # (G, A, 2, 3)
    excess = np.zeros((CROUCH_LEVELS, len(active)))
    for h, (_, shoulder, elbow, wrist) in enumerate(arms.ARMS):
        reach = margin * (d.shape.bone(elbow) + d.shape.bone(wrist))
        dist = np.linalg.norm(shoulders[:, :, h] - targets[h, active], axis=-1)
        excess += np.maximum(weights[h, active] * dist - reach, 0.0)  # w * dist: blended
    best = np.argmin(excess + CROUCH_COST * levels, axis=0)
    first = np.where((excess <= 0.0).any(0), (excess <= 0.0).argmax(0), best)
    return levels[first, 0], excess[first, np.arange(len(active))] <= 0.0


def _crouch_curve(d: _Drive, targets: np.ndarray, weights: np.ndarray,
                  obstacle: Obstacle | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N,) crouch in [0, 1] and the (N,) squat-lift share ``upright`` (step 2 of the module
    docstring; searched where a hand reaches, then held and smoothed over time).

    People stoop first. Where the stooping chest or head comes into the object the hands hold
    (``obstacle``; typically a low grip, the head beyond the hands, and the object lifted before
    the crouch has unwound), a squat lift (``torso.stoop``'s ``upright``: knees first, trunk up)
    takes over around those frames (held ``UPRIGHT_HOLD``, smoothed), no more at any frame than
    lets the hands still reach their targets (``_reach_cap``), and the crouch is searched again
    with it. What is left (a grip the squat cannot reach) the neck takes up (step 5).
    """
    active = np.flatnonzero((weights > 0.0).any(0))
    if not len(active):
        return np.zeros(len(d.root)), d.upright

    def curve(drive: _Drive) -> np.ndarray:
        required = np.zeros(len(drive.root))
        required[active] = _crouch_search(drive, targets, weights, active)[0]
        window = max(1, int(0.6 * drive.fps))
        smooth = gaussian_filter1d(maximum_filter1d(required, window), 0.15 * drive.fps, mode="nearest")
        return np.clip(np.maximum(smooth, required), 0.0, 1.0)

    crouch, upright = curve(d), d.upright
    if obstacle is None:
        return crouch, upright
    bent = np.flatnonzero(crouch > 0.0)
    conflict = np.zeros(len(d.root))
    conflict[bent] = _upper_blocked(d, crouch[bent], bent, obstacle)
    if not conflict.any():
        return crouch, upright
    width, sigma = 2 * max(1, int(UPRIGHT_HOLD * d.fps)) + 1, UPRIGHT_SIGMA * d.fps
    upright = 2.0 * gaussian_filter1d(maximum_filter1d(conflict, width), sigma, mode="nearest")
    # nowhere more than the hands allow (held and smoothed from below)
    cap = _reach_cap(d, targets, weights, active)
    cap = np.minimum(cap, gaussian_filter1d(minimum_filter1d(cap, width), sigma, mode="nearest"))
    upright = np.clip(np.minimum(upright, cap), 0.0, 1.0)
    return curve(replace(d, upright=upright)), upright


def _reach_cap(d: _Drive, targets: np.ndarray, weights: np.ndarray, active: np.ndarray) -> np.ndarray:
    """(N,) the largest squat-lift share of ``UPRIGHT_LEVELS`` (or 0) at which some crouch lets
    the hands reach their targets, at each frame (1 where no hand has a target)."""
    cap = np.ones(len(d.root))
    cap[active] = 0.0
    ok = np.ones(len(active), dtype=bool)
    for u in UPRIGHT_LEVELS:
        _, reaches = _crouch_search(replace(d, upright=np.full(len(d.root), u)), targets, weights, active,
                                    CAP_REACH_MARGIN)
        ok &= reaches
        cap[active[ok]] = u
    return cap


def _wrist_targets(d: _Drive, glob: np.ndarray, pos: np.ndarray, targets: np.ndarray,
                   weights: np.ndarray) -> np.ndarray:
    """(2, N, 3) wrist targets: relaxed arm, then gesture, then contact (``arms.py``)."""
    c, chest = d.controls, glob[:, 9]
    lengths = tuple((d.shape.bone(e), d.shape.bone(w)) for _, _, e, w in arms.ARMS)
    fwd = np.stack([np.sin(d.root[:, 2]), np.cos(d.root[:, 2])], -1)
    ahead = ((d.plan.toes[0][:, [0, 2]] - d.plan.toes[1][:, [0, 2]]) * fwd).sum(-1)
    relaxed = arms.relaxed_offsets(lengths, d.style, ahead,
                                   d.style.step_length * d.shape.scale, d.fps)
    out = []
    forward = chest[:, :, 2]
    for h, (_, shoulder, _, _) in enumerate(arms.ARMS):
        relaxed_world = np.einsum("nij,nj->ni", chest, relaxed[h])
        gesture_world = np.einsum("nij,nj->ni", chest, c.gesture[h])
        offset = arms.arc_blend(relaxed_world, gesture_world, c.gesture_w[h], forward)
        offset = arms.arc_blend(offset, targets[h] - pos[:, shoulder], weights[h], forward)
        out.append(pos[:, shoulder] + offset)
    return np.stack(out)


def _arm_rotations(d: _Drive, local, glob, pos, targets, weights) -> dict[int, np.ndarray]:
    """Collar, shoulder, elbow and wrist globals (N, 3, 3) and the collar locals (in ``local``)."""
    wrists = _wrist_targets(d, glob, pos, targets, weights)
    collars = arms.collar_rotations(glob[:, 9], pos[:, [16, 17]].transpose(1, 0, 2), wrists)
    local[:, 13], local[:, 14] = collars[0], collars[1]
    glob, pos = forward_kinematics(local, pos[:, 0], d.shape.offsets)
    poles = arms.elbow_poles(glob[:, 9])
    out, ends, fore = {}, [], []
    back = np.array([0.0, 0.0, -1.0])
    for h, (collar, shoulder, elbow, wrist) in enumerate(arms.ARMS):
        mid, end = two_bone_ik(pos[:, shoulder], wrists[h], d.shape.bone(elbow),
                               d.shape.bone(wrist), poles[h])
        out[collar] = glob[:, collar]
        out[shoulder] = _bone_rotation(mid - pos[:, shoulder], poles[h], d.shape.offsets[elbow], back)
        out[elbow] = _bone_rotation(end - mid, poles[h], d.shape.offsets[wrist], back)
        fore_dir = (end - mid) / np.linalg.norm(end - mid, axis=-1, keepdims=True)
        ahead = np.clip((fore_dir * glob[:, 9, :, 2]).sum(-1), 0.0, 1.0)
        out[elbow] = out[elbow] @ A2R(np.stack(
            [arms.side_of(h) * arms.PRONATION * ahead, 0.0 * ahead, 0.0 * ahead], -1))
        ends.append(end)
        fore.append(out[elbow])
    flex = d.style.wrist_flex + d.controls.wrist[..., 0]
    hands = arms.hand_rotations(np.stack(fore), np.stack(ends), flex, d.controls.wrist[..., 1], d.fps)
    for h, (_, _, elbow, wrist) in enumerate(arms.ARMS):
        out[wrist] = out[elbow] @ hands[h]
    return out


def _leg_rotations(d: _Drive, pos: np.ndarray) -> dict[int, np.ndarray]:
    """Global hip, knee, ankle and toe rotations (N, 3, 3) per leg (step 4).

    The knee points mostly the pelvis's way, partly the foot's; the shin turns with the foot
    and rotates inwards as the knee bends (``SCREW_HOME``); the toes bend about the oblique
    metatarsal axis (``TOE_AXIS``, the inner side ahead of the outer).
    """
    out = {}
    z = np.array([0.0, 0.0, 1.0])
    heading = np.stack([np.sin(d.pelvis_yaw), np.zeros(len(pos)), np.cos(d.pelvis_yaw)], -1)
    for f, (hip, knee, ankle, toe) in enumerate(LEGS):
        side = 1.0 if f == 0 else -1.0
        forward = d.plan.rotations[f] @ z
        forward[:, 1] = 0.0
        forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
        knee_dir = heading + 0.6 * forward
        outer = side * np.stack([np.cos(d.pelvis_yaw), np.zeros(len(pos)), -np.sin(d.pelvis_yaw)], -1)
        mid, end = two_bone_ik(pos[:, hip], d.plan.ankles[f], d.shape.bone(knee),
                               d.shape.bone(ankle), knee_dir, KNEE_FLOOR * d.shape.scale, outer)
        out[hip] = _bone_rotation(mid - pos[:, hip], knee_dir, d.shape.offsets[knee], z)
        thigh, shin = mid - pos[:, hip], end - mid
        cos = (thigh * shin).sum(-1) / (np.linalg.norm(thigh, axis=-1) * np.linalg.norm(shin, axis=-1))
        inward = yaw_rotation(-side * SCREW_HOME * np.arccos(np.clip(cos, -1.0, 1.0)))
        out[knee] = _bone_rotation(shin, np.einsum("nij,nj->ni", inward, forward),
                                   d.shape.offsets[ankle], z)
        out[ankle] = d.plan.rotations[f]
        axis = np.array([1.0, 0.0, -side * TOE_AXIS]) / np.hypot(1.0, TOE_AXIS)
        out[toe] = out[ankle] @ A2R(-d.plan.toe_bend[f][:, None] * axis)
    return out


def _drive(shape, style, root, controls, fps) -> _Drive:
    times = np.arange(len(root)) / fps
    plan = plan_footsteps(root, controls.stance, times, shape.foot, style.step_length * shape.scale,
                          controls.heel, controls.lifts)
    shift, pelvis_turn = torso.gait_pelvis(root, plan.toes, plan.support, style.sway, fps)
    shift = shift + controls.shift
    left = np.stack([np.cos(root[:, 2]), -np.sin(root[:, 2])], -1)
    gaze = controls.look[:, [0, 2]] - root[:, :2]
    turn = np.angle(np.exp(1j * (np.arctan2(gaze[:, 0], gaze[:, 1]) - root[:, 2])))
    gaze_twist = torso.CHEST_SHARE * controls.look_w * np.clip(turn, -torso.LOOK_LIMITS[0],
                                                                torso.LOOK_LIMITS[0])
    return _Drive(shape=shape, style=style, root=root, controls=controls, plan=plan,
                  pelvis_xz=root[:, :2] + shift[:, None] * left, pelvis_yaw=root[:, 2] + pelvis_turn,
                  shift=shift, gaze_twist=gaussian_filter1d(gaze_twist, 0.1 * fps, mode="nearest"),
                  fps=fps, upright=np.zeros(len(root)))


def _clear_head(chest: np.ndarray, neck_pos: np.ndarray, neck: np.ndarray, shape: BodyShape,
                obstacle: Obstacle, fps: float) -> np.ndarray:
    """Local neck rotations (N, 3, 3), extended (chin up) where the head would be closer to the
    obstacle than its ``CLEARANCE`` (step 5): the least of ``NECK_EXTENSIONS`` that clears it (the
    largest where none does), held and smoothed over time."""
    def heads(extension: np.ndarray, frames: np.ndarray) -> np.ndarray:
        rot = chest[frames] @ neck[frames] @ torso.axis_rotation(0, -extension)
        return neck_pos[frames] + np.einsum("...ij,j->...i", rot, shape.offsets[15])

    need = CLEARANCE[2] * shape.scale
    frames = np.arange(len(neck))
    close = np.flatnonzero(obstacle.clearance(heads(np.zeros(len(neck)), frames), frames) < need)
    if not len(close):
        return neck
    options = np.array(NECK_EXTENSIONS)[:, None] * np.ones(len(close))          # (E, C)
    gap = obstacle.clearance(heads(options, close), np.broadcast_to(close, options.shape))
    ok = gap >= need
    wanted = np.zeros(len(neck))
    wanted[close] = options[np.where(ok.any(0), ok.argmax(0), len(NECK_EXTENSIONS) - 1), 0]
    hold = max(1, int(0.2 * fps))
    smooth = gaussian_filter1d(maximum_filter1d(wanted, 2 * hold + 1), 0.1 * fps, mode="nearest")
    return neck @ torso.axis_rotation(0, -np.maximum(smooth, wanted))


def animate_body(shape: BodyShape, style: Style, root: np.ndarray, controls: BodyControls,
                 targets: np.ndarray, weights: np.ndarray, fps: float,
                 obstacle: Obstacle | None = None) -> tuple[BodyMotion, FootPlan]:
    """Pose a body over N frames (module docstring, steps 1-5).

    Args:
        shape: the person's proportions.
        style: how the person moves.
        root: (N, 3) pelvis planar path ``[x, z, yaw]``.
        controls: the script's per-frame controls.
        targets: (2, N, 3) wrist contact targets (left, right), metres, world frame.
        weights: (2, N) how much each wrist follows its target (0 free, 1 on target).
        fps: frames per second.
        obstacle: the scene's object, which the stooping upper body keeps out of (step 2).

    Returns:
        The :class:`BodyMotion` and the footstep plan it stands on.
    """
    d = _drive(shape, style, root, controls, fps)
    crouch, upright = _crouch_curve(d, targets, weights, obstacle)
    d = replace(d, upright=upright)
    local, glob, pos = _torso_pose(d, crouch)
    rotations = _arm_rotations(d, local, glob, pos, targets, weights)
    rotations.update(_leg_rotations(d, pos))
    neck, head = torso.head_rotations(glob[:, 9], pos[:, 12], controls.look, controls.look_w)
    if obstacle is not None:
        neck = _clear_head(glob[:, 9], pos[:, 12], neck, shape, obstacle, fps)
    local[:, 12], local[:, 15] = neck, head
    for joint in sorted(rotations):
        parent = PARENTS[joint]
        parent_global = rotations.get(parent, glob[:, parent])
        local[:, joint] = np.swapaxes(parent_global, -1, -2) @ rotations[joint]
    glob, positions = forward_kinematics(local, pos[:, 0], shape.offsets)
    return BodyMotion(local_rotations=local, root_positions=pos[:, 0].copy(), global_rotations=glob,
                      positions=positions), d.plan
