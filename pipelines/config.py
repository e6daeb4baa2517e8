"""TOML configs into frozen dataclasses (STYLE.md rule 2).

``load_config(Cls, "configs/tiny.toml", ["train.lr=3e-4", "data.motion_dir=out/motion"])``
builds ``Cls`` (a frozen dataclass, possibly nesting other dataclasses) from the file, then
applies ``--set a.b=value`` overrides. Values are parsed as TOML literals (``3e-4``,
``true``, ``[1, 2]``, ``"x"``), falling back to a plain string. Unknown keys raise
:class:`ConfigError` listing the valid ones; each dataclass validates itself in
``__post_init__``.

The repository's ``configs/`` folder installs as the data package ``sketch2colab.configs``,
so a bare name (``tiny``, ``paper.toml``) that is not a file on disk resolves to the bundled
copy (:func:`resolve_config_path`) — ``s2c train vqvae --config tiny`` works from any folder.
"""

from __future__ import annotations

import collections.abc
import copy
import dataclasses
import sys
import typing
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from sketch2colab.datasets.errors import ConfigError

T = TypeVar("T")


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _unquoted(text: str) -> str:
    """The string an override's text means for a string field: a TOML string literal's
    value (``"a b"`` -> ``a b``), else the text itself."""
    value = _parse_value(text)
    return value if isinstance(value, str) else text


def _set_nested(tree: dict, dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    node = tree
    for key in parents:
        node = node.setdefault(key, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {dotted}: {key!r} is a value, not a section")
    node[leaf] = value


# How a value of each scalar field type is named in messages: (one, several).
_SCALAR_NAMES = {bool: ("true or false", "booleans"), int: ("an integer", "integers"),
                 float: ("a number", "numbers"), str: ("a string", "strings")}


def _describe(hint: Any) -> str:
    """A reader's name of a field type: ``an integer``, ``a list of 2 numbers [a, b]`` ..."""
    if hint in _SCALAR_NAMES:
        return _SCALAR_NAMES[hint][0]
    args = typing.get_args(hint)
    if hint is tuple or typing.get_origin(hint) is tuple:
        items = set(args) - {Ellipsis}
        kind = _SCALAR_NAMES[next(iter(items))][1] if len(items) == 1 and items <= set(_SCALAR_NAMES) else "values"
        if not args or args[-1] is Ellipsis:
            return f"a list of {kind} [a, b, ...]"
        return f"a list of {len(args)} {kind} [{', '.join('abcdefgh'[:len(args)])}]"
    if _is_mapping(hint):
        return "a table" + (f" of {_SCALAR_NAMES.get(args[1], ('', 'values'))[1]}" if len(args) == 2 else "")
    return getattr(hint, "__name__", str(hint))


def _is_mapping(hint: Any) -> bool:
    return hint is dict or typing.get_origin(hint) in (dict, collections.abc.Mapping)


class _WrongType(Exception):
    """A value that does not fit its field's type (turned into a ConfigError by :func:`_build`)."""


def _coerce(hint: Any, value: Any) -> Any:
    """``value`` as a value of ``hint``: lists become tuples, integers become floats where a
    float is expected; anything else that does not fit raises :class:`_WrongType`.

    Types other than scalars, tuples and mappings pass through (``__post_init__`` checks them).
    """
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint in _SCALAR_NAMES:  # bool is an int to Python, not to a config
        if not isinstance(value, hint) or (hint is not bool and isinstance(value, bool)):
            raise _WrongType
        return value
    args = typing.get_args(hint)
    if hint is tuple or typing.get_origin(hint) is tuple:
        if not isinstance(value, (list, tuple)):
            raise _WrongType
        if not args:
            return tuple(value)
        if args[-1] is Ellipsis:
            return tuple(_coerce(args[0], v) for v in value)
        if len(value) != len(args):
            raise _WrongType
        return tuple(_coerce(a, v) for a, v in zip(args, value))
    if _is_mapping(hint):
        if not isinstance(value, dict):
            raise _WrongType
        return {k: _coerce(args[1], v) for k, v in value.items()} if len(args) == 2 else value
    return value


def _build(cls: type, values: dict, where: str, typed: Mapping[str, str]) -> Any:
    """``cls`` from a TOML table; ``typed`` holds the raw ``--set`` text by dotted key (a string
    field takes the text as typed: ``--set data.motion_dir=2024`` is the folder "2024")."""
    if not isinstance(values, dict):
        raise ConfigError(f"{where or 'config'}: expected a table, got {values!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{where or 'config'}: unknown key(s) {unknown}; valid keys: {sorted(fields)}")
    kwargs = {}
    for name, value in values.items():
        hint = hints[name]
        key = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, key, typed)
            continue
        if isinstance(value, dict) and not _is_mapping(hint):
            raise ConfigError(f"{key}: {name!r} is a value, not a section")
        if hint is str and key in typed:
            value = typed[key]
        try:
            kwargs[name] = _coerce(hint, value)
        except _WrongType:
            raise ConfigError(f"{key}: expected {_describe(hint)}, got {value!r}") from None
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where or 'config'}: {err}") from None


def bundled_configs() -> list[str]:
    """Names of the configs shipped in ``sketch2colab.configs`` (``configs/`` in the repo)."""
    return sorted(p.name[:-5] for p in resources.files("sketch2colab.configs").iterdir()
                  if p.name.endswith(".toml"))


def resolve_config_path(path: str | Path) -> Path:
    """``path`` if it is a file, else the bundled config of that name (``tiny``, ``paper.toml``)."""
    path = Path(path)
    if path.is_file():
        return path
    name = path.name[:-5] if path.name.endswith(".toml") else path.name
    if path.parent == Path(".") and name in bundled_configs():
        with resources.as_file(resources.files("sketch2colab.configs") / f"{name}.toml") as found:
            return Path(found)
    raise ConfigError(f"{path}: config file not found (bundled configs: {', '.join(bundled_configs())})")


def _apply_overrides(tree: dict, overrides: Sequence[str], where: str = "") -> dict[str, str]:
    """Set each ``key=value`` of ``overrides`` in ``tree`` (keys relative to the section
    ``where``); returns the raw text by full dotted key (see :func:`_build`)."""
    typed: dict[str, str] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        _set_nested(tree, key.strip(), _parse_value(text.strip()))
        typed[f"{where}.{key.strip()}" if where else key.strip()] = _unquoted(text.strip())
    return typed


def load_config(cls: type[T], path: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Build the frozen dataclass ``cls`` from a TOML file and ``key=value`` overrides."""
    tree: dict = {}
    if path is not None:
        path = resolve_config_path(path)
        try:
            tree = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{path}: invalid TOML ({err})") from None
    typed = _apply_overrides(tree, overrides)
    return _build(cls, tree, "", typed)


def config_to_dict(cfg: Any) -> dict:
    """A JSON/TOML-friendly dict of a (nested) config dataclass."""
    def plain(v: Any) -> Any:
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v
    return {k: plain(v) for k, v in dataclasses.asdict(cfg).items()}


def config_from_dict(cls: type[T], values: dict, where: str = "", overrides: Sequence[str] = ()) -> T:
    """Inverse of :func:`config_to_dict`: rebuild a (nested) config dataclass, validated.

    ``overrides`` are ``key=value`` texts as ``--set`` takes them, keys relative to this
    section (``guidance.eta_raw=0`` for a ``sampling`` table), applied to a copy of ``values``.
    """
    tree = copy.deepcopy(values)
    return _build(cls, tree, where, _apply_overrides(tree, overrides, where))
