"""Strict JSON types for manifests, summaries and ``--json`` output (one converter for all)."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

from hoflon_cli.errors import HoflonError

__all__ = ["to_jsonable"]


def to_jsonable(obj: Any, where: str = "value", error: type[Exception] = HoflonError) -> Any:
    """Convert ``obj`` into strict JSON types (dict/list/str/int/float/bool/None).

    Dataclasses become dicts, tuples and sets lists, paths strings, numpy scalars and arrays
    Python numbers and lists; non-finite floats become None (JSON has no NaN).

    Raises:
        error: naming ``where`` (e.g. ``config.critic.lr``) for a value JSON cannot hold.
    """
    if obj is None or isinstance(obj, bool | int | str):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        out = {}
        for key, value in obj.items():
            if not isinstance(key, str | int | float | bool):
                raise error(f"{where} has a key of type {type(key).__name__}; use strings")
            out[str(key)] = to_jsonable(value, f"{where}.{key}", error)
        return out
    if isinstance(obj, list | tuple):
        return [to_jsonable(v, f"{where}[{i}]", error) for i, v in enumerate(obj)]
    if isinstance(obj, set | frozenset):
        items = sorted(obj, key=repr)
        return [to_jsonable(v, f"{where}[{i}]", error) for i, v in enumerate(items)]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy arrays and scalars
        return to_jsonable(obj.tolist(), where, error)
    raise error(f"{where} is not JSON-serializable (type {type(obj).__name__})")
