"""The tag map: which OPC UA node carries each of a plant's signals, in which unit, within which bounds.

A control system publishes its tags in physical units under node ids of its own. The tag map
(TOML) says, for one plant::

    [tags]
    plant = "polymerization-cstr"      # the plant it belongs to (checked against --plant)

    [trigger]                          # changes once per sample: the service decides on a change
    node = "ns=2;s=poly.sample"
    kind = "counter"                   # "counter" (value), "timestamp" (source timestamp) or
                                       # "clock" (no node: the service samples on its own clock)
    [heartbeat]                        # optional: the plant's own heartbeat counter
    node = "ns=2;s=poly.heartbeat"
    timeout_samples = 2.0              # unchanged this many samples (or the trigger overdue
                                       # by this many periods): the plant's heartbeat stopped
    [enable]                           # optional: the operator's switch (Boolean)
    node = "ns=2;s=poly.hoflon.enable"
    [status]                           # optional, each: what the service publishes
    mode = "..."                       # "control/hoflon", "control/fallback", "shadow/..."
    heartbeat = "..."                  # the service's counter, +1 per served sample
    phi_lat = "..."                    # φ_lat of the chosen action
    q_hat = "..."                      # Q̂ of the chosen action
    reason = "..."                     # reason of the last hand-back to the fallback
    sample = "..."                     # the trigger value the last write belongs to
    [service]
    frozen_after = 3                   # a value unchanged this many samples is stale (0: off)
    late_fraction = 0.8                # a sample decided later than this part of the period is late
    [supervisor]                       # SupervisorConfig, except move_limit (per MV, below)
    stale_samples = 3.0
    [signals.T]                        # a measurement: node, unit, physical bounds (required)
    node = "ns=2;s=poly.T"
    unit = "K"
    low = 250.0
    high = 450.0
    [signals.u_Tc]                     # a manipulated variable: the plant's action box applies
    node = "ns=2;s=poly.u_Tc"          # written (and read back as the value in place)
    readback = "..."                   # optional: where the value in place is read instead
    unit = "K"
    recommendation = "..."             # optional: where shadow mode publishes its move
    move_limit = 12.0                  # optional: largest change per sample, physical units

Every signal of the plant must be mapped, with the plant's own unit; a problem is one line
naming the file, the table and the key. A plant description may carry the same tables under
``[opcua]``; the built-in plants ship theirs as ``hoflon_cli/configs/tags/<short>.toml``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hoflon_cli.live import LiveError

if TYPE_CHECKING:
    from hoflon_cli.control.supervisor import SupervisorConfig
    from hoflon_cli.plants.definition import PlantDefinition

__all__ = [
    "Tag",
    "TagMap",
    "TRIGGER_KINDS",
    "STATUS_TAGS",
    "parse_tag_map",
    "load_tag_map",
    "plant_tag_map",
]

TRIGGER_KINDS = ("counter", "timestamp", "clock")
"""How the plant says a new sample is there."""
STATUS_TAGS = ("mode", "heartbeat", "phi_lat", "q_hat", "reason", "sample")
"""What the service may publish, every sample."""
_TABLES = ("tags", "trigger", "heartbeat", "enable", "status", "service", "supervisor", "signals")


@dataclass(frozen=True)
class Tag:
    """One plant signal on the wire (physical units)."""

    signal: str
    """The plant's signal name."""
    node: str
    """Node id (e.g. ``ns=2;s=poly.T``): read for a measurement, written for an MV."""
    unit: str
    """Physical unit (equal to the plant's)."""
    manipulated: bool = False
    """True for a manipulated variable."""
    low: float | None = None
    """Lowest plausible physical value (measurements)."""
    high: float | None = None
    """Highest plausible physical value (measurements)."""
    readback: str = ""
    """MVs: where the value in place is read (default: ``node``)."""
    recommendation: str = ""
    """MVs: where shadow mode publishes its move ("" : nowhere)."""
    move_limit: float | None = None
    """MVs: largest change per sample, physical units (None: the whole range)."""

    @property
    def read_node(self) -> str:
        """The node read every sample (the measurement, or the MV's value in place)."""
        return self.readback or self.node


@dataclass(frozen=True)
class TagMap:
    """A checked tag map of one plant (module docstring)."""

    plant: str
    """The plant id."""
    measurements: tuple[Tag, ...]
    """One per observation, in the plant's observation order."""
    actions: tuple[Tag, ...]
    """One per MV, in the plant's action order."""
    trigger: str = ""
    """The trigger node ("" with ``trigger_kind`` clock)."""
    trigger_kind: str = "counter"
    """One of :data:`TRIGGER_KINDS`."""
    heartbeat: str = ""
    """The plant's heartbeat node ("" : the trigger is the heartbeat)."""
    heartbeat_timeout: float = 2.0
    """Sampling periods without a heartbeat change before it counts as stopped."""
    enable: str = ""
    """The operator's enable node ("" : always enabled)."""
    status: Mapping[str, str] = field(default_factory=dict)
    """Published status tags: name (one of :data:`STATUS_TAGS`) -> node."""
    frozen_after: int = 0
    """Samples a measurement may keep exactly the same value before it counts as stale (0: off)."""
    late_fraction: float = 0.8
    """A sample decided later than this fraction of the period after its trigger is late."""
    supervisor: Any = None
    """The :class:`~hoflon_cli.control.supervisor.SupervisorConfig` (move limits scaled)."""
    source: str = "tag map"
    """Where it was read from, for messages."""
    raw: Mapping[str, Any] = field(default_factory=dict)
    """The parsed tables as given (kept in the session artifact's config)."""

    def nodes(self) -> list[str]:
        """Every node the service touches (for the check that they exist)."""
        out = [t.read_node for t in self.measurements + self.actions]
        out += [t.node for t in self.actions if t.readback]
        out += [t.recommendation for t in self.actions if t.recommendation]
        out += [n for n in (self.trigger, self.heartbeat, self.enable) if n]
        out += list(self.status.values())
        return list(dict.fromkeys(out))

    def observation_bounds(self, plant: PlantDefinition) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) scaled bounds of the observations, for the supervisor."""
        signals = plant.spec.observations
        low = np.array(
            [s.to_scaled(t.low) for s, t in zip(signals, self.measurements, strict=True)]
        )
        high = np.array(
            [s.to_scaled(t.high) for s, t in zip(signals, self.measurements, strict=True)]
        )
        return np.minimum(low, high), np.maximum(low, high)  # a negative scale swaps them


class _Table:
    """Typed access to one table of a tag map; each problem a one-line LiveError."""

    def __init__(self, data: Any, where: str, source: str) -> None:
        if not isinstance(data, Mapping):
            raise LiveError(f"{source}: [{where}] must be a table")
        self.data, self.where, self.source, self.used = data, where, source, set()

    def fail(self, key: str, rule: str) -> LiveError:
        return LiveError(f"{self.source}: '{key}' in [{self.where}] {rule}")

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = None) -> Any:
        self.used.add(key)
        if key not in self.data:
            return default
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if isinstance(value, bool) and bool not in kinds:
            raise self.fail(key, f"must be a {kinds[0].__name__}, not {value!r}")
        if not isinstance(value, kinds):
            raise self.fail(key, f"must be a {kinds[0].__name__}, not {value!r}")
        if isinstance(value, float | int) and not isinstance(value, bool):
            if not math.isfinite(value) and key not in ("phi_threshold",):
                raise self.fail(key, "must be finite")
            return float(value) if float in kinds else value
        return value

    def node(self, key: str, required: bool = False) -> str:
        value = self.get(key, str, "")
        if required and not value:
            raise self.fail(key, "is required (a node id such as 'ns=2;s=plant.tag')")
        if value and not _looks_like_node_id(value):
            raise self.fail(key, f"is not an OPC UA node id: {value!r} (e.g. 'ns=2;s=plant.tag')")
        return value

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise LiveError(f"{self.source}: unknown key '{unknown[0]}' in [{self.where}]")


def _looks_like_node_id(text: str) -> bool:
    """Syntax only (``ns=<n>;`` or ``nsu=<uri>;`` then ``i=``/``s=``/``g=``/``b=``)."""
    parts = text.split(";")
    head = parts[-1]
    if len(parts) > 2 or head[:2] not in ("i=", "s=", "g=", "b=") or len(head) < 3:
        return False
    if len(parts) == 2:
        ns = parts[0]
        return (ns.startswith("ns=") and ns[3:].isdigit()) or ns.startswith("nsu=")
    return True


def _signal_tag(plant: PlantDefinition, name: str, table: Any, source: str) -> Tag:
    spec = plant.spec
    r = _Table(table, f"signals.{name}", source)
    manipulated = name in spec.action_names
    signal = spec.signal(name)
    unit = r.get("unit", str, None)
    if unit is None:
        raise r.fail("unit", f"is required (the plant's unit of {name} is '{signal.unit}')")
    if unit.strip() != signal.unit:
        raise r.fail("unit", f"'{unit}' contradicts the plant's unit of {name}, '{signal.unit}'")
    low, high = r.get("low", float), r.get("high", float)
    if manipulated and (low is not None or high is not None):
        raise r.fail(
            "low" if low is not None else "high",
            f"is not allowed: an MV's bounds are the plant's action box "
            f"[{signal.physical_low:g}, {signal.physical_high:g}] {signal.unit}",
        )
    if not manipulated and (low is None or high is None):
        raise r.fail("low" if low is None else "high", "is required (physical bounds)")
    if not manipulated and not low < high:
        raise r.fail("low", f"must be below high ({low:g} >= {high:g})")
    move = r.get("move_limit", float)
    if move is not None and (not manipulated or not move > 0):
        raise r.fail("move_limit", "must be positive, and only for a manipulated variable")
    readback = r.node("readback") if manipulated else ""
    recommendation = r.node("recommendation") if manipulated else ""
    tag = Tag(name, r.node("node", required=True), unit.strip(), manipulated, low, high,
              readback, recommendation, move)  # fmt: skip
    r.done()
    return tag


def _supervisor(plant: PlantDefinition, table: Any, actions: tuple[Tag, ...], source: str) -> Any:
    from hoflon_cli.config import config_from_dict
    from hoflon_cli.control.supervisor import SupervisorConfig
    from hoflon_cli.errors import ConfigError

    if not isinstance(table, Mapping):
        raise LiveError(f"{source}: [supervisor] must be a table")
    if "move_limit" in table:
        raise LiveError(
            f"{source}: 'move_limit' in [supervisor] is not allowed: give each MV its "
            "move_limit in physical units under [signals.<MV>]"
        )
    try:
        config: SupervisorConfig = config_from_dict(SupervisorConfig, table, source)
    except ConfigError as err:
        raise LiveError(str(err).replace("[SupervisorConfig]", "[supervisor]")) from None
    signals = plant.spec.actions
    if any(t.move_limit is not None for t in actions):
        limits = tuple(
            (s.high - s.low) if t.move_limit is None else t.move_limit / abs(s.scale)
            for s, t in zip(signals, actions, strict=True)
        )
        config = replace(config, move_limit=limits)
    return config


def parse_tag_map(
    data: Mapping[str, Any], plant: PlantDefinition, source: str = "tag map"
) -> TagMap:
    """Build and check a :class:`TagMap` of ``plant`` from parsed TOML.

    Raises:
        LiveError: One line naming the file, table and key of the first problem.
    """
    if not isinstance(data, Mapping):
        raise LiveError(f"{source}: a tag map must be a TOML table")
    unknown = [k for k in data if k not in _TABLES]
    if unknown:
        raise LiveError(f"{source}: unknown table '{unknown[0]}' (known: {', '.join(_TABLES)})")
    spec = plant.spec
    head = _Table(data.get("tags", {}), "tags", source)
    named = head.get("plant", str, "")
    head.done()
    if named and named not in plant.names:
        raise LiveError(f"{source}: the tag map is for plant '{named}', not {spec.id}")
    signals = _Table(data.get("signals", {}), "signals", source)
    known = spec.observation_names + spec.action_names
    for name in signals.data:
        if name not in known:
            raise LiveError(
                f"{source}: unknown signal '{name}' in [signals] (the plant {spec.id} has "
                f"{', '.join(known)})"
            )
    missing = [n for n in known if n not in signals.data]
    if missing:
        raise LiveError(f"{source}: no tag for the plant's signal '{missing[0]}' in [signals]")
    tags = {name: _signal_tag(plant, name, signals.data[name], source) for name in known}

    trigger = _Table(data.get("trigger", {}), "trigger", source)
    kind = trigger.get("kind", str, "counter")
    if kind not in TRIGGER_KINDS:
        raise trigger.fail("kind", f"must be one of {', '.join(TRIGGER_KINDS)} (got {kind!r})")
    trigger_node = trigger.node("node", required=kind != "clock")
    trigger.done()
    beat = _Table(data.get("heartbeat", {}), "heartbeat", source)
    beat_node = beat.node("node")
    timeout = beat.get("timeout_samples", float, 2.0)
    if not timeout > 0:
        raise beat.fail("timeout_samples", "must be positive")
    beat.done()
    enable = _Table(data.get("enable", {}), "enable", source)
    enable_node = enable.node("node")
    enable.done()
    status_table = _Table(data.get("status", {}), "status", source)
    status = {k: status_table.node(k) for k in STATUS_TAGS}
    status_table.done()
    service = _Table(data.get("service", {}), "service", source)
    frozen = service.get("frozen_after", int, 0)
    late = service.get("late_fraction", float, 0.8)
    service.done()
    if frozen < 0:
        raise service.fail("frozen_after", "must be >= 0")
    if not 0 < late <= 1:
        raise service.fail("late_fraction", "must be in (0, 1]")
    actions = tuple(tags[n] for n in spec.action_names)
    return TagMap(
        plant=spec.id,
        measurements=tuple(tags[n] for n in spec.observation_names),
        actions=actions,
        trigger=trigger_node,
        trigger_kind=kind,
        heartbeat=beat_node,
        heartbeat_timeout=timeout,
        enable=enable_node,
        status={k: v for k, v in status.items() if v},
        frozen_after=frozen,
        late_fraction=late,
        supervisor=_supervisor(plant, data.get("supervisor", {}), actions, source),
        source=source,
        raw=dict(data),
    )


def load_tag_map(path: str | Path, plant: PlantDefinition) -> TagMap:
    """Read and check a tag map file.

    Raises:
        LiveError: An unreadable file, invalid TOML or an invalid tag map.
    """
    from hoflon_cli.config import read_toml
    from hoflon_cli.errors import ConfigError

    try:
        data = read_toml(path)
    except ConfigError as err:
        raise LiveError(str(err).replace("config file", "tag map")) from None
    return parse_tag_map(data, plant, source=Path(path).name)


def plant_tag_map(plant: PlantDefinition) -> TagMap:
    """The plant's own tag map: a description's ``[opcua]`` table, else the shipped file.

    Raises:
        LiveError: The plant has none (pass ``--tags``), or it is invalid.
    """
    table = plant.config_tables().get("opcua")
    if isinstance(table, Mapping):
        return parse_tag_map(table, plant, source=f"[opcua] of {plant.source or plant.id}")
    resource = resources.files("hoflon_cli").joinpath("configs", "tags", f"{plant.short}.toml")
    if not resource.is_file():
        raise LiveError(
            f"plant {plant.id} has no tag map of its own (no [opcua] table); pass --tags FILE"
        )
    source = f"{plant.short}.toml (shipped)"
    return parse_tag_map(_loads(resource.read_text(encoding="utf-8"), source), plant, source)


def _loads(text: str, source: str) -> dict[str, Any]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10 needs the tomli backport
        import tomli as tomllib
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise LiveError(f"invalid TOML in {source}: {err}") from None
