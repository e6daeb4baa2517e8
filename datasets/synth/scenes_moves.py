"""Person-only scenes (InterHuman-like) where people move together: push, lead, talk, dance.

Same contract as ``scenes_person.py``: ``(rng, fps) -> (actors, params)``, 8-12 s each.
"""

from __future__ import annotations

import numpy as np

from sketch2colab.datasets.synth import choreo
from sketch2colab.datasets.synth.meshes import PALM_OFFSET
from sketch2colab.datasets.synth.paths import compose_planar, heading_towards
from sketch2colab.datasets.synth.scenes_object import pair
from sketch2colab.datasets.synth.script import frame_times


def push(rng, fps: float):
    """A walks up and shoves B in the chest with both hands; B stumbles back a few steps."""
    # Longest: 0.6 + (3.0 - 0.62) / 0.9 + 0.35 + 1.1 + 4.0 = 8.7 s.
    start_gap, gap = rng.uniform(2.0, 3.0), rng.uniform(0.58, 0.66)
    yaw, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.9, 1.3)
    t0 = rng.uniform(0.3, 0.6)
    poses, stops = choreo.opposed(yaw, start_gap), choreo.opposed(yaw, gap)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    a, b = actors
    b_pose = stops[1]
    a.key(0.0, poses[0])
    arrive = choreo.walk(a, t0, poses[0], compose_planar(b_pose, np.array([0.0, gap, np.pi])), speed)
    hit = arrive + 0.35
    back = rng.uniform(0.7, 1.2)
    stumble = rng.uniform(0.7, 1.1)
    b.key(0.0, b_pose)
    b.key(hit, b_pose)
    b_end = compose_planar(b_pose, np.array([rng.uniform(-0.15, 0.15), -back, rng.uniform(-0.3, 0.3)]))
    b.key(hit + stumble, b_end)
    a_end = compose_planar(a.pose(arrive), np.array([0.0, 0.25, 0.0]))
    a.key(hit - 0.1, a.pose(arrive))
    a.key(hit + 0.3, a_end)
    back = hit + stumble + rng.uniform(0.8, 1.4)  # then B squares up and A steps back
    choreo.pace(b, back, rng, a_end[:2], (0.2, 0.45))
    choreo.pace(a, back + rng.uniform(0.0, 0.5), rng, b_end[:2], (0.2, 0.4))
    reach, release = (hit - 0.45, hit - 0.05), (hit + 0.15, hit + 0.45)
    for h in (0, 1):
        s = 1.0 if h == 0 else -1.0
        a.attach(h, reach, release, 9, np.array([s * 0.1, 0.02, 0.13]))
        a.wrist(h, reach, release, flex=-0.9)
    b.add("bend", (hit, hit + 0.2), (hit + 0.5, hit + stumble + 0.4), 0.35)
    for h in (0, 1):
        s = 1.0 if h == 0 else -1.0
        b.gesture(h, (hit + 0.05, hit + 0.3), (hit + stumble, hit + stumble + 0.6),
                  np.array([s * 0.25, -0.15, 0.25]) * b.shape.scale)
    angry = rng.random() < 0.5
    if angry:
        choreo.point_at(b, b.hand, hit + stumble + 0.8, hit + stumble + 2.2,
                        np.array([*(a_end[:2] - b_end[:2]), 0.0])[[0, 2, 1]])
    return actors, {"speed": speed, "distance": back, "angry": angry}


def point_follow(rng, fps: float):
    """A points somewhere, then walks there; B follows a step behind."""
    # Longest: 0.5 + 0.4 + 1.8 + 0.4 + 5.0 / 0.9 + 1.2 = 9.9 s.
    yaw = rng.uniform(-np.pi, np.pi)
    gap = rng.uniform(1.0, 1.5)
    poses = choreo.opposed(yaw, gap)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    a, b = actors
    which = rng.choice(["left", "right", "behind"])
    turn = {"left": np.pi / 2, "right": -np.pi / 2, "behind": np.pi}[which] + rng.uniform(-0.3, 0.3)
    heading = poses[0][2] + turn
    direction = np.array([np.sin(heading), 0.0, np.cos(heading)])
    t_point = rng.uniform(0.5, 1.0)
    t_go = t_point + rng.uniform(1.3, 1.8)
    speed, distance = rng.uniform(0.9, 1.3), rng.uniform(3.0, 5.0)
    goal = poses[0][:2] + distance * direction[[0, 2]]
    a.key(0.0, poses[0])
    a.key(t_go, poses[0])
    a.key(t_go + 0.5, np.array([*poses[0][:2], heading_towards(poses[0][:2], goal)]))
    arrive = choreo.walk(a, t_go + 0.5, a.pose(t_go + 0.5), np.array([*goal, heading]), speed)
    hand = a.hand
    choreo.point_at(a, hand, t_point, t_go + 0.2, direction + np.array([0.0, -0.15, 0.0]))
    b.key(0.0, poses[1])
    follow = t_go + rng.uniform(0.5, 1.0)
    b_goal = goal - 1.0 * direction[[0, 2]] + 0.4 * rng.choice([-1.0, 1.0]) * direction[[2, 0]] * [1, -1]
    b.key(follow, np.array([*poses[1][:2], heading_towards(poses[1][:2], goal)]))
    choreo.walk(b, follow + 0.3, b.pose(follow), np.array([*b_goal, heading_towards(b_goal, goal)]), speed)
    b.look((t_point, t_point + 0.4), (t_go, t_go + 0.4), b.point(15) + 3.0 * direction)
    return actors, {"hand": hand, "direction": which, "speed": speed, "arrive": arrive}


def talk(rng, fps: float):
    """Stand and talk: the speakers take turns gesturing, the listener nods."""
    gap = rng.uniform(1.0, 1.6)
    yaw = rng.uniform(-np.pi, np.pi)
    times = frame_times(rng.uniform(8.0, 11.5), fps)
    actors = pair(rng, times)
    poses = choreo.opposed(yaw, gap, rng.uniform(-0.2, 0.2))
    for p, actor in enumerate(actors):
        actor.key(0.0, compose_planar(poses[p], np.array([0.0, 0.0, rng.uniform(-0.3, 0.3)])))
        actor.key(rng.uniform(0.5, 1.5), poses[p])
    turns, t, speaker = [], rng.uniform(0.3, 0.8), int(rng.integers(2))
    both_hands = rng.random() < 0.4
    while t < times[-1] - 1.5:  # who speaks when; now and then someone takes a step or two
        length = min(rng.uniform(2.0, 3.5), times[-1] - 0.3 - t)
        turns.append((speaker, t, length))
        if rng.random() < 0.7 and t > 1.6:
            mover = int(speaker if rng.random() < 0.6 else 1 - speaker)
            choreo.pace(actors[mover], t + rng.uniform(0.0, 0.6), rng,
                        actors[1 - mover].pose(t)[:2], (0.15, 0.4))
        t, speaker = t + length + rng.uniform(0.2, 0.6), 1 - speaker
    for speaker, t, length in turns:
        actor, listener = actors[speaker], actors[1 - speaker]
        choreo.beats(actor, (0, 1) if both_hands else (actor.hand,), t, t + length, rng)
        choreo.nod(listener, t + 0.4, t + min(length, 1.6), actor.head(), int(rng.integers(1, 3)))
    turns = [s for s, _, _ in turns]
    return actors, {"first": turns[0], "turns": len(turns), "both_hands": both_hands}


def circle(rng, fps: float):
    """Face each other and side-step around a common centre (clockwise or not)."""
    radius = rng.uniform(0.7, 1.1)
    yaw = rng.uniform(-np.pi, np.pi)
    sweep = rng.uniform(0.6, 1.2) * np.pi
    clockwise = rng.random() < 0.5
    t0, duration = rng.uniform(0.5, 1.2), rng.uniform(5.0, 7.5)
    times = frame_times(t0 + duration + rng.uniform(1.0, 2.0), fps)
    actors = pair(rng, times)
    sign = -1.0 if clockwise else 1.0  # counter-clockwise seen from above = +yaw about +Y
    u = np.clip((times - t0) / duration, 0.0, 1.0)
    ease = u ** 3 * (10 - 15 * u + 6 * u * u)
    for p, actor in enumerate(actors):
        angle = yaw + p * np.pi + sign * sweep * ease
        xz = radius * np.stack([np.sin(angle), np.cos(angle)], -1)
        actor.set_path(np.concatenate([xz, (angle + np.pi)[:, None]], -1))
        actor.add("squat", (t0, t0 + 0.6), (t0 + duration - 0.4, t0 + duration + 0.2),
                  rng.uniform(0.05, 0.2))
    guard = rng.random() < 0.5
    if guard:
        for actor in actors:
            for h in (0, 1):
                s = 1.0 if h == 0 else -1.0
                actor.gesture(h, (t0, t0 + 0.6), (t0 + duration - 0.3, t0 + duration + 0.3),
                              np.array([-s * 0.05, -0.1, 0.32]) * actor.shape.scale)
    return actors, {"clockwise": clockwise, "sweep": sweep, "guard": guard}


def dance_turn(rng, fps: float):
    """Holding hands up high, B turns once under the raised arms, then they bow or part."""
    yaw = rng.uniform(-np.pi, np.pi)
    gap = rng.uniform(0.7, 0.85)
    poses = choreo.opposed(yaw, gap)
    start_gap = rng.uniform(2.0, 3.0)
    starts = choreo.opposed(yaw, start_gap)
    speed = rng.uniform(0.8, 1.1)
    t0 = rng.uniform(0.3, 0.6)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    a, b = actors
    arrive = 0.0
    for p, actor in enumerate(actors):
        actor.key(0.0, starts[p])
        arrive = choreo.walk(actor, t0, starts[p], poses[p], speed)
    spin = (arrive + 1.0, arrive + 1.0 + rng.uniform(1.6, 2.2))
    direction = rng.choice([-1.0, 1.0])
    b.key(spin[0], poses[1])
    b.key(spin[1], np.array([*poses[1][:2], poses[1][2] + direction * 2 * np.pi]))
    hand = a.hand
    meet = np.zeros((len(times), 3))
    meet[:, [0, 2]] = 0.5 * (a.root[:, :2] + b.root[:, :2])
    meet[:, 1] = 0.5 * (a.shape.stand_height + b.shape.stand_height) + 0.55
    reach, release = (arrive - 0.2, arrive + 0.6), (spin[1] + 0.3, spin[1] + 0.8)
    a.reach(hand, reach, release, meet)
    b.attach(1 - hand, reach, release, 20 + hand, np.array([0.0, 0.06, 0.0]))
    bow = rng.random() < 0.5
    if bow:
        for actor in actors:
            actor.add("bend", (release[1], release[1] + 0.6), (release[1] + 1.4, release[1] + 2.0), 0.45)
    return actors, {"hand": hand, "direction": "left" if direction > 0 else "right", "bow": bow}


def pull_hand(rng, fps: float):
    """A takes B's hand (same hands, as in a handshake), turns round and walks off pulling B
    along behind."""
    yaw = rng.uniform(-np.pi, np.pi)
    gap = rng.uniform(0.56, 0.62)  # arms half out each way: the hands meet in the middle
    poses = choreo.opposed(yaw, gap)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    a, b = actors
    hand = a.hand
    t_take = rng.uniform(0.8, 1.5)
    t_turn = t_take + 0.8
    veer = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.35)
    away = 1.0 if hand == 1 else -1.0  # turning away from the holding hand keeps it in reach
    turn = np.pi * away + veer         # turn round, walking off a little aside
    heading = poses[0][2] + turn
    fwd = np.array([np.sin(heading), np.cos(heading)])
    speed, distance = rng.uniform(0.8, 1.2), rng.uniform(3.5, 5.0)
    a.key(0.0, poses[0])
    a.key(t_turn, poses[0])
    a.key(t_turn + 0.35, np.array([*poses[0][:2], poses[0][2] + turn / 2]))  # keys turn the short way
    a.key(t_turn + 0.7, np.array([*poses[0][:2], heading]))
    a_goal = np.array([*(poses[0][:2] + distance * fwd), heading])
    a_arrive = choreo.walk(a, t_turn + 0.7, a.pose(t_turn + 0.7), a_goal, speed)
    lag = rng.uniform(0.1, 0.25)
    a_fwd = np.stack([np.sin(a.root[:, 2]), np.cos(a.root[:, 2])], -1)
    behind = a.root[:, :2] - gap * a_fwd  # B keeps ``gap`` behind A, setting off ``lag`` later
    turn_b = a.window((t_turn + 0.7 + lag - 0.3, t_turn + 0.7 + lag + 0.5), (1e9, 1e9 + 1))
    b_path = np.tile(poses[1], (len(times), 1))
    b_path[:, :2] = poses[1][:2] + turn_b[:, None] * (behind - poses[1][:2])
    b_path[:, 2] = poses[1][2] + turn_b * np.angle(np.exp(1j * (heading - poses[1][2])))
    b.set_path(b_path)
    side = (1.0 if hand == 0 else -1.0) * 0.08
    a_left = np.stack([np.cos(a.root[:, 2]), -np.sin(a.root[:, 2])], -1)
    meet = np.zeros((len(times), 3))
    aside = a.window((t_turn, t_turn + 0.7), (1e9, 1e9 + 1))  # the grip moves to A's hand side
    share = a.arm_length(hand) / (a.arm_length(hand) + b.arm_length(hand))
    meet[:, [0, 2]] = a.root[:, :2] + share * (b.root[:, :2] - a.root[:, :2]) + (aside * side)[:, None] * a_left
    meet[:, 1] = min(a.rest_height(16), b.rest_height(16)) - 0.3  # below the lower shoulders
    reach, release = (t_take - 0.4, t_take + 0.2), (a_arrive + 0.2, a_arrive + 0.7)
    a.reach(hand, reach, release, meet)
    # a same-hand grip: B's wrist past A's palm (the hand's +-x in its frame) and a palm's
    # depth below it, so the forearms lead away from the clasp instead of through each other
    grip = np.array([(0.08 if hand == 0 else -0.08), -PALM_OFFSET, 0.0])
    b.attach(hand, reach, release, 20 + hand, grip)
    b.add("bend", (t_turn + 0.6, t_turn + 1.0), (t_turn + 1.6, t_turn + 2.4), -0.12)
    return actors, {"hand": hand, "speed": speed, "turn": "left" if veer > 0 else "right"}


def sit_side(rng, fps: float):
    """Both walk to a seat (unseen), turn around and sit side by side, then talk seated."""
    yaw = rng.uniform(-np.pi, np.pi)
    fwd, left = choreo.facing_line(yaw)
    # seat centres apart: the inner hands rest ~0.3 m out from each pelvis, so closer seats
    # put them into each other for the whole sitting (an unscripted, clip-long hand contact)
    apart = rng.uniform(0.72, 0.85)
    distance = rng.uniform(2.0, 3.2)
    speed = rng.uniform(0.8, 1.2)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    sit_at = []
    for p, actor in enumerate(actors):
        sign = 1.0 if p == 0 else -1.0
        seat = sign * apart / 2 * left
        start = np.array([*(seat + distance * fwd + sign * rng.uniform(0.0, 0.5) * left), yaw + np.pi])
        actor.key(0.0, start)
        t0 = rng.uniform(0.3, 0.8)
        arrive = choreo.walk(actor, t0, start, np.array([*(seat + 0.25 * fwd), yaw + np.pi]), speed)
        actor.key(arrive + 0.9, np.array([*(seat + 0.25 * fwd), yaw]))
        down = arrive + 1.0
        actor.key(down + 1.2, np.array([*(seat + 0.05 * fwd), yaw]))
        choreo.sit_down(actor, down, 1.2, 0.2)
        sit_at.append(down + 1.2)
    talker = int(rng.integers(2))
    t = max(sit_at) + 0.4
    if times[-1] - t > 1.2:
        choreo.beats(actors[talker], (actors[talker].hand,), t, times[-1] - 0.1, rng)
    crosser = int(rng.integers(2)) if rng.random() < 0.7 else -1
    if crosser >= 0 and times[-1] - sit_at[crosser] > 2.0:  # one leg over the other
        t0 = sit_at[crosser] + rng.uniform(0.3, 0.8)
        actors[crosser].lift_foot(int(rng.integers(2)), t0, min(t0 + rng.uniform(2.0, 4.0), times[-1] + 1.0),
                                  0.28 * actors[crosser].shape.scale, 0.12)
    return actors, {"speed": speed, "talker": talker, "crossed": crosser >= 0}


def shoulder_tap(rng, fps: float):
    """A walks up behind B and taps B's shoulder; B turns round and they face each other."""
    yaw = rng.uniform(-np.pi, np.pi)
    fwd, left = choreo.facing_line(yaw)
    times = frame_times(12.0, fps)
    actors = pair(rng, times)
    a, b = actors
    b_pose = np.array([0.0, 0.0, yaw])
    hand, shoulder = a.hand, int(rng.integers(2))
    behind = compose_planar(b_pose, np.array([(0.12 if shoulder == 0 else -0.12), -0.55, 0.0]))
    start = compose_planar(behind, np.array([rng.uniform(-1.0, 1.0), -rng.uniform(2.5, 3.5), 0.0]))
    start = choreo.face(start, behind[:2])
    speed = rng.uniform(0.8, 1.2)
    a.key(0.0, start)
    arrive = choreo.walk(a, rng.uniform(0.3, 0.8), start, np.array([*behind[:2], yaw]), speed)
    tap = arrive + 0.3
    b.key(0.0, b_pose)
    b.key(tap + 0.4, b_pose)
    turn = 1.0 if shoulder == 0 else -1.0
    b.key(tap + 0.85, compose_planar(b_pose, np.array([0.0, 0.07, turn * np.pi / 2])))  # this way round
    b.key(tap + 1.3, compose_planar(b_pose, np.array([0.0, 0.15, turn * np.pi])))
    # the fingers tap: the wrist a hand's length above and behind the shoulder, not inside it
    a.attach(hand, (tap - 0.35, tap), (tap + 0.2, tap + 0.5), 16 + shoulder,
             np.array([0.0, 0.10, -0.07]))
    a.key(tap + 0.8, np.array([*behind[:2], yaw]))
    a_back = compose_planar(np.array([*behind[:2], yaw]), np.array([0.0, -0.35, 0.0]))
    a.key(tap + 1.6, a_back)
    choreo.pace(a, tap + rng.uniform(2.6, 3.6), rng, b_pose[:2], (0.2, 0.4))
    choreo.pace(b, tap + rng.uniform(2.0, 3.0), rng, a_back[:2], (0.15, 0.35))
    b.look((0.0, 0.01), (tap + 0.3, tap + 0.8), b.point(15) + 3.0 * np.array([fwd[0], 0.0, fwd[1]]))
    choreo.beats(a, (hand,), tap + 2.0, min(tap + 5.0, times[-1] - 0.2), rng)
    return actors, {"hand": hand, "shoulder": shoulder, "speed": speed}


def give_take(rng, fps: float):
    """A holds out something small in one hand; B takes it with one hand and looks at it."""
    yaw = rng.uniform(-np.pi, np.pi)
    start_gap, gap = rng.uniform(2.5, 4.0), rng.uniform(0.9, 1.1)
    speed = rng.uniform(0.8, 1.2)
    times = frame_times(rng.uniform(8.0, 10.5), fps)
    actors = pair(rng, times)
    a, b = actors
    starts, stops = choreo.opposed(yaw, start_gap), choreo.opposed(yaw, gap)
    arrive = 0.0
    for p, actor in enumerate(actors):
        actor.key(0.0, starts[p])
        arrive = choreo.walk(actor, rng.uniform(0.3, 0.6), starts[p], stops[p], speed)
    hand_a, hand_b = a.hand, b.hand
    fwd, left = choreo.facing_line(yaw)
    meet = np.array([0.0, 0.5 * (a.shape.stand_height + b.shape.stand_height) + 0.05, 0.0])
    meet[[0, 2]] = 0.04 * (1.0 if hand_a == 0 else -1.0) * left
    give = arrive + 0.6
    leaves = rng.random() < 0.6
    if leaves:  # the giver walks off once the hand is free
        choreo.walk_off(a, give + 1.1, rng, (1.0, 2.2), speed)
    a.reach(hand_a, (give - 0.6, give), (give + 0.5, give + 1.0), meet - 0.03 * np.array([fwd[0], 0, fwd[1]]))
    b.reach(hand_b, (give - 0.4, give + 0.1), (give + 0.5, give + 1.0), meet + 0.03 * np.array([fwd[0], 0, fwd[1]]))
    b.gesture(hand_b, (give + 0.5, give + 1.0), (times[-1] - 0.8, times[-1] - 0.2),
              np.array([-0.1 * (1.0 if hand_b == 0 else -1.0), -0.2, 0.3]) * b.shape.scale)
    b.look((give + 0.6, give + 1.0), (give + 2.0, give + 2.4),
           b.point(9) + 0.35 * np.array([fwd[0], 0.0, fwd[1]]) * -1.0 + np.array([0.0, -0.25, 0.0]))
    return actors, {"give_hand": hand_a, "take_hand": hand_b, "speed": speed, "leaves": leaves}


def follow(rng, fps: float):
    """A walks a curving path; B follows about a metre behind."""
    yaw = rng.uniform(-np.pi, np.pi)
    speed = rng.uniform(0.9, 1.4)
    times = frame_times(rng.uniform(8.5, 11.5), fps)
    actors = pair(rng, times)
    a, b = actors
    bend = rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.4)
    t0, duration = rng.uniform(0.4, 0.9), times[-1] - 1.5
    u = np.clip((times - t0) / (duration - t0), 0.0, 1.0)
    heading = yaw + bend * u ** 2 * (3 - 2 * u)
    ramp = np.clip(np.minimum(times - t0, duration - times) / 0.8, 0.0, 1.0)
    pace = speed * ramp * ramp * (3 - 2 * ramp)
    step = pace / fps
    xz = np.cumsum(step[:, None] * np.stack([np.sin(heading), np.cos(heading)], -1), axis=0)
    a.set_path(np.concatenate([xz, heading[:, None]], -1))
    shift = int(rng.uniform(0.9, 1.3) / speed * fps)
    bxz = np.concatenate([np.repeat(xz[:1], shift, 0), xz[:-shift]]) - 1.0 * np.array(
        [np.sin(yaw), np.cos(yaw)])
    bh = np.concatenate([np.full(shift, heading[0]), heading[:-shift]])
    b.set_path(np.concatenate([bxz, bh[:, None]], -1))
    return actors, {"speed": speed, "turn": "left" if bend > 0 else "right"}
