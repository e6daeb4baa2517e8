"""Person-only scenes (InterHuman-like) with busy feet: sparring, dancing, exercising.

Same contract as ``scenes_person.py``: ``(rng, fps) -> (actors, params)``, 8-12 s each.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.synth import choreo
from sketch2colab.datasets.synth.arms import side_of
from sketch2colab.datasets.synth.paths import heading_towards
from sketch2colab.datasets.synth.scenes_object import pair
from sketch2colab.datasets.synth.script import frame_times


def _beat_times(rng, start: float, end: float, low: float, high: float) -> list[float]:
    keys = [start]
    while keys[-1] + high < end:
        keys.append(keys[-1] + rng.uniform(low, high))
    return keys


def spar(rng, fps: float):
    """Boxing practice: guard up, knees bent, light footwork around each other, punches and
    dodges (no contact), now and then a kick from a standing stance."""
    times = frame_times(rng.uniform(8.5, 11.5), fps)
    actors = pair(rng, times)
    end = times[-1]
    gap = rng.uniform(1.1, 1.5)
    centre, angle, t = np.zeros(2), rng.uniform(-np.pi, np.pi), 0.0
    kicks = []
    while t < end:
        d = gap + rng.uniform(-0.15, 0.15)
        fwd = np.array([np.sin(angle), np.cos(angle)])
        for p, actor in enumerate(actors):
            xz = centre + (-1.0 if p == 0 else 1.0) * d / 2 * fwd
            other = centre + (1.0 if p == 0 else -1.0) * d / 2 * fwd
            actor.key(t, np.array([*xz, heading_towards(xz, other)]))
        if rng.random() < 0.2 and t + 1.4 < end and t > 0.5:
            kicks.append((int(rng.integers(2)), t + 0.2))
            t += 1.1
            for p, actor in enumerate(actors):
                actor.key(t, actor.pose(t - 1.1))
        else:
            centre = centre + rng.uniform(-0.15, 0.15, 2)
            angle += rng.uniform(-0.35, 0.35)
        t += rng.uniform(0.45, 0.9)
    for p, actor in enumerate(actors):
        actor.add("squat", (0.0, 0.6), (end - 0.6, end), rng.uniform(0.12, 0.25))
        for h in (0, 1):
            s = side_of(h)
            actor.gesture(h, (0.0, 0.5), (end - 0.6, end),
                          np.array([-s * 0.12, 0.12, 0.22]) * actor.shape.scale)
    for p, t in kicks:
        actors[p].lift_foot(int(rng.integers(2)), t, t + 0.6, rng.uniform(0.25, 0.45),
                            rng.uniform(0.25, 0.45))
        actors[1 - p].add("bend", (t + 0.1, t + 0.3), (t + 0.5, t + 0.8), -0.2)
    for p, actor in enumerate(actors):
        partner = actors[1 - p]
        t = rng.uniform(0.8, 1.6)
        while t < end - 1.0:
            hand = int(rng.integers(2))
            target = actor.to_chest(partner.head() - actor.point(16 + hand))
            target = target / np.linalg.norm(target, axis=-1, keepdims=True) * 0.9 * actor.arm_length(hand)
            actor.gesture(hand, (t, t + 0.15), (t + 0.25, t + 0.5), target)
            partner.add("bend", (t + 0.05, t + 0.25), (t + 0.45, t + 0.8), -0.15)
            partner.add("side", (t + 0.05, t + 0.25), (t + 0.45, t + 0.8), rng.uniform(-0.25, 0.25))
            t += rng.uniform(0.9, 2.2)
    return actors, {"gap": gap, "kicks": len(kicks)}


def dance(rng, fps: float):
    """Face each other and dance: step-touch side to side on the beat, arms swinging, with a
    turn now and then."""
    times = frame_times(rng.uniform(8.5, 11.5), fps)
    actors = pair(rng, times)
    yaw = rng.uniform(-np.pi, np.pi)
    gap = rng.uniform(1.0, 1.6)
    beat = rng.uniform(0.45, 0.65)
    width = rng.uniform(0.25, 0.4)
    fwd, left = choreo.facing_line(yaw)
    poses = choreo.opposed(yaw, gap)
    keys = np.arange(0.5, times[-1] - 0.3, beat)
    turns = rng.random() < 0.5
    spin = len(keys) // 2 if turns else -10  # the beats k = spin, spin + 1 turn half round each
    for p, actor in enumerate(actors):
        actor.key(0.0, poses[p])
        for k, t in enumerate(keys):
            side = (1.0 if k % 2 == 0 else -1.0) * width / 2
            turned = np.pi * np.clip(k - spin + 1, 0, 2) * (1.0 if p == 0 else -1.0)
            pose = np.array([*(poses[p][:2] + side * left), poses[p][2] + turned])
            actor.key(t + beat * 0.55, pose)  # step on the beat, then hold (close the feet)
            actor.key(t + beat * 0.99, pose)
        for h in (0, 1):
            s = side_of(h)
            phase = 2 * np.pi * (times - 0.5) / (2 * beat) + (0.0 if h == 0 else np.pi)
            points = np.stack([s * (0.25 + 0.1 * np.sin(phase)), 0.05 + 0.2 * np.sin(phase),
                               0.2 + 0.05 * np.cos(phase)], -1) * actor.shape.scale
            actor.gesture(h, (0.3, 0.8), (times[-1] - 0.5, times[-1]), points)
        actor.add("squat", (0.3, 0.8), (times[-1] - 0.5, times[-1]),
                  0.08 + 0.06 * np.sin(2 * np.pi * (times - 0.5) / beat) ** 2)
    return actors, {"beat": beat, "turns": turns, "width": width}


def exercise(rng, fps: float):
    """Exercise side by side: squats, forward lunges or side lunges, in step or one after the
    other."""
    times = frame_times(rng.uniform(8.5, 11.5), fps)
    actors = pair(rng, times)
    yaw = rng.uniform(-np.pi, np.pi)
    fwd, left = choreo.facing_line(yaw)
    kind = str(rng.choice(["squats", "lunges", "side lunges", "squat jumps"]))
    period = rng.uniform(1.6, 2.4)
    in_step = rng.random() < 0.6
    apart = rng.uniform(1.0, 1.6)
    for p, actor in enumerate(actors):
        sign = 1.0 if p == 0 else -1.0
        pose = np.array([*(sign * apart / 2 * left), yaw])
        lunge_fwd: list = []
        offset = 0.0 if in_step else period / 2
        t = rng.uniform(0.6, 1.0) + offset
        count = 0
        while t + period < times[-1] - 0.2:
            down, up = (t, t + 0.45 * period), (t + 0.55 * period, t + period)
            if kind == "squat jumps":
                actor.add("squat", (t, t + 0.35 * period), (t + 0.4 * period, t + 0.5 * period), 0.5)
                actor.jump(t + 0.5 * period, 0.32, rng.uniform(0.12, 0.2))
                for h in (0, 1):
                    actor.gesture(h, (t + 0.3 * period, t + 0.5 * period), (t + 0.7 * period, t + period),
                                  np.array([side_of(h) * 0.12, 0.45, 0.1]) * actor.shape.scale)
            elif kind == "squats":
                actor.add("squat", down, up, rng.uniform(0.55, 0.8))
                for h in (0, 1):
                    actor.gesture(h, down, up, np.array([side_of(h) * 0.05, -0.02, 0.5]) * actor.shape.scale)
            else:
                foot = count % 2
                step = (np.array([0.0, 0.5, 0.0]) if kind == "lunges"
                        else np.array([side_of(foot) * 0.4, 0.05, 0.0])) * actor.shape.scale
                actor.stance(foot, down, up, 0.6 * step)
                actor.add("shift", down, up, 0.4 * step[0])
                lunge_fwd.append((down, up, 0.4 * step[2]))
                actor.add("squat", (down[0] + 0.2 * period, up[0]), up, rng.uniform(0.4, 0.6))
                for h in (0, 1):
                    actor.gesture(h, down, up, np.array([side_of(h) * 0.08, -0.38, -0.02]) * actor.shape.scale)
            t += period
            count += 1
        actor.key(0.0, pose)  # a forward lunge carries the pelvis forward 40 % of the step
        for down, up, ahead in lunge_fwd:
            moved = np.array([*(pose[:2] + ahead * fwd), yaw])
            actor.key(down[0], pose)
            actor.key(down[1], moved)
            actor.key(up[0], moved)
            actor.key(up[1], pose)
        actor.look((0.0, 0.01), (times[-1], times[-1] + 1.0),
                   actor.point(15) + 3.0 * np.array([fwd[0], -0.3, fwd[1]]))
    return actors, {"kind": kind, "in_step": in_step}
