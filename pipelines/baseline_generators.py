"""The Supp. S4.6 baselines as ``s2c sample`` generators (registered in ``generators.GENERATORS``).

:class:`Sketch2AnimGenerator` loads a ``s2c train sketch2anim-int`` run (the whole model,
frozen backbone included, from its EMA weights) and samples exactly as the teacher does
(ancestral DDPM over 1000 steps, or DDIM-K), from the aligner's lifted 3D conditions.
:class:`RetrievalAdaptGenerator` loads a ``s2c train retrieval-adapt`` checkpoint and its
retrieval index; ``--steps`` is the tuner's DDIM step count (default the run's
``tuner.steps``), the only sampler ``ddim``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sketch2colab.models.baselines.retrieval_adapt import RetrievalAdaptConfig
from sketch2colab.models.baselines.sketch2anim import Sketch2AnimConfig
from sketch2colab.models.decoder_api import fingerprint
from sketch2colab.models.diffusion import VPConfig
from sketch2colab.models.teacher import per_clip_normal
from sketch2colab.pipelines.config import config_from_dict
from sketch2colab.pipelines.generators import RunGenerator, SampleRequest, TeacherGenerator


class Sketch2AnimGenerator(TeacherGenerator):
    """A trained Sketch2Anim-INT run; ``sample`` is the teacher's (DDPM-1000 or DDIM-K)."""

    kind = "sketch2anim-int"
    samplers = ("ddpm", "ddim")

    def __init__(self, folder: Path, info: dict, device: torch.device, overrides: Sequence[str] = ()) -> None:
        from sketch2colab.pipelines.training.stage_sketch2anim import build_sketch2anim

        RunGenerator.__init__(self, folder, info, device, overrides)  # not the teacher's model: this run's own
        model = build_sketch2anim(config_from_dict(Sketch2AnimConfig, info["baseline"], "baseline"),
                                  self.model_config, config_from_dict(VPConfig, info["diffusion"], "diffusion"),
                                  self.frozen)
        self.model = self._load_weights(model)
        self.default_steps = {"ddpm": self.model.schedule.num_steps, "ddim": 50}


class RetrievalAdaptGenerator(RunGenerator):
    """A trained RetrievAdapt run with its index: retrieval, DTW, ``steps`` tuner DDIM steps, velocity MLP."""

    kind = "retrieval-adapt"
    samplers = ("ddim",)

    def __init__(self, folder: Path, info: dict, device: torch.device, overrides: Sequence[str] = ()) -> None:
        from sketch2colab.pipelines.training.stage_retrieval import build_retrieval_adapt, load_index

        super().__init__(folder, {**info, "model": {}}, device, overrides)  # this run has no latent denoiser config
        self.info = info
        self.config = config_from_dict(RetrievalAdaptConfig, info["baseline"], "baseline")
        self.model = self._load_weights(build_retrieval_adapt(self.config, self.frozen))
        self.index = load_index(folder).to(device)
        self.fingerprint = fingerprint({**self.model.state_dict(), "index.descriptors": self.index.descriptors,
                                        "index.features": self.index.features})
        self.default_steps = {"ddim": self.config.tuner.steps}

    @torch.no_grad()
    def sample(self, request: SampleRequest) -> tuple[dict[str, torch.Tensor], np.ndarray]:
        """Decoded motion (B, ...) and (B, 0, 0) phase occupancies (RetrievAdapt has none)."""
        _, cond, mask = self._prepare(request)
        k, w = cond.keyframe_time.shape[1], self.config.tuner.window
        v, d = self.index.features.shape[1], self.index.features.shape[3]
        noise = per_clip_normal((k, v, w, d), request.generators, self.device)
        motion, _ = self.model.sample(cond, mask, self.index, self.frozen.decoder.mean, self.frozen.decoder.std,
                                      noise, request.steps)
        return ({key: value.float().cpu() for key, value in motion.items()},
                np.zeros((len(request.generators), 0, 0), np.float32))
