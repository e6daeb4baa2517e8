"""CORE4D-Real release facts the loader needs beyond one sequence's files (Supp. S4.1).

**Where the release unpacks.** CORE4D's README lays the download out as
``CORE4D_Real/{object_models, human_object_motions, ..., action_labels.json}`` next to
``CORE4D_Synthetic/``; its V2 update (2024/8/17) ships "updated human motions in
``CORE4D_Real_human_object_motions_v2``". :func:`resolve_core4d_root` accepts, as
``--root``:

1. the ``CORE4D_Real`` folder itself (the one holding ``action_labels.json``);
2. the release folder holding ``CORE4D_Real/``;
3. the motion folder itself (``.../CORE4D_Real/human_object_motions``), read with its
   parent as the root.

Inside the root the sequences are read from ``human_object_motions/<date>/<seq>/``; when
that folder is absent and ``CORE4D_Real_human_object_motions_v2/`` is present, from that
one, with the same per-sequence layout (``docs/file_definitions.md`` documents one
layout; a sequence folder that does not follow it is skipped naming the missing file).
When both are present, ``human_object_motions/`` is read and the other is named in the
notes. A root with none of these raises an error naming what was looked for (and a
``.zip`` of the motion folder still to unpack, if there is one).

**Action labels** (``action_labels.json``: ``{"<date>/<seq>": "<label>"}``). A label is
``<action>[_<modifier>...]``, e.g. ``move1_obs0``, ``raise2_rot_obs1``, ``strike_obs0``
(``obs0/1/3`` name the obstacle setting). The class is the part before the first ``_``
(as in CORE4D's ``FID_score/dataset.py``), with the aliases ``raise1/raise2/raise3 ->
raise`` of ``docs/file_definitions.md`` (which defines all four as "raising the object
together"); a first token that is none of the eight known classes is ``"other"``, as in
that evaluation code (strike, notify, anything new). Note the one difference:
``FID_score/dataset.py`` has no aliases, so *its* class for ``raise2_*`` is "other".
The raw label is kept as the clip's ``text``; no sequence is skipped for its label (a
sequence with no label gets class "other" and empty text, and is counted).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sketch2colab.datasets.errors import InputFormatError

RELEASE_REAL_DIR = "CORE4D_Real"
MOTIONS_DIR = "human_object_motions"
V2_MOTIONS_DIR = "CORE4D_Real_human_object_motions_v2"
MOTIONS_DIRS: tuple[str, ...] = (MOTIONS_DIR, V2_MOTIONS_DIR)  # read in this order
ACTION_LABELS_FILE = "action_labels.json"

ACTION_CLASSES: tuple[str, ...] = (
    "move1", "move2", "raise", "rot", "pass1", "pass2", "join", "leave", "other")
OTHER_ACTION = "other"
ACTION_ALIASES: dict[str, str] = {"raise1": "raise", "raise2": "raise", "raise3": "raise"}
ACTION_RULE = ("class = the label's part before the first '_', with raise1/raise2/raise3 "
               "-> raise (docs/file_definitions.md); any other unknown first token -> other "
               "(as CORE4D's FID_score/dataset.py); the raw label is the clip's text")


def action_class(label: str) -> str:
    """The action class of a raw CORE4D label (module docstring), one of ACTION_CLASSES."""
    token = label.split("_", 1)[0]
    token = ACTION_ALIASES.get(token, token)
    return token if token in ACTION_CLASSES else OTHER_ACTION


def describe_labels(labels: dict[str, str | None]) -> dict:
    """The label -> class mapping of the given sequences, for ``meta/info.json``.

    Args:
        labels: ``{sequence id: raw label, or None when it has none}``.

    Returns:
        ``{"classes", "rule", "labels": {raw: class}, "sequences_per_class": {class: n},
        "other_first_tokens", "unlabelled"}``.
    """
    classes = [OTHER_ACTION if label is None else action_class(label)
               for label in labels.values()]
    raw = sorted({label for label in labels.values() if label is not None})
    others = sorted({label.split("_", 1)[0] for label in raw
                     if action_class(label) == OTHER_ACTION})
    return {"classes": list(ACTION_CLASSES), "rule": ACTION_RULE,
            "labels": {label: action_class(label) for label in raw},
            "sequences_per_class": {c: classes.count(c) for c in ACTION_CLASSES if c in classes},
            "other_first_tokens": others,
            "unlabelled": sum(label is None for label in labels.values())}


@dataclass(frozen=True)
class Core4DLayout:
    """Where one CORE4D-Real release was found.

    Attributes:
        root: the ``CORE4D_Real`` folder (``object_models/``, ``action_labels.json``).
        motions: the folder of ``<date>/<seq>/`` sequence folders.
        notes: what was resolved, in words (empty when ``--root`` was the plain layout).
    """

    root: Path
    motions: Path
    notes: tuple[str, ...] = ()


def _motions_in(root: Path) -> tuple[Path | None, tuple[str, ...]]:
    present = [name for name in MOTIONS_DIRS if (root / name).is_dir()]
    if not present:
        return None, ()
    notes = [] if present[0] == MOTIONS_DIR else [
        f"sequences read from {present[0]}/ (the V2 release's folder name)"]
    notes += [f"{name}/ is also present and was not read; move it away and give "
              f"{present[0]}/ another name to read it instead" for name in present[1:]]
    return root / present[0], tuple(notes)


def resolve_core4d_root(root: str | Path) -> Core4DLayout:
    """Find the CORE4D_Real root and its motion folder from what ``--root`` names.

    Raises:
        InputFormatError: none of the accepted layouts (module docstring) is there.
    """
    given = Path(root)
    candidates = [(given, ()), (given / RELEASE_REAL_DIR,
                                (f"--root is the release folder; read {RELEASE_REAL_DIR}/",))]
    for candidate, why in candidates:
        motions, notes = _motions_in(candidate)
        if motions is not None:
            return Core4DLayout(candidate, motions, why + notes)
    if given.name in MOTIONS_DIRS and given.is_dir():
        return Core4DLayout(given.parent, given, (f"--root is the motion folder {given.name}/; "
                                                  f"read with its parent as the root",))
    zips = sorted(p.name for c, _ in candidates for p in c.glob("*.zip")
                  if p.stem in MOTIONS_DIRS) if given.is_dir() else []
    unzip = f" (found {', '.join(zips)}: unzip it in place first)" if zips else ""
    raise InputFormatError(
        f"{given / MOTIONS_DIR}: folder not found{unzip}; --root must be the "
        f"{RELEASE_REAL_DIR} folder holding {MOTIONS_DIR}/<date>/<seq>/ (or {V2_MOTIONS_DIR}/), "
        f"object_models/ and {ACTION_LABELS_FILE}, or the release folder holding "
        f"{RELEASE_REAL_DIR}/")
