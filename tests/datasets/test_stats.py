"""meta/stats.json: hand-computed statistics and one-line errors for a damaged file."""

from __future__ import annotations

import numpy as np
import pytest

from sketch2colab.datasets.errors import InputFormatError
from sketch2colab.datasets.shard_folder import STATS_PATH, atomic_write_json
from sketch2colab.datasets.stats import MIN_STD, compute_motion_stats, load_motion_stats


def _batch(positions: np.ndarray) -> dict:
    b, h, n = positions.shape[:3]
    return {"positions": positions, "rotations_6d": np.zeros((b, h, n, 22, 6)),
            "object_poses": np.zeros((b, 0, n, 7)), "object_anchors": np.zeros((b, 0, n, 0, 3))}


def test_hand_computed_mean_std_and_person_only_round_trip(tmp_path):
    pos = np.zeros((2, 1, 2, 22, 3))
    pos[0, 0, :, 0, 0] = [1.0, 3.0]   # joint 0, x: samples 1, 3, 5, 7 -> mean 4, std sqrt(5)
    pos[1, 0, :, 0, 0] = [5.0, 7.0]
    stats = compute_motion_stats([_batch(pos)])
    assert stats["num_clips"] == 2 and stats["channels"]["object_poses"]["count"] == 0
    atomic_write_json(tmp_path / STATS_PATH, stats)
    loaded = load_motion_stats(tmp_path)
    assert set(loaded) == {"positions", "rotations_6d", "velocities"}  # no object channels
    mean, std = loaded["positions"]
    assert mean[0, 0] == pytest.approx(4.0) and std[0, 0] == pytest.approx(np.sqrt(5.0))
    assert std[0, 1] == pytest.approx(MIN_STD)  # constant channel, clamped
    assert loaded["velocities"][0][0, 0] == pytest.approx(2.0)  # 3 - 1 and 7 - 5


@pytest.mark.parametrize("content, message", [
    (None, "stats.json: missing; re-run `s2c ingest`"),
    ("{not json", "not a valid stats.json"),
    ('{"split": "train"}', "KeyError: 'channels'"),
    ('{"channels": {"positions": {"count": 4, "std": [1.0]}}}', "KeyError: 'mean'"),
    ('{"channels": {"positions": [1, 2]}}', "AttributeError"),
    ('{"channels": {"positions": {"count": 4, "mean": [[1.0], [2.0, 3.0]], "std": [1.0]}}}',
     "ValueError"),
    ('{"channels": {"positions": {"count": 4, "mean": [1.0, 2.0], "std": [1.0]}}}',
     "mean and std shapes differ"),
])
def test_damaged_stats_json_is_a_one_line_error(tmp_path, content, message):
    if content is not None:
        (tmp_path / "meta").mkdir()
        (tmp_path / STATS_PATH).write_text(content)
    with pytest.raises(InputFormatError, match=message) as err:
        load_motion_stats(tmp_path)
    assert str(err.value).startswith(str(tmp_path / STATS_PATH)) and "\n" not in str(err.value)
