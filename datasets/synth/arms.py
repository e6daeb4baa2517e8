"""Arms of the generator's body: where the wrists go, collars, elbows and hands (``body.py``).

Wrist targets blend three layers per frame: the **relaxed arm** (hanging with the style's
abduction and elbow bend, swinging against the opposite leg while walking: the arm flexes
forward as the opposite foot moves ahead), the script's **gesture** (a wrist point in the
chest frame, relative to the shoulder: waving, pointing, talking hands) by its weight, and the
**contact target** (world: an object's grip, the partner's hand or back) by its weight.

Collars follow the arm (scapulohumeral rhythm): elevated when the wrist goes above
``RAISE_FROM`` rad from hanging, protracted when it reaches forward. Shoulder and elbow come
from two-bone IK with the elbow pointing back, a little out and down (``ELBOW_POLE``, chest
frame; at rest, T-pose arms along ±X with the elbow pointing back, so hanging arms carry no
twist); the forearm pronates (twists at the elbow) as it points forward. Collars also turn about their own axis as the arm rises. Hands: the style's relaxed
flexion plus the script's flexion / twist, plus a lag that bends the hand against the
forearm's motion (the hand trails the moving arm), towards or away from the palm and the
thumb.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from sketch2colab.datasets.rotations import A2R

ARMS = ((13, 16, 18, 20), (14, 17, 19, 21))  # collar, shoulder, elbow, wrist; left, right
ELBOW_POLE = np.array([0.35, -0.45, -1.0])   # chest frame, x mirrored for the right arm
RAISE_FROM = 1.2      # rad of arm elevation before the collar lifts
COLLAR_RAISE = 0.3    # collar elevation per rad of arm elevation beyond RAISE_FROM
COLLAR_FORWARD = 0.2  # rad, collar protraction at a straight-forward reach
HAND_LAG = 0.22       # rad of hand flexion (deviation) per m/s of wrist speed along the palm
                      # normal (the thumb direction)
PRONATION = 0.6      # rad of forearm twist (at the elbow) when the forearm points straight ahead
COLLAR_AXIAL = 0.25   # collar rotation about its own axis per rad of elevation beyond RAISE_FROM


def side_of(hand: int) -> float:
    """+1 for the left arm (body +X), -1 for the right."""
    return 1.0 if hand == 0 else -1.0


def arm_point(lengths: tuple[float, float], side: float, flex: np.ndarray, abduct: np.ndarray,
              elbow: np.ndarray) -> np.ndarray:
    """(..., 3) wrist offset from the shoulder, chest frame, for a relaxed arm pose.

    Args:
        lengths: upper arm and forearm, metres.
        side: +1 left, -1 right.
        flex: shoulder flexion (arm forward), rad; abduct: arm out to the side, rad;
        elbow: elbow bend (forearm forward), rad.
    """
    upper = np.stack([side * np.sin(abduct) * np.ones_like(flex), -np.cos(abduct) * np.cos(flex),
                      np.cos(abduct) * np.sin(flex)], -1)
    forward = np.array([0.0, 0.0, 1.0]) - upper[..., 2:3] * upper
    forward /= np.maximum(np.linalg.norm(forward, axis=-1, keepdims=True), 1e-9)
    fore = np.cos(elbow)[..., None] * upper + np.sin(elbow)[..., None] * forward
    return lengths[0] * upper + lengths[1] * fore


def relaxed_offsets(lengths: tuple[tuple[float, float], ...], style, toe_ahead: np.ndarray,
                    step_length: float, fps: float) -> np.ndarray:
    """(2, N, 3) relaxed wrist offsets from the shoulders (chest frame), swinging with gait.

    Args:
        lengths: per arm (upper, fore) lengths.
        style: the person's :class:`~sketch2colab.datasets.synth.body.Style`.
        toe_ahead: (N,) how far the left toe is ahead of the right, metres.
        step_length: the person's step length, metres.
        fps: frames per second.
    """
    phase = gaussian_filter1d(np.clip(toe_ahead / step_length, -1.0, 1.0), 0.05 * fps,
                              mode="nearest")
    out = []
    for hand in range(2):
        flex = style.arm_swing * (-phase if hand == 0 else phase)
        elbow = style.elbow_bend + 0.5 * np.maximum(flex, 0.0)
        out.append(arm_point(lengths[hand], side_of(hand), flex, np.full_like(flex, style.arm_out),
                             elbow))
    return np.stack(out)


def _slerp(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit vectors (..., 3) by weights (...,)."""
    cos = np.clip((a * b).sum(-1), -1.0, 1.0)
    angle = np.arccos(cos)[..., None]
    small = angle < 1e-6
    sin = np.where(small, 1.0, np.sin(angle))
    out = np.where(small, a + w[..., None] * (b - a),
                   (np.sin((1 - w[..., None]) * angle) * a + np.sin(w[..., None] * angle) * b) / sin)
    return out / np.maximum(np.linalg.norm(out, axis=-1, keepdims=True), 1e-12)


def arc_blend(a: np.ndarray, b: np.ndarray, w: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Blend two wrist offsets from the shoulder (..., 3) by ``w`` (...,) along an arc in front
    of the body: the direction follows a spherical quadratic Bezier through a point biased to
    ``forward`` (..., 3), the distance is blended linearly. A straight blend between a hanging
    hand and one above the head would pass through the shoulder and flip the elbow."""
    ra, rb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    da, db = a / np.maximum(ra, 1e-9)[..., None], b / np.maximum(rb, 1e-9)[..., None]
    mid = da + db + 0.8 * forward
    mid /= np.maximum(np.linalg.norm(mid, axis=-1, keepdims=True), 1e-9)
    direction = _slerp(_slerp(da, mid, w), _slerp(mid, db, w), w)
    return direction * (ra + w * (rb - ra))[..., None]


def collar_rotations(chest: np.ndarray, shoulders: np.ndarray, wrists: np.ndarray) -> np.ndarray:
    """(2, N, 3, 3) collar local rotations for wrist targets (module docstring).

    Args:
        chest: (N, 3, 3) spine3 global rotation (the collars' parent).
        shoulders: (2, N, 3) shoulder positions with the collars at rest.
        wrists: (2, N, 3) wrist targets.
    """
    out = []
    for hand in range(2):
        v = np.einsum("nji,nj->ni", chest, wrists[hand] - shoulders[hand])
        v /= np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
        elevation = np.arccos(np.clip(-v[:, 1], -1.0, 1.0))
        raise_ = COLLAR_RAISE * np.clip(elevation - RAISE_FROM, 0.0, 1.6)
        forward = COLLAR_FORWARD * np.clip(v[:, 2], 0.0, 1.0)
        side = side_of(hand)
        axial = COLLAR_AXIAL * np.clip(elevation - RAISE_FROM, 0.0, 1.6)
        axis = np.stack([-axial, -side * forward, side * raise_], -1)
        out.append(A2R(axis))
    return np.stack(out)


def elbow_poles(chest: np.ndarray) -> np.ndarray:
    """(2, N, 3) world pole directions of the elbows."""
    poles = []
    for hand in range(2):
        pole = ELBOW_POLE * np.array([side_of(hand), 1.0, 1.0])
        poles.append(chest @ pole)
    return np.stack(poles)


def hand_rotations(forearm: np.ndarray, wrist_pos: np.ndarray, flex: np.ndarray,
                   twist: np.ndarray, fps: float) -> np.ndarray:
    """(2, N, 3, 3) wrist local rotations: flexion (with the lag) and twist.

    Args:
        forearm: (2, N, 3, 3) elbow global rotations.
        wrist_pos: (2, N, 3) wrist positions.
        flex: (2, N) flexion towards the palm, rad (style + script).
        twist: (2, N) rotation about the forearm, rad.
        fps: frames per second.
    """
    out = []
    for hand in range(2):
        side = side_of(hand)
        velocity = gaussian_filter1d(np.gradient(wrist_pos[hand], axis=0) * fps, 0.05 * fps,
                                     axis=0, mode="nearest")
        palm = forearm[hand] @ np.array([0.0, -1.0, 0.0])
        thumb = forearm[hand] @ np.array([0.0, 0.0, 1.0])
        lag = np.clip(-HAND_LAG * (velocity * palm).sum(-1), -0.5, 0.5)
        deviation = np.clip(-HAND_LAG * (velocity * thumb).sum(-1), -0.3, 0.3)
        total = flex[hand] + lag
        zero = np.zeros_like(total)
        out.append(A2R(np.stack([side * twist[hand], zero, zero], -1))
                   @ A2R(np.stack([zero, -side * deviation, -side * total], -1)))
    return np.stack(out)
