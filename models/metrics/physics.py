"""Physical-plausibility metric: the foot-skate ratio (Supp. S4.5, after Sketch2Anim [13]).

The ratio follows OmniControl's ``calculate_skating_ratio`` (which Sketch2Anim reuses), with the
clip's own frame rate instead of a fixed 20 fps:

1. Horizontal (X-Z, the world is Y up) speed of each foot joint between consecutive frames,
   v_n = ‖Δxz_n‖ · fps, n = 1 … T−1 (m/s).
2. Its moving average over ``avg_window`` = 5 samples (zero-padded at the clip ends, exactly
   ``scipy.ndimage.uniform_filter1d(mode="constant")``).
3. A foot is in contact at step n when its height y is below 5 cm in both frames n−1 and n.
4. It skates at step n when in contact and both the speed and its moving average exceed
   0.5 m/s.
5. A step skates when either foot skates; the ratio is the share of the T−1 steps that skate.

The feet are ``skeleton.FEET`` (joints 10 and 11, the toes). With two humans the per-clip value
is the mean of the per-human ratios.

:func:`foot_skate_energy` reports the same artefact in the form of Eq. (S31): the guidance
energy E_foot of :mod:`sketch2colab.models.energies` (one implementation of S31), evaluated
without gradients.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from sketch2colab.datasets.skeleton import FEET, NUM_JOINTS
from sketch2colab.models.energies import foot_skating_energy, scale_3d
from sketch2colab.models.metrics.validation import as_float, per_clip

HEIGHT_THRESHOLD_M = 0.05
SPEED_THRESHOLD_MPS = 0.5
AVERAGE_WINDOW = 5


def moving_average(values: torch.Tensor, window: int) -> torch.Tensor:
    """Zero-padded moving average along the last axis, as scipy's ``uniform_filter1d``.

    ``scipy.ndimage.uniform_filter1d(x, size=window, mode="constant", origin=0)`` averages
    x[n - window // 2 : n + (window - 1) // 2 + 1] with zeros outside the signal.

    Args:
        values: (..., T) float.
        window: number of samples, >= 1.

    Returns:
        (..., T) float.
    """
    if window < 1:
        raise ValueError(f"avg_window must be >= 1, got {window}")
    flat = values.reshape(-1, 1, values.shape[-1])  # (R, 1, T)
    padded = F.pad(flat, (window // 2, (window - 1) // 2))  # (R, 1, T + window - 1)
    return F.avg_pool1d(padded, window, stride=1).reshape(values.shape)


def foot_steps(positions: torch.Tensor, fps: torch.Tensor | float,
               height_threshold: float = HEIGHT_THRESHOLD_M) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Steps 1 and 3 of the foot-skate ratio, per foot and step (module docstring).

    Args:
        positions: (B, H, T, J, 3) joints, metres, Y up with the floor at y = 0, T >= 2.
        fps: (B,) or scalar frames per second of each clip.
        height_threshold: contact height, metres (5 cm).

    Returns:
        speed (B, H, 2, T−1) horizontal m/s, contact (B, H, 2, T−1) bool (below the height in
        both frames), height (B, H, 2, T) metres, of the feet ``skeleton.FEET``.
    """
    pos = as_float("positions", positions, (None, None, None, NUM_JOINTS, 3))
    if pos.shape[2] < 2:
        raise ValueError(f"the foot steps need at least 2 frames, got {pos.shape[2]}")
    rate = per_clip("fps", fps, pos.shape[0])
    feet = pos[:, :, :, list(FEET)].movedim(3, 2)  # (B, H, 2, T, 3)
    step = feet[..., 1:, :] - feet[..., :-1, :]  # (B, H, 2, T-1, 3)
    speed = torch.linalg.vector_norm(step[..., [0, 2]], dim=-1) * rate[:, None, None, None]  # (B, H, 2, T-1)
    height = feet[..., 1]  # (B, H, 2, T)
    contact = (height[..., :-1] < height_threshold) & (height[..., 1:] < height_threshold)
    return speed, contact, height


def foot_skate_ratio(positions: torch.Tensor, fps: torch.Tensor | float,
                     height_threshold: float = HEIGHT_THRESHOLD_M,
                     speed_threshold: float = SPEED_THRESHOLD_MPS,
                     avg_window: int = AVERAGE_WINDOW) -> torch.Tensor:
    """Foot-skate ratio per clip (see the module docstring for the five steps).

    Args:
        positions: (B, H, T, J, 3) joints, metres, Y up with the floor at y = 0.
        fps: (B,) or scalar frames per second of each clip.
        height_threshold: contact height, metres (5 cm).
        speed_threshold: skating speed, m/s (0.5).
        avg_window: moving-average window in samples (5; 1 disables the averaging).

    Returns:
        (B,) share of the T−1 steps that skate, in [0, 1], averaged over humans.
    """
    speed, contact, _ = foot_steps(positions, fps, height_threshold)
    speed_avg = moving_average(speed, avg_window)  # (B, H, 2, T-1)
    skating = contact & (speed > speed_threshold) & (speed_avg > speed_threshold)  # (B, H, 2, T-1)
    skating_step = skating.any(dim=2).to(torch.float64)  # (B, H, T-1)
    return skating_step.mean(dim=2).mean(dim=1)


def foot_skate_energy(positions: torch.Tensor, s_3d: torch.Tensor | float | None = None) -> torch.Tensor:
    """The S31 form E_foot per clip (heels = ankles, toes = feet; ε_z = 0.015, ε_v = 0.05).

    Args:
        positions: (B, H, T, J, 3) joints, metres, T >= 2.
        s_3d: (B,) or scalar reference scale, metres; default the motion's own mean bone
            length over ``skeleton.SCALE_BONES`` (``energies.scale_3d``).

    Returns:
        (B,) mean squared stance-phase horizontal velocity in (s_3D / frame)².
    """
    pos = as_float("positions", positions, (None, None, None, NUM_JOINTS, 3))
    if pos.shape[2] < 2:
        raise ValueError(f"foot_skate_energy needs at least 2 frames, got {pos.shape[2]}")
    with torch.no_grad():
        scale = scale_3d(pos) if s_3d is None else per_clip("s_3d", s_3d, pos.shape[0])
        return foot_skating_energy(pos, scale)
