"""pipelines/config.py: TOML + --set overrides into frozen dataclasses."""

from dataclasses import dataclass, field

import pytest

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.pipelines.config import config_to_dict, load_config


@dataclass(frozen=True)
class Inner:
    lr: float = 1e-4
    sizes: tuple[int, ...] = (1, 2)

    def __post_init__(self):
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")


@dataclass(frozen=True)
class Outer:
    name: str = "tiny"
    steps: int = 10
    train: Inner = field(default_factory=Inner)


def test_file_then_overrides(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('name = "paper"\n[train]\nlr = 2\nsizes = [4, 8]\n')
    cfg = load_config(Outer, path, ["steps=5", "train.lr=3e-4"])
    assert cfg == Outer(name="paper", steps=5, train=Inner(lr=3e-4, sizes=(4, 8)))
    assert isinstance(cfg.train.lr, float) and isinstance(cfg.train.sizes, tuple)
    assert config_to_dict(cfg) == {"name": "paper", "steps": 5, "train": {"lr": 3e-4, "sizes": [4, 8]}}


def test_bare_string_override_and_defaults():
    assert load_config(Outer, None, ["name=some/path"]).name == "some/path"
    assert load_config(Outer) == Outer()


@pytest.mark.parametrize("overrides, message", [
    (["train.lrr=1"], "unknown key(s) ['lrr']"),
    (["train.lr=-1"], "lr must be > 0, got -1"),
    (["steps"], "expected key=value"),
    (["steps.x=1"], "'steps' is a value"),
])
def test_errors_name_the_problem(overrides, message):
    with pytest.raises(ConfigError, match=__import__("re").escape(message)):
        load_config(Outer, None, overrides)


def test_missing_and_invalid_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(Outer, tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(Outer, bad)
