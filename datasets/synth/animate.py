"""Turn a scene script into motion: footsteps, body IK and FK for both people."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sketch2colab.datasets.synth.body import BodyMotion, animate_body
from sketch2colab.datasets.synth.gait import FootPlan, plan_footsteps
from sketch2colab.datasets.synth.phase_labels import phases_from_weights
from sketch2colab.datasets.synth.scenarios import SceneScript

STEP_LENGTH = 0.3  # m per step at body scale 1


@dataclass(frozen=True)
class AnimatedScene:
    """A scripted scene with its generated motion.

    Attributes:
        script: the scene script.
        bodies: per person :class:`BodyMotion` (N frames).
        plans: per person :class:`FootPlan` (which frames each foot is planted).
        phases: (2, N) int8 phase indices (``phase_labels.PHASE_STATES``).
    """

    script: SceneScript
    bodies: tuple[BodyMotion, BodyMotion]
    plans: tuple[FootPlan, FootPlan]
    phases: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.bodies[0].positions)


def animate_scene(script: SceneScript) -> AnimatedScene:
    """Plan footsteps and pose both bodies of ``script``."""
    bodies, plans = [], []
    for person in script.people:
        times = np.arange(len(person.root)) / script.fps
        plan = plan_footsteps(person.root, times, person.shape.ankle_rest,
                              person.shape.ankle_height, STEP_LENGTH * person.shape.scale)
        plans.append(plan)
        bodies.append(animate_body(person.shape, person.root, plan, person.targets,
                                   person.weights, script.fps))
    phases = np.stack([phases_from_weights(p.weights) for p in script.people])
    return AnimatedScene(script=script, bodies=tuple(bodies), plans=tuple(plans), phases=phases)
