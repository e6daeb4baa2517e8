"""CORE4D-Real release rules: action labels -> classes (never a skip), release folder names."""

from __future__ import annotations

import json
import shutil

import pytest
from factories import write_core4d_root

from sketch2colab.datasets.core4d import Core4DSource
from sketch2colab.datasets.core4d_release import (ACTION_CLASSES, V2_MOTIONS_DIR, action_class,
                                                  resolve_core4d_root)
from sketch2colab.datasets.errors import InputFormatError

IDS = ("20231002/004", "20231002/005", "20231003_1/tst", "20231003_1/000")


@pytest.mark.parametrize("label, expected", [
    # every action annotation of CORE4D's docs/file_definitions.md, with obstacle tags
    ("move1_obs0", "move1"), ("move2_obs3", "move2"), ("raise_obs1", "raise"),
    ("raise1_obs0", "raise"), ("raise2_obs1", "raise"), ("raise3", "raise"),
    ("rot_obs0", "rot"), ("raise_rot_obs0", "raise"), ("raise2_rot_obs1", "raise"),
    ("pass1_obs0", "pass1"), ("pass2", "pass2"), ("join_obs1", "join"), ("leave_obs3", "leave"),
    ("strike_obs0", "other"), ("notify_obs1", "other"),
    # anything else CORE4D's FID_score/dataset.py would also put in its "other" class
    ("", "other"), ("_obs0", "other"), ("dance", "other"), ("Move1_obs0", "other"),
    ("raise4_obs0", "other"), ("other_obs0", "other"),
])
def test_action_class_of_real_labels(label, expected):
    assert action_class(label) == expected
    assert expected in ACTION_CLASSES


def test_every_sequence_is_ingested_whatever_its_label(tmp_path):
    root = tmp_path / "CORE4D_Real"
    write_core4d_root(root, sequence_ids=IDS)
    labels = {IDS[0]: "raise2_rot_obs1", IDS[1]: "strike_obs0", IDS[2]: "notify"}  # IDS[3]: none
    (root / "action_labels.json").write_text(json.dumps(labels))
    source = Core4DSource(root)
    assert source.sequence_ids() == sorted(IDS) and source.scan_skips() == []
    got = {sid: (source.load_sequence(sid).action, source.load_sequence(sid).text) for sid in IDS}
    assert got == {IDS[0]: ("raise", "raise2_rot_obs1"), IDS[1]: ("other", "strike_obs0"),
                   IDS[2]: ("other", "notify"), IDS[3]: ("other", "")}
    actions = source.describe()["actions"]
    assert actions["labels"] == {"notify": "other", "raise2_rot_obs1": "raise",
                                 "strike_obs0": "other"}
    assert actions["other_first_tokens"] == ["notify", "strike"]
    assert actions["sequences_per_class"] == {"raise": 1, "other": 3}
    assert actions["unlabelled"] == 1 and actions["classes"] == list(ACTION_CLASSES)
    assert "raise1/raise2/raise3" in actions["rule"]


def test_labels_file_still_required_and_well_formed(tmp_path):
    write_core4d_root(tmp_path, sequence_ids=IDS[:1])
    (tmp_path / "action_labels.json").write_text(json.dumps({IDS[0]: 3}))
    with pytest.raises(InputFormatError, match="action_labels.json: expected a JSON object"):
        Core4DSource(tmp_path)
    (tmp_path / "action_labels.json").unlink()
    with pytest.raises(InputFormatError, match="action_labels.json: action labels not found"):
        Core4DSource(tmp_path)


def _release(tmp_path):
    """<tmp>/CORE4D/CORE4D_Real/... as CORE4D's README lays the download out."""
    real = tmp_path / "CORE4D" / "CORE4D_Real"
    write_core4d_root(real, sequence_ids=IDS[:2])
    return real


def test_root_may_be_the_release_folder_or_the_motion_folder(tmp_path):
    real = _release(tmp_path)
    plain = Core4DSource(real)
    for given, note in ((real.parent, "--root is the release folder; read CORE4D_Real/"),
                        (real / "human_object_motions", "--root is the motion folder")):
        source = Core4DSource(given)
        assert source.root == real and source.sequence_ids() == plain.sequence_ids()
        assert note in source.describe()["notes"][0]
    assert plain.describe()["notes"] == [] and plain.describe()["motions_dir"] == (
        "human_object_motions")


def test_v2_motion_folder_name_is_read(tmp_path):
    real = _release(tmp_path)
    (real / "human_object_motions").rename(real / V2_MOTIONS_DIR)
    for given in (real, real.parent, real / V2_MOTIONS_DIR):
        source = Core4DSource(given)
        assert source.sequence_ids() == sorted(IDS[:2])
        assert source.describe()["motions_dir"] == V2_MOTIONS_DIR
        assert source.load_sequence(IDS[0]).num_frames == 6


def test_both_motion_folders_read_the_documented_one_and_say_so(tmp_path):
    real = _release(tmp_path)
    shutil.copytree(real / "human_object_motions" / "20231002" / "004",
                    real / V2_MOTIONS_DIR / "20231009" / "001")
    source = Core4DSource(real)
    assert source.sequence_ids() == sorted(IDS[:2])
    notes = source.describe()["notes"]
    assert len(notes) == 1 and f"{V2_MOTIONS_DIR}/ is also present and was not read" in notes[0]


def test_missing_motion_folder_names_what_was_looked_for(tmp_path):
    with pytest.raises(InputFormatError) as info:
        resolve_core4d_root(tmp_path / "nowhere")
    message = str(info.value)
    assert message.startswith(f"{tmp_path / 'nowhere' / 'human_object_motions'}: folder not found")
    assert V2_MOTIONS_DIR in message and "CORE4D_Real" in message and "\n" not in message
    (tmp_path / "CORE4D_Real").mkdir()
    (tmp_path / "CORE4D_Real" / "human_object_motions.zip").write_bytes(b"PK")
    with pytest.raises(InputFormatError, match=r"found human_object_motions.zip: unzip it"):
        Core4DSource(tmp_path)
