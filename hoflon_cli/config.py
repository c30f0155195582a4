"""Configuration: frozen dataclasses filled from per-plant TOML defaults and a user's file.

Layers, later ones winning key by key (nested tables merge recursively):

1. the plant's defaults (its definition's ``config_tables()``: for a built-in plant the package
   file ``hoflon_cli/configs/<plant>.toml``), table ``[<section>]``;
2. an optional profile overlay from the same file, ``[profiles.<profile>.<section>]``
   (e.g. ``small``: few trees and epochs, for tests and ``make smoke``);
3. an optional user file, table ``[<section>]`` (the file may hold tables for other commands,
   which are ignored here).

Every layer is checked against the dataclass: an unknown key or a value of the wrong type is a
one-line :class:`~hoflon_cli.errors.ConfigError` naming the key, the table and the file. An int
is accepted for a float field; a bool is never accepted as a number.
"""

from __future__ import annotations

import dataclasses
import sys
import types
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Protocol, TypeVar, Union, get_args, get_origin, get_type_hints

from hoflon_cli.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 needs the tomli backport
    import tomli as tomllib

__all__ = [
    "load_config",
    "config_to_dict",
    "config_from_dict",
    "read_toml",
    "package_defaults",
    "require",
    "merge_tables",
    "ConfigSource",
]

T = TypeVar("T")


class ConfigSource(Protocol):
    """Where a plant's defaults come from: a plant definition (anything with these two)."""

    @property
    def short(self) -> str:
        """The plant's short name (names the defaults in messages)."""
        ...

    def config_tables(self) -> dict[str, Any]:
        """The plant's default tables ([critic], [aae], [iql], [control], [profiles] …)."""
        ...


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning any read or parse failure into a one-line ConfigError."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise ConfigError(f"config file '{path}' does not exist") from None
    except OSError as err:
        raise ConfigError(f"cannot read config file '{path}': {err.strerror or err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"invalid TOML in '{path}': {err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"invalid TOML in '{path}': not UTF-8 text") from None


def package_defaults(name: str) -> dict[str, Any]:
    """The parsed package defaults ``hoflon_cli/configs/<name>.toml`` (a built-in plant's)."""
    resource = resources.files("hoflon_cli").joinpath("configs", f"{name}.toml")
    if not resource.is_file():
        raise ConfigError(f"no default configuration '{name}' in the package")
    try:
        return tomllib.loads(resource.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:  # a packaging bug, still reported in one line
        raise ConfigError(f"invalid TOML in package defaults {name}.toml: {err}") from None


def require(ok: bool, key: str, value: Any, rule: str) -> None:
    """For a config's ``__post_init__``: raise a one-line ConfigError unless ``ok``.

    Example: ``require(0 <= self.gamma <= 1, "gamma", self.gamma, "in [0, 1]")``.
    """
    if not ok:
        raise ConfigError(f"invalid value for '{key}': {value!r} (must be {rule})")


def _table(data: Mapping[str, Any], key: str, where: str) -> dict[str, Any]:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"'{key}' must be a table in {where}, got {type(value).__name__}")
    return value


def load_config(
    cls: type[T],
    plant: ConfigSource,
    section: str,
    path: str | Path | None = None,
    profile: str | None = None,
) -> T:
    """Build config ``cls`` for one plant from its defaults, a profile and a user file.

    Args:
        cls: A frozen dataclass whose fields all have defaults.
        plant: The plant's definition (its ``config_tables()`` are the defaults).
        section: The TOML table to read, e.g. "critic", "aae", "iql".
        path: Optional user TOML file; only its ``[section]`` table is used.
        profile: Optional profile name, e.g. "small".

    Returns:
        An instance of ``cls``.

    Raises:
        ConfigError: Unknown key, wrong type, unknown profile, unreadable or invalid TOML.
    """
    defaults = plant.config_tables()
    source = f"{plant.short}.toml"
    merged = _check_layer(cls, _table(defaults, section, source), section, source)
    if profile is not None:
        profiles = _table(defaults, "profiles", source)
        if profile not in profiles:
            known = ", ".join(sorted(profiles)) or "none"
            raise ConfigError(f"unknown profile '{profile}' (known: {known})")
        where = f"profile '{profile}' of {source}"
        layer = _table(_table(profiles, profile, source), section, where)
        merged = merge_tables(merged, _check_layer(cls, layer, section, where))
    if path is not None:
        user = read_toml(path)
        where = Path(path).name
        merged = merge_tables(
            merged, _check_layer(cls, _table(user, section, where), section, where)
        )
    try:
        return _build(cls, merged)
    except ConfigError as err:  # a range check in __post_init__: say which table it concerns
        raise ConfigError(f"{err} in [{section}]") from None


def config_from_dict(cls: type[T], data: Mapping[str, Any], source: str = "saved config") -> T:
    """Rebuild a config from :func:`config_to_dict` output, with the same checks as a file."""
    return _build(cls, _check_layer(cls, dict(data), cls.__name__, source))


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON/TOML-able dict of a config dataclass (tuples become lists, nested stay nested)."""

    def convert(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [convert(v) for v in value]
        return value

    return convert(config)


# ------------------------------------------------------------------------------------ internals


def merge_tables(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` laid on ``base`` key by key, nested tables merged (how config layers combine)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = value
    return out


def _check_layer(cls: type, layer: dict[str, Any], section: str, where: str) -> dict[str, Any]:
    """Validate one layer against ``cls``; returns it with values converted (int->float, list->tuple)."""
    hints = get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, Any] = {}
    for key, value in layer.items():
        if key not in names:
            raise ConfigError(f"unknown key '{key}' in [{section}] of {where}")
        kind = hints[key]
        if _is_dataclass_type(kind):
            if not isinstance(value, dict):
                raise ConfigError(
                    f"wrong type for '{key}' in [{section}] of {where}: "
                    f"expected a table, got {_type_name(value)}"
                )
            out[key] = _check_layer(kind, value, f"{section}.{key}", where)
        else:
            out[key] = _convert(value, kind, key, section, where)
    return out


def _build(cls: type[T], values: dict[str, Any]) -> T:
    hints = get_type_hints(cls)
    kwargs = {}
    for key, value in values.items():
        kwargs[key] = _build(hints[key], value) if _is_dataclass_type(hints[key]) else value
    return cls(**kwargs)


def _is_dataclass_type(kind: Any) -> bool:
    return isinstance(kind, type) and dataclasses.is_dataclass(kind)


def _type_name(value: Any) -> str:
    return {bool: "bool", int: "int", float: "float", str: "str", list: "array", dict: "table"}.get(
        type(value), type(value).__name__
    )


def _expected(kind: Any) -> str:
    origin = get_origin(kind)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(kind))
    if origin in (Union, types.UnionType):
        return " or ".join(_expected(a) for a in get_args(kind) if a is not type(None))
    if origin in (tuple, list):
        return f"array of {_expected(get_args(kind)[0])}"
    return getattr(kind, "__name__", str(kind))


def _convert(value: Any, kind: Any, key: str, section: str, where: str) -> Any:
    converted = _try_convert(value, kind)
    if converted is _INVALID:
        raise ConfigError(
            f"wrong type for '{key}' in [{section}] of {where}: "
            f"expected {_expected(kind)}, got {_type_name(value)} {value!r}"
        )
    return converted


_INVALID = object()


def _try_convert(value: Any, kind: Any) -> Any:
    origin = get_origin(kind)
    if kind is Any:
        return value
    if origin is Literal:
        return value if value in get_args(kind) and not isinstance(value, bool) else _INVALID
    if origin in (Union, types.UnionType):
        for arg in get_args(kind):
            if arg is type(None):
                continue
            converted = _try_convert(value, arg)
            if converted is not _INVALID:
                return converted
        return _INVALID
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            return _INVALID
        item_kind = get_args(kind)[0]
        items = [_try_convert(v, item_kind) for v in value]
        if any(item is _INVALID for item in items):
            return _INVALID
        return tuple(items) if origin is tuple else items
    if kind is bool:
        return value if isinstance(value, bool) else _INVALID
    if isinstance(value, bool):  # bool is an int subclass: never accept it as a number
        return _INVALID
    if kind is float:
        return float(value) if isinstance(value, int | float) else _INVALID
    if kind is int:
        return value if isinstance(value, int) else _INVALID
    if kind is str:
        return value if isinstance(value, str) else _INVALID
    return value if isinstance(value, kind) else _INVALID
