"""pipelines/config.py: TOML + --set overrides into frozen dataclasses."""

from dataclasses import dataclass, field
from typing import Mapping

import pytest

from sketch2colab.datasets.errors import ConfigError
from sketch2colab.pipelines.config import config_from_dict, config_to_dict, load_config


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


@dataclass(frozen=True)
class Typed:
    steps: int = 1
    lr: float = 1.0
    amp: bool = True
    name: str = "x"
    pair: tuple[float, float] = (0.0, 1.0)
    sizes: tuple[int, ...] = (1,)
    weights: Mapping[str, float] = field(default_factory=dict)


@pytest.mark.parametrize("override, message", [
    ("steps=ten", "steps: expected an integer, got 'ten'"),
    ("steps=1.5", "steps: expected an integer, got 1.5"),
    ("steps=true", "steps: expected an integer, got True"),
    ("lr=fast", "lr: expected a number, got 'fast'"),
    ("amp=1", "amp: expected true or false, got 1"),
    ("pair=[1, 2, 3]", "pair: expected a list of 2 numbers [a, b], got [1, 2, 3]"),
    ("sizes=256", "sizes: expected a list of integers [a, b, ...], got 256"),
    ("sizes=[256, 'x']", "sizes: expected a list of integers [a, b, ...], got [256, 'x']"),
    ("weights={a = 'b'}", "weights: expected a table of numbers, got {'a': 'b'}"),
])
def test_type_errors_name_the_key_the_type_and_the_value(override, message):
    with pytest.raises(ConfigError) as err:
        load_config(Typed, None, [override])
    assert str(err.value) == message


def test_typed_values_are_coerced_and_strings_keep_the_typed_text(tmp_path):
    cfg = load_config(Typed, None, ["lr=2", "pair=[1, 2]", "sizes=[4, 8]", "name=2024", "weights={a = 1}"])
    assert cfg == Typed(lr=2.0, pair=(1.0, 2.0), sizes=(4, 8), name="2024", weights={"a": 1.0})
    assert isinstance(cfg.lr, float) and isinstance(cfg.pair[0], float) and isinstance(cfg.weights["a"], float)
    assert load_config(Typed, None, ['name="a b"']).name == "a b"  # a TOML string: its value
    path = tmp_path / "c.toml"
    path.write_text("name = 5\n")  # in a file the TOML type is the value's type
    with pytest.raises(ConfigError, match=r"^name: expected a string, got 5$"):
        load_config(Typed, path)


def test_config_from_dict_applies_overrides_to_a_copy():
    from sketch2colab.pipelines.training.stage_student import SamplingDefaults

    stored = config_to_dict(SamplingDefaults())
    cfg = config_from_dict(SamplingDefaults, stored, "sampling", ["guidance.eta_raw=0", "guidance.jacobian=exact",
                                                                  "steps_interhuman=45"])
    assert cfg.guidance.eta_raw == 0.0 and cfg.guidance.jacobian == "exact" and cfg.steps_for("interhuman") == 45
    assert cfg.steps_for("core4d") == 30 and stored["guidance"]["eta_raw"] == 0.5  # the stored dict is untouched
    with pytest.raises(ConfigError, match=r"sampling.guidance: unknown key\(s\) \['warp'\]"):
        config_from_dict(SamplingDefaults, stored, "sampling", ["guidance.warp=1"])
    with pytest.raises(ConfigError, match="w_cnt"):
        config_from_dict(SamplingDefaults, stored, "sampling", ["guidance.w_cnt=0"])
