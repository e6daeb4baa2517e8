"""Person-only scenes (InterHuman-like: two people, no object): greetings and touches.

Every builder takes ``(rng, fps)`` and returns ``(actors, params)``; the params name what
was drawn (which hand, how fast, which way), for the sentences of ``texts.py``. Contacts
between the two (hands meeting, a hand on the other's back) are contact windows, so the
phase labels mark them; gestures without touch (waving, pointing, talking hands) are not.
Timings are drawn so every scene lasts 8-12 s (the longest draw is in each builder's comment).
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.synth import choreo
from sketch2colab.datasets.synth.meshes import PALM_OFFSET
from sketch2colab.datasets.synth.paths import compose_planar
from sketch2colab.datasets.synth.scenes_object import pair
from sketch2colab.datasets.synth.script import frame_times

HUG_STAGGER = 0.09  # m each hugger stands to its own right: heads side by side, not head on


def approach(rng, fps: float):
    """Two people walk towards each other, stop at talking distance and talk a little."""
    # Longest: 1.0 + 0.6 + (6.0 - 1.0) / (2 * 0.9) + 3.5 = 7.9 + 0.6 s.
    gap, start_gap = rng.uniform(1.0, 1.5), rng.uniform(4.0, 6.0)
    yaw, speed, t0 = rng.uniform(-np.pi, np.pi), rng.uniform(0.9, 1.4), rng.uniform(0.3, 1.0)
    t1 = t0 + choreo.walk_time((start_gap - gap) / 2, speed)
    times = frame_times(t1 + 0.6 + rng.uniform(2.0, 3.5), fps)
    actors = pair(rng, times)
    starts, stops = choreo.opposed(yaw, start_gap), choreo.opposed(yaw, gap)
    delay = rng.uniform(0.0, 0.6)
    for p, actor in enumerate(actors):
        actor.key(0.0, starts[p])
        choreo.walk(actor, t0 + (delay if p else 0.0), starts[p], stops[p], speed)
    talker = int(rng.integers(2))
    choreo.beats(actors[talker], (actors[talker].hand,), t1 + delay + 0.5, times[-1] - 0.2, rng)
    return actors, {"speed": speed, "talker": talker}


def handshake(rng, fps: float):
    """Walk up to each other, shake hands (both right, or both left), let go and step back."""
    # Longest: 0.4 + (4.0 - 0.72) / (2 * 0.8) + 0.1 + 0.9 + 2.0 + 0.8 + 1.4 + 0.5 = 8.15 + ... s.
    gap, start_gap = rng.uniform(0.72, 0.82), rng.uniform(3.0, 4.0)
    yaw, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.3)
    fwd, _ = choreo.facing_line(yaw)
    walk = (0.4, 0.4 + choreo.walk_time((start_gap - gap) / 2, speed))
    reach, shake = (walk[1] + 0.1, walk[1] + 1.0), rng.uniform(1.2, 2.0)
    release = (reach[1] + shake, reach[1] + shake + 0.8)
    leave = release[1] + rng.uniform(1.0, 1.6)
    times = frame_times(leave + 0.5, fps)
    actors = pair(rng, times)
    hand = 1 if rng.random() < 0.85 else 0
    starts, stops = choreo.opposed(yaw, start_gap), choreo.opposed(yaw, gap)
    backs = choreo.opposed(yaw, gap + rng.uniform(0.6, 1.2))
    for p, actor in enumerate(actors):
        for t, pose in ((0.0, starts[p]), (walk[0], starts[p]), (walk[1], stops[p]),
                        (release[1], stops[p]), (leave, backs[p])):
            actor.key(t, pose)
    if times[-1] - leave > 1.5:  # one of them walks off
        choreo.walk_off(actors[int(rng.integers(2))], leave + 0.2, rng, (1.0, 2.0), speed)
    height = 0.55 * (actors[0].shape.scale + actors[1].shape.scale)
    side = (1.0 if hand == 1 else -1.0) * 0.12
    meet = np.array([side * fwd[1], height, -side * fwd[0]]) + np.zeros((len(times), 3))
    meet[:, 1] += 0.035 * np.sin(2 * np.pi * 2.5 * (times - reach[1])) * actors[0].window(
        (reach[1], reach[1] + 0.2), (release[0] - 0.2, release[0]))
    for p, actor in enumerate(actors):
        sign = 1.0 if p == 0 else -1.0
        actor.reach(hand, reach, release, meet - sign * 0.03 * np.array([fwd[0], 0.0, fwd[1]]))
        actor.wrist(hand, reach, release, twist=0.8)
    return actors, {"hand": hand, "speed": speed}


def pass_by(rng, fps: float):
    """Two people walk past each other; one of them nods or waves on the way."""
    # Longest: 0.5 + 6.0 / 0.9 + 1.0 = 8.2 s.
    length, side = rng.uniform(4.5, 6.0), rng.uniform(0.35, 0.55)
    yaw, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.9, 1.45)
    walk = (0.5, 0.5 + choreo.walk_time(length, speed))
    times = frame_times(walk[1] + 1.0, fps)
    actors = pair(rng, times)
    fwd, left = choreo.facing_line(yaw)
    keep = "left" if rng.random() < 0.5 else "right"  # the side of the way each walks on
    sign_side = 1.0 if keep == "left" else -1.0       # person 0's offset towards its own left
    for p, actor in enumerate(actors):
        sign = 1.0 if p == 0 else -1.0
        offset = sign * sign_side * side * left
        facing = yaw + (0.0 if p == 0 else np.pi)
        start = np.array([*(offset - sign * length / 2 * fwd), facing])
        stop = np.array([*(offset + sign * length / 2 * fwd), facing])
        actor.key(0.0, start)
        actor.key(walk[0], start)
        actor.key(walk[1], stop)
    greeter = int(rng.integers(2))
    mid = 0.5 * (walk[0] + walk[1])
    greeting = "waves" if rng.random() < 0.5 else "nods"
    if greeting == "waves":
        choreo.wave(actors[greeter], actors[greeter].hand, mid - 1.3, mid + 0.2, rng)
    else:
        choreo.nod(actors[greeter], mid - 1.0, mid + 0.1, actors[1 - greeter].head(), 1)
    return actors, {"speed": speed, "keep": keep, "greeting": greeting, "greeter": greeter}


def wave_answer(rng, fps: float):
    """A waves from across the room, B turns and waves back, then B walks over to A."""
    # Longest: 0.8 + 1.8 + 0.5 + 2.0 + 0.3 + (6.0 - 1.2) / 1.0 = 10.2 s.
    gap = rng.uniform(4.0, 6.0)
    yaw = rng.uniform(-np.pi, np.pi)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    a, b = actors
    poses = choreo.opposed(yaw, gap)
    b_away = poses[1].copy()
    b_away[2] += rng.choice([-1.0, 1.0]) * rng.uniform(0.9, 1.8)
    t_wave = rng.uniform(0.3, 0.8)
    a_end = t_wave + rng.uniform(1.4, 1.8)
    turn = t_wave + rng.uniform(0.5, 0.9)
    b_wave = (turn + 0.5, turn + 0.5 + rng.uniform(1.2, 2.0))
    a.key(0.0, poses[0])
    b.key(0.0, b_away)
    b.key(turn, b_away)
    b.key(turn + 0.6, poses[1])
    speed = rng.uniform(1.0, 1.4)
    fwd, _ = choreo.facing_line(yaw)
    meet_a = poses[0].copy()  # A comes part of the way
    meet_a[:2] += rng.uniform(0.4, 1.0) * fwd
    stop = np.array([*(meet_a[:2] + rng.uniform(1.0, 1.3) * fwd), poses[1][2]])
    arrive = choreo.walk(b, b_wave[1] + 0.3, poses[1], stop, speed)
    choreo.walk(a, a_end + rng.uniform(0.3, 1.0), poses[0], meet_a, rng.uniform(0.8, 1.1))
    a_hand, b_hand = a.hand, b.hand
    choreo.wave(a, a_hand, t_wave, a_end, rng)
    choreo.wave(b, b_hand, *b_wave, rng)
    b.look((0.0, 0.01), (turn - 0.1, turn + 0.3), b.point(15) + 3.0 * np.stack(
        [np.sin(b.root[:, 2]), np.zeros(len(times)), np.cos(b.root[:, 2])], -1))
    return actors, {"wave_hand": a_hand, "answer_hand": b_hand, "speed": speed,
                    "turn": "left" if b_away[2] < poses[1][2] else "right", "arrive": arrive}


def high_five(rng, fps: float):
    """Walk up and slap hands high (one hand or both), then step back or walk on past."""
    # Longest: 0.5 + (4.5 - 0.75) / (2 * 0.9) + 0.15 + 0.35 + 0.3 + 1.3 + 3.5 / 1.0 ... <= 12 s.
    start_gap, gap = rng.uniform(3.5, 4.5), rng.uniform(0.62, 0.72)
    yaw, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.9, 1.4)
    walk = (0.5, 0.5 + choreo.walk_time((start_gap - gap) / 2, speed))
    double = rng.random() < 0.3
    hand = 1 if rng.random() < 0.75 else 0
    after = "walk on" if rng.random() < 0.4 and not double else "step back"
    jump = after == "step back" and rng.random() < 0.4
    hit = walk[1] + (0.6 if jump else 0.15)
    reach, release = (hit - 0.6, hit), (hit + 0.05, hit + 0.45)
    times = frame_times(hit + 1.3 + (choreo.walk_time(2.5, speed) if after == "walk on" else 1.6), fps)
    actors = pair(rng, times)
    fwd, left = choreo.facing_line(yaw)
    starts, stops = choreo.opposed(yaw, start_gap), choreo.opposed(yaw, gap)
    height = min(actors[0].rest_height(16), actors[1].rest_height(16)) + 0.2  # above the shoulders
    for p, actor in enumerate(actors):
        actor.key(0.0, starts[p])
        choreo.walk(actor, walk[0], starts[p], stops[p], speed)
        actor.key(hit + 0.5, stops[p])
        if after == "walk on":  # each steps to its own left first, then walks on past the other
            aside = compose_planar(stops[p], np.array([0.5, 0.1, 0.6]))
            goal = compose_planar(stops[p], np.array([0.55, 2.3, 0.0]))
            choreo.walk(actor, choreo.walk(actor, hit + 0.7, stops[p], aside, speed), aside,
                        goal, speed)
        else:
            actor.key(hit + 1.8, compose_planar(stops[p], np.array([0.0, -0.6, 0.0])))
    if jump:
        for actor in actors:
            actor.jump(hit - 0.12, 0.3, rng.uniform(0.1, 0.16))
        height += 0.08
    for h in ((0, 1) if double else (hand,)):
        lateral = (1.0 if h == 1 else -1.0) * (0.18 if double else 0.14)
        meet = np.array([0.0, height, 0.0])
        meet[[0, 2]] = lateral * left
        for p, actor in enumerate(actors):
            own = h if p == 0 else 1 - h
            sign = 1.0 if p == 0 else -1.0  # palm to palm: each wrist PALM_OFFSET short of the meeting point
            palm = sign * PALM_OFFSET * np.array([fwd[0], 0.0, fwd[1]])
            actor.reach(own, reach, release, meet - palm)
            actor.wrist(own, reach, release, flex=-0.5)
    return actors, {"double": double, "hand": hand, "speed": speed, "after": after, "jump": jump}


def hug(rng, fps: float):
    """Walk up, hug (arms around each other, leaning in) for a while, let go and step back."""
    # Longest: 0.5 + (4.0 - 0.42) / (2 * 0.8) + 0.8 + 3.0 + 0.7 + 1.5 + 0.5 = 9.24 s.
    start_gap, gap = rng.uniform(2.5, 4.0), rng.uniform(0.36, 0.42)
    yaw, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.2)
    walk = (0.5, 0.5 + choreo.walk_time((start_gap - gap) / 2, speed))
    reach = (walk[1] - 0.3, walk[1] + 0.5)
    hold = rng.uniform(1.5, 3.0)
    release = (reach[1] + hold, reach[1] + hold + 0.7)
    times = frame_times(release[1] + rng.uniform(1.0, 1.5) + 0.5, fps)
    actors = pair(rng, times)
    a, b = actors
    # each a little to its own right, so the heads pass beside each other (over the shoulders),
    # and stepping back straight (not across each other's knees)
    _, left = choreo.facing_line(yaw)
    stops, backs = ([pose + np.array([*(sign * HUG_STAGGER * left), 0.0])
                     for pose, sign in zip(choreo.opposed(yaw, g), (-1.0, 1.0))]
                    for g in (gap, gap + rng.uniform(0.8, 1.2)))
    starts = choreo.opposed(yaw, start_gap)
    for p, actor in enumerate(actors):
        actor.key(0.0, starts[p])
        choreo.walk(actor, walk[0], starts[p], stops[p], speed)
        actor.key(release[1], stops[p])
        actor.key(times[-1] - 0.3, backs[p])
        actor.add("bend", (reach[0], reach[1]), release, 0.15)
    high = rng.random() < 0.5  # a's arms over b's shoulders, b's around a's waist
    for h in (0, 1):
        s = 1.0 if h == 0 else -1.0
        behind = b.point(9) + np.stack([np.sin(b.root[:, 2]), np.zeros(len(times)),
                                        np.cos(b.root[:, 2])], -1) * -0.12
        lateral = np.stack([np.cos(b.root[:, 2]), np.zeros(len(times)), -np.sin(b.root[:, 2])], -1)
        # the hands round the other's back, just clear of its trunk (not through its flanks)
        a.reach(h, reach, release,
                behind - s * 0.12 * lateral + np.array([0, 0.12 if high else -0.05, 0]))
        b.attach(h, reach, release, 3 if high else 9, np.array([-s * 0.12, 0.0, -0.12]))
    return actors, {"speed": speed, "high": high, "hold": hold}


def bow(rng, fps: float):
    """Stand facing each other and bow, one after the other or together, then part."""
    # 12 s: walk up (<= 3.6 s), bow (<= 5 s), walk off.
    gap = rng.uniform(1.4, 2.2)
    yaw = rng.uniform(-np.pi, np.pi)
    together = rng.random() < 0.4
    first = int(rng.integers(2))
    t0 = rng.uniform(0.8, 1.5)
    depth = rng.uniform(0.5, 0.9)
    down, hold = rng.uniform(0.6, 0.8), rng.uniform(0.8, 1.6)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    poses = choreo.opposed(yaw, gap)
    arrive = 0.0
    for p, actor in enumerate(actors):
        start = compose_planar(poses[p], np.array([0.0, -rng.uniform(1.0, 1.5), 0.0]))
        actor.key(0.0, start)
        arrive = max(arrive, choreo.walk(actor, t0 + (0.0 if p else 0.2), start, poses[p], 1.0))
    begin = arrive + 0.3
    end = 0.0
    for p, actor in enumerate(actors):
        start = begin if together or p == first else begin + down + hold * 0.5
        end = max(end, start + 2 * down + hold)
        actor.add("bend", (start, start + down), (start + down + hold, start + 2 * down + hold), depth)
        for h in (0, 1):
            actor.gesture(h, (start, start + down), (start + down + hold, start + 2 * down + hold),
                          np.array([(0.05 if h == 0 else -0.05), -0.45, 0.06]) * actor.shape.scale)
    for actor in actors:  # and part
        choreo.walk_off(actor, end + rng.uniform(0.3, 0.8), rng, (1.0, 2.0), 1.0)
    return actors, {"together": together, "first": first, "depth": depth}
