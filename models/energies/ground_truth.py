"""Energies on ground-truth motion and on noisy copies of it: is each lowest on the truth?

Guidance pushes decoded motion down every energy's gradient, so each energy should be lowest
on the motion its storyboard was drawn from. :func:`ground_truth_report` measures that for
any clips with storyboards (the property test and ``benchmarks/energies_ground_truth.py``
run it on the built-in generator's clips; it runs unchanged on real data):

* ``clean``: targets from :func:`.targets.without_perturbations` (exact keyposes, clean
  strokes) — the energies that can be 0 on the truth should be ≈ 0 there;
* ``perturbed``: targets from the storyboards as drawn (dislocated joints, hand-drawn
  strokes) — the truth is no longer a minimum, but it should score below the average of
  noisy copies.

The noise (:func:`noisy_motion`) is i.i.d. Gaussian per frame: ``sigma`` metres on joint
positions, object translations and anchors, 2 ``sigma`` on the 6D rotation entries.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
import torch

from sketch2colab.datasets.motion import MotionClip
from sketch2colab.datasets.object_table import ObjectRecord
from sketch2colab.models.energies.config import DEFAULT_CONFIG, EnergyConfig
from sketch2colab.models.energies.targets import (DEFAULT_TARGET_CONFIG, TargetConfig,
                                                  build_guidance_targets, without_perturbations)
from sketch2colab.models.energies.terms import energy_terms
from sketch2colab.models.energies.weights import TERM_NAMES
from sketch2colab.storyboard.types import Storyboard


def ground_truth_motion(clips: Sequence[MotionClip], max_humans: int = 2, max_objects: int = 1,
                        dtype: torch.dtype = torch.float64) -> dict[str, torch.Tensor]:
    """Clips as the decoder's output dict (``FrozenDecoder.decode``), padded to the slots.

    Padded humans / objects are copies of slot 0 (any finite values do: every energy masks
    them) and an object's pose is the identity where the clip has none.

    Returns:
        positions (B, H, N, 22, 3), rotations_6d (B, H, N, 22, 6), object_poses (B, O, N, 7),
        object_anchors (B, O, N, K_o, 3); K_o = the most anchors of any object (0 if none).
    """
    n = clips[0].num_frames
    k_o = max([0] + [c.object_anchors.shape[2] for c in clips if c.num_objects])
    out = {"positions": [], "rotations_6d": [], "object_poses": [], "object_anchors": []}
    for c in clips:
        humans = np.arange(max_humans) % c.num_humans
        out["positions"].append(c.positions[humans])
        out["rotations_6d"].append(c.rotations_6d[humans])
        poses = np.tile(np.array([0, 0, 0, 1, 0, 0, 0], np.float64), (max_objects, n, 1))
        anchors = np.zeros((max_objects, n, k_o, 3))
        if c.num_objects:
            poses[:c.num_objects], anchors[:c.num_objects] = c.object_poses, c.object_anchors
        out["object_poses"].append(poses)
        out["object_anchors"].append(anchors)
    return {k: torch.tensor(np.stack(v), dtype=dtype) for k, v in out.items()}


def noisy_motion(motion: Mapping[str, torch.Tensor], generator: torch.Generator,
                 sigma: float = 0.01) -> dict[str, torch.Tensor]:
    """A copy with i.i.d. Gaussian noise (module docstring); object rotations are kept."""
    def noise(x: torch.Tensor, std: float) -> torch.Tensor:
        return std * torch.randn(x.shape, generator=generator, dtype=x.dtype).to(x.device)

    out = {"positions": motion["positions"] + noise(motion["positions"], sigma),
           "rotations_6d": motion["rotations_6d"] + noise(motion["rotations_6d"], 2 * sigma),
           "object_anchors": motion["object_anchors"] + noise(motion["object_anchors"], sigma)}
    poses = motion["object_poses"].clone()
    poses[..., :3] += noise(poses[..., :3], sigma)
    out["object_poses"] = poses
    return out


def ground_truth_report(clips: Sequence[MotionClip], storyboards: Sequence[Storyboard],
                        objects: Mapping[str, ObjectRecord] | None, draws: int = 4,
                        sigma: float = 0.01, seed: int = 0,
                        cfg: EnergyConfig = DEFAULT_CONFIG,
                        target_cfg: TargetConfig = DEFAULT_TARGET_CONFIG
                        ) -> dict[str, dict[str, torch.Tensor]]:
    """Every energy of :data:`TERM_NAMES` on the truth and on ``draws`` noisy copies.

    Args:
        clips: the ground-truth clips, all with the same number of frames.
        storyboards: theirs, in the same order.
        objects: the object table by name, or None.
        draws: noisy copies per clip.
        sigma: noise level, metres.
        seed: of the noise.
        cfg, target_cfg: energy constants and object sampling.

    Returns:
        ``{"clean" | "perturbed": {"gt": (B, T), "noisy": (draws, B, T)}}`` float64, T terms
        in :data:`TERM_NAMES` order.
    """
    names = [c.object_names for c in clips]
    max_humans = max(c.num_humans for c in clips)
    max_objects = max(1, max(c.num_objects for c in clips))
    motion = ground_truth_motion(clips, max_humans, max_objects)
    report = {}
    for label, boards in (("clean", [without_perturbations(sb) for sb in storyboards]),
                          ("perturbed", list(storyboards))):
        targets = build_guidance_targets(boards, objects, names, max_humans, max_objects,
                                         target_cfg, dtype=torch.float64)
        generator = torch.Generator().manual_seed(seed)

        def evaluate(m: Mapping[str, torch.Tensor]) -> torch.Tensor:
            terms = energy_terms(m, targets, cfg)
            return torch.stack([terms[name].detach() for name in TERM_NAMES], -1)  # (B, T)

        report[label] = {"gt": evaluate(motion),
                         "noisy": torch.stack([evaluate(noisy_motion(motion, generator, sigma))
                                               for _ in range(draws)])}
    return report
