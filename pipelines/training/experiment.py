"""The training config file (``configs/<name>.toml``) and running one stage from it.

One file configures every stage: ``[data]`` is shared, each stage has its own table
(``[vqvae.model]``, ``[vqvae.train]``, ``[align.model]``, ``[align.train]`` ...). Later stages
add their table to :class:`ExperimentConfig` and their class to :data:`STAGES`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from sketch2colab.pipelines.config import load_config
from sketch2colab.pipelines.training.data import DataConfig
from sketch2colab.pipelines.training.harness import fit
from sketch2colab.pipelines.training.stage_align import AlignStage, AlignStageConfig
from sketch2colab.pipelines.training.stage_ctmc import CTMCStage, CTMCStageConfig
from sketch2colab.pipelines.training.stage_evaluator import EvaluatorStage, EvaluatorStageConfig
from sketch2colab.pipelines.training.stage_retrieval import RetrievalAdaptStage, RetrievalAdaptStageConfig
from sketch2colab.pipelines.training.stage_sketch2anim import Sketch2AnimStage, Sketch2AnimStageConfig
from sketch2colab.pipelines.training.stage_student import StudentStage, StudentStageConfig
from sketch2colab.pipelines.training.stage_surrogate import SurrogateStage, SurrogateStageConfig
from sketch2colab.pipelines.training.stage_teacher import TeacherStage, TeacherStageConfig
from sketch2colab.pipelines.training.stage_vqvae import VQVAEStage, VQVAEStageConfig

STAGES = {"vqvae": VQVAEStage, "align": AlignStage, "teacher": TeacherStage, "student": StudentStage,
          "ctmc": CTMCStage, "surrogate": SurrogateStage, "evaluator": EvaluatorStage,
          "sketch2anim-int": Sketch2AnimStage, "retrieval-adapt": RetrievalAdaptStage}


@dataclass(frozen=True)
class ExperimentConfig:
    """All stages' settings; see ``configs/tiny.toml`` and ``configs/paper.toml``."""

    data: DataConfig = field(default_factory=DataConfig)
    vqvae: VQVAEStageConfig = field(default_factory=VQVAEStageConfig)
    align: AlignStageConfig = field(default_factory=AlignStageConfig)
    teacher: TeacherStageConfig = field(default_factory=TeacherStageConfig)
    student: StudentStageConfig = field(default_factory=StudentStageConfig)
    ctmc: CTMCStageConfig = field(default_factory=CTMCStageConfig)
    surrogate: SurrogateStageConfig = field(default_factory=SurrogateStageConfig)
    evaluator: EvaluatorStageConfig = field(default_factory=EvaluatorStageConfig)
    sketch2anim_int: Sketch2AnimStageConfig = field(default_factory=Sketch2AnimStageConfig)
    retrieval_adapt: RetrievalAdaptStageConfig = field(default_factory=RetrievalAdaptStageConfig)

    def stage(self, name: str):
        """The table of stage ``name`` (a CLI name: ``sketch2anim-int`` is ``[sketch2anim_int]``)."""
        return getattr(self, name.replace("-", "_"))


def load_experiment(path: str | Path | None, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """``load_config`` for :class:`ExperimentConfig` (TOML file + ``a.b=value`` overrides)."""
    return load_config(ExperimentConfig, path, overrides)


def run_stage(name: str, config: ExperimentConfig, device: str = "cpu", resume: bool = False) -> dict[str, float]:
    """Build stage ``name`` from ``config`` and train it; returns the final val metrics."""
    stage = STAGES[name](config.data, config.stage(name))
    return fit(stage, device, resume)
