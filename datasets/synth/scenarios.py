"""The generator's scene registry: which scenes exist and how a named one is scripted.

Object scenes (CORE4D, one object each) live in ``scenes_object.py``, person-only scenes
(InterHuman) in ``scenes_person.py``; ``texts.py`` words them (CORE4D action labels,
InterHuman sentences). Each scene draws all its parameters from the generator it is given.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.synth import scenes_active as sa
from sketch2colab.datasets.synth import scenes_handover as sh
from sketch2colab.datasets.synth import scenes_moves as sm
from sketch2colab.datasets.synth import scenes_object as so
from sketch2colab.datasets.synth import scenes_person as sp
from sketch2colab.datasets.synth import texts
from sketch2colab.datasets.synth.script import MAX_DURATION, MIN_DURATION, SceneScript

__all__ = ["MAX_DURATION", "MIN_DURATION", "OBJECT_SCENARIOS", "PERSON_SCENARIOS",
           "object_scene", "person_scene"]

_OBJECT_SCENES: dict[str, Callable] = {
    "carry": so.carry,
    "handoff": sh.handoff,
    "lift": so.lift,
    "push": so.push,
    "place": sh.place,
    "join": sh.join,
    "rot": lambda r, a, f: so.lift(r, a, f, low=True),
    "drag": so.drag,
    "leave": sh.leave,
    "carry_to": lambda r, a, f: so.carry(r, a, f, both_know=True),
    "one_hand": lambda r, a, f: sh.handoff(r, a, f, one_hand=True),
    "around": so.around,
    "onto_surface": so.onto_surface,
    "pass_back": lambda r, a, f: sh.handoff(r, a, f, giver=1),
    "raise_rot": lambda r, a, f: so.lift(r, a, f, rotate=True),
    "take_down": lambda r, a, f: so.onto_surface(r, a, f, take_down=True),
}

_PERSON_SCENES: dict[str, Callable] = {
    "approach": sp.approach, "handshake": sp.handshake, "pass_by": sp.pass_by,
    "high_five": sp.high_five, "hug": sp.hug, "talk": sm.talk, "wave_answer": sp.wave_answer,
    "push": sm.push, "circle": sm.circle, "point_follow": sm.point_follow,
    "dance_turn": sm.dance_turn, "pull_hand": sm.pull_hand, "sit_side": sm.sit_side,
    "bow": sp.bow, "shoulder_tap": sm.shoulder_tap, "give_take": sm.give_take,
    "follow": sm.follow, "spar": sa.spar, "dance": sa.dance, "exercise": sa.exercise,
}

OBJECT_SCENARIOS: tuple[str, ...] = tuple(_OBJECT_SCENES)
PERSON_SCENARIOS: tuple[str, ...] = tuple(_PERSON_SCENES)


def object_scene(name: str, rng: np.random.Generator, fps: float, asset: ObjectAsset) -> SceneScript:
    """Script one of :data:`OBJECT_SCENARIOS` with ``asset`` (CORE4D-style, one object)."""
    actors, obj, params = _OBJECT_SCENES[name](rng, asset, fps)
    people = tuple(actor.build() for actor in actors)
    return SceneScript(scenario=name, fps=fps, people=people, asset=asset,
                       object_transforms=obj.transforms,
                       action=texts.object_label(name, params, asset.category),
                       texts=texts.object_sentences(name, params, asset.category, rng),
                       support_height=float(params.get("support", 0.0)))


def person_scene(name: str, rng: np.random.Generator, fps: float) -> SceneScript:
    """Script one of :data:`PERSON_SCENARIOS` (InterHuman-style, no object)."""
    actors, params = _PERSON_SCENES[name](rng, fps)
    people = tuple(actor.build() for actor in actors)
    return SceneScript(scenario=name, fps=fps, people=people, asset=None, object_transforms=None,
                       action="", texts=texts.person_sentences(name, params, rng))
