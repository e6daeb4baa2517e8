"""The built-in generator stage (``s2c synth``): config, run, one function per sequence.

``run(config, out_dir)`` writes ``out_dir/core4d/`` (laid out like the CORE4D-Real root) and/or
``out_dir/interhuman/`` (the InterHuman root); see ``writers.py`` for the files. Layout rules:

* CORE4D sequence i lives in ``human_object_motions/<DATES[i % 3]>/<i // 3 + 1:03d>``; its
  scenario is ``OBJECT_SCENARIOS[i % len(OBJECT_SCENARIOS)]`` (:func:`core4d_scenario`). Role
  by ``i % 7``: 1 -> test on a seen object (one
  already used in training), 2 -> test on an unseen object (from a held-out set), else train;
  written to the three official list files (entries ``"<date>.<seq>"``). Odd i spell the object
  capitalised in ``object_metadata.json`` (``Box021``), to exercise case-insensitive matching.
* InterHuman sequence i has id ``str(i + 1)``, scenario
  ``PERSON_SCENARIOS[i % len(PERSON_SCENARIOS)]`` (:func:`interhuman_scenario`) and split
  ``INTERHUMAN_SPLIT_PATTERN[i % 10]``; with two or more sequences the last id is also put on
  ``ignore_list.txt`` (its files exist), to exercise the ignore path.

Randomness: every sequence and object mesh draws from its own generator seeded by
``clip_seed(seed, name)``, so the same seed gives byte-identical files.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.datasets.motion import ObjectAsset
from sketch2colab.datasets.shard_folder import atomic_write_bytes, clip_seed
from sketch2colab.datasets.synth.animate import animate_scene
from sketch2colab.datasets.synth.meshes import CATEGORIES, make_object, obj_bytes
from sketch2colab.datasets.synth.scenarios import (OBJECT_SCENARIOS, PERSON_SCENARIOS,
                                                   object_scene, person_scene)
from sketch2colab.datasets.synth.writers import (write_core4d_sequence, write_interhuman_sequence,
                                                 write_json, write_lines)

FORMATS: tuple[str, ...] = ("core4d", "interhuman", "both")
CORE4D_FPS = 15.0
INTERHUMAN_FPS = 30.0
DATES: tuple[str, ...] = ("20231002", "20231003_1", "20231003_2")
INTERHUMAN_SPLIT_PATTERN: tuple[str, ...] = (
    "train", "test", "val", "train", "train", "test", "train", "train", "train", "train")
SEEN_INSTANCES = (21, 7)   # object numbers per category used in training and seen-object tests
UNSEEN_INSTANCE = 42       # object number per category only in unseen-object tests


@dataclass(frozen=True)
class SynthConfig:
    """What ``s2c synth`` generates.

    Attributes:
        clips: sequences per format (>= 1).
        seed: global seed.
        format: ``core4d``, ``interhuman`` or ``both``.
    """

    clips: int = 24
    seed: int = 0
    format: str = "both"

    def __post_init__(self) -> None:
        if not isinstance(self.clips, int) or self.clips < 1:
            raise ConfigError(f"synth: clips must be an integer >= 1, got {self.clips!r}")
        if self.format not in FORMATS:
            raise ConfigError(f"synth: format must be one of {FORMATS}, got {self.format!r}")


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng(clip_seed(seed, name))


def _object_catalogue(seed: int) -> dict[str, ObjectAsset]:
    names = [f"{c}{k:03d}" for c in CATEGORIES for k in (*SEEN_INSTANCES, UNSEEN_INSTANCE)]
    return {n: make_object(n[:-3], n, _rng(seed, f"object/{n}")) for n in names}


def core4d_scenario(index: int) -> str:
    """The scene script of CORE4D sequence ``index`` (module docstring)."""
    return OBJECT_SCENARIOS[index % len(OBJECT_SCENARIOS)]


def interhuman_scenario(index: int) -> str:
    """The scene script of InterHuman sequence ``index`` (module docstring)."""
    return PERSON_SCENARIOS[index % len(PERSON_SCENARIOS)]


def core4d_sequence(config: SynthConfig, root: Path, index: int,
                    objects: dict[str, ObjectAsset], used: list[str]) -> tuple[str, str, str]:
    """Generate and write CORE4D sequence ``index``; returns (``date/seq``, label, role)."""
    date, seq = DATES[index % len(DATES)], f"{index // len(DATES) + 1:03d}"
    rng = _rng(config.seed, f"core4d/{date}/{seq}")
    role = {1: "test_seen", 2: "test_unseen"}.get(index % 7, "train")
    if role == "test_unseen":
        name = f"{CATEGORIES[rng.integers(len(CATEGORIES))]}{UNSEEN_INSTANCE:03d}"
    elif role == "test_seen" and used:
        name = used[int(rng.integers(len(used)))]
    else:
        category = CATEGORIES[rng.integers(len(CATEGORIES))]
        name = f"{category}{SEEN_INSTANCES[int(rng.integers(len(SEEN_INSTANCES)))]:03d}"
        if role == "train" and name not in used:
            used.append(name)
    asset = objects[name]
    scene = animate_scene(object_scene(core4d_scenario(index), rng, CORE4D_FPS, asset))
    spelled = name.capitalize() if index % 2 else name
    write_core4d_sequence(root / "human_object_motions" / date / seq, scene, spelled,
                          f"object_models/{asset.category}/{name}_m.obj", rng)
    return f"{date}/{seq}", scene.script.action, role


def write_core4d(config: SynthConfig, root: Path, progress: tqdm) -> None:
    """All CORE4D sequences, the used meshes, action labels and the official split lists."""
    objects = _object_catalogue(config.seed)
    used: list[str] = []
    labels, roles = {}, {"train": [], "test_seen": [], "test_unseen": []}
    for index in range(config.clips):
        key, label, role = core4d_sequence(config, root, index, objects, used)
        labels[key] = label
        roles[role].append(key.replace("/", "."))
        progress.update(1)
    for asset in objects.values():
        atomic_write_bytes(root / "object_models" / asset.category / f"{asset.name}_m.obj",
                           obj_bytes(asset))
    write_json(root / "action_labels.json", labels)
    write_json(root / "train_sequence_names.json", roles["train"])
    write_json(root / "test_sequence_names_seen_obj.json", roles["test_seen"])
    write_json(root / "test_sequence_names_unseen_obj.json", roles["test_unseen"])


def interhuman_sequence(config: SynthConfig, root: Path, index: int) -> tuple[str, str]:
    """Generate and write InterHuman sequence ``index``; returns (id, split)."""
    seq_id = str(index + 1)
    rng = _rng(config.seed, f"interhuman/{seq_id}")
    scene = animate_scene(person_scene(interhuman_scenario(index), rng, INTERHUMAN_FPS))
    write_interhuman_sequence(root, seq_id, scene, rng)
    return seq_id, INTERHUMAN_SPLIT_PATTERN[index % len(INTERHUMAN_SPLIT_PATTERN)]


def write_interhuman(config: SynthConfig, root: Path, progress: tqdm) -> None:
    """All InterHuman sequences, the split files and the ignore list."""
    splits: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for index in range(config.clips):
        seq_id, split = interhuman_sequence(config, root, index)
        splits[split].append(seq_id)
        progress.update(1)
    for split, ids in splits.items():
        write_lines(root / f"{split}.txt", ids)
    write_lines(root / "ignore_list.txt", [str(config.clips)] if config.clips >= 2 else [])


def run(config: SynthConfig, out_dir: str | Path) -> list[Path]:
    """Generate the dataset(s) under ``out_dir``; returns the roots written."""
    out_dir = Path(out_dir)
    kinds = ("core4d", "interhuman") if config.format == "both" else (config.format,)
    writers = {"core4d": write_core4d, "interhuman": write_interhuman}
    with tqdm(total=config.clips * len(kinds), desc="synth", unit="seq", disable=None) as bar:
        for kind in kinds:
            writers[kind](config, out_dir / kind, bar)
    return [out_dir / kind for kind in kinds]
