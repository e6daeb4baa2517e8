"""Idle behaviour of a person between scripted actions (``actor.Actor.build``).

Rules (all drawn from the actor's generator; times on the actor's frame grid):

* **standing** frames: pelvis slower than 5 cm/s, turning slower than 0.15 rad/s, not seated;
* **gaze**: by default at the partner's head (or level straight ahead without a partner);
  where no look is scripted, glances elsewhere (Poisson, one per 3.5 s of unscripted time,
  0.6-1.6 s each, 0.5-1.2 rad to either side, slightly down or up);
* **hands**: in standing runs of at least 2 s with both hands free, a sequence of relaxed
  poses (``RELAXED_POSES``, the one-handed ones with the dominant hand; each 1.8-3 s, one in
  ten left hanging), eased in over 0.9 s and out over 0.8 s;
* **weight shifts**: in standing runs of at least 1.5 s the pelvis shifts from foot to foot
  (keys every 0.9-2.0 s, up to 3 cm to either side, cruise-eased);
* **small steps and a resting leg**: in standing runs of at least 1.5 s without contact, an
  event every 0.7-1.6 s: with probability 0.4 one leg rests for 1-3.5 s (its heel raised by
  0.35-0.6 rad about the toes, the weight shifted 2-4 cm onto the other leg), otherwise one
  foot steps 12-28 cm forward or back, 8-16 cm sideways or turns 0.2-0.45 rad, or (with
  probability 0.6, when it has moved) back to where it stood.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.synth.arms import side_of
from sketch2colab.datasets.synth.paths import keyframe_track

GLANCE_EVERY = 3.5  # s of unscripted gaze per glance, on average
RELAXED_POSES = ("clasp", "hips", "cross", "chin", "scratch", "pockets")


def runs(mask: np.ndarray, min_frames: int) -> list[tuple[int, int]]:
    """Runs ``[a, b)`` of True in ``mask`` at least ``min_frames`` long."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_frames]


def standing(actor) -> np.ndarray:
    """(N,) True where the person stands (module rule)."""
    root = actor.root
    speed = np.linalg.norm(np.gradient(root[:, :2], axis=0), axis=-1) * actor.fps
    turn = np.abs(np.gradient(root[:, 2])) * actor.fps
    still = (speed < 0.05) & (turn < 0.15) & (actor._ch["sit"] < 0.01)
    for _, t0, t1, _, _ in actor._lifts:  # keep clear of scripted foot lifts
        still &= (actor.times < t0 - 0.4) | (actor.times > t1 + 0.4)
    return still


def default_look(actor) -> np.ndarray:
    """(N, 3) the unscripted gaze point: the partner's head, or 3 m straight ahead."""
    if actor.partner is not None:
        return actor.partner.head()
    root = actor.root
    ahead = np.stack([np.sin(root[:, 2]), np.zeros(actor.n), np.cos(root[:, 2])], -1)
    return actor.head() + 3.0 * ahead


def _t(actor, frame: int) -> float:
    return float(actor.times[min(frame, actor.n - 1)])


def glances(actor) -> None:
    """Look elsewhere now and then where no look is scripted (module rule)."""
    rng, free = actor.rng, actor.looking() <= 0.0
    count = rng.poisson(free.sum() / actor.fps / GLANCE_EVERY)
    for _ in range(count):
        frame = int(rng.integers(actor.n))
        length = rng.uniform(0.6, 1.6)
        end = min(frame + int(length * actor.fps), actor.n - 1)
        if not free[frame:end + 1].all():
            continue
        head, base = actor.head()[frame], default_look(actor)[frame]
        gaze = base - head
        yaw = np.arctan2(gaze[0], gaze[2]) + rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.2)
        pitch = rng.uniform(-0.45, 0.15)
        point = head + 2.5 * np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch),
                                       np.cos(yaw) * np.cos(pitch)])
        t0, t1 = _t(actor, frame), _t(actor, end)
        actor.look((t0, t0 + 0.25), (t1 - 0.25, t1), point)
        free[frame:end + 1] = False


def relaxed_pose(name: str, hand: int, scale: float) -> np.ndarray | None:
    """Chest-frame wrist point (3,) relative to the shoulder for a relaxed pose (None: unused)."""
    s = side_of(hand)
    table = {"clasp": (-s * 0.12, -0.38, 0.22), "hips": (s * 0.06, -0.40, -0.01),
             "cross": (-s * 0.20, -0.22, 0.20), "pockets": (s * 0.03, -0.47, 0.02),
             "chin": (-s * 0.14, 0.02, 0.20), "scratch": (-s * 0.05, 0.25, 0.02)}
    return np.array(table[name]) * scale


def relaxed_hands(actor) -> None:
    """Relaxed hand poses in standing runs with free hands (module rule)."""
    rng = actor.rng
    for a, b in runs(standing(actor) & actor.free(), int(2.0 * actor.fps)):
        t, end = _t(actor, a) + rng.uniform(0.0, 0.3), _t(actor, b - 1) - rng.uniform(0.0, 0.3)
        while end - t >= 1.8:
            stop = min(end, t + rng.uniform(1.8, 3.0))
            if end - stop < 1.8:
                stop = end
            if rng.random() < 0.9:
                name = RELAXED_POSES[rng.integers(len(RELAXED_POSES))]
                hands = (actor.hand,) if name in ("chin", "scratch") else (0, 1)
                for hand in hands:
                    actor.gesture(hand, (t, t + 0.9), (stop - 0.8, stop),
                                  relaxed_pose(name, hand, actor.shape.scale))
            t = stop


def weight_shifts(actor) -> None:
    """Shift the weight from foot to foot while standing (module rule)."""
    rng = actor.rng
    for a, b in runs(standing(actor), int(1.5 * actor.fps)):
        t0, t1 = _t(actor, a), _t(actor, b - 1)
        keys = [t0]
        while keys[-1] < t1:
            keys.append(keys[-1] + rng.uniform(0.9, 2.0))
        values = rng.uniform(-0.03, 0.03, size=(len(keys), 1)) * actor.shape.scale
        values[0] = values[-1] = 0.0
        track = keyframe_track(np.minimum(np.array(keys), t1), values, actor.times)[:, 0]
        inside = (actor.times >= t0) & (actor.times <= t1)
        actor._ch["shift"] += np.where(inside, track, 0.0)


def small_steps(actor) -> None:
    """Small steps and resting one leg while standing without contact (module rule)."""
    rng, scale = actor.rng, actor.shape.scale
    contact_free = actor._acc["contact"][0].sum(0) <= 0.0
    for a, b in runs(standing(actor) & contact_free, int(1.5 * actor.fps)):
        t, t1 = _t(actor, a) + rng.uniform(0.2, 1.0), _t(actor, b - 1) - 0.6
        moved = [np.zeros(3), np.zeros(3)]
        while t < t1:
            foot = int(rng.integers(2))
            if rng.random() < 0.4 and t1 - t > 1.8:
                hold = rng.uniform(1.0, min(3.5, t1 - t - 0.6))
                on, off = (t, t + 0.45), (t + hold, t + hold + 0.45)
                actor.heel(foot, on, off, rng.uniform(0.35, 0.6))
                actor.add("shift", on, off, -side_of(foot) * rng.uniform(0.02, 0.04) * scale)
                t += hold + 0.45 + rng.uniform(0.2, 0.8)
                continue
            if moved[foot].any() and rng.random() < 0.6:
                delta = -moved[foot]
            else:
                kind = rng.integers(3)
                delta = (np.array([0.0, rng.choice([-1.0, 1.0]) * rng.uniform(0.12, 0.28) * scale, 0.0])
                         if kind == 0 else
                         np.array([side_of(foot) * rng.uniform(0.08, 0.16) * scale, 0.0, 0.0])
                         if kind == 1 else np.array([0.0, 0.0, side_of(foot) * rng.uniform(0.2, 0.45)]))
            actor.stance(foot, (t, t + 0.8), (1e9, 1e9 + 1), delta)
            moved[foot] = moved[foot] + delta
            t += rng.uniform(0.7, 1.6)


def add_idle(actor) -> None:
    """All idle behaviours of the module docstring, in a fixed order."""
    glances(actor)
    relaxed_hands(actor)
    weight_shifts(actor)
    small_steps(actor)
