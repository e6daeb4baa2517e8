"""One person's part in a scene, built step by step: path keys, contacts, gestures, looks.

Scene builders create an :class:`Actor` per person, add pelvis keys (``key``) and, once the
path is fixed, windows of contact (``reach``, ``attach``), gestures, looks and body controls
(``add``: bend, twist, side, sit, shift, squat; ``stance``; ``wrist``). Windows rise over
``on = (t0, t1)`` and fall over ``off = (t2, t3)`` with the minimum-jerk ease; overlapping
windows of one channel blend by their weights. :meth:`Actor.build` then adds the **idle
behaviour** of a person who is not scripted at that moment (each drawn from the actor's own
generator, so seeded per sequence): looking at the partner with glances around, hands that
rest in one of a few relaxed poses (clasped, on the hips, arms crossed, hand at the chin,
scratching the head, hands in the pockets), weight shifts from foot to foot and an occasional
small step while standing. Nothing is noise: every idle move is a smooth transition between
held poses.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.rotations import forward_kinematics, yaw_rotation
from sketch2colab.datasets.skeleton import HEAD, NUM_JOINTS
from sketch2colab.datasets.synth.body import BodyControls, BodyShape, Style
from sketch2colab.datasets.synth.paths import (compose_planar, keyframe_track, smoothstep_window,
                                               unwrap_keys)
from sketch2colab.datasets.synth.script import Attachment, ObjectTrack, PersonScript

_SCALAR = ("bend", "twist", "side", "sit", "shift", "squat", "rise")


def random_shape(rng: np.random.Generator) -> BodyShape:
    """Body proportions of one person: height factor 0.9-1.1 and part factors around 1."""
    u = rng.uniform
    return BodyShape(scale=float(u(0.9, 1.1)), legs=float(u(0.95, 1.05)), arms=float(u(0.95, 1.05)),
                     shoulders=float(u(0.92, 1.08)), torso=float(u(0.95, 1.05)),
                     hips=float(u(0.92, 1.08)))


def random_style(rng: np.random.Generator) -> Style:
    """How one person moves; one in seven is left-handed."""
    u = rng.uniform
    return Style(step_length=float(u(0.55, 0.72)), arm_swing=float(u(0.3, 0.55)),
                 elbow_bend=float(u(0.2, 0.5)), arm_out=float(u(0.15, 0.35)),
                 knee_bend=float(u(0.005, 0.03)), sway=float(u(0.12, 0.28)),
                 posture=float(u(-0.05, 0.1)), wrist_flex=float(u(0.05, 0.3)),
                 hand=0 if rng.random() < 1 / 7 else 1, toe_out=float(u(0.03, 0.2)))


class Actor:
    """Accumulates one person's script over the frame times ``times`` (module docstring)."""

    def __init__(self, rng: np.random.Generator, times: np.ndarray) -> None:
        self.rng, self.times = rng, times
        self.fps, self.n = 1.0 / (times[1] - times[0]), len(times)
        self.shape, self.style = random_shape(rng), random_style(rng)
        neutral = BodyControls.neutral(self.n, self.shape, self.style)
        self._ch = {k: np.array(getattr(neutral, k)) for k in (*_SCALAR, "stance", "wrist", "heel")}
        self._acc = {k: (np.zeros((2, self.n)), np.zeros((2, self.n, 3))) for k in ("contact", "gesture")}
        self._acc["look"] = (np.zeros(self.n), np.zeros((self.n, 3)))
        self._keys: list[tuple[float, np.ndarray]] = []
        self._follow: list[tuple[ObjectTrack, np.ndarray, float, float]] = []
        self._attach: list[Attachment] = []
        self._lifts: list[tuple[float, ...]] = []
        self._root: np.ndarray | None = None
        self.partner: "Actor | None" = None
        _, self._rest = forward_kinematics(np.tile(np.eye(3), (NUM_JOINTS, 1, 1)), np.zeros(3),
                                           self.shape.offsets)  # (22, 3) rest joints

    @property
    def hand(self) -> int:
        """The dominant hand (0 left, 1 right)."""
        return self.style.hand

    # --- the pelvis path -------------------------------------------------------------------
    def key(self, t: float, pose) -> None:
        """A planar pelvis key ``[x, z, yaw]`` at time ``t`` (before the path is used)."""
        assert self._root is None, "keys must come before the path is used"
        self._keys.append((float(t), np.asarray(pose, np.float64)))

    def follow(self, obj: ObjectTrack, rel: np.ndarray, t0: float, t1: float) -> None:
        """During [t0, t1] the pelvis is ``obj ∘ rel`` (carrying: rigid with the object)."""
        self._follow.append((obj, rel, t0, t1))

    def set_path(self, root: np.ndarray) -> None:
        """Use a ready-made pelvis path (N, 3) instead of keys (continuous moves)."""
        assert not self._keys and self._root is None
        root = np.array(root, np.float64)
        root[:, 2] = np.unwrap(root[:, 2])
        self._root = root

    def _keyed(self, times: np.ndarray) -> np.ndarray:
        keys = sorted(self._keys, key=lambda k: k[0])
        return keyframe_track(np.array([k[0] for k in keys]),
                              unwrap_keys(np.stack([k[1] for k in keys])), times)

    @property
    def root(self) -> np.ndarray:
        """(N, 3) the pelvis path, from the keys (cruise segments) and the follows."""
        if self._root is None:
            root = self._keyed(self.times)
            for obj, rel, t0, t1 in self._follow:
                mask = (self.times >= t0) & (self.times <= t1)
                root[mask] = compose_planar(obj.planar[mask], rel)
            root[:, 2] = np.unwrap(root[:, 2])
            self._root = root
        return self._root

    def pose(self, t: float) -> np.ndarray:
        """Planar pelvis pose at time ``t`` from the keys so far (the path once it is fixed)."""
        if self._root is not None:
            return self._root[min(int(round(t * self.fps)), self.n - 1)]
        return self._keyed(np.array([t]))[0]

    def point(self, joint: int, lift: float = 0.0) -> np.ndarray:
        """(N, 3) approximate world track of ``joint`` standing upright (rest pose on the path)."""
        root = self.root
        rot = yaw_rotation(root[:, 2])
        base = np.stack([root[:, 0], np.full(self.n, self.shape.stand_height + lift), root[:, 1]], -1)
        return base + rot @ self._rest[joint]

    def rest_height(self, joint: int) -> float:
        """Height of ``joint`` standing upright in the rest pose, metres."""
        return float(self.shape.stand_height + self._rest[joint, 1])

    def head(self) -> np.ndarray:
        """(N, 3) approximate head track."""
        return self.point(HEAD)

    def window(self, on: tuple[float, float], off: tuple[float, float]) -> np.ndarray:
        """(N,) weight rising over ``on`` and falling over ``off``."""
        return smoothstep_window(self.times, on, off)

    # --- channels ----------------------------------------------------------------------------
    def _blend(self, name: str, index, on, off, value) -> None:
        w = self.window(on, off)
        weights, sums = self._acc[name]
        target = np.broadcast_to(np.asarray(value, np.float64), (self.n, 3))
        if index is None:
            weights += w
            sums += w[:, None] * target
        else:
            weights[index] += w
            sums[index] += w[:, None] * target

    def reach(self, hand: int, on, off, target) -> None:
        """Contact: the wrist on a world point (3,) or track (N, 3) (phase labels follow)."""
        self._blend("contact", hand, on, off, target)

    def attach(self, hand: int, on, off, joint: int, offset) -> None:
        """Contact on the partner's ``joint`` (its frame, ``offset`` metres); one per hand."""
        assert all(a.hand != hand for a in self._attach), "one attachment per hand"
        self._blend("contact", hand, on, off, np.zeros(3))
        self._attach.append(Attachment(hand, joint, np.asarray(offset, np.float64)))

    def gesture(self, hand: int, on, off, points) -> None:
        """The wrist at chest-frame points (3,) / (N, 3) relative to its shoulder."""
        self._blend("gesture", hand, on, off, points)

    def look(self, on, off, point) -> None:
        """Look at a world point (3,) / track (N, 3)."""
        self._blend("look", None, on, off, point)

    def add(self, channel: str, on, off, amount) -> None:
        """Add ``amount`` (scalar or (N,)) x window to one of ``bend, twist, side, sit, shift, squat``."""
        self._ch[channel] += self.window(on, off) * amount

    def stance(self, foot: int, on, off, delta) -> None:
        """Move a foot's standing place by ``delta = [x, z, yaw]`` (body frame) over the window."""
        self._ch["stance"][foot] += self.window(on, off)[:, None] * np.asarray(delta, np.float64)

    def lift_foot(self, foot: int, t0: float, t1: float, height: float, kick: float = 0.0) -> None:
        """Lift a planted foot off the floor over [t0, t1] and put it back (kick: forward reach)."""
        self._lifts.append((float(foot), t0, t1, height, kick))

    def jump(self, t0: float, flight: float, height: float) -> None:
        """A two-footed hop in place: dip, push off at ``t0``, ``flight`` s in the air, land, dip."""
        self.add("squat", (t0 - 0.35, t0 - 0.05), (t0, t0 + 0.15), 0.3)
        self.add("squat", (t0 + flight, t0 + flight + 0.12), (t0 + flight + 0.2, t0 + flight + 0.55), 0.25)
        u = np.clip((self.times - t0) / flight, 0.0, 1.0)
        self._ch["rise"] += height * 4.0 * u * (1.0 - u)
        for foot in (0, 1):
            self.lift_foot(foot, t0, t0 + flight, 0.8 * height + 0.02)

    def heel(self, foot: int, on, off, pitch: float) -> None:
        """Raise a planted foot's heel by ``pitch`` rad (toes stay down) over the window."""
        self._ch["heel"][foot] += self.window(on, off) * pitch

    def wrist(self, hand: int, on, off, flex=0.0, twist=0.0) -> None:
        """Extra hand flexion / twist (rad, scalars or (N,)) over the window."""
        w = self.window(on, off)
        self._ch["wrist"][hand, :, 0] += w * flex
        self._ch["wrist"][hand, :, 1] += w * twist

    def to_chest(self, direction: np.ndarray) -> np.ndarray:
        """(N, 3) world directions (3,) / (N, 3) in the heading frame (chest frame, upright)."""
        rot = yaw_rotation(self.root[:, 2])
        return np.einsum("nji,nj->ni", rot, np.broadcast_to(direction, (self.n, 3)))

    def arm_length(self, hand: int) -> float:
        """Upper arm + forearm, metres."""
        return self.shape.bone(18 + hand) + self.shape.bone(20 + hand)

    # --- build -------------------------------------------------------------------------------
    def build(self, idle: bool = True) -> PersonScript:
        """The finished :class:`PersonScript`, with the idle behaviour when ``idle``."""
        from sketch2colab.datasets.synth import idle as idle_module
        if idle:
            idle_module.add_idle(self)
        cw, cs = self._acc["contact"]
        gw, gs = self._acc["gesture"]
        lw, ls = self._acc["look"]
        targets = cs / np.maximum(cw, 1e-12)[..., None]
        look = idle_module.default_look(self)
        look = look + np.minimum(lw, 1.0)[:, None] * (ls / np.maximum(lw, 1e-12)[:, None] - look)
        controls = BodyControls(
            stance=self._ch["stance"], gesture=gs / np.maximum(gw, 1e-12)[..., None],
            gesture_w=np.minimum(gw, 1.0), wrist=self._ch["wrist"], look=look,
            look_w=np.ones(self.n), heel=self._ch["heel"],
            lifts=np.array(self._lifts, np.float64).reshape(-1, 5), **{k: self._ch[k] for k in _SCALAR})
        return PersonScript(shape=self.shape, style=self.style, root=self.root, targets=targets,
                            weights=np.minimum(cw, 1.0), controls=controls,
                            attachments=tuple(self._attach))

    def free(self, hand: int | None = None) -> np.ndarray:
        """(N,) True where the hand(s) carry no contact and no gesture."""
        hands = (0, 1) if hand is None else (hand,)
        busy = np.zeros(self.n, bool)
        for h in hands:
            busy |= (self._acc["contact"][0][h] > 0) | (self._acc["gesture"][0][h] > 0)
        return ~busy

    def looking(self) -> np.ndarray:
        """(N,) scripted look weight."""
        return self._acc["look"][0]
