"""The search space of ``hoflon tune``: which ``[control]`` settings vary, and how.

A space is a TOML file whose tables sit where the settings sit in a config file
(``[control.w_ae]``, ``[control.batched.refine_rounds]``), each with a type (float, int,
categorical) and a range or choices; :func:`load_space` checks every name against
:class:`~hoflon_cli.control.config.ControlConfig` and every bound by building the config with
it, so a name the config does not have, a bad type or an empty range fails in one line before
any trial. The shipped spaces are ``hoflon_cli/configs/tune/<plant>.toml``.

Also here: laying a trial's values on the base settings (:func:`apply_settings`) and writing
the chosen settings as a ``[control]`` TOML table that ``hoflon control --config`` reads
(:func:`control_toml`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import types
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import numpy as np

from hoflon_cli.errors import ConfigError, HoflonError
from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "SearchParameter",
    "SearchSpace",
    "load_space",
    "apply_settings",
    "control_toml",
    "file_settings",
    "check_config_path",
    "write_config_file",
]

_SPACE_DIR = Path(__file__).resolve().parent.parent / "configs" / "tune"
_KINDS = ("float", "int", "categorical")
_KEYS = {"float": {"low", "high", "log"}, "int": {"low", "high", "log"}, "categorical": {"choices"}}


@dataclass(frozen=True)
class SearchParameter:
    """One setting the search varies."""

    path: tuple[str, ...]
    """Where it sits in the config file, e.g. ``("control", "batched", "refine_rounds")``."""
    kind: Literal["float", "int", "categorical"]
    """Its type in the search."""
    low: float | int | None = None
    """Lowest value (float and int)."""
    high: float | int | None = None
    """Highest value (float and int), included."""
    log: bool = False
    """Sample on a log scale (float and int; ``low`` must be positive)."""
    choices: tuple[Any, ...] = ()
    """The values a categorical takes."""

    @property
    def name(self) -> str:
        """The dotted name, e.g. ``control.w_ae`` (a column of the trials table)."""
        return ".".join(self.path)

    def distribution(self) -> Any:
        """The Optuna distribution of the parameter."""
        from optuna.distributions import (
            CategoricalDistribution,
            FloatDistribution,
            IntDistribution,
        )

        if self.kind == "float":
            return FloatDistribution(float(self.low), float(self.high), log=self.log)  # type: ignore[arg-type]
        if self.kind == "int":
            return IntDistribution(int(self.low), int(self.high), log=self.log)  # type: ignore[arg-type]
        return CategoricalDistribution(list(self.choices))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description (for the manifest)."""
        out: dict[str, Any] = {"name": self.name, "type": self.kind}
        if self.kind == "categorical":
            out["choices"] = list(self.choices)
        else:
            out.update(low=self.low, high=self.high, log=self.log)
        return out


@dataclass(frozen=True)
class SearchSpace:
    """The parameters of a search, in the order of the file, and the file's text."""

    parameters: tuple[SearchParameter, ...]
    text: str
    """The space file as given (stored in the artifact as ``space.toml``)."""
    source: str
    """Where it came from (a path, or ``<short>`` for a shipped space)."""

    def distributions(self) -> dict[str, Any]:
        """Optuna distributions by parameter name."""
        return {p.name: p.distribution() for p in self.parameters}


def _space_file(space: str | Path | None, plant: PlantDefinition) -> Path:
    if space is None:
        shipped = _SPACE_DIR / f"{plant.short}.toml"
        if not shipped.is_file():
            raise ConfigError(f"no shipped search space for {plant.short}: give --space FILE.toml")
        return shipped
    path = Path(space)
    if path.suffix != ".toml" and (_SPACE_DIR / f"{space}.toml").is_file():
        return _SPACE_DIR / f"{space}.toml"
    return path


def load_space(space: str | Path | None, plant: PlantDefinition, base: Any) -> SearchSpace:
    """Read and check a search space against the base settings' :class:`ControlConfig`.

    ``space`` is a TOML file, a shipped space's name (``poly``, ``paper``) or None (the plant's
    shipped space). Each parameter is a table at the setting's place in a config file::

        [control.w_ae]            # ControlConfig.w_ae
        type = "float"            # float, int or categorical
        low = 10.0
        high = 10000.0
        log = true

        [control.batched.refine_rounds]
        type = "int"
        low = 1
        high = 6

        [control.phi_space]
        type = "categorical"
        choices = ["raw", "scaled"]

    Raises:
        ConfigError: One line naming the problem: an unreadable file, a table other than
            ``[control]``, a setting ``ControlConfig`` does not have, a bad type, a missing or
            empty range, or a bound that is not a valid setting.
    """
    from hoflon_cli.config import read_toml
    from hoflon_cli.control.config import ControlConfig

    path = _space_file(space, plant)
    data = read_toml(path)
    where = path.name
    for key in data:
        if key != "control":
            raise ConfigError(
                f"unknown table [{key}] in {where} (a search space tunes [control] settings)"
            )
    table = data.get("control")
    if not isinstance(table, dict):
        raise ConfigError(f"{where} names no parameter (expected tables such as [control.w_ae])")
    parameters = tuple(_walk(table, ("control",), ControlConfig, where))
    if not parameters:
        raise ConfigError(f"{where} names no parameter (expected tables such as [control.w_ae])")
    for parameter in parameters:
        for value in _extremes(parameter):
            try:
                apply_settings(base, {parameter.name: value})
            except ConfigError as err:
                raise ConfigError(
                    f"'{parameter.name}' = {value!r} in {where} is not a valid setting: {err}"
                ) from None
    if space is None:
        source = plant.short
    elif path.parent == _SPACE_DIR and path.suffix != Path(str(space)).suffix:
        source = str(space)  # a shipped space by its name
    else:
        source = str(path.resolve())  # so the redo command works from any folder
    return SearchSpace(parameters, path.read_text(encoding="utf-8"), source)


def _walk(table: dict[str, Any], path: tuple[str, ...], cls: type, where: str) -> Iterator[Any]:
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key, value in table.items():
        name = ".".join((*path, key))
        if key not in names:
            raise ConfigError(
                f"unknown parameter '{name}' in {where}: {cls.__name__} has no setting "
                f"'{key}' (known: {', '.join(names)})"
            )
        hint = hints[key]
        if not isinstance(value, dict):
            raise ConfigError(
                f"'{name}' in {where} must be a table with a type (float, int or categorical), "
                f"got {type(value).__name__} {value!r}"
            )
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            yield from _walk(value, (*path, key), hint, where)
        else:
            yield _parameter(value, (*path, key), _field_kind(hint), where)


def _field_kind(hint: Any) -> str:
    origin = get_origin(hint)
    if origin in (Union, types.UnionType):
        inner = [a for a in get_args(hint) if a is not type(None)]
        return _field_kind(inner[0]) if len(inner) == 1 else "other"
    if hint is bool:
        return "bool"
    if hint is int:
        return "int"
    if hint is float:
        return "float"
    if origin is Literal or hint is str:
        return "choice"
    return "other"


def _number(value: Any, integer: bool) -> bool:
    if isinstance(value, bool):
        return False
    return isinstance(value, int) if integer else isinstance(value, int | float)


def _parameter(table: dict[str, Any], path: tuple[str, ...], field: str, where: str) -> Any:
    name = ".".join(path)
    kind = table.get("type")
    if kind not in _KINDS:
        raise ConfigError(
            f"bad type {kind!r} for '{name}' in {where} (known: float, int, categorical)"
        )
    extra = set(table) - _KEYS[kind] - {"type"}
    if extra:
        raise ConfigError(f"unknown key '{sorted(extra)[0]}' for {kind} '{name}' in {where}")
    if field == "other":
        raise ConfigError(
            f"'{name}' in {where} cannot be tuned: only numbers, integers, switches and "
            "named choices can (not lists)"
        )
    if kind == "categorical":
        return _categorical(table, path, field, where)
    allowed = {"float": ("float",), "int": ("int", "float")}[kind]
    if field not in allowed:
        hint = {"int": "int", "float": "float"}.get(field, "categorical")
        raise ConfigError(
            f"bad type for '{name}' in {where}: it is a{'n' if hint == 'int' else ''} "
            f'{hint} setting, not {kind} (use type = "{hint}")'
        )
    for bound in ("low", "high"):
        if bound not in table:
            raise ConfigError(f"'{name}' in {where} needs '{bound}'")
        if not _number(table[bound], kind == "int"):
            raise ConfigError(
                f"'{bound}' of '{name}' in {where} must be a{'n integer' if kind == 'int' else ' number'}, "
                f"got {table[bound]!r}"
            )
    low, high, log = table["low"], table["high"], table.get("log", False)
    if not isinstance(log, bool):
        raise ConfigError(f"'log' of '{name}' in {where} must be true or false, got {log!r}")
    if not (math.isfinite(low) and math.isfinite(high)) or not low < high:
        raise ConfigError(
            f"empty range for '{name}' in {where}: low {low!r} must be below high {high!r}"
        )
    if log and low <= 0:
        raise ConfigError(f"'{name}' in {where} has log = true: low must be above 0, got {low!r}")
    if kind == "float":
        low, high = float(low), float(high)
    return SearchParameter(path, kind, low, high, log)


def _categorical(table: dict[str, Any], path: tuple[str, ...], field: str, where: str) -> Any:
    name = ".".join(path)
    choices = table.get("choices")
    if not isinstance(choices, list) or len(choices) < 2:
        raise ConfigError(f"'{name}' in {where} needs at least two 'choices', got {choices!r}")
    for choice in choices:
        if not isinstance(choice, bool | int | float | str):
            raise ConfigError(
                f"the choices of '{name}' in {where} must be numbers, switches or names, "
                f"got {type(choice).__name__} {choice!r}"
            )
    if len({type(c) for c in choices}) != 1 or len(set(choices)) != len(choices):
        raise ConfigError(f"the choices of '{name}' in {where} must be distinct and of one type")
    return SearchParameter(path, "categorical", choices=tuple(choices))


def _extremes(parameter: SearchParameter) -> tuple[Any, ...]:
    if parameter.kind == "categorical":
        return parameter.choices
    return (parameter.low, parameter.high)


def apply_settings(base: Any, values: dict[str, Any]) -> Any:
    """``base`` (a ControlConfig) with ``values`` (dotted names ``control.…``) laid on it.

    Raises:
        ConfigError: A value the config refuses (e.g. a negative weight).
    """
    from hoflon_cli.config import config_to_dict
    from hoflon_cli.control.config import control_config_from_dict

    data = config_to_dict(base)
    for name, value in values.items():
        *tables, key = name.split(".")[1:]
        node = data
        for table in tables:
            node = node[table]
        node[key] = value.item() if isinstance(value, np.generic) else value
    return control_config_from_dict(data)


# ------------------------------------------------------------------------------------ TOML out


def file_settings(settings: Any) -> Any:
    """``settings`` as ``config.toml`` writes them, every setting with a value.

    A settled weight left unset (None: "the transient weight") becomes the value it stands for,
    since TOML cannot say None and a left-out key would let a ``--profile`` or ``--config`` that
    sets it win. The controller behaves the same with either form.
    """
    settled = settings.settled
    return dataclasses.replace(
        settings,
        settled_w_q=settled.w_q,
        settled_w_ae=settled.w_ae,
        settled_w_du=settled.w_du,
    )


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a TOML basic string
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise HoflonError(f"cannot write {value!r} to TOML")  # pragma: no cover - config types only


def control_toml(control: dict[str, Any], header: list[str]) -> str:
    """A ``[control]`` table (nested tables after the keys; None values left out)."""
    lines = [f"# {line}" for line in header]

    def table(name: str, values: dict[str, Any]) -> None:
        lines.append("")
        lines.append(f"[{name}]")
        nested = []
        for key, value in values.items():
            if value is None:
                continue
            if isinstance(value, dict):
                nested.append((key, value))
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        for key, value in nested:
            table(f"{name}.{key}", value)

    table("control", control)
    return "\n".join(lines) + "\n"


def check_config_path(path: Path | None) -> None:
    """Refuse a ``--write-config`` path that cannot be written (before any trial)."""
    if path is None:
        return
    if path.exists() and path.is_dir():
        raise HoflonError(f"--write-config {path} is a directory")
    if not path.parent.is_dir():
        raise HoflonError(f"--write-config: folder '{path.parent}' does not exist")
    if not os.access(path.parent, os.W_OK):
        raise HoflonError(f"--write-config: folder '{path.parent}' is not writable")


def write_config_file(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (a temporary file renamed over it)."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise HoflonError(f"cannot write {path}: {err.strerror or err}") from None
    return path
