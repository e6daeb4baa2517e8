"""Per-frame interaction phase labels: the generator's one sidecar file.

Neither CORE4D nor InterHuman has per-frame phases; the built-in generator writes them next
to each sequence so the CTMC stages (Supp. S2.6: approach/withdraw, contact/release,
hold/carry) have ground truth on synthetic data. Paths:

    CORE4D:     <root>/human_object_motions/<date>/<seq>/phase_labels.json
    InterHuman: <root>/phase_labels/<id>.json

File content (JSON)::

    {"states": ["approach", "contact", "hold"], "fps": 15.0,
     "person1": [0, 0, 1, 2, ...], "person2": [...]}      # one state index per frame

Per person and frame: ``approach`` while no hand is on its target (weight 0), ``hold`` while a
hand is fully on it (weight 1: gripping the object, or the handshake), ``contact`` in between
(reaching or letting go).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sketch2colab.datasets.errors import InputFormatError

PHASE_STATES: tuple[str, ...] = ("approach", "contact", "hold")
CORE4D_PHASE_FILE = "phase_labels.json"
INTERHUMAN_PHASE_DIR = "phase_labels"


def phases_from_weights(weights: np.ndarray) -> np.ndarray:
    """(2, N) hand weights in [0, 1] -> (N,) int8 state indices into :data:`PHASE_STATES`."""
    top = weights.max(axis=0)
    return np.where(top <= 0.0, 0, np.where(top >= 1.0 - 1e-9, 2, 1)).astype(np.int8)


def phase_labels_json(phases: np.ndarray, fps: float) -> dict:
    """The sidecar content for (H, N) per-person phases."""
    out: dict = {"states": list(PHASE_STATES), "fps": float(fps)}
    for h, person in enumerate(phases):
        out[f"person{h + 1}"] = [int(v) for v in person]
    return out


def read_phase_labels(path: str | Path) -> np.ndarray:
    """Read a sidecar -> (H, N) int8 state indices. Raises InputFormatError if malformed."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        people = [np.asarray(data[f"person{h}"], np.int8) for h in (1, 2)]
        if list(data["states"]) != list(PHASE_STATES):
            raise ValueError(f"states {data['states']} != {list(PHASE_STATES)}")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputFormatError(f"{path}: not a phase-label file ({err}); regenerate it with "
                               "`s2c synth`") from err
    if people[0].shape != people[1].shape or people[0].min(initial=0) < 0 or \
            max(p.max(initial=0) for p in people) >= len(PHASE_STATES):
        raise InputFormatError(f"{path}: phase labels have mismatched lengths or bad values")
    return np.stack(people)
