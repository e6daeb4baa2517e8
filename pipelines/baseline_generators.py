"""The Supp. S4.6 baselines as ``s2c sample`` generators (registered in ``generators.GENERATORS``).

:class:`Sketch2AnimGenerator` loads a ``s2c train sketch2anim-int`` run (the whole model,
frozen backbone included, from its EMA weights) and samples exactly as the teacher does
(ancestral DDPM over 1000 steps, or DDIM-K), from the aligner's lifted 3D conditions.
"""

from __future__ import annotations

from pathlib import Path

import torch

from sketch2colab.models.baselines.sketch2anim import Sketch2AnimConfig
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.pipelines.config import config_from_dict
from sketch2colab.pipelines.generators import RunGenerator, TeacherGenerator


class Sketch2AnimGenerator(TeacherGenerator):
    """A trained Sketch2Anim-INT run; ``sample`` is the teacher's (DDPM-1000 or DDIM-K)."""

    kind = "sketch2anim-int"
    samplers = ("ddpm", "ddim")

    def __init__(self, folder: Path, info: dict, device: torch.device) -> None:
        from sketch2colab.pipelines.training.stage_sketch2anim import build_sketch2anim

        RunGenerator.__init__(self, folder, info, device)  # not the teacher's model: this run's own
        model = build_sketch2anim(config_from_dict(Sketch2AnimConfig, info["baseline"], "baseline"),
                                  self.model_config, config_from_dict(VPConfig, info["diffusion"], "diffusion"),
                                  self.frozen)
        self.model = self._load_weights(model)
        self.default_steps = {"ddpm": self.model.schedule.num_steps, "ddim": 50}
