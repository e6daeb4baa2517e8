"""The training-set switch of the Supp. S4.6 baselines: CORE4D-only or the CORE4D + InterHuman union.

The paper trains RetrievAdapt and Sketch2Anim-INT on the union of CORE4D and InterHuman for its
main table (Table 2) and on CORE4D alone for Table S1 ("CORE4D-only"), and on InterHuman alone
for Table S2. One config serves all rows: ``[data]`` lists every motion folder
(``data.motion_dirs``), and the stage's ``training_set`` keeps

    "all"         every configured folder (the union when both datasets are configured)
    "core4d"      the folders ingested from CORE4D-format data (``s2c ingest --source core4d``)
    "interhuman"  the folders ingested from InterHuman-format data

as recorded in each motion folder's ``meta/info.json`` (``config.source``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from sketch2colab.datasets.errors import ConfigError, InputFormatError
from sketch2colab.datasets.shard_folder import read_info
from sketch2colab.pipelines.training.data import DataConfig

TRAINING_SETS = ("all", "core4d", "interhuman")


def motion_folder_source(motion_dir: str) -> str:
    """The dataset format a motion folder was ingested from ("core4d" or "interhuman")."""
    if not Path(motion_dir).is_dir():
        raise InputFormatError(f"{motion_dir}: motion folder not found; run `s2c ingest` first")
    return str(read_info(Path(motion_dir), "motion").config.get("source", ""))


def select_training_set(data: DataConfig, training_set: str, stage: str) -> DataConfig:
    """``data`` restricted to the folders of ``training_set`` (module docstring).

    Raises:
        ConfigError: an unknown set, or no configured folder of that set.
    """
    if training_set not in TRAINING_SETS:
        raise ConfigError(f"{stage}.training_set must be one of {TRAINING_SETS}, got {training_set!r}")
    if training_set == "all":
        return data
    kept = [(m, s) for m, s in data.folders if motion_folder_source(m) == training_set]
    if not kept:
        raise ConfigError(f"{stage}.training_set = {training_set!r}, but none of the motion folders "
                          f"{[m for m, _ in data.folders]} was ingested from {training_set} data; add one "
                          f"to data.motion_dirs or set {stage}.training_set=\"all\"")
    if len(kept) == 1:  # the one-folder form, so `s2c sample` finds data.motion_dir as usual
        return replace(data, motion_dir=kept[0][0], storyboard_dir=kept[0][1], motion_dirs=(), storyboard_dirs=())
    motion, boards = zip(*kept)
    return replace(data, motion_dir="", storyboard_dir="", motion_dirs=tuple(motion),
                   storyboard_dirs=tuple(boards) if all(boards) else ())
