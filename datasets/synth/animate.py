"""Turn a scene script into motion: footsteps, body IK and FK for both people.

People whose contacts are attached to the partner's body (``PersonScript.attachments``: a
hand on the partner's back or chest) are animated after the partner, their targets read from
the partner's finished joints; two people attached to each other are refused.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sketch2colab.datasets.synth.body import BodyMotion, animate_body
from sketch2colab.datasets.synth.gait import FootPlan
from sketch2colab.datasets.synth.obstacle import Obstacle
from sketch2colab.datasets.synth.phase_labels import phases_from_weights
from sketch2colab.datasets.synth.script import PersonScript, SceneScript


@dataclass(frozen=True)
class AnimatedScene:
    """A scripted scene with its generated motion.

    Attributes:
        script: the scene script (attached contact targets filled in).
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


def _resolve(person: PersonScript, partner: BodyMotion) -> PersonScript:
    """Fill the attached hands' targets from the partner's joints."""
    targets = person.targets.copy()
    for a in person.attachments:
        targets[a.hand] = (partner.positions[:, a.joint]
                           + np.einsum("nij,j->ni", partner.global_rotations[:, a.joint], a.offset))
    return replace(person, targets=targets)


def animate_scene(script: SceneScript) -> AnimatedScene:
    """Plan footsteps and pose both bodies of ``script`` (module docstring)."""
    people = list(script.people)
    if people[0].attachments and people[1].attachments:
        raise ValueError(f"{script.scenario}: both people attached to each other")
    order = (1, 0) if people[0].attachments else (0, 1)
    bodies: list = [None, None]
    plans: list = [None, None]
    obstacle = (Obstacle.from_asset(script.asset, script.object_transforms)
                if script.asset is not None and script.object_transforms is not None else None)
    for index in order:
        person = people[index]
        if person.attachments:
            person = people[index] = _resolve(person, bodies[1 - index])
        bodies[index], plans[index] = animate_body(person.shape, person.style, person.root,
                                                   person.controls, person.targets,
                                                   person.weights, script.fps, obstacle)
    phases = np.stack([phases_from_weights(p.weights) for p in people])
    return AnimatedScene(script=replace(script, people=tuple(people)), bodies=tuple(bodies),
                         plans=tuple(plans), phases=phases)
